# lipsync replicas: REST on 8000, gRPC on 50051, default clone baked into the image.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: lipsync
  labels:
    app.kubernetes.io/name: lipsync
    app.kubernetes.io/component: server
spec:
  # The HorizontalPodAutoscaler owns the replica count; this is only the first rollout's.
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: lipsync
      app.kubernetes.io/component: server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: lipsync
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      # In-flight renders finish: the server drains on SIGTERM, readiness drops first.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: lipsync
              app.kubernetes.io/component: server
      containers:
        - name: lipsync
          image: lipsync:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            - name: PYOPENGL_PLATFORM
              value: osmesa
            - name: LIPSYNC_MODELS
              value: /opt/lipsync/models
            - name: LIPSYNC_HOST
              value: 0.0.0.0
            - name: LIPSYNC_PORT
              value: "8000"
            - name: LIPSYNC_GRPC_PORT
              value: "50051"
            # One render process per requested CPU: the HPA adds pods, not processes.
            - name: LIPSYNC_WORKERS
              value: "1"
          resources:
            # Rendering is software GL (llvmpipe): CPU-bound, and the HPA scales on this request.
            requests:
              cpu: "1"
              memory: 768Mi
            limits:
              cpu: "2"
              memory: 2Gi
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            failureThreshold: 24
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 3
          # Ready once the clones are loaded (trajectories), while the render workers still start;
          # a Deployment that serves renders only would probe /readyz?require=clones,renderer.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
