# Super-Mimic on Kubernetes: the five services, redis and the coordinator's KEDA scaler. Render an overlay, not this:
#   kubectl apply -k deploy/overlays/cpu     (reference backends, no GPU)
#   kubectl apply -k deploy/overlays/gpu     (foundation backends, GPU nodes, vLLM for the VLM)
# Needs KEDA (keda.sh) for the ScaledObjects and an RWX storage class for the artifacts volume.
# The API-key Secret is created out of band, never committed: see secret.template.yaml.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: supermimic
labels:
  - pairs:
      app.kubernetes.io/part-of: supermimic
resources:
  - namespace.yaml
  - artifacts-pvc.yaml
  - redis.yaml
  - coordinator.yaml
  - planner.yaml
  - videogen.yaml
  - perception.yaml
  - robot.yaml
  - keda-coordinator.yaml
configMapGenerator:
  # One ConfigMap read by every service through envFrom; each reads only its own prefix (settings ignore the rest).
  - name: supermimic-config
    literals:
      - COORDINATOR_REDIS_URL=redis://redis:6379/0
      - COORDINATOR_PLANNER_URL=http://planner:8001
      - COORDINATOR_VIDEOGEN_URL=http://videogen:8002
      - COORDINATOR_PERCEPTION_URL=http://perception:8003
      - COORDINATOR_ROBOT_URL=http://robot:8004
      - COORDINATOR_ARTIFACT_ROOT=/artifacts
      # The job queue is the Redis stream <prefix>:queue (consumer group workers); the KEDA scalers read sm:queue.
      - COORDINATOR_KEY_PREFIX=sm
      - PLANNER_BACKEND=reference
      - VIDEOGEN_BACKEND=reference
      - PERCEPTION_BACKEND=reference
      - ROBOT_BACKEND=sim
      - MUJOCO_GL=egl
