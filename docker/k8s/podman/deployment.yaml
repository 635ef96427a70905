# The Deployment of docker/k8s/deployment.yaml, adapted for `podman kube play` on one host
# (docker/smoke-test.sh fills in __IMAGE__ and __PORT__):
# - hostNetwork on 127.0.0.1 only (no bridge network, no private address ranges);
# - one replica (podman runs one pod per Deployment);
# - no probe: podman 4.3 implements no `grpc:` probe and turns an `exec` probe into a
#   CMD-SHELL health check (`/bin/sh -c "... || exit 1"`), which cannot run in `scratch` (no
#   shell), so it always reports unhealthy; it ignores the image's HEALTHCHECK too. The smoke
#   test checks health from the host and with `podman exec ... /clamp-planner health`.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: clamp-planner
  labels:
    app.kubernetes.io/name: clamp-planner
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: clamp-planner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: clamp-planner
    spec:
      hostNetwork: true
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: planner
          image: __IMAGE__
          imagePullPolicy: Never
          args: ["serve"]
          env:
            - name: CLAMP_LISTEN
              value: "127.0.0.1:__PORT__"
            - name: CLAMP_HEALTH_ADDR
              value: "127.0.0.1:__PORT__"
          resources:
            requests:
              cpu: 500m
              memory: 192Mi
            limits:
              cpu: "2"
              memory: 384Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
