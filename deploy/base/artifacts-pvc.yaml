# Large artifacts (videos, depth, trajectories) shared by every pod; ReadWriteMany because pods of several
# Deployments, on several nodes, read and write it. Point COORDINATOR_ARTIFACT_ROOT at s3:// to drop it.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: supermimic-artifacts
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 100Gi
