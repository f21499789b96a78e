# Super-Mimic on one host: five services, redis and (GPU stack) a vLLM server. Usage: docs/deploy.md.
#
# Profiles. Compose always starts services that have no `profiles` key and has no "default profile", so:
# - The CPU stack (reference backends, simulated robot, no weights) carries no profile. `docker compose up` starts it,
#   and so does `docker compose --profile cpu up` (`cpu` names this default stack; no service needs enabling).
# - The GPU stack is the `gpu` profile: the same services with a `-gpu` suffix on the foundation backends, with GPU
#   device reservations, plus `vlm` (the stock vLLM OpenAI server with Qwen2.5-VL-72B-Instruct AWQ) for the planner.
#   `docker compose --profile gpu up coordinator-gpu` starts exactly that stack (the named service and what it depends
#   on). Plain `--profile gpu up` also keeps the CPU stack running beside it; the two never share a job queue, since
#   the GPU coordinator uses redis database 1.
# Both stacks share redis (AOF on), the artifacts volume and, on the GPU side, the read-only models folder.
#
# No top-level `name:` (docker-compose v1 refuses it): the project is named after the folder, or `-p NAME`.
# Images. Videogen and perception are built in two variants of one Dockerfile (build arg VARIANT): the CPU stack runs
# `-cpu` tags, the GPU stack the CUDA ones. The base images are variables, defaulting to the public ones (the same
# defaults as the Dockerfiles' ARGs): SM_PYTHON_IMAGE, SM_CUDA_IMAGE and SM_REDIS_IMAGE. `make images` builds every
# CPU image, also where no registry can be reached (docs/deploy.md).

x-base-images:
  python: &python-image "${SM_PYTHON_IMAGE:-python:3.11-slim-bookworm}"
  cuda: &cuda-image "${SM_CUDA_IMAGE:-nvidia/cuda:12.8.1-cudnn-runtime-ubuntu22.04}"

x-image-build:
  coordinator: &build-coordinator
    {context: ., dockerfile: docker/coordinator.Dockerfile, args: {PYTHON_IMAGE: *python-image}}
  planner: &build-planner {context: ., dockerfile: docker/planner.Dockerfile, args: {PYTHON_IMAGE: *python-image}}
  robot: &build-robot {context: ., dockerfile: docker/robot.Dockerfile, args: {PYTHON_IMAGE: *python-image}}
  videogen-cpu: &build-videogen-cpu
    {context: ., dockerfile: docker/videogen.Dockerfile, args: {VARIANT: cpu, PYTHON_IMAGE: *python-image}}
  perception-cpu: &build-perception-cpu
    {context: ., dockerfile: docker/perception.Dockerfile, args: {VARIANT: cpu, PYTHON_IMAGE: *python-image}}
  videogen-gpu: &build-videogen-gpu
    {context: ., dockerfile: docker/videogen.Dockerfile, args: {VARIANT: gpu, CUDA_IMAGE: *cuda-image}}
  perception-gpu: &build-perception-gpu
    {context: ., dockerfile: docker/perception.Dockerfile, args: {VARIANT: gpu, CUDA_IMAGE: *cuda-image}}

# The test of each healthcheck is set per service: it names the service's own port and /readyz.
x-health: &health
  interval: 10s
  timeout: 5s
  retries: 6
  start_period: 60s

# Foundation models load from disk for minutes before /readyz turns 200.
x-health-gpu: &health-gpu
  interval: 30s
  timeout: 10s
  retries: 5
  start_period: 20m

x-service: &service
  restart: unless-stopped
  volumes:
    - artifacts:/artifacts

x-gpu-service: &gpu-service
  restart: unless-stopped
  volumes:
    - artifacts:/artifacts
    - ${SM_MODELS_DIR:-./models}:/models:ro
  shm_size: 8gb

# Every service: the deployed profile (a service without the internal token refuses to start) and the token that
# internal calls carry. The secrets come from the host or the ignored .env, which `make secrets` writes; compose
# stops with the message below when one is missing, never falling back to a default.
x-internal-env: &internal-env
  SM_PROFILE: deployed
  SM_SERVICE_TOKEN: ${SM_SERVICE_TOKEN:?run `make secrets` (writes .env) or export SM_SERVICE_TOKEN}
  # The coordinator sends large media (demo, frames, observations, imagined videos) as file:///artifacts/... URIs;
  # every service mounts the artifacts volume there and reads blobs only under it.
  SM_BLOB_ROOTS: /artifacts

x-coordinator-env: &coordinator-env
  <<: *internal-env
  COORDINATOR_HOST: 0.0.0.0
  COORDINATOR_PORT: "8000"
  COORDINATOR_ARTIFACT_ROOT: /artifacts
  # Passed through from the host only when set there (never a default secret): a comma-separated list of keys.
  COORDINATOR_API_KEYS:

