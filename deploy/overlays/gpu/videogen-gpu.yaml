# videogen on a GPU node: one GPU per pod. Wan2.2 TI2V-5B (bf16, with its UMT5 text encoder and VAE) needs ~30 GB of GPU memory.
# The startup probe allows 20 minutes for the models to load from the models volume before liveness applies.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: videogen
spec:
  template:
    spec:
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: videogen
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 10
            failureThreshold: 120
          resources:
            requests: {cpu: "4", memory: 32Gi, nvidia.com/gpu: 1}
            limits: {memory: 64Gi, nvidia.com/gpu: 1}
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
            - name: dshm
              mountPath: /dev/shm
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: supermimic-models
            readOnly: true
        - name: dshm
          emptyDir:
            medium: Memory
            sizeLimit: 8Gi
