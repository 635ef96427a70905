# clamp-planner with TLS and mutual TLS: docker/k8s/deployment.yaml with the certificate, key and
# client CA from the Secret `clamp-planner-tls` (cert-manager's layout: tls.crt, tls.key, ca.crt)
# and the probes on the plaintext health port, since kubelet's gRPC probes cannot speak TLS.
# Apply it instead of docker/k8s/deployment.yaml (same name, labels and Service).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: clamp-planner
  labels:
    app.kubernetes.io/name: clamp-planner
    app.kubernetes.io/component: planner
spec:
  # No `replicas`: the HorizontalPodAutoscaler owns the count (from 2); a value here would
  # reset it on every `kubectl apply`.
  revisionHistoryLimit: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: clamp-planner
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: clamp-planner
        app.kubernetes.io/component: planner
    spec:
      # Longer than preStop (5 s) + the server's drain grace (CLAMP_DRAIN_GRACE, 10 s) + the
      # 1 s it gives computations to stop, so the kubelet never SIGKILLs a draining server.
      terminationGracePeriodSeconds: 30
      # One node lost takes one replica, not all: what the PodDisruptionBudget assumes.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: clamp-planner
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        # The Secret's files belong to this group (defaultMode 0440 below).
        fsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: clamp-planner
          image: localhost/clamp-planner:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            - name: CLAMP_LISTEN
              value: "0.0.0.0:50051"
            - name: CLAMP_METRICS_ADDR
              value: "0.0.0.0:9090"
            - name: CLAMP_DRAIN_GRACE
              value: "10s"
            # GOAWAY every 5 min: clients balancing over the headless Service re-resolve and
            # find the replicas the HPA added since they connected.
            - name: CLAMP_MAX_CONNECTION_AGE
              value: "5m"
            - name: CLAMP_LOG_FORMAT
              value: json
            # Connection memory bounded under the memory limit, as in ../deployment.yaml.
            - name: CLAMP_MAX_CONNECTIONS
              value: "256"
            - name: CLAMP_HTTP2_MAX_CONCURRENT_STREAMS
              value: "64"
            - name: CLAMP_TLS_CERT
              value: /etc/clamp-planner/tls/tls.crt
            - name: CLAMP_TLS_KEY
              value: /etc/clamp-planner/tls/tls.key
            # Clients must present a certificate this CA signed; drop it for TLS without mTLS.
            - name: CLAMP_TLS_CLIENT_CA
              value: /etc/clamp-planner/tls/ca.crt
            # The kubelet updates the mounted Secret in place when cert-manager renews it (up
            # to about a minute later); the server reloads the files when they change. A
            # change caught half-way fails to load, keeps the old material and is retried.
            - name: CLAMP_TLS_WATCH_INTERVAL
              value: "30s"
            # grpc.health.v1.Health alone, in plaintext, for the probes (and the image's
            # HEALTHCHECK, `clamp-planner health`, which calls CLAMP_HEALTH_ADDR).
            - name: CLAMP_HEALTH_LISTEN
              value: "0.0.0.0:50052"
            - name: CLAMP_HEALTH_ADDR
              value: "127.0.0.1:50052"
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
            - name: health
              containerPort: 50052
              protocol: TCP
          volumeMounts:
            - name: tls
              mountPath: /etc/clamp-planner/tls
              readOnly: true
          # Native gRPC probes on the plaintext health port, which answers with the main
          # listener's status: NOT_SERVING once draining, so readiness fails then; the pod has
          # left the endpoints when it began terminating (preStop below).
          startupProbe:
            grpc:
              port: 50052
            periodSeconds: 1
            failureThreshold: 30
          readinessProbe:
            grpc:
              port: 50052
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50052
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Give endpoints/DNS time to drop this pod before SIGTERM starts the drain
            # (the image has no shell, so the kubelet's own sleep action: Kubernetes >= 1.29).
            preStop:
              sleep:
                seconds: 5
          resources:
            # Planning is CPU-bound and the heap is small: requests sized for the
            # benchmarks' throughput per core (docs/benchmarks.md), limits for bursts.
            # Memory: RSS after a load run is 56-67 MB and peaked at 127-162 MB under a
            # flood of 10,000-link calls past the queue; the request covers that peak, the
            # limit keeps ~2x it.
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
      volumes:
        - name: tls
          secret:
            secretName: clamp-planner-tls
            # Readable by the server's group (fsGroup) only.
            defaultMode: 0440
