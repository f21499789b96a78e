"""Static checks of docker/, docker-compose.yml and deploy/ (issue 2): no Docker engine or cluster is needed.

Each check is a function of the repository root that returns a list of problems, so the same check runs on the real
tree (it must find none) and on a deliberately broken copy in a tmp dir (it must find the break).
Kustomize overlays are rendered by a small pure-Python renderer (resources, strategic-merge patches by name,
configMapGenerator merge, replacements, local-config resources, namespace); when `kubectl` is installed its real
`kustomize` output is compared with it. `test_schemas.py` validates the rendered objects against the real schemas.
"""

from __future__ import annotations

import copy
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]

PORTS = {"coordinator": 8000, "planner": 8001, "videogen": 8002, "perception": 8003, "robot": 8004}
GPU_SERVICES = {"videogen", "perception"}
# Deployments of the gpu overlay that must hold a GPU: the two foundation services and vLLM.
GPU_DEPLOYMENTS = {"videogen", "perception", "vlm"}


def job_stream() -> tuple[str, str]:
    """The coordinator's work queue as its own code names it: stream ``<key_prefix>:queue``, its consumer group."""
    from sm_coordinator import store
    from sm_coordinator.settings import Settings

    return f"{Settings().key_prefix}:queue", store.GROUP


def videogen_stream() -> tuple[str, str]:
    """videogen's generation requests: stream ``<VIDEOGEN_KEY_PREFIX>:queue``, read by the consumer group videogen.

    The setting comes with videogen's Redis-backed generations; until this branch has them, their default."""
    from sm_videogen.settings import Settings

    return f"{getattr(Settings(), 'key_prefix', 'sm:videogen')}:queue", "videogen"


def coordinator_workers() -> int:
    """Worker coroutines per coordinator replica, the default the ConfigMap may override."""
    from sm_coordinator.settings import Settings

    return Settings().workers


# The gauge perception scales on (shared/supermimic/service.py): the /v1 requests a service is serving now.
IN_FLIGHT_GAUGE = "supermimic_requests_in_flight"
# The trigger metadata each KEDA scaler we use reads (KEDA v2.20, pkg/scalers/*_scaler.go, the `keda:"name=..."`
# tags; `<name>FromEnv` reads the value from the target's environment). Trigger metadata is a free map in KEDA's
# schema, so a misspelt key passes schema validation and the scaler silently falls back to its default.
TRIGGER_METADATA = {
    "redis-streams": {
        "address", "addresses", "host", "hosts", "port", "ports", "username", "usernameFromEnv", "password",
        "passwordFromEnv", "sentinelUsername", "sentinelPassword", "sentinelMaster", "enableTLS", "unsafeSsl",
        "databaseIndex", "stream", "consumerGroup", "pendingEntriesCount", "streamLength", "lagCount",
        "activationLagCount",
    },
    "prometheus": {
        "serverAddress", "query", "queryParameters", "threshold", "activationThreshold", "namespace",
        "customHeaders", "ignoreNullValues", "unsafeSsl", "awsRegion", "timeout", "identityOwner", "authModes",
        "authMode", "apiKey", "method", "keyParamName",
    },
}


# Non-prefixed variables a service container may carry (libraries read them, not our settings).
FOREIGN_ENV = {"MUJOCO_GL", "PYOPENGL_PLATFORM", "HF_HUB_OFFLINE", "HF_HOME"}
# Deployment-wide settings every service reads (supermimic.settings, supermimic.artifacts): the profile, the internal
# token and the folders blobs sent by reference are read from.
DEPLOYMENT_ENV = {"SM_PROFILE", "SM_SERVICE_TOKEN", "SM_BLOB_ROOTS"}
INTERNAL = ("planner", "videogen", "perception", "robot")  # reached by the coordinator only
CLUSTER_SCOPED = {"Namespace", "PersistentVolume", "ClusterRole", "ClusterRoleBinding", "StorageClass"}


# ---------------------------------------------------------------------------------------------------- parsing


