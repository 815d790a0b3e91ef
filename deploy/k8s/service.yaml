# ClusterIP for REST (balanced per connection, fine for HTTP/1.1 clients).
apiVersion: v1
kind: Service
metadata:
  name: lipsync
  labels:
    app.kubernetes.io/name: lipsync
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: lipsync
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
---
# Headless: one DNS A record per ready pod, so that gRPC clients balance per call
# (`lipsync-client --grpc dns:///lipsync-grpc.NAMESPACE.svc.cluster.local:50051`, round_robin).
# A ClusterIP would pin each long-lived HTTP/2 connection, and all its calls, to one pod.
apiVersion: v1
kind: Service
metadata:
  name: lipsync-grpc
  labels:
    app.kubernetes.io/name: lipsync
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: lipsync
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
