# Voluntary disruptions (node drains, upgrades) keep at least one replica serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: clamp-planner
  labels:
    app.kubernetes.io/name: clamp-planner
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: clamp-planner
