# Robot: observations (RGB-D, K, T_base_cam), fenced motion execution and safety limits. ROBOT_BACKEND=sim runs the
# robosuite/MuJoCo xArm7 simulation (headless EGL rendering) and the synthetic human-demo renderer; ROBOT_BACKEND=xarm
# drives a real xArm7 through xarm-python-sdk. CPU only.
# Build from the repository root: docker build -f docker/robot.Dockerfile .
# PYTHON_IMAGE: python:3.11-slim-bookworm or a stand-in with the same contract (`python` and `pip` of Python 3.11 on
# PATH, Debian's apt); `make images` builds one from debootstrap where no registry can be reached.
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# libegl1/libgl1/libosmesa6: MuJoCo's EGL (GPU or Mesa) and OSMesa renderers. fonts-noto-color-emoji: the demo
# renderer's glyphs. libfribidi0: Pillow's bundled raqm layout loads it at run time; without it a skin-tone emoji
# renders as a yellow hand beside a loose tone swatch, and the demo shows no pick-and-place the planner can find.
# libusb-1.0-0: open3d-cpu. libglib2.0-0: mediapipe's hand models in the demo renderer.
# gcc, libc6-dev: evdev (robosuite -> pynput) has no wheel on PyPI and builds from source; a slim image has no compiler.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libegl1 libgl1 libgles2 libosmesa6 libglib2.0-0 libusb-1.0-0 fonts-noto-color-emoji libfribidi0 \
        gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

RUN groupadd --gid 10001 supermimic \
    && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin supermimic

WORKDIR /opt/supermimic
# requirements.lock (the development venv's exact versions) constrains every install, so an image runs what the
# tests ran; docker/constraints.txt holds the pins that must never move.
COPY requirements.lock ./
COPY docker/constraints.txt docker/healthcheck.py docker/fix-cv2.sh docker/
# torch, the CPU build. PyPI's Linux wheel is the CUDA build and brings gigabytes of CUDA libraries, so torch comes
# from PyTorch's CPU index, or from the index TORCH_INDEX_URL names (a mirror); TORCH_INDEX_URL set empty leaves it to
# pip's own configuration (its index and find-links). The build fails if what arrived is a CUDA build after all.
ARG TORCH_INDEX_URL
RUN index="${TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}" \
    && pip install ${index:+--index-url "$index"} torch==2.13.0 \
    && python -c "import sys, torch; sys.exit(torch.version.cuda and f'torch {torch.__version__} is a CUDA build')"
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
    ROBOT_DEMO_CACHE=/var/lib/supermimic/robot/demos \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl
# Relative paths in settings (the robot's fence store, ...) resolve under a folder the service may write.
RUN mkdir -p /artifacts /var/lib/supermimic/robot && chown -R supermimic:supermimic /artifacts /var/lib/supermimic
WORKDIR /var/lib/supermimic
USER supermimic
# Fail the build, not the first request, when the simulator cannot be imported.
RUN python -c "import robosuite, mujoco; print('robosuite', robosuite.__version__, 'mujoco', mujoco.__version__)" \
    && python -c "from PIL import features; assert features.check('raqm'), 'Pillow has no raqm layout (libfribidi0)'"
EXPOSE 8004
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=6 \
    CMD ["python", "/opt/supermimic/docker/healthcheck.py", "http://127.0.0.1:8004/readyz"]
CMD ["python", "-m", "sm_robot"]
