# Scale on CPU: the work is CPU-bound and the service stateless, so replicas add capacity
# linearly once clients balance across them (headless Service + round_robin).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: clamp-planner
  labels:
    app.kubernetes.io/name: clamp-planner
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: clamp-planner
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      # Clients re-resolve DNS lazily; do not flap replicas they have just found.
      stabilizationWindowSeconds: 300
