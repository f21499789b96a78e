# perception: hands, scene objects, tracking, video depth and grasp proposals.
apiVersion: v1
kind: Service
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: perception
spec:
  selector:
    app.kubernetes.io/name: perception
  ports:
    - name: http
      port: 8003
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: perception
spec:
  # No replicas field: 1 by default; the gpu overlay hands the count to KEDA.
  selector:
    matchLabels:
      app.kubernetes.io/name: perception
  template:
    metadata:
      labels:
        app.kubernetes.io/name: perception
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8003"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: perception
          image: supermimic/perception:latest
          ports:
            - name: http
              containerPort: 8003
          env:
            - name: PERCEPTION_HOST
              value: 0.0.0.0
            - name: PERCEPTION_PORT
              value: "8003"
            - name: SM_SERVICE_TOKEN
              valueFrom:
                secretKeyRef: {name: supermimic-internal, key: SM_SERVICE_TOKEN}
          envFrom:
            - configMapRef:
                name: supermimic-config
          # /readyz is 503 until the backend is loaded and warm; the startup probe holds liveness off until then.
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests: {cpu: "500m", memory: 1Gi}
            limits: {memory: 8Gi}
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: supermimic-artifacts
