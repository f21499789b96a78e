# robot: observations and fenced motion execution; one robot (one simulated scene), so one replica.
apiVersion: v1
kind: Service
metadata:
  name: robot
  labels:
    app.kubernetes.io/name: robot
spec:
  selector:
    app.kubernetes.io/name: robot
  ports:
    - name: http
      port: 8004
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: robot
  labels:
    app.kubernetes.io/name: robot
spec:
  replicas: 1
  # Recreate: two pods must never drive one robot, not even during a rollout.
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: robot
  template:
    metadata:
      labels:
        app.kubernetes.io/name: robot
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8004"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: robot
          image: supermimic/robot:latest
          ports:
            - name: http
              containerPort: 8004
          env:
            - name: ROBOT_HOST
              value: 0.0.0.0
            - name: ROBOT_PORT
              value: "8004"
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
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: artifacts
              mountPath: /artifacts
            # The fence store of executed command ids (ROBOT_FENCE_PATH) outlives the pod.
            - name: robot-state
              mountPath: /var/lib/supermimic/robot
      volumes:
        - name: artifacts
          persistentVolumeClaim:
            claimName: supermimic-artifacts
        - name: robot-state
          persistentVolumeClaim:
            claimName: supermimic-robot-state
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: supermimic-robot-state
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 1Gi
