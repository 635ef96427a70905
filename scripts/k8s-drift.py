"""Fails when docker/k8s/podman/deployment.yaml, the variant `podman kube play` runs in the
smoke test, drifts from docker/k8s/deployment.yaml in what they must share: the container's
args, resources and security context, the pod's user, seccomp profile and grace period. Run by
scripts/ops-checks. The variant's deliberate differences (host network, one replica, no
probes, no preStop, its own env) are documented in its header and not compared."""

import sys

import yaml


def spec(path):
    with open(path) as f:
        deployment = yaml.safe_load(f)
    pod = deployment["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    return {
        "args": container.get("args"),
        "resources": container.get("resources"),
        "container securityContext": container.get("securityContext"),
        "runAsUser": pod["securityContext"].get("runAsUser"),
        "runAsGroup": pod["securityContext"].get("runAsGroup"),
        "runAsNonRoot": pod["securityContext"].get("runAsNonRoot"),
        "seccompProfile": pod["securityContext"].get("seccompProfile"),
        "terminationGracePeriodSeconds": pod.get("terminationGracePeriodSeconds"),
    }


real, variant = (spec(path) for path in sys.argv[1:3])
drift = [key for key in real if real[key] != variant[key]]
for key in drift:
    print(f"{sys.argv[2]} drifts from {sys.argv[1]} in {key}: {variant[key]!r} != {real[key]!r}")
sys.exit(1 if drift else 0)
