# CPU-based scaling. Inference is CPU-bound (workers x compute_threads cores per pod). New pods
# only take new episodes (and resumed ones); removing a pod moves its resumable episodes to the
# others and ends the rest, so scale down slowly. At least 2 replicas: one to fail over to.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: diar-server
  labels:
    app.kubernetes.io/name: diar-server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: diar-server
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 60
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      stabilizationWindowSeconds: 900
      policies:
        - type: Pods
          value: 1
          periodSeconds: 300
