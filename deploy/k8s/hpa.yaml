# Scale on CPU: rendering (llvmpipe) and MLPG are CPU-bound, so CPU tracks the render queue.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: lipsync
  labels:
    app.kubernetes.io/name: lipsync
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: lipsync
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      # Renders are bursty (a dialog turn at a time): do not shed pods between bursts.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
