# Voluntary disruptions (node drains) keep at least one replica serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: lipsync
  labels:
    app.kubernetes.io/name: lipsync
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: lipsync
      app.kubernetes.io/component: server
