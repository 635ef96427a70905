# Headless: DNS returns every ready pod's address, so gRPC clients balance per request across
# replicas (HTTP/2 keeps one long-lived connection, which a ClusterIP would pin to one pod).
# Python: grpc.insecure_channel("dns:///clamp-planner.NAMESPACE.svc.cluster.local:50051",
#   options=[("grpc.lb_policy_name", "round_robin")]). Rust: tonic's Channel::balance_channel
#   over the resolved addresses, removing those that stop SERVING (a static balance_list keeps
#   picking a gone pod). See docs/deployment.md.
apiVersion: v1
kind: Service
metadata:
  name: clamp-planner
  labels:
    app.kubernetes.io/name: clamp-planner
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: clamp-planner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
