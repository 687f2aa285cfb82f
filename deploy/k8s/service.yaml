# ClientIP affinity sends a reconnecting client back to the pod that holds its episodes. It is
# best effort (NAT, proxies, scale-down and rollouts break it). Episodes that are not resumable
# need it: their clients must answer NOT_FOUND by starting a new episode. Resumable ones continue
# on another pod from their token, and affinity only spares them that slower step. See
# docs/operations.md#episodes-and-replicas and #one-service-address.
apiVersion: v1
kind: Service
metadata:
  name: diar-server
  labels:
    app.kubernetes.io/name: diar-server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: diar-server
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP:
      timeoutSeconds: 3600
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9464
      targetPort: metrics
      appProtocol: http
