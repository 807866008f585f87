# Two Services over the same pods:
# - reds-server: one virtual IP. kube-proxy balances *connections*, and a gRPC
#   client keeps one connection, so every call of that client lands on one
#   replica. Fine for few clients or behind an L7 proxy / mesh.
# - reds-headless: no virtual IP; DNS returns every ready pod. Clients use
#   `dns:///reds-headless.NAMESPACE.svc.cluster.local:50051` with the
#   round_robin policy, so their streams and calls spread over the replicas.
apiVersion: v1
kind: Service
metadata:
  name: reds-server
  labels:
    app.kubernetes.io/name: reds-server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: reds-server
    app.kubernetes.io/component: scoring
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: reds-headless
  labels:
    app.kubernetes.io/name: reds-server
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: reds-server
    app.kubernetes.io/component: scoring
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
