# Scales the scoring replicas on CPU (scoring is CPU-bound: LibTorch on
# --score_threads cores). A new replica only gets *new* connections: clients
# already connected keep theirs until they reconnect or re-resolve DNS
# (docs/DEPLOY.md, "Scaling"). Scale-down is slow so that open episodes
# (Score streams) are rarely cut; a cut stream ends UNAVAILABLE after the
# server's grace period and the client reopens it on another replica.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: reds-server
  labels:
    app.kubernetes.io/name: reds-server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: reds-server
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
    scaleUp:
      stabilizationWindowSeconds: 30
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      stabilizationWindowSeconds: 600
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