def parse_dockerfile(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, with line continuations joined and comments dropped."""
    instructions: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if pending and line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1].rstrip() + " "
            continue
        full = (pending + line).strip()
        pending = ""
        if not full:
            continue
        word, _, rest = full.partition(" ")
        if not re.fullmatch(r"[A-Za-z]+", word):
            raise ValueError(f"not a Dockerfile instruction: {full[:60]!r}")
        instructions.append((word.upper(), rest.strip()))
    if pending:
        raise ValueError("Dockerfile ends inside a line continuation")
    return instructions


def dockerfile_base_image(instructions: list[tuple[str, str]]) -> str:
    """The image of the first FROM, with ARG defaults declared before it substituted."""
    args: dict[str, str] = {}
    for word, rest in instructions:
        if word == "ARG":
            name, _, default = rest.partition("=")
            args[name.strip()] = default.strip()
        elif word == "FROM":
            image = rest.split()[0]
            return re.sub(r"\$\{?(\w+)\}?", lambda m: args.get(m.group(1), m.group(0)), image)
    raise ValueError("no FROM")


def exec_form(rest: str) -> list[str] | None:
    try:
        value = json.loads(rest)
    except json.JSONDecodeError:
        return None
    return value if isinstance(value, list) and all(isinstance(v, str) for v in value) else None


def load_yaml_docs(path: Path) -> list[dict]:
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc]


def merge_patch(base, patch):
    """Strategic-merge subset: maps merge recursively, lists of named maps merge by name, anything else replaces."""
    if isinstance(base, dict) and isinstance(patch, dict):
        out = dict(base)
        for key, value in patch.items():
            out[key] = merge_patch(base[key], value) if key in base else copy.deepcopy(value)
        return out
    named = lambda items: isinstance(items, list) and all(isinstance(i, dict) and "name" in i for i in items)  # noqa: E731
    if named(base) and named(patch):
        out = [copy.deepcopy(i) for i in base]
        for item in patch:
            match = next((i for i, b in enumerate(out) if b["name"] == item["name"]), None)
            if match is None:
                out.insert(0, copy.deepcopy(item))
            else:
                out[match] = merge_patch(out[match], item)
        return out
    return copy.deepcopy(patch)


class KustomizeError(ValueError):
    pass


LOCAL_CONFIG = "config.kubernetes.io/local-config"


def _field(doc: dict, path: str, create: bool = False) -> tuple[dict | list, str | int]:
    """(parent, key) of a kustomize field path: dotted; ``[key=value]`` selects a list item, digits an index."""
    parts = re.findall(r"\[[^\]]*\]|[^.\[\]]+", path)
    node = doc
    for part in parts[:-1]:
        if part.startswith("["):
            key, _, value = part[1:-1].partition("=")
            node = next(item for item in node if str(item.get(key)) == value)
        elif isinstance(node, list):
            node = node[int(part)]
        else:
            node = node.setdefault(part, {}) if create else node[part]
    last = parts[-1]
    return node, int(last) if isinstance(node, list) else last


def apply_replacements(docs: list[dict], replacements: list[dict], kfile: Path) -> None:
    """kustomize's ``replacements``: copy one field of a source resource into fields of target resources."""
    def select(sel: dict) -> list[dict]:
        return [d for d in docs if d["kind"] == sel.get("kind", d["kind"])
                and d["metadata"]["name"] == sel.get("name", d["metadata"]["name"])]

    for entry in replacements:
        source = entry["source"]
        found = select(source)
        if len(found) != 1:
            raise KustomizeError(f"{kfile}: replacement source {source} matches {len(found)} resources")
        try:
            parent, key = _field(found[0], source.get("fieldPath", "metadata.name"))
            value = parent[key]
        except (KeyError, IndexError, StopIteration, TypeError) as exc:
            raise KustomizeError(f"{kfile}: replacement source {source} has no such field") from exc
        for target in entry["targets"]:
            hits = select(target["select"])
            if not hits:
                raise KustomizeError(f"{kfile}: replacement target {target['select']} matches no resource")
            for doc in hits:
                create = (target.get("options") or {}).get("create", False)
                for path in target["fieldPaths"]:
                    try:
                        parent, key = _field(doc, path, create)
                        if not create and isinstance(parent, dict) and key not in parent:
                            raise KeyError(key)
                        parent[key] = value
                    except (KeyError, IndexError, StopIteration, TypeError) as exc:
                        raise KustomizeError(f"{kfile}: replacement target {doc['kind']}/{doc['metadata']['name']} "
                                             f"has no field {path}") from exc


def render_kustomization(folder: Path) -> list[dict]:
    kfile = folder / "kustomization.yaml"
    if not kfile.is_file():
        raise KustomizeError(f"{folder}: no kustomization.yaml")
    spec = yaml.safe_load(kfile.read_text()) or {}
    docs: list[dict] = []
    for entry in spec.get("resources", []):
        path = (folder / entry).resolve()
        if path.is_dir():
            docs += render_kustomization(path)
        elif path.is_file():
            docs += load_yaml_docs(path)
        else:
            raise KustomizeError(f"{kfile}: resource {entry!r} does not exist")
    for generator in spec.get("configMapGenerator", []):
        data = dict(literal.split("=", 1) for literal in generator.get("literals", []))
        for entry in generator.get("files", []):
            if not (folder / entry.split("=")[-1]).is_file():
                raise KustomizeError(f"{kfile}: configMapGenerator file {entry!r} does not exist")
        if generator.get("behavior") == "merge":
            target = [d for d in docs if d["kind"] == "ConfigMap" and d["metadata"]["name"] == generator["name"]]
            if not target:
                raise KustomizeError(f"{kfile}: merge into missing ConfigMap {generator['name']!r}")
            target[0]["data"].update(data)
        else:
            metadata = {"name": generator["name"]}
            if annotations := (generator.get("options") or {}).get("annotations"):
                metadata["annotations"] = dict(annotations)
            docs.append({"apiVersion": "v1", "kind": "ConfigMap", "metadata": metadata, "data": data})
    for entry in spec.get("patches", []):
        path = folder / entry["path"]
        if not path.is_file():
            raise KustomizeError(f"{kfile}: patch {entry['path']!r} does not exist")
        for patch in load_yaml_docs(path):
            kind, name = patch["kind"], patch["metadata"]["name"]
            hits = [i for i, d in enumerate(docs) if d["kind"] == kind and d["metadata"]["name"] == name]
            if not hits:
                raise KustomizeError(f"{path}: patches {kind}/{name}, which no resource defines")
            docs[hits[0]] = merge_patch(docs[hits[0]], patch)
    apply_replacements(docs, spec.get("replacements", []), kfile)
    # Resources marked local-config feed replacements and are not part of the output.
    docs = [d for d in docs if str((d["metadata"].get("annotations") or {}).get(LOCAL_CONFIG)).lower() != "true"]
    if namespace := spec.get("namespace"):
        for doc in docs:
            if doc["kind"] not in CLUSTER_SCOPED:
                doc["metadata"]["namespace"] = namespace
    return docs


def pod_spec(doc: dict) -> dict:
    return doc["spec"]["template"]["spec"]


# ---------------------------------------------------------------------------------------------------- checks


def dockerfile_problems(root: Path) -> list[str]:
    problems: list[str] = []
    for service, port in PORTS.items():
        path = root / "docker" / f"{service}.Dockerfile"
        if not path.is_file():
            problems.append(f"{service}: no docker/{service}.Dockerfile")
            continue
        try:
            steps = parse_dockerfile(path.read_text())
        except ValueError as exc:
            problems.append(f"{path.name}: {exc}")
            continue
        words = [w for w, _ in steps]
        first = next((w for w in words if w != "ARG"), None)
        if first != "FROM":
            problems.append(f"{path.name}: the first instruction (after ARGs) is {first}, not FROM")
            continue
        base = dockerfile_base_image(steps)
        if service in GPU_SERVICES and not base.startswith("nvidia/cuda:"):
            problems.append(f"{path.name}: GPU service on {base!r}, not a CUDA base image")
        if service not in GPU_SERVICES and not base.startswith("python:3.11-slim"):
            problems.append(f"{path.name}: CPU service on {base!r}, not python:3.11-slim")
        exposed = [rest for w, rest in steps if w == "EXPOSE"]
        if exposed != [str(port)]:
            problems.append(f"{path.name}: EXPOSE {exposed}, expected [{port}]")
        checks = [rest for w, rest in steps if w == "HEALTHCHECK"]
        if len(checks) != 1 or f"127.0.0.1:{port}/readyz" not in checks[0]:
            problems.append(f"{path.name}: needs one HEALTHCHECK on 127.0.0.1:{port}/readyz, has {checks}")
        cmd = [exec_form(rest) for w, rest in steps if w == "CMD"]
        if cmd[-1:] != [["python", "-m", f"sm_{service}"]]:
            problems.append(f"{path.name}: CMD {cmd[-1:]}, expected python -m sm_{service}")
        users = [rest for w, rest in steps if w == "USER"]
        if not users or users[-1].split(":")[0] in {"root", "0"}:
            problems.append(f"{path.name}: does not run as a non-root USER")
        env = " ".join(rest for w, rest in steps if w == "ENV")
        if f"{service.upper()}_HOST=0.0.0.0" not in env:
            problems.append(f"{path.name}: {service.upper()}_HOST=0.0.0.0 not set (the default listens on loopback)")
        for w, rest in steps:
            if w == "COPY" and not rest.startswith("--from"):
                for source in rest.split()[:-1]:
                    if not source.startswith("--") and not (root / source).exists():
                        problems.append(f"{path.name}: COPY source {source!r} does not exist")
        runs = "\n".join(rest for w, rest in steps if w == "RUN")
        if "torch==2.13.0" not in runs:
            problems.append(f"{path.name}: torch==2.13.0 not installed")
        cpu_index = "download.pytorch.org/whl/cpu" in runs
        if (service in GPU_SERVICES) == cpu_index:
            problems.append(f"{path.name}: torch must come from the CPU index exactly on CPU images")
        if re.search(r"pip install[^\n]*\bopencv-(contrib-)?python(?!-headless)\b", runs):
            problems.append(f"{path.name}: installs a non-headless OpenCV")
        if f"services/{service}" not in runs or "./shared" not in runs:
            problems.append(f"{path.name}: does not install shared/ and services/{service}")
        for w, rest in steps:
            if (
                w == "RUN"
                and "pip install -e" not in rest
                and "./shared" in rest
                and "-c requirements.lock" not in rest
            ):
                problems.append(f"{path.name}: installs the project without -c requirements.lock")
        if service in GPU_SERVICES and f"services/{service}[foundation]" not in runs:
            problems.append(f"{path.name}: GPU image without the foundation extra")
        last_install = max(i for i, (w, rest) in enumerate(steps) if w == "RUN" and "pip install" in rest)
        if "fix-cv2.sh" not in steps[last_install][1]:
            problems.append(f"{path.name}: the last pip install is not followed by fix-cv2.sh (cv2 may be replaced)")
        if "open3d" in runs and "libusb-1.0-0" not in runs:
            problems.append(f"{path.name}: installs open3d without libusb-1.0-0")
    robot = (root / "docker" / "robot.Dockerfile").read_text() if (root / "docker/robot.Dockerfile").is_file() else ""
    for needed in ("robosuite==1.5.2", "mujoco==3.9.0", "h5py", "libegl1", "fonts-noto-color-emoji", "MUJOCO_GL=egl"):
        if needed not in robot:
            problems.append(f"robot.Dockerfile: missing {needed}")
    perception = root / "docker" / "perception.Dockerfile"
    if perception.is_file() and "mediapipe==0.10.21" not in perception.read_text():
        problems.append("perception.Dockerfile: mediapipe==0.10.21 not installed")
    constraints = (
        (root / "docker" / "constraints.txt").read_text() if (root / "docker/constraints.txt").is_file() else ""
    )
    for pin in (
        "numpy<2",
        "torch==2.13.0",
        "mediapipe==0.10.21",
        "robosuite==1.5.2",
        "mujoco==3.9.0",
        "opencv-contrib-python-headless==4.11.0.86",
    ):
        if pin not in constraints.splitlines():
            problems.append(f"docker/constraints.txt: missing pin {pin}")
    ignore = root / ".dockerignore"
    text = ignore.read_text() if ignore.is_file() else ""
    lines = {line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")}
    if not {".venv", ".git"} <= lines:
        problems.append(".dockerignore must exclude .venv and .git")
    if lines & {"shared", "services", "docker", "shared/", "services/", "docker/"}:
        problems.append(".dockerignore excludes a folder the images COPY")
    return problems


def compose_problems(root: Path) -> list[str]:
    problems: list[str] = []
    compose = yaml.safe_load((root / "docker-compose.yml").read_text())
    services: dict = compose["services"]
    volumes = set(compose.get("volumes") or {})

    def stack_of(name: str) -> str:
        profiles = services[name].get("profiles")
        if not profiles:
            return "always"
        return "gpu" if profiles == ["gpu"] else f"unexpected profiles {profiles}"

    expected = {s: "always" for s in PORTS} | {f"{s}-gpu": "gpu" for s in PORTS} | {"redis": "always", "vlm": "gpu"}
    for name, stack in expected.items():
        if name not in services:
            problems.append(f"compose: no service {name!r}")
        elif stack_of(name) != stack:
            problems.append(f"compose: {name} is in {stack_of(name)!r}, expected {stack!r}")
    for name, svc in services.items():
        if "build" in svc:
            context = root / svc["build"].get("context", ".")
            dockerfile = context / svc["build"].get("dockerfile", "Dockerfile")
            if not context.is_dir() or not dockerfile.is_file():
                problems.append(f"compose: {name} builds from {dockerfile.relative_to(root)}, which does not exist")
        elif "image" not in svc:
            problems.append(f"compose: {name} has neither build nor image")
        test = (svc.get("healthcheck") or {}).get("test")
        if not test:
            problems.append(f"compose: {name} has no healthcheck")
        base = name.removesuffix("-gpu")
        if base in PORTS:
            if f"127.0.0.1:{PORTS[base]}/readyz" not in " ".join(test or []):
                problems.append(f"compose: {name} healthcheck does not probe :{PORTS[base]}/readyz")
            expect_backend = "reference" if stack_of(name) == "always" else "foundation"
            env = svc.get("environment") or {}
            prefix = base.upper() + "_"
            if base != "coordinator":
                backend = str(env.get(f"{prefix}BACKEND", ""))
                wanted = {"sim", "${SM_ROBOT_BACKEND:-sim}"} if base == "robot" else {expect_backend}
                if backend not in wanted:
                    problems.append(f"compose: {name} {prefix}BACKEND={backend!r}, expected one of {sorted(wanted)}")
            for key in env:
                if not key.startswith(prefix) and key not in FOREIGN_ENV | DEPLOYMENT_ENV:
                    problems.append(f"compose: {name} sets {key}, outside its {prefix} prefix")
            if env.get("SM_PROFILE") != "deployed":
                problems.append(f"compose: {name} does not run in the deployed profile (SM_PROFILE)")
            if not re.fullmatch(r"\$\{SM_SERVICE_TOKEN:\?[^}]+\}", str(env.get("SM_SERVICE_TOKEN", ""))):
                problems.append(f"compose: {name} must require SM_SERVICE_TOKEN from the host (${{...:?}}), no default")
        for dep, cond in (svc.get("depends_on") or {}).items():
            if dep not in services:
                problems.append(f"compose: {name} depends on undefined {dep}")
                continue
            if (cond or {}).get("condition") != "service_healthy":
                problems.append(f"compose: {name} -> {dep} is not condition: service_healthy")
            if stack_of(name) == "always" and stack_of(dep) != "always":
                problems.append(f"compose: default-stack {name} depends on {dep} of profile {stack_of(dep)}")
        for mount in svc.get("volumes") or []:
            source = mount.split(":")[0]
            if not source.startswith((".", "/", "$")) and source not in volumes:
                problems.append(f"compose: {name} mounts undeclared volume {source}")
    for name in ("coordinator", "coordinator-gpu"):
        env = (services.get(name) or {}).get("environment") or {}
        suffix = "" if name == "coordinator" else "-gpu"
        for target in ("planner", "videogen", "perception", "robot"):
            url = env.get(f"COORDINATOR_{target.upper()}_URL")
            if url != f"http://{target}{suffix}:{PORTS[target]}":
                problems.append(f"compose: {name} COORDINATOR_{target.upper()}_URL={url!r} is not its stack's {target}")
            if f"{target}{suffix}" not in (services.get(name) or {}).get("depends_on", {}):
                problems.append(f"compose: {name} does not wait for {target}{suffix}")
        if not str(env.get("COORDINATOR_REDIS_URL", "")).startswith("redis://:${SM_REDIS_PASSWORD}@redis:6379/"):
            problems.append(f"compose: {name} COORDINATOR_REDIS_URL does not point at redis with its password")
        if "COORDINATOR_API_KEYS" not in env or env["COORDINATOR_API_KEYS"] is not None:
            problems.append(f"compose: {name} must pass COORDINATOR_API_KEYS through from the host, with no default")
    cpu_db = (services.get("coordinator") or {}).get("environment", {}).get("COORDINATOR_REDIS_URL")
    gpu_db = (services.get("coordinator-gpu") or {}).get("environment", {}).get("COORDINATOR_REDIS_URL")
    if cpu_db == gpu_db:
        problems.append("compose: both coordinators share one redis database, so one job queue")
    for name in ("videogen-gpu", "perception-gpu", "vlm"):
        devices = (((services.get(name) or {}).get("deploy") or {}).get("resources") or {}).get("reservations", {})
        if not any("gpu" in d.get("capabilities", []) for d in devices.get("devices", [])):
            problems.append(f"compose: {name} reserves no GPU device")
    for name, svc in services.items():
        if stack_of(name) == "always" and "deploy" in svc and "devices" in str(svc["deploy"]):
            problems.append(f"compose: default-stack {name} reserves a device")
    planner = (services.get("planner-gpu") or {}).get("environment") or {}
    if planner.get("PLANNER_VLM_BASE_URL") != "http://vlm:8000/v1":
        problems.append("compose: planner-gpu PLANNER_VLM_BASE_URL does not point at the vlm service")
    vlm = services.get("vlm") or {}
    if not str(vlm.get("image", "")).startswith("vllm/vllm-openai:"):
        problems.append("compose: vlm is not the stock vllm/vllm-openai image")
    if "Qwen2.5-VL-72B-Instruct" not in " ".join(vlm.get("command", [])):
        problems.append("compose: vlm does not serve Qwen2.5-VL-72B-Instruct")
    redis_cmd = (services.get("redis") or {}).get("command", [])
    if "--appendonly" not in redis_cmd:
        problems.append("compose: redis runs without AOF")
    if "--requirepass" not in redis_cmd or not re.fullmatch(
            r"\$\{SM_REDIS_PASSWORD:\?[^}]+\}", str(redis_cmd[redis_cmd.index("--requirepass") + 1])):
        problems.append("compose: redis must require a password taken from the host (SM_REDIS_PASSWORD)")
    return problems


def kustomize_problems(root: Path) -> list[str]:
    problems: list[str] = []
    for kfile in sorted((root / "deploy").rglob("kustomization.yaml")):
        spec = yaml.safe_load(kfile.read_text()) or {}
        listed = list(spec.get("resources", [])) + [p["path"] for p in spec.get("patches", [])]
        for entry in listed:
            if not (kfile.parent / entry).exists():
                problems.append(f"{kfile.relative_to(root)}: references missing {entry}")
    for manifest in sorted((root / "deploy").rglob("*.yaml")):
        try:
            for doc in load_yaml_docs(manifest):
                required = (
                    {"apiVersion", "kind"}
                    if manifest.name == "kustomization.yaml"
                    else {"apiVersion", "kind", "metadata"}
                )
                if not required <= set(doc):
                    problems.append(f"{manifest.relative_to(root)}: a document without apiVersion/kind/metadata")
        except yaml.YAMLError as exc:
            problems.append(f"{manifest.relative_to(root)}: does not parse: {exc}")
    if problems:
        return problems
    for overlay in ("cpu", "gpu"):
        try:
            docs = render_kustomization(root / "deploy" / "overlays" / overlay)
        except KustomizeError as exc:
            problems.append(f"overlay {overlay}: {exc}")
            continue
        problems += [f"overlay {overlay}: {p}" for p in rendered_problems(docs, gpu=overlay == "gpu")]
    return problems


def rendered_problems(docs: list[dict], gpu: bool) -> list[str]:
    problems: list[str] = []
    by_kind: dict[str, dict[str, dict]] = {}
    for doc in docs:
        by_kind.setdefault(doc["kind"], {})[doc["metadata"]["name"]] = doc
        if doc["kind"] not in CLUSTER_SCOPED and doc["metadata"].get("namespace") != "supermimic":
            problems.append(f"{doc['kind']}/{doc['metadata']['name']} is not in namespace supermimic")
    deployments = by_kind.get("Deployment", {})
    for name in PORTS:
        if name not in deployments:
            problems.append(f"no Deployment {name}")
        service = by_kind.get("Service", {}).get(name)
        if not service or service["spec"]["ports"][0]["port"] != PORTS[name]:
            problems.append(f"Service {name} missing or not on port {PORTS[name]}")
    for name, deployment in deployments.items():
        spec = pod_spec(deployment)
        for container in spec["containers"]:
            ready, live = container.get("readinessProbe"), container.get("livenessProbe")
            if not ready or not live:
                problems.append(f"Deployment {name}: container {container['name']} lacks readiness or liveness probe")
                continue
            if name in PORTS and (ready["httpGet"]["path"], live["httpGet"]["path"]) != ("/readyz", "/healthz"):
                problems.append(f"Deployment {name}: readiness must probe /readyz and liveness /healthz")
        requested = [
            str(c.get("resources", {}).get("limits", {}).get("nvidia.com/gpu", "")) for c in spec["containers"]
        ]
        if name in GPU_DEPLOYMENTS and gpu:
            if requested != ["1"]:
                problems.append(f"GPU Deployment {name} does not request nvidia.com/gpu: 1 (limits: {requested})")
            startup = spec["containers"][0].get("startupProbe") or {}
            budget = startup.get("periodSeconds", 10) * startup.get("failureThreshold", 3)
            if budget < 600:
                problems.append(f"GPU Deployment {name}: startupProbe allows {budget} s, less than 10 minutes")
            if not spec.get("nodeSelector") or not any(
                t.get("key") == "nvidia.com/gpu" for t in spec.get("tolerations", [])
            ):
                problems.append(f"GPU Deployment {name} lacks a nodeSelector or the nvidia.com/gpu toleration")
        elif any(requested):
            problems.append(f"Deployment {name} requests a GPU outside the gpu overlay's GPU services")
        if "1" in requested and deployment["spec"].get("strategy", {}).get("type") != "Recreate":
            problems.append(f"GPU Deployment {name} must use strategy Recreate (a rolling update needs a second GPU)")
        configmaps = {
            e["configMapRef"]["name"] for c in spec["containers"] for e in c.get("envFrom", []) if "configMapRef" in e
        }
        for missing in configmaps - set(by_kind.get("ConfigMap", {})):
            problems.append(f"Deployment {name} reads ConfigMap {missing}, which is not rendered")
    if gpu and "vlm" not in deployments:
        problems.append("the gpu overlay runs no vlm Deployment")
    config = next(iter(by_kind.get("ConfigMap", {}).values()), {}).get("data", {})
    family = "foundation" if gpu else "reference"
    for name in ("PLANNER", "VIDEOGEN", "PERCEPTION"):
        if config.get(f"{name}_BACKEND") != family:
            problems.append(f"ConfigMap {name}_BACKEND={config.get(f'{name}_BACKEND')!r}, expected {family}")
    if gpu and config.get("PLANNER_VLM_BASE_URL") != "http://vlm:8000/v1":
        problems.append("ConfigMap PLANNER_VLM_BASE_URL does not point at the vlm Service")
    problems += scaling_problems(by_kind, config, gpu)
    redis = by_kind.get("StatefulSet", {}).get("redis")
    if (
        not redis
        or "--appendonly" not in pod_spec(redis)["containers"][0].get("args", [])
        or not redis["spec"].get("volumeClaimTemplates")
    ):
        problems.append("redis must be a StatefulSet with AOF on a PVC")
    problems += internal_network_problems(by_kind, config)
    for secret in by_kind.get("Secret", {}).values():
        if any(secret.get("data", {}).values()) or any(secret.get("stringData", {}).values()):
            problems.append(f"Secret {secret['metadata']['name']} carries a value in git")
    return problems


def scaling_problems(by_kind: dict[str, dict[str, dict]], config: dict, gpu: bool) -> list[str]:
    """Each service scales on a signal that measures its own work, and the robot never scales (one arm, one driver).

    coordinator: its job stream's lag (jobs queued) and pending entries (jobs its workers hold, COORDINATOR_WORKERS
    per replica); videogen (gpu): its own request stream, lag + pending entries added by a formula; perception (gpu):
    the requests it is serving, from Prometheus. Trigger metadata keys must be ones KEDA's scaler reads."""
    problems: list[str] = []
    deployments = by_kind.get("Deployment", {})
    scaled = by_kind.get("ScaledObject", {})
    for name, scaler in scaled.items():
        target = scaler["spec"]["scaleTargetRef"]
        if target.get("kind", "Deployment") != "Deployment" or target["name"] not in deployments:
            problems.append(f"ScaledObject {name} targets {target}, which is not a rendered Deployment")
        for trigger in scaler["spec"]["triggers"]:
            known = TRIGGER_METADATA.get(trigger["type"])
            if known is None:
                problems.append(f"ScaledObject {name}: trigger type {trigger['type']} has no parameter list here")
                continue
            for key in sorted(set(trigger.get("metadata", {})) - known):
                problems.append(f"ScaledObject {name}: {trigger['type']} trigger has unknown metadata {key!r}")
    expected_scalers = {"coordinator"} | (GPU_SERVICES if gpu else set())
    by_target: dict[str, list[dict]] = {}
    for scaler in scaled.values():
        by_target.setdefault(scaler["spec"]["scaleTargetRef"]["name"], []).append(scaler)
    if not expected_scalers <= set(by_target):
        problems.append(f"ScaledObjects cover {sorted(by_target)}, expected at least {sorted(expected_scalers)}")

    # One arm is one device: exactly one robot pod, never two during a rollout, and nothing may scale it.
    robot = deployments.get("robot")
    strategy = ((robot or {}).get("spec", {}).get("strategy") or {}).get("type")
    if robot and (robot["spec"].get("replicas") != 1 or strategy != "Recreate"):
        problems.append("Deployment robot must have replicas: 1 and strategy Recreate (one arm, one driver)")
    hpas = by_kind.get("HorizontalPodAutoscaler", {}).values()
    if "robot" in by_target or any(h["spec"]["scaleTargetRef"]["name"] == "robot" for h in hpas):
        problems.append("a ScaledObject or HorizontalPodAutoscaler targets the robot, which must stay one replica")

    streams = {"coordinator": job_stream()}
    if gpu:
        streams["videogen"] = videogen_stream()
    prefixes = {"coordinator": "COORDINATOR_KEY_PREFIX", "videogen": "VIDEOGEN_KEY_PREFIX"}
    for service, (stream, _group) in streams.items():
        if config.get(prefixes[service]) not in (None, stream.removesuffix(":queue")):
            problems.append(f"ConfigMap {prefixes[service]} does not match the scalers' stream {stream}")
    for name, scaler in scaled.items():
        target = scaler["spec"]["scaleTargetRef"]["name"]
        for trigger in scaler["spec"]["triggers"]:
            if trigger["type"] != "redis-streams":
                continue
            meta = trigger["metadata"]
            if target not in streams:
                problems.append(f"ScaledObject {name} reads the Redis stream {meta.get('stream')}, not a signal of "
                                f"{target}'s own work")
            elif (meta.get("stream"), meta.get("consumerGroup")) != streams[target]:
                problems.append(f"ScaledObject {name} reads {meta.get('stream')}/{meta.get('consumerGroup')}, not "
                                f"its stream {'/'.join(streams[target])}")
            # With a consumer group, lagCount switches the scaler to the lag and silently drops pendingEntriesCount.
            if ("lagCount" in meta) == ("pendingEntriesCount" in meta):
                problems.append(f"ScaledObject {name}: a redis-streams trigger needs exactly one of lagCount and "
                                "pendingEntriesCount")

    def stream_triggers(service: str, mode: str) -> list[dict]:
        return [t for s in by_target.get(service, []) for t in s["spec"]["triggers"]
                if t["type"] == "redis-streams" and mode in t["metadata"]]

    for service in streams:
        if not stream_triggers(service, "lagCount") or not stream_triggers(service, "pendingEntriesCount"):
            problems.append(f"{service} does not scale on both the lag and the pending entries of its stream")
    workers = int(config.get("COORDINATOR_WORKERS", coordinator_workers()))
    held = [t["metadata"]["pendingEntriesCount"] for t in stream_triggers("coordinator", "pendingEntriesCount")]
    if held and held != [str(workers)]:
        problems.append(f"the coordinator's pending-entries trigger counts {held} jobs per replica, but a replica's "
                        f"workers hold {workers} (COORDINATOR_WORKERS)")
    if gpu:
        for scaler in by_target.get("videogen", []):
            names = {t.get("name") for t in scaler["spec"]["triggers"]}
            modifiers = ((scaler["spec"].get("advanced") or {}).get("scalingModifiers") or {})
            used = set(re.findall(r"[A-Za-z_]\w*", modifiers.get("formula", "")))
            if not modifiers.get("target") or not used or used != names or "+" not in modifiers["formula"]:
                problems.append(f"ScaledObject {scaler['metadata']['name']}: videogen's demand is its waiting plus "
                                f"its running generations: a scalingModifiers formula adding the named triggers "
                                f"{sorted(map(str, names))}, with a target, got {modifiers or 'none'}")
        queries = [t for s in by_target.get("perception", []) for t in s["spec"]["triggers"]
                   if t["type"] == "prometheus"]
        for trigger in queries:
            meta = trigger["metadata"]
            if IN_FLIGHT_GAUGE not in meta.get("query", "") or 'service="perception"' not in meta.get("query", ""):
                problems.append(f"perception's prometheus trigger does not read "
                                f"{IN_FLIGHT_GAUGE}{{service=\"perception\"}}")
            if not re.fullmatch(r"https?://[^\s/]+(:\d+)?/?\S*", meta.get("serverAddress", "")):
                problems.append(f"perception's prometheus trigger has serverAddress {meta.get('serverAddress')!r}, "
                                "not a URL (PROMETHEUS_SERVER_ADDRESS is set in the gpu overlay)")
            if not re.fullmatch(r"\d+(\.\d+)?", meta.get("threshold", "")) or float(meta["threshold"]) <= 0:
                problems.append(f"perception's prometheus trigger needs a positive threshold, has "
                                f"{meta.get('threshold')!r}")
        if not queries:
            problems.append("perception does not scale on the requests it is serving (a prometheus trigger)")
    return problems


def _secret_env(container: dict, name: str) -> tuple[str, str] | None:
    """(Secret, key) an env var of the container comes from, if it comes from a Secret."""
    for entry in container.get("env", []):
        ref = (entry.get("valueFrom") or {}).get("secretKeyRef")
        if entry["name"] == name and ref:
            return ref["name"], ref["key"]
    return None


def internal_network_problems(by_kind: dict[str, dict[str, dict]], config: dict) -> list[str]:
    """Only the coordinator drives the internal services: the token on, from a Secret, in every service; Redis
    behind a password, reached by its clients (the coordinator, videogen) with it; NetworkPolicies that admit the
    coordinator alone to the internal services, and Redis's clients and KEDA's operator alone to Redis."""
    problems: list[str] = []
    deployments = by_kind.get("Deployment", {})
    if config.get("SM_PROFILE") != "deployed":
        problems.append("ConfigMap SM_PROFILE is not 'deployed': a service without the token would start")
    for name in PORTS:
        if name not in deployments:
            continue
        container = pod_spec(deployments[name])["containers"][0]
        if _secret_env(container, "SM_SERVICE_TOKEN") != ("supermimic-internal", "SM_SERVICE_TOKEN"):
            problems.append(f"Deployment {name} does not take SM_SERVICE_TOKEN from the supermimic-internal Secret")
    for name in PORTS:
        for container in pod_spec(deployments[name])["containers"] if name in deployments else []:
            defined: set[str] = set()
            for entry in container.get("env", []):
                # $(VAR) expands only a variable defined earlier in the list; a later one stays literal text.
                for ref in re.findall(r"(?<!\$)\$\(([A-Za-z_][A-Za-z0-9_]*)\)", entry.get("value", "")):
                    if ref not in defined:
                        problems.append(f"Deployment {name}: {entry['name']} uses $({ref}) before it is defined")
                defined.add(entry["name"])
    # The coordinator (jobs) and videogen (generations) share db 0 of Redis, with its password.
    redis_urls = {"coordinator": "COORDINATOR_REDIS_URL", "videogen": "VIDEOGEN_REDIS_URL"}
    for name, variable in redis_urls.items():
        container = pod_spec(deployments[name])["containers"][0] if name in deployments else {}
        url = next((e.get("value", "") for e in container.get("env", []) if e["name"] == variable), "")
        if _secret_env(container, "REDIS_PASSWORD") != ("supermimic-internal", "REDIS_PASSWORD") or \
                url != "redis://:$(REDIS_PASSWORD)@redis:6379/0":
            problems.append(f"the {name} does not reach Redis db 0 with the password from supermimic-internal "
                            f"({variable}={url!r})")
    if "videogen" in deployments:
        spec = pod_spec(deployments["videogen"])
        claims = {v["name"]: (v.get("persistentVolumeClaim") or {}).get("claimName") for v in spec.get("volumes", [])}
        shared = {m["mountPath"] for m in spec["containers"][0].get("volumeMounts", [])
                  if claims.get(m["name"]) == "supermimic-artifacts"}
        root = next((e.get("value") for e in spec["containers"][0].get("env", [])
                     if e["name"] == "VIDEOGEN_ARTIFACT_ROOT"), None)
        if root is None or root not in shared:
            problems.append(f"videogen's VIDEOGEN_ARTIFACT_ROOT={root!r} is not where the shared artifacts volume "
                            f"(supermimic-artifacts) is mounted ({sorted(shared)}): replicas would not see each "
                            "other's videos")
    redis = by_kind.get("StatefulSet", {}).get("redis")
    if redis:
        container = pod_spec(redis)["containers"][0]
        args = container.get("args", [])
        if "--requirepass" not in args or args[args.index("--requirepass") + 1] != "$(REDIS_PASSWORD)" or \
                _secret_env(container, "REDIS_PASSWORD") != ("supermimic-internal", "REDIS_PASSWORD"):
            problems.append("redis does not require the password from supermimic-internal")
    auths = by_kind.get("TriggerAuthentication", {})
    for name, scaler in by_kind.get("ScaledObject", {}).items():
        for trigger in scaler["spec"]["triggers"]:
            ref = (trigger.get("authenticationRef") or {}).get("name")
            if trigger["type"] == "redis-streams" and (ref not in auths or not any(
                    t.get("parameter") == "password" and t.get("name") == "supermimic-internal"
                    for t in auths[ref]["spec"].get("secretTargetRef", []))):
                problems.append(f"ScaledObject {name} reads Redis without its password")

    policies = list(by_kind.get("NetworkPolicy", {}).values())
    if not any(p["spec"].get("podSelector") == {} and "Ingress" in p["spec"].get("policyTypes", [])
               and not p["spec"].get("ingress") for p in policies):
        problems.append("no default-deny ingress NetworkPolicy for the namespace")
    coordinator_peer = {"podSelector": {"matchLabels": {"app.kubernetes.io/name": "coordinator"}}}
    videogen_peer = {"podSelector": {"matchLabels": {"app.kubernetes.io/name": "videogen"}}}
    keda_peer = {"namespaceSelector": {"matchLabels": {"kubernetes.io/metadata.name": "keda"}},
                 "podSelector": {"matchLabels": {"app": "keda-operator"}}}
    allowed = {name: [coordinator_peer] for name in INTERNAL} | {"redis": [coordinator_peer, videogen_peer, keda_peer],
                                                                 "vlm": [{"podSelector": {"matchLabels": {
                                                                     "app.kubernetes.io/name": "planner"}}}]}
    for target, peers in allowed.items():
        if target != "redis" and target not in deployments:
            continue
        selecting = [p for p in policies if target == (p["spec"].get("podSelector") or {}).get(
            "matchLabels", {}).get("app.kubernetes.io/name")]
        if not selecting:
            problems.append(f"no NetworkPolicy admits anyone to {target}: it is unreachable")
        for policy in selecting:
            for rule in policy["spec"].get("ingress", []):
                sources = rule.get("from")
                if not sources or any(peer not in peers for peer in sources):
                    problems.append(f"NetworkPolicy {policy['metadata']['name']} admits {sources or 'anyone'} to "
                                    f"{target}, not only {peers}")
    admitted_to_redis = [peer for p in policies if p["spec"].get("podSelector") == {"matchLabels": {
                         "app.kubernetes.io/name": "redis"}} for rule in p["spec"].get("ingress", [])
                         for peer in rule.get("from") or []]
    clients = {"coordinator": coordinator_peer, "videogen": videogen_peer, "KEDA's operator": keda_peer}
    for client, peer in clients.items():
        if peer not in admitted_to_redis:
            problems.append(f"no NetworkPolicy admits {client} to redis, which it reads")
    return problems


# ---------------------------------------------------------------------------------------------------- tests


def test_dockerfiles():
    assert dockerfile_problems(ROOT) == []


def test_compose():
    assert compose_problems(ROOT) == []


def test_kustomize_manifests():
    assert kustomize_problems(ROOT) == []


def test_secret_template_matches_what_the_coordinator_reads():
    template, internal = load_yaml_docs(ROOT / "deploy/base/secret.template.yaml")
    docs = render_kustomization(ROOT / "deploy/overlays/cpu")
    coordinator = next(d for d in docs if d["kind"] == "Deployment" and d["metadata"]["name"] == "coordinator")
    refs = {e["secretRef"]["name"] for e in pod_spec(coordinator)["containers"][0]["envFrom"] if "secretRef" in e}
    assert refs == {template["metadata"]["name"]}
    assert set(template["stringData"]) == {"COORDINATOR_API_KEYS"}
    assert not any(template["stringData"].values())
    assert internal["metadata"]["name"] == "supermimic-internal"
    assert set(internal["stringData"]) == {"SM_SERVICE_TOKEN", "REDIS_PASSWORD"} and not any(internal["stringData"].values())
    makefile = (ROOT / "Makefile").read_text()  # generated, never typed: make deploy-secrets draws both at random
    assert "create secret generic supermimic-internal" in makefile and makefile.count("openssl rand") >= 2


def test_perception_scales_on_a_gauge_every_service_exports():
    # The metric perception's KEDA trigger queries is the one the shared service plumbing declares.
    assert f'Gauge("{IN_FLIGHT_GAUGE}"' in (ROOT / "shared/supermimic/service.py").read_text()


def test_parse_dockerfile_joins_continuations():
    steps = parse_dockerfile(
        'ARG X=nvidia/cuda:1\nFROM ${X}\n# note\nRUN a \\\n    # inside\n    && b\nCMD ["python"]\n'
    )
    assert steps == [("ARG", "X=nvidia/cuda:1"), ("FROM", "${X}"), ("RUN", "a && b"), ("CMD", '["python"]')]
    assert dockerfile_base_image(steps) == "nvidia/cuda:1"


@pytest.fixture()
def broken_copy(tmp_path: Path) -> Path:
    for name in ("docker", "deploy", "shared", "services"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("docker-compose.yml", ".dockerignore", "requirements.lock"):
        shutil.copy(ROOT / name, tmp_path / name)
    return tmp_path


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def test_checks_fail_on_broken_copies(broken_copy: Path):
    assert dockerfile_problems(broken_copy) == [] and compose_problems(broken_copy) == []
    assert kustomize_problems(broken_copy) == []

    _edit(broken_copy / "docker/videogen.Dockerfile", "FROM ${CUDA_IMAGE}", "FROM python:3.11-slim-bookworm")
    _edit(broken_copy / "docker/planner.Dockerfile", "EXPOSE 8001", "EXPOSE 8000")
    (broken_copy / "docker/robot.Dockerfile").unlink()
    problems = " | ".join(dockerfile_problems(broken_copy))
    assert "videogen.Dockerfile: GPU service on 'python:3.11-slim-bookworm'" in problems
    assert "planner.Dockerfile: EXPOSE ['8000']" in problems
    assert "robot: no docker/robot.Dockerfile" in problems
    _edit(broken_copy / "docker/coordinator.Dockerfile", "-c requirements.lock -c", "-c")
    assert "coordinator.Dockerfile: installs the project without -c requirements.lock" in dockerfile_problems(
        broken_copy
    )
    assert "no service" not in " ".join(compose_problems(broken_copy))
    assert "robot.Dockerfile, which does not exist" in " ".join(compose_problems(broken_copy))

    _edit(
        broken_copy / "docker-compose.yml",
        "  planner-gpu:\n    <<: *service\n    profiles: [gpu]\n",
        "  planner-gpu:\n    <<: *service\n",
    )
    assert "compose: planner-gpu is in 'always', expected 'gpu'" in compose_problems(broken_copy)

    _edit(
        broken_copy / "deploy/overlays/gpu/videogen-gpu.yaml",
        "limits: {memory: 64Gi, nvidia.com/gpu: 1}",
        "limits: {memory: 64Gi}",
    )
    _edit(
        broken_copy / "deploy/overlays/gpu/keda-perception.yaml",
        "name: perception\n  minReplicaCount",
        "name: perceptoin\n  minReplicaCount",
    )
    # The old signal: videogen scaled on the coordinator's job stream.
    _edit(broken_copy / "deploy/overlays/gpu/keda-videogen.yaml", "stream: sm:videogen:queue\n        consumerGroup: "
          "videogen", "stream: sm:queue\n        consumerGroup: workers")
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "ScaledObject videogen reads sm:queue/workers, not its stream sm:videogen:queue/videogen" in problems
    assert "GPU Deployment videogen does not request nvidia.com/gpu" in problems
    assert "ScaledObject perception targets" in problems

    _edit(broken_copy / "deploy/base/network-policies.yaml",
          "        - podSelector:\n            matchLabels:\n              app.kubernetes.io/name: coordinator\n"
          "      ports:\n        - {protocol: TCP, port: 8004}",
          "        - podSelector: {}\n      ports:\n        - {protocol: TCP, port: 8004}")
    _edit(broken_copy / "deploy/base/planner.yaml", "            - name: SM_SERVICE_TOKEN\n", "            - name: SM_TOKEN\n")
    _edit(broken_copy / "deploy/base/redis.yaml", '"--requirepass", "$(REDIS_PASSWORD)"', '"--port", "6379"')
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "NetworkPolicy robot-from-coordinator admits [{'podSelector': {}}] to robot" in problems
    assert "Deployment planner does not take SM_SERVICE_TOKEN" in problems
    assert "redis does not require the password" in problems
    _edit(broken_copy / "deploy/base/network-policies.yaml",
          "        - podSelector:\n            matchLabels:\n              app.kubernetes.io/name: videogen\n"
          "        - namespaceSelector:", "        - namespaceSelector:")
    _edit(broken_copy / "deploy/base/videogen.yaml", "            - name: REDIS_PASSWORD\n",
          "            - name: REDIS_PASS\n")
    _edit(broken_copy / "deploy/base/videogen.yaml", "value: /artifacts\n", "value: /tmp/videos\n")
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "no NetworkPolicy admits videogen to redis" in problems
    assert "Deployment videogen: VIDEOGEN_REDIS_URL uses $(REDIS_PASSWORD) before it is defined" in problems
    assert "the videogen does not reach Redis db 0 with the password" in problems
    assert "videogen's VIDEOGEN_ARTIFACT_ROOT='/tmp/videos' is not where the shared artifacts volume" in problems
    _edit(broken_copy / "docker-compose.yml", "  SM_PROFILE: deployed\n", "  SM_PROFILE: local\n")
    assert "compose: robot does not run in the deployed profile (SM_PROFILE)" in compose_problems(broken_copy)

    # Scaling signals: a misspelt trigger key (the schema takes any key), a formula that drops the running
    # generations, a workers count the held-jobs trigger does not follow, and a robot that could run twice.
    _edit(broken_copy / "deploy/base/keda-coordinator.yaml", 'pendingEntriesCount: "2"', 'pendingEntriesCont: "2"')
    _edit(broken_copy / "deploy/overlays/gpu/keda-videogen.yaml", "formula: waiting + running", "formula: waiting")
    _edit(broken_copy / "deploy/overlays/gpu/keda-perception.yaml", "name: perceptoin\n", "name: perception\n")
    _edit(broken_copy / "deploy/overlays/gpu/keda-perception.yaml", "time(supermimic_requests_in_flight{", "time(up{")
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "ScaledObject coordinator: redis-streams trigger has unknown metadata 'pendingEntriesCont'" in problems
    assert "coordinator does not scale on both the lag and the pending entries of its stream" in problems
    assert "ScaledObject videogen: videogen's demand is its waiting plus its running generations" in problems
    assert "perception's prometheus trigger does not read supermimic_requests_in_flight" in problems
    _edit(broken_copy / "deploy/base/keda-coordinator.yaml", 'pendingEntriesCont: "2"', 'pendingEntriesCount: "2"')
    _edit(broken_copy / "deploy/base/kustomization.yaml", "COORDINATOR_WORKERS=2", "COORDINATOR_WORKERS=4")
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "counts ['2'] jobs per replica, but a replica's workers hold 4" in problems
    _edit(broken_copy / "deploy/base/robot.yaml", "  replicas: 1\n  strategy:\n    type: Recreate\n",
          "  replicas: 2\n")
    with (broken_copy / "deploy/base/robot.yaml").open("a") as f:
        f.write("---\napiVersion: autoscaling/v2\nkind: HorizontalPodAutoscaler\nmetadata: {name: robot}\n"
                "spec: {scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: robot}, maxReplicas: 2}\n")
    problems = " | ".join(kustomize_problems(broken_copy))
    assert "Deployment robot must have replicas: 1 and strategy Recreate" in problems
    assert "a ScaledObject or HorizontalPodAutoscaler targets the robot" in problems

    (broken_copy / "deploy/overlays/gpu/vlm.yaml").unlink()
    assert kustomize_problems(broken_copy) == ["deploy/overlays/gpu/kustomization.yaml: references missing vlm.yaml"]


@pytest.mark.skipif(shutil.which("kubectl") is None, reason="kubectl is not installed")
@pytest.mark.parametrize("overlay", ["cpu", "gpu"])
def test_kubectl_kustomize_agrees_with_the_renderer(overlay: str):
    folder = ROOT / "deploy" / "overlays" / overlay
    try:
        out = subprocess.run(["kubectl", "kustomize", str(folder)], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"kubectl kustomize cannot run here: {exc}")
    assert out.returncode == 0, out.stderr
    real = [doc for doc in yaml.safe_load_all(out.stdout) if doc]
    # Generated ConfigMaps get a content hash suffix in real kustomize.
    strip = lambda name: re.sub(r"-[a-z0-9]{10}$", "", name)  # noqa: E731
    assert sorted((d["kind"], strip(d["metadata"]["name"])) for d in real) == sorted(
        (d["kind"], d["metadata"]["name"]) for d in render_kustomization(folder)
    )
    # The real output must pass the same checks, and every ConfigMap a Deployment reads must exist under its hash name.
    names = {d["metadata"]["name"] for d in real if d["kind"] == "ConfigMap"}
    for deployment in (d for d in real if d["kind"] == "Deployment"):
        for container in pod_spec(deployment)["containers"]:
            for source in container.get("envFrom", []):
                if "configMapRef" in source:
                    assert source["configMapRef"]["name"] in names
                    source["configMapRef"]["name"] = strip(source["configMapRef"]["name"])
    for doc in real:
        if doc["kind"] == "ConfigMap":
            doc["metadata"]["name"] = strip(doc["metadata"]["name"])
    assert rendered_problems(real, gpu=overlay == "gpu") == []
