# Model weights, filled once (e.g. a Job running `huggingface-cli download` into it) and mounted read-only:
# Qwen2.5-VL-72B-Instruct-AWQ, Wan2.2-TI2V-5B-Diffusers, Wan2.2-Lightning, grounding-dino-base, sam2.1-hiera-large,
# Depth-Anything-V2-Large-hf. ReadOnlyMany so every GPU pod on every node mounts the same copy.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: supermimic-models
spec:
  accessModes: [ReadOnlyMany]
  resources:
    requests:
      storage: 400Gi
