# Voluntary disruptions (node drains, upgrades) take one pod at a time, so another pod is always
# there: its resumable episodes resume on the others, the rest end and their clients start new
# ones there (docs/operations.md#drain, #failover).
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: diar-server
  labels:
    app.kubernetes.io/name: diar-server
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: diar-server
