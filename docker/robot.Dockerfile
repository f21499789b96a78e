# syntax=docker/dockerfile:1.7
# Robot: observations (RGB-D, K, T_base_cam), fenced motion execution and safety limits. ROBOT_BACKEND=sim runs the
# robosuite/MuJoCo xArm7 simulation (headless EGL rendering) and the synthetic human-demo renderer; ROBOT_BACKEND=xarm
# drives a real xArm7 through xarm-python-sdk. CPU only.
# Build from the repository root: docker build -f docker/robot.Dockerfile .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# libegl1/libgl1/libosmesa6: MuJoCo's EGL (GPU or Mesa) and OSMesa renderers. fonts-noto-color-emoji: the demo
# renderer's glyphs. libusb-1.0-0: open3d-cpu. libglib2.0-0: mediapipe's hand models in the demo renderer.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libegl1 libgl1 libgles2 libosmesa6 libglib2.0-0 libusb-1.0-0 fonts-noto-color-emoji \
    && rm -rf /var/lib/apt/lists/*

RUN groupadd --gid 10001 supermimic \
    && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin supermimic

WORKDIR /opt/supermimic
# requirements.lock (the development venv's exact versions) constrains every install, so an image runs what the
# tests ran; docker/constraints.txt holds the pins that must never move.
COPY requirements.lock ./
COPY docker/constraints.txt docker/healthcheck.py docker/fix-cv2.sh docker/
# torch from the CPU index: the PyPI wheel is the CUDA build and brings gigabytes of CUDA libraries.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
# The simulator stack in its own layer: it changes far less often than the code.
RUN pip install -c requirements.lock -c docker/constraints.txt robosuite==1.5.2 mujoco==3.9.0 h5py pyyaml \
    && sh docker/fix-cv2.sh

COPY shared shared
COPY services/robot services/robot
# Editable installs keep package data (task files, demo assets) next to the code, read from /opt/supermimic.
RUN pip install -c requirements.lock -c docker/constraints.txt -e ./shared -e ./services/robot \
    && sh docker/fix-cv2.sh

ENV ROBOT_HOST=0.0.0.0 \
    ROBOT_PORT=8004 \
    ROBOT_BACKEND=sim \
    ROBOT_FENCE_PATH=/var/lib/supermimic/robot/fence.sqlite \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl
# Relative paths in settings (the robot's fence store, ...) resolve under a folder the service may write.
RUN mkdir -p /artifacts /var/lib/supermimic/robot && chown -R supermimic:supermimic /artifacts /var/lib/supermimic
WORKDIR /var/lib/supermimic
USER supermimic
# Fail the build, not the first request, when the simulator cannot be imported.
RUN python -c "import robosuite, mujoco; print('robosuite', robosuite.__version__, 'mujoco', mujoco.__version__)"
EXPOSE 8004
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=6 \
    CMD ["python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8004/readyz"]
CMD ["python", "-m", "sm_robot"]
