# Super-Mimic developer commands. `make run` and `make test` each set up what they need first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
TASK ?= meal_prep
STAMP := $(VENV)/.setup-stamp
# KEDA's API types for the manifest tests (tests/deploy/test_schemas.py), installed from tools/keda's lock file.
TOOLS := .tools
NPM_STAMP := $(TOOLS)/.setup-stamp
APT_PACKAGES := redis-server haproxy libusb-1.0-0 libfribidi0 fonts-noto-color-emoji libegl1 libgl1 libgles2 libosmesa6 libegl-mesa0 libgl1-mesa-dri chromium
EDITABLES := -e shared -e services/coordinator -e services/planner -e services/videogen -e services/perception -e services/robot -e services/bench
export MUJOCO_GL ?= egl

.PHONY: setup run test lint bench bench-coordinator bench-gpu soak secrets deploy-secrets images compose-smoke clean

# The dashboard's vendored Plotly.js (services/coordinator/sm_coordinator/ui/package-lock.json), served by the coordinator.
UI_DIR := services/coordinator/sm_coordinator/ui
UI_STAMP := $(UI_DIR)/node_modules/.setup-stamp

setup: $(STAMP) $(NPM_STAMP) $(UI_STAMP)

$(STAMP): requirements.lock shared/pyproject.toml $(wildcard services/*/pyproject.toml)
	@bash .ci/apt-setup $(APT_PACKAGES)
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q --no-deps -r requirements.lock
	$(PIP) install -q --no-deps $(EDITABLES)
	$(PY) -c "import cv2, torch, mediapipe, robosuite, open3d, fastapi, redis; print('environment ok: torch', torch.__version__, 'cv2', cv2.__version__)"
	@touch $(STAMP)

# npm ci installs exactly the lock file. The KEDA models declare node >= 22 and run on node 20 (the tests run them);
# --loglevel=error keeps that engine warning out of every setup. Without npm, Debian's nodejs and npm are installed.
$(NPM_STAMP): tools/keda/package.json tools/keda/package-lock.json
	@command -v npm >/dev/null || bash .ci/apt-setup nodejs npm
	@mkdir -p $(TOOLS)
	cp tools/keda/package.json tools/keda/package-lock.json $(TOOLS)/
	npm ci --prefix $(TOOLS) --ignore-scripts --no-audit --no-fund --loglevel=error
	@touch $(NPM_STAMP)

$(UI_STAMP): $(UI_DIR)/package.json $(UI_DIR)/package-lock.json
	@command -v npm >/dev/null || bash .ci/apt-setup nodejs npm
	npm ci --prefix $(UI_DIR) --ignore-scripts --no-audit --no-fund --loglevel=error
	@touch $(UI_STAMP)

run: setup
	$(PY) -m supermimic.stack up --task $(TASK) --then '$(PY) -m supermimic.stack demo --task $(TASK)'

test: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check shared services tests
	$(VENV)/bin/mypy shared/supermimic --ignore-missing-imports

bench: setup
	$(PY) -m supermimic.bench $(BENCH_ARGS)

bench-coordinator: setup
	$(PY) -m sm_coordinator.bench

# The foundation models at full size with random weights, timed on one CUDA GPU in at most 9 minutes; results in
# results/gpu-<time>/. Not part of `make test`, and no `setup` (its torch is the CPU build): it runs with this
# venv's Python where there is one (which has no CUDA, so it says so and exits 2), else the machine's python3.
# docs/bench-gpu.md says what a GPU machine needs.
BENCH_GPU_PY ?= $(if $(wildcard $(PY)),$(PY),python3)
bench-gpu:
	PYTHONPATH=shared:services/planner:services/videogen:services/perception$${PYTHONPATH:+:$$PYTHONPATH} \
	  $(BENCH_GPU_PY) -m supermimic.bench_gpu $(BENCH_GPU_ARGS)

# Jobs under faults for SOAK_MINUTES (default 20) on the local stack; not part of `make test`.
SOAK_MINUTES ?= 20
soak: setup
	$(PY) -m supermimic.soak --minutes $(SOAK_MINUTES) $(SOAK_ARGS)

# The local secrets (API key, internal service token, Redis password) in the ignored .env; docker compose reads it.
secrets: setup
	$(PY) -m supermimic.stack secrets

# Container images and the CPU compose stack; minutes each, so not part of `make test` (docs/deploy.md).
# `make images`: every CPU image. IMAGES_BASE=local (the default) needs no registry: the base images are built here
# from debootstrap and the host's pip configuration goes into the builds; IMAGES_BASE=public uses Docker Hub's.
# `make compose-smoke`: the CPU stack up, every healthcheck healthy, one short job through the coordinator's published
# port, everything down again. COMPOSE may be any compose that reads docker-compose.yml ("docker compose", with
# ENGINE=docker); the default is podman-compose, installed into the venv.
ENGINE ?= podman
IMAGES_BASE ?= local
PODMAN_COMPOSE := $(VENV)/bin/podman-compose
COMPOSE ?= $(PODMAN_COMPOSE)
ENGINE_PACKAGES := podman buildah runc netavark aardvark-dns iptables debootstrap
export ENGINE IMAGES_BASE COMPOSE

images:
	@if [ "$(ENGINE)" = podman ]; then bash .ci/apt-setup $(ENGINE_PACKAGES); fi
	bash docker/build-images.sh

compose-smoke: secrets $(filter $(PODMAN_COMPOSE),$(COMPOSE))
	bash docker/compose-smoke.sh

$(PODMAN_COMPOSE): | setup
	$(PIP) install -q podman-compose==1.6.0

# The cluster's internal Secret (service token and Redis password), generated once; an existing one is kept.
NAMESPACE ?= supermimic
deploy-secrets:
	@kubectl -n $(NAMESPACE) get secret supermimic-internal >/dev/null 2>&1 && echo "supermimic-internal exists; kept" || \
	  kubectl -n $(NAMESPACE) create secret generic supermimic-internal \
	    --from-literal=SM_SERVICE_TOKEN="$$(openssl rand -hex 32)" --from-literal=REDIS_PASSWORD="$$(openssl rand -hex 32)"

clean:
	rm -rf .run $(VENV) $(TOOLS)
