# syntax=docker/dockerfile:1.7
# Perception: hand landmarks (MediaPipe), scene objects, tracking, video depth and grasp proposals.
# PERCEPTION_BACKEND=foundation runs Grounded SAM 2 and Depth Anything on a GPU (weights from PERCEPTION_GDINO_PATH,
# PERCEPTION_SAM2_PATH and PERCEPTION_DEPTH_PATH, mounted at /models); PERCEPTION_BACKEND=reference runs the RGB-D
# tabletop segmentation, OpenCV tracking and the antipodal grasp sampler on the CPU in the same image.
# Build from the repository root: docker build -f docker/perception.Dockerfile .
ARG CUDA_IMAGE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu22.04
FROM ${CUDA_IMAGE}

ENV DEBIAN_FRONTEND=noninteractive \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Python 3.11 from deadsnakes (Ubuntu 22.04 ships 3.10), in a venv that owns `python` and `pip`.
# libusb-1.0-0: open3d-cpu's library links it. libgl1/libegl1/libgles2: mediapipe's native graph libraries.
RUN apt-get update \
    && apt-get install -y --no-install-recommends software-properties-common gpg-agent \
    && add-apt-repository -y ppa:deadsnakes/ppa \
    && apt-get update \
    && apt-get install -y --no-install-recommends \
        python3.11 python3.11-venv libglib2.0-0 libgl1 libegl1 libgles2 libusb-1.0-0 \
    && apt-get purge -y software-properties-common && apt-get autoremove -y \
    && rm -rf /var/lib/apt/lists/*
RUN python3.11 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

RUN groupadd --gid 10001 supermimic \
    && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin supermimic

WORKDIR /opt/supermimic
# requirements.lock (the development venv's exact versions) constrains every install, so an image runs what the
# tests ran; docker/constraints.txt holds the pins that must never move.
COPY requirements.lock ./
COPY docker/constraints.txt docker/healthcheck.py docker/fix-cv2.sh docker/
# A CUDA build of torch. The PyPI Linux wheel is one (it brings its CUDA runtime as nvidia-* wheels, so only the
# driver comes from the host); TORCH_INDEX_URL can point at a download.pytorch.org/whl/cuXXX index instead.
ARG TORCH_INDEX_URL=https://pypi.org/simple
RUN pip install --index-url ${TORCH_INDEX_URL} torch==2.13.0
# mediapipe 0.10.21 needs numpy<2 (the constraints file holds it there) and pulls opencv-contrib-python: fix-cv2.sh
# swaps it for the headless build.
RUN pip install -c requirements.lock -c docker/constraints.txt mediapipe==0.10.21 open3d-cpu transformers accelerate tokenizers \
    && sh docker/fix-cv2.sh

COPY shared shared
COPY services/perception services/perception
# Editable installs keep package data next to the code, read from /opt/supermimic.
RUN pip install -c requirements.lock -c docker/constraints.txt -e ./shared -e "./services/perception[foundation]" \
    && sh docker/fix-cv2.sh

ENV PERCEPTION_HOST=0.0.0.0 \
    PERCEPTION_PORT=8003 \
    HF_HUB_OFFLINE=1 \
    HF_HOME=/tmp/hf
# Relative paths in settings (the robot's fence store, ...) resolve under a folder the service may write.
RUN mkdir -p /artifacts /models /var/lib/supermimic && chown supermimic:supermimic /artifacts /var/lib/supermimic
WORKDIR /var/lib/supermimic
USER supermimic
RUN python -c "import mediapipe, open3d, cv2; print('mediapipe', mediapipe.__version__, 'cv2', cv2.__version__)"
EXPOSE 8003
# start-period: loading GroundingDINO, SAM 2 and Depth Anything from disk takes minutes.
HEALTHCHECK --interval=30s --timeout=10s --start-period=15m --retries=5 \
    CMD ["python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8003/readyz"]
CMD ["python", "-m", "sm_perception"]
