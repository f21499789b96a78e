# syntax=docker/dockerfile:1.7
# Videogen (FDP generation): the imagined future video of one subtask. VIDEOGEN_BACKEND=foundation runs diffusers
# Wan2.2 image-to-video with the Lightning 4-step distillation on a GPU (weights from VIDEOGEN_WAN_PATH, mounted at
# /models); VIDEOGEN_BACKEND=reference runs the kinematic imaginer on the CPU in the same image.
# Build from the repository root: docker build -f docker/videogen.Dockerfile .
ARG CUDA_IMAGE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu22.04
FROM ${CUDA_IMAGE}

ENV DEBIAN_FRONTEND=noninteractive \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Python 3.11 from deadsnakes (Ubuntu 22.04 ships 3.10), in a venv that owns `python` and `pip`.
RUN apt-get update \
    && apt-get install -y --no-install-recommends software-properties-common gpg-agent \
    && add-apt-repository -y ppa:deadsnakes/ppa \
    && apt-get update \
    && apt-get install -y --no-install-recommends \
        python3.11 python3.11-venv libglib2.0-0 libgl1 libegl1 libusb-1.0-0 \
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
RUN pip install -c requirements.lock -c docker/constraints.txt diffusers transformers accelerate tokenizers sentencepiece

COPY shared shared
COPY services/videogen services/videogen
# Editable installs keep package data next to the code, read from /opt/supermimic.
RUN pip install -c requirements.lock -c docker/constraints.txt -e ./shared -e "./services/videogen[foundation]" \
    && sh docker/fix-cv2.sh

ENV VIDEOGEN_HOST=0.0.0.0 \
    VIDEOGEN_PORT=8002 \
    HF_HUB_OFFLINE=1 \
    HF_HOME=/tmp/hf
# Relative paths in settings (the robot's fence store, ...) resolve under a folder the service may write.
RUN mkdir -p /artifacts /models /var/lib/supermimic && chown supermimic:supermimic /artifacts /var/lib/supermimic
WORKDIR /var/lib/supermimic
USER supermimic
EXPOSE 8002
# start-period: loading Wan2.2 and its text encoder from disk takes minutes.
HEALTHCHECK --interval=30s --timeout=10s --start-period=20m --retries=5 \
    CMD ["python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8002/readyz"]
CMD ["python", "-m", "sm_videogen"]
