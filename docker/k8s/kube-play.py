"""Writes docker/k8s/deployment.yaml, the Deployment Kubernetes runs, as `podman kube play`
runs it on this one host (docker/smoke-test.sh), changed only where one host with podman 4.3
needs it:

- one replica (the HorizontalPodAutoscaler owns the count in Kubernetes; podman runs one pod);
- the host's network, every port on 127.0.0.1 (no bridge network, no private address range),
  so CLAMP_LISTEN, CLAMP_METRICS_ADDR and the probes name the ports given, and the container
  declares no ports (podman would publish them, which it refuses on the host's network);
- the image given, never pulled;
- for docker/k8s/tls/deployment.yaml, the health port given (CLAMP_HEALTH_LISTEN, the
  HEALTHCHECK's CLAMP_HEALTH_ADDR and the probes) and the Secret volume as a host directory
  holding the same files (tls.crt, tls.key, ca.crt): podman 4.3 has no Kubernetes Secrets.

Everything else (args, the rest of the env, resources, security contexts, grace period,
probes, preStop) is the Deployment's own; docs/deployment.md says which of them podman acts on.

    python docker/k8s/kube-play.py DEPLOYMENT IMAGE GRPC_PORT METRICS_PORT [HEALTH_PORT TLS_DIR] > kube.yaml
"""

import sys

import yaml

LOOPBACK = "127.0.0.1"


def for_kube_play(deployment, image, grpc_port, metrics_port, health_port=None, tls_dir=None):
    deployment["spec"]["replicas"] = 1
    pod = deployment["spec"]["template"]["spec"]
    pod["hostNetwork"] = True
    (container,) = pod["containers"]
    container["image"] = image
    container["imagePullPolicy"] = "Never"
    del container["ports"]
    addresses = {
        "CLAMP_LISTEN": f"{LOOPBACK}:{grpc_port}",
        "CLAMP_METRICS_ADDR": f"{LOOPBACK}:{metrics_port}",
    }
    if health_port is not None:
        addresses["CLAMP_HEALTH_LISTEN"] = f"{LOOPBACK}:{health_port}"
    env = container["env"]
    missing = set(addresses) - {var["name"] for var in env}
    if missing:
        sys.exit(f"the Deployment sets no {', '.join(sorted(missing))}: update kube-play.py")
    # The image's `clamp-planner health` (its HEALTHCHECK) calls CLAMP_HEALTH_ADDR: the
    # plaintext health port when there is one.
    addresses["CLAMP_HEALTH_ADDR"] = addresses.get("CLAMP_HEALTH_LISTEN", addresses["CLAMP_LISTEN"])
    probe_port = grpc_port if health_port is None else health_port
    env[:] = [var for var in env if var["name"] not in addresses]
    env += [{"name": name, "value": value} for name, value in addresses.items()]
    # The probes name the gRPC port; on the host's network it is the one given.
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        if "grpc" in container.get(probe, {}):
            container[probe]["grpc"]["port"] = probe_port
    if tls_dir is not None:
        volumes = pod.get("volumes", [])
        secrets = [volume for volume in volumes if "secret" in volume]
        if not secrets:
            sys.exit("TLS_DIR given but the Deployment mounts no Secret: update kube-play.py")
        for volume in secrets:
            del volume["secret"]
            volume["hostPath"] = {"path": tls_dir, "type": "Directory"}
    return deployment


def main():
    path, image, grpc_port, metrics_port = sys.argv[1:5]
    health_port, tls_dir = (int(sys.argv[5]), sys.argv[6]) if len(sys.argv) > 6 else (None, None)
    with open(path) as f:
        deployment = yaml.safe_load(f)
    yaml.safe_dump(
        for_kube_play(deployment, image, int(grpc_port), int(metrics_port), health_port, tls_dir),
        sys.stdout,
        sort_keys=False,
    )


if __name__ == "__main__":
    main()