services:
  redis:
    image: ${SM_REDIS_IMAGE:-redis:7.4-alpine}
    # AOF: job records, event streams and the work queue survive a restart. A password: only the coordinator has it.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec",
              "--requirepass", "${SM_REDIS_PASSWORD:?run `make secrets` (writes .env) or export SM_REDIS_PASSWORD}"]
    environment:
      REDISCLI_AUTH: ${SM_REDIS_PASSWORD}
    restart: unless-stopped
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  # ---------------------------------------------------------------- CPU stack (no profile: the default)
  coordinator:
    <<: *service
    build: *build-coordinator
    image: supermimic/coordinator:${SM_TAG:-dev}
    environment:
      <<: *coordinator-env
      COORDINATOR_REDIS_URL: redis://:${SM_REDIS_PASSWORD}@redis:6379/0
      COORDINATOR_PLANNER_URL: http://planner:8001
      COORDINATOR_VIDEOGEN_URL: http://videogen:8002
      COORDINATOR_PERCEPTION_URL: http://perception:8003
      COORDINATOR_ROBOT_URL: http://robot:8004
    ports:
      - "${SM_COORDINATOR_PORT:-8000}:8000"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8000/readyz"]
    depends_on:
      redis: {condition: service_healthy}
      planner: {condition: service_healthy}
      videogen: {condition: service_healthy}
      perception: {condition: service_healthy}
      robot: {condition: service_healthy}

  planner:
    <<: *service
    build: *build-planner
    image: supermimic/planner:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      PLANNER_BACKEND: reference
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8001/readyz"]

  videogen:
    <<: *service
    build: *build-videogen-cpu
    image: supermimic/videogen:${SM_TAG:-dev}-cpu
    environment:
      <<: *internal-env
      VIDEOGEN_BACKEND: reference
      # Generations in Redis and videos in the shared artifacts volume, so any replica (or a restarted one) has them.
      VIDEOGEN_REDIS_URL: redis://:${SM_REDIS_PASSWORD}@redis:6379/0
      VIDEOGEN_ARTIFACT_ROOT: /artifacts
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8002/readyz"]
    depends_on:
      redis: {condition: service_healthy}

  perception:
    <<: *service
    build: *build-perception-cpu
    image: supermimic/perception:${SM_TAG:-dev}-cpu
    environment:
      <<: *internal-env
      PERCEPTION_BACKEND: reference
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8003/readyz"]

  robot:
    <<: *service
    # The fence store of executed command ids outlives the container: a motion is never sent twice.
    volumes:
      - artifacts:/artifacts
      - robot-state:/var/lib/supermimic/robot
    build: *build-robot
    image: supermimic/robot:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      ROBOT_BACKEND: sim
      MUJOCO_GL: egl
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8004/readyz"]

  # ---------------------------------------------------------------- GPU stack (profile gpu)
  # GPU layout: vlm on ${SM_VLM_GPU:-0}; videogen and perception share ${SM_VIDEOGEN_GPU:-1}/${SM_PERCEPTION_GPU:-1}.
  # videogen's default, Wan2.2 I2V-A14B, needs an 80 GB GPU of its own. On a single 80 GB GPU set all three to 0, serve
  # Qwen2.5-VL-7B-Instruct (SM_VLM_MODEL, SM_VLM_SERVED_NAME) instead of the 72B one, give vLLM
  # SM_VLM_GPU_MEMORY_UTILIZATION=0.35 and run TI2V-5B (SM_WAN_DIR, SM_LIGHTNING_LORA=, SM_LIGHTNING_LORA_2=):
  # docs/deploy.md, "One GPU for everything".
  coordinator-gpu:
    <<: *service
    profiles: [gpu]
    build: *build-coordinator
    image: supermimic/coordinator:${SM_TAG:-dev}
    environment:
      <<: *coordinator-env
      COORDINATOR_REDIS_URL: redis://:${SM_REDIS_PASSWORD}@redis:6379/1
      COORDINATOR_PLANNER_URL: http://planner-gpu:8001
      COORDINATOR_VIDEOGEN_URL: http://videogen-gpu:8002
      COORDINATOR_PERCEPTION_URL: http://perception-gpu:8003
      COORDINATOR_ROBOT_URL: http://robot-gpu:8004
    ports:
      - "${SM_GPU_COORDINATOR_PORT:-8100}:8000"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8000/readyz"]
    depends_on:
      redis: {condition: service_healthy}
      planner-gpu: {condition: service_healthy}
      videogen-gpu: {condition: service_healthy}
      perception-gpu: {condition: service_healthy}
      robot-gpu: {condition: service_healthy}

  planner-gpu:
    <<: *service
    profiles: [gpu]
    build: *build-planner
    image: supermimic/planner:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      PLANNER_BACKEND: foundation
      PLANNER_VLM_BASE_URL: http://vlm:8000/v1
      PLANNER_VLM_MODEL: ${SM_VLM_SERVED_NAME:-Qwen/Qwen2.5-VL-72B-Instruct}
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8001/readyz"]
    depends_on:
      vlm: {condition: service_healthy}

  videogen-gpu:
    <<: *gpu-service
    profiles: [gpu]
    build: *build-videogen-gpu
    image: supermimic/videogen:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      VIDEOGEN_BACKEND: foundation
      VIDEOGEN_REDIS_URL: redis://:${SM_REDIS_PASSWORD}@redis:6379/1
      VIDEOGEN_ARTIFACT_ROOT: /artifacts
      VIDEOGEN_WAN_PATH: /models/${SM_WAN_DIR:-Wan2.2-I2V-A14B-Diffusers}
      # Lightning's two I2V-A14B LoRAs (paths in the container); set both empty for TI2V-5B, which has none
      VIDEOGEN_LIGHTNING_LORA_PATH: ${SM_LIGHTNING_LORA-/models/Wan2.2-Lightning/Wan2.2-I2V-A14B-4steps-lora-rank64-Seko-V1/high_noise_model.safetensors}
      VIDEOGEN_LIGHTNING_LORA_2_PATH: ${SM_LIGHTNING_LORA_2-/models/Wan2.2-Lightning/Wan2.2-I2V-A14B-4steps-lora-rank64-Seko-V1/low_noise_model.safetensors}
      VIDEOGEN_DEVICE: cuda
    healthcheck:
      <<: *health-gpu
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8002/readyz"]
    depends_on:
      redis: {condition: service_healthy}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${SM_VIDEOGEN_GPU:-1}"]
              capabilities: [gpu]

  perception-gpu:
    <<: *gpu-service
    profiles: [gpu]
    build: *build-perception-gpu
    image: supermimic/perception:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      PERCEPTION_BACKEND: foundation
      # MediaPipe hands run on the CPU in both families.
      PERCEPTION_HANDS_BACKEND: reference
      PERCEPTION_GDINO_PATH: /models/${SM_GDINO_DIR:-grounding-dino-base}
      PERCEPTION_SAM2_PATH: /models/${SM_SAM2_DIR:-sam2.1-hiera-large}
      PERCEPTION_DEPTH_PATH: /models/${SM_DEPTH_DIR:-Depth-Anything-V2-Large-hf}
      PERCEPTION_DEVICE: cuda
    healthcheck:
      <<: *health-gpu
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8003/readyz"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${SM_PERCEPTION_GPU:-1}"]
              capabilities: [gpu]

  # The robot service needs no GPU; the GPU stack gets its own so the two stacks never drive one scene.
  robot-gpu:
    <<: *service
    profiles: [gpu]
    # The fence store of executed command ids outlives the container: a motion is never sent twice.
    volumes:
      - artifacts:/artifacts
      - robot-gpu-state:/var/lib/supermimic/robot
    build: *build-robot
    image: supermimic/robot:${SM_TAG:-dev}
    environment:
      <<: *internal-env
      ROBOT_BACKEND: ${SM_ROBOT_BACKEND:-sim}
      MUJOCO_GL: egl
    healthcheck:
      <<: *health
      test: ["CMD", "python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8004/readyz"]

  # The stock vLLM OpenAI-compatible server. AWQ 4-bit weights (~41 GB) leave room for the KV cache on one 80 GB GPU.
  vlm:
    profiles: [gpu]
    image: vllm/vllm-openai:${SM_VLLM_TAG:-v0.10.1.1}
    restart: unless-stopped
    command:
      - --model
      - /models/${SM_VLM_MODEL:-Qwen2.5-VL-72B-Instruct-AWQ}
      - --served-model-name
      - ${SM_VLM_SERVED_NAME:-Qwen/Qwen2.5-VL-72B-Instruct}
      - --max-model-len
      - "32768"
      # vLLM's share of its GPU. 0.92 suits a GPU of its own (SM_VLM_GPU apart from videogen's and perception's);
      # on one GPU for everything serve Qwen2.5-VL-7B-Instruct at 0.35 (docs/deploy.md, "One GPU for everything").
      - --gpu-memory-utilization
      - "${SM_VLM_GPU_MEMORY_UTILIZATION:-0.92}"
      # What the planner sends: at most PLANNER_VLM_MAX_IMAGES (8) images, no video, each at most
      # PLANNER_VLM_IMAGE_MAX_SIDE (768) px on its longer side, so max_pixels = 768 * 768. vLLM reserves memory for
      # the largest input these allow (Qwen2.5-VL's own default is 12845056 pixels, 16384 tokens, per image).
      - --limit-mm-per-prompt
      - '{"image": 8, "video": 0}'
      - --mm-processor-kwargs
      - '{"max_pixels": 589824}'
      - --port
      - "8000"
    environment:
      HF_HUB_OFFLINE: "1"
    volumes:
      - ${SM_MODELS_DIR:-./models}:/models:ro
    ipc: host
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=5)"]
      interval: 30s
      timeout: 10s
      retries: 5
      start_period: 30m
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["${SM_VLM_GPU:-0}"]
              capabilities: [gpu]

volumes:
  redis-data:
  artifacts:
  robot-state:
  robot-gpu-state:
