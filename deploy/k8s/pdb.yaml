# Voluntary disruptions (node drains, upgrades) take one pod at a time; its episodes end and
# its clients start new ones on the others (docs/operations.md#drain).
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
