# coordinator: the job API and the plan-imagine-execute-verify loop; scaled by KEDA on its job stream's lag (keda-coordinator.yaml).
apiVersion: v1
kind: Service
metadata:
  name: coordinator
  labels:
    app.kubernetes.io/name: coordinator
spec:
  selector:
    app.kubernetes.io/name: coordinator
  ports:
    - name: http
      port: 8000
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: coordinator
  labels:
    app.kubernetes.io/name: coordinator
spec:
  # No replicas field: KEDA owns the count (keda-coordinator.yaml).
  selector:
    matchLabels:
      app.kubernetes.io/name: coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: coordinator
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: coordinator
          image: supermimic/coordinator:latest
          ports:
            - name: http
              containerPort: 8000
          env:
            - name: COORDINATOR_HOST
              value: 0.0.0.0
            - name: COORDINATOR_PORT
              value: "8000"
            - name: SM_SERVICE_TOKEN
              valueFrom:
                secretKeyRef: {name: supermimic-internal, key: SM_SERVICE_TOKEN}
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef: {name: supermimic-internal, key: REDIS_PASSWORD}
            - name: COORDINATOR_REDIS_URL
              value: redis://:$(REDIS_PASSWORD)@redis:6379/0
          envFrom:
            - configMapRef:
                name: supermimic-config
            - secretRef:
                # Created out of band: see secret.template.yaml.
                name: supermimic-api-keys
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
            requests: {cpu: "250m", memory: 512Mi}
            limits: {memory: 2Gi}
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: supermimic-artifacts
