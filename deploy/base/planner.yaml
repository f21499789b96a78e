# planner: HIT: keyframes, baseline plan, subtask planning, verification, grasp choice.
apiVersion: v1
kind: Service
metadata:
  name: planner
  labels:
    app.kubernetes.io/name: planner
spec:
  selector:
    app.kubernetes.io/name: planner
  ports:
    - name: http
      port: 8001
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: planner
  labels:
    app.kubernetes.io/name: planner
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: planner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: planner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8001"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: planner
          image: supermimic/planner:latest
          ports:
            - name: http
              containerPort: 8001
          env:
            - name: PLANNER_HOST
              value: 0.0.0.0
            - name: PLANNER_PORT
              value: "8001"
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
