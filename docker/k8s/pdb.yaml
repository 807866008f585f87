# Keeps a replica serving during node drains and cluster upgrades.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: reds-server
  labels:
    app.kubernetes.io/name: reds-server
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: reds-server
      app.kubernetes.io/component: scoring
