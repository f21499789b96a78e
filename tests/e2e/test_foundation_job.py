"""End to end on the foundation backends: the real stack (``supermimic.stack.Stack``), every service on its foundation
family, with tiny randomly initialised models saved to disk in the real formats and loaded by the services' own code.

- planner: the in-process Qwen2.5-VL (``PLANNER_VLM_LOCAL_PATH``, ``sm_planner.tiny_qwen``) with xgrammar-constrained
  decoding; keyframes are the same algorithm in both families.
- videogen: Wan2.2 I2V-A14B-shaped (two experts) with two Lightning LoRAs in lightx2v's format (``sm_videogen.tiny_wan``).
- perception: GroundingDINO + SAM2 (objects), SAM2 video (track), Depth Anything V2 (depth)
  (``sm_perception.tiny_models``). Hands are MediaPipe in both families; grasps stay on the reference sampler, since
  the foundation one (AnyGrasp) is licensed and not installed.
- robot: the simulated xArm7.

Random weights plan nonsense, so success is not the bar. The bar: the stages run on the foundation backends with no
contract or shape error anywhere, and each job ends in a terminal state with a declared error code (or succeeds).

Two jobs, because random weights cannot segment: a random Grounded SAM 2 mask covers 10-90 % of the frame, objects and
table together, and no grasp exists on it, so job 1 (every perception endpoint on the foundation family) ends at the
grasp with ``no grasp candidate``, after hands, keyframes, abstraction, observation with Grounded SAM 2, planning,
imagination, tracking and depth. Job 2 restarts perception with ``PERCEPTION_OBJECTS_BACKEND=reference`` (the tabletop
segmentation's masks are objects), so the attempt goes on through the grasp to the trajectory and past it, on the
foundation planner, videogen, tracker and depth. With today's seed it even ends ``succeeded``: the random plan moves
one object onto another, the motion checks pass and the random verifier says yes, while the simulator's scorer (which
the test prints) says the demo's step was not done; the foundation baseline carries no coverage evidence to catch it.

The planner's checkpoint is drawn with ``torch.manual_seed(seed)`` at ``init_std`` 1.0 (see ``write_tiny_qwen``: at
Qwen's 0.02 the object and the destination always come out the same id, which the planner rightly rejects). With a
seed, greedy decoding under the schema gives a fixed answer for fixed inputs: ``PLANNER_SEEDS[0]`` gives a non-empty
baseline and a plan whose object is graspable today. Its answers change when the prompts or the scene do, so the test
goes down the list (restarting the planner on the next seed's checkpoint) until a job reaches its stage, and fails
only when none does.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import httpx
import pytest
from supermimic.client import parse_sse
from supermimic.contracts.errors import DECLARED, CommonCode
from supermimic.service import SERVICE_TOKEN_HEADER
from supermimic.stack import DEMO_CACHE, Stack, free_port, write_task_prefix

pytestmark = [pytest.mark.slow, pytest.mark.foundation]

PLANNER_SEEDS = (10, 1)  # tried in this order; with the grip-cue keyframes, 10 reaches the trajectory (5, 4, 0 no longer do)
PLANNER_INIT_STD = 1.0
API_KEY = "foundation-e2e-key"
TERMINAL = ("succeeded", "failed", "cancelled")
# what the foundation family answers on /readyz: one name per service, per endpoint for perception
FOUNDATION_PERCEPTION = "hands=mediapipe,objects=grounded-sam2,track=sam2-video,depth=depth-anything-v2,grasps=antipodal"
OPTIONS = {"num_frames": 5, "max_attempts_per_subtask": 1, "max_replans": 0}  # one short attempt



@pytest.fixture(scope="module")
def one_subtask_task(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_task_prefix("meal_prep", 1, tmp_path_factory.mktemp("task"))


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    pytest.importorskip("xgrammar")
    pytest.importorskip("diffusers")
    from sm_perception.tiny_models import write_tiny_perception
    from sm_planner.tiny_qwen import write_tiny_qwen
    from sm_videogen.tiny_wan import write_tiny_wan

    root = tmp_path_factory.mktemp("checkpoints")
    wan = write_tiny_wan(root / "wan", "i2v-a14b", loras=True)
    perception = write_tiny_perception(root / "perception", seed=0, gdino_max_text_len=64)
    qwen = write_tiny_qwen(root / "qwen", seed=PLANNER_SEEDS[0], init_std=PLANNER_INIT_STD)
    return {"qwen": qwen, "wan": wan.wan_path, "lora": wan.lora_path, "lora_2": wan.lora_2_path,
            **{k: Path(v) for k, v in perception.items()}}


def foundation_env(ck: dict[str, Path]) -> dict[str, str]:
    """Every service on its foundation backend, on the CPU in float32, with small warm-ups and answers."""
    return {
        "PLANNER_BACKEND": "foundation", "PLANNER_VLM_LOCAL_PATH": str(ck["qwen"]),
        # short free text (8 chars) and one item per list: a random model writes every string to its bound
        "PLANNER_VLM_ANSWER_TEXT_CHARS": "8", "PLANNER_VLM_ANSWER_LIST_ITEMS": "1", "PLANNER_VLM_MAX_TOKENS": "256",
        "VIDEOGEN_BACKEND": "foundation", "VIDEOGEN_WAN_PATH": str(ck["wan"]),
        "VIDEOGEN_LIGHTNING_LORA_PATH": str(ck["lora"]), "VIDEOGEN_LIGHTNING_LORA_2_PATH": str(ck["lora_2"]),
        "VIDEOGEN_DEVICE": "cpu", "VIDEOGEN_DTYPE": "fp32", "VIDEOGEN_OFFLOAD": "none", "VIDEOGEN_WARMUP_SIZE": "32",
        "VIDEOGEN_MAX_SEQUENCE_LENGTH": "16",
        "VIDEOGEN_VAE_TILING": "false",  # a tiny VAE gains nothing from tiles and pays for their overlap
        "PERCEPTION_BACKEND": "foundation", "PERCEPTION_HANDS_BACKEND": "reference",
        "PERCEPTION_GRASPS_BACKEND": "reference",
        "PERCEPTION_GDINO_PATH": str(ck["gdino"]), "PERCEPTION_SAM2_PATH": str(ck["sam2"]),
        "PERCEPTION_SAM2_VIDEO_PATH": str(ck["sam2_video"]), "PERCEPTION_DEPTH_PATH": str(ck["depth"]),
        "PERCEPTION_DEVICE": "cpu", "PERCEPTION_DEPTH_INPUT_SIZE": "56",
        # a random GroundingDINO scores low: thresholds 0 let its boxes through to SAM2 (as tests/perception does)
        "PERCEPTION_BOX_THRESHOLD": "0", "PERCEPTION_TEXT_THRESHOLD": "0",
        "ROBOT_SCORING": "true",
    }


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, one_subtask_task: Path, checkpoints: dict[str, Path]):
    with Stack(tmp_path_factory.mktemp("stack"), free_port(), str(one_subtask_task), foundation_env(checkpoints),
              port_offset=5000).running(API_KEY, 240) as s:
        yield s


def wait_ready(stack: Stack, service: str, timeout_s: float = 120) -> dict:
    deadline = time.monotonic() + timeout_s
    with httpx.Client(timeout=5) as http:
        while time.monotonic() < deadline:
            try:
                r = http.get(f"{stack.url(service)}/readyz")
                if r.status_code == 200:
                    return r.json()
            except httpx.HTTPError:
                pass
            if stack.process(service).poll() is not None:
                pytest.fail(f"{service} exited: see {stack.run_dir}/logs/{service}.log")
            time.sleep(0.25)
    pytest.fail(f"{service} not ready after {timeout_s} s")


def run_job(stack: Stack, task: Path, video: Path) -> tuple[dict, list[str]]:
    """Lay the robot's scene, submit a one-attempt ``video`` job, wait for its end: (job record, stages finished)."""
    headers = {"Authorization": f"Bearer {API_KEY}"}
    with httpx.Client(timeout=60) as http:
        r = http.post(f"{stack.url('robot')}/v1/reset", json={"task": str(task), "seed": 1000, "scene": "robot"},
                      headers={SERVICE_TOKEN_HEADER: stack.service_token})
        assert r.status_code == 200, r.text
        r = http.post(f"{stack.url('coordinator')}/v1/jobs", headers=headers,
                      data={"setting": "video", "options": json.dumps(OPTIONS)},
                      files={"video": (video.name, video.read_bytes(), "video/mp4")})
        assert r.status_code == 202, r.text
        job = r.json()
        deadline = time.monotonic() + 300
        while job["status"] not in TERMINAL and time.monotonic() < deadline:
            time.sleep(1.0)
            job = http.get(f"{stack.url('coordinator')}/v1/jobs/{job['id']}", headers=headers).json()
        assert job["status"] in TERMINAL, f"job still {job['status']} at stage {job.get('stage')} after 300 s"
        events = http.get(f"{stack.url('coordinator')}/v1/jobs/{job['id']}/events", headers=headers, timeout=30)
    stages = [e["data"]["stage"] for e in parse_sse(events.text.splitlines()) if e["event"] == "stage_finished"]
    return job, stages


def job_until(stack: Stack, task: Path, video: Path, planner: dict, stage: str) -> tuple[dict, list[str], int]:
    """The first job, over ``PLANNER_SEEDS``, whose stages reach ``stage``: (job, stages, planner seed). Every job on
    the way must end with a declared code. ``planner``: its checkpoint's ``path`` and the ``seed`` it holds now."""
    from sm_planner.tiny_qwen import write_tiny_qwen

    tried = []
    for seed in PLANNER_SEEDS:
        if planner["seed"] != seed:
            write_tiny_qwen(planner["path"], seed=seed, init_std=PLANNER_INIT_STD)
            stack.kill("planner")
            stack.restart("planner")
            wait_ready(stack, "planner")
            planner["seed"] = seed
        job, stages = run_job(stack, task, video)
        check_terminal(job)
        if stage in stages:
            return job, stages, seed
        tried.append((seed, (job.get("error") or {}).get("code"), stages[-1] if stages else None))
    pytest.fail(f"no planner seed of {PLANNER_SEEDS} reached the {stage} stage (seed, code, last stage): {tried}; "
                "the random planner's answers changed with the prompts or the scene: add a seed that works")


def check_terminal(job: dict) -> None:
    """Terminal, and either succeeded or failed with a declared code that is no contract error."""
    assert job["status"] in ("succeeded", "failed"), job["status"]
    if job["status"] == "failed":
        code = job["error"]["code"]
        assert code in DECLARED, job["error"]
        assert code not in (CommonCode.INVALID_REQUEST, CommonCode.BAD_PAYLOAD), job["error"]
        assert "does not match the contract" not in job["error"]["message"], job["error"]


def outcome(job: dict) -> str:
    code = (job.get("error") or {}).get("code")
    return f"{job['status']}{f' ({code})' if code else ''}: {job['subtasks'][0]['reason'] if job['subtasks'] else ''}"


def check_logs(stack: Stack) -> None:
    """No traceback and no 500 in any service's log: nothing failed for its shape or its contract."""
    problems = []
    for log in sorted((stack.run_dir / "logs").glob("*.log")):
        text = log.read_text(errors="replace")
        for pattern in (r"Traceback \(most recent call last\)", r'HTTP/1\.1" 500'):
            if re.search(pattern, text):
                line = next(ln for ln in text.splitlines() if re.search(pattern, ln))
                problems.append(f"{log.name}: {line[:300]}")
    assert not problems, problems


def test_a_job_runs_on_the_foundation_backends(stack: Stack, one_subtask_task: Path,
                                               checkpoints: dict[str, Path]) -> None:
    from sm_robot.demo.render import cached_demo

    # 1. every service loaded and warmed its foundation backend
    with httpx.Client(timeout=10) as http:
        ready = {name: http.get(f"{stack.url(name)}/readyz").json() for name in ("planner", "videogen", "perception",
                                                                                  "robot")}
    assert ready["planner"]["backend"] == ready["videogen"]["backend"] == "foundation", ready
    assert ready["perception"]["backend"] == FOUNDATION_PERCEPTION and ready["robot"]["backend"] == "sim", ready
    video = Path(cached_demo(str(one_subtask_task), 3, DEMO_CACHE).video_path)
    planner = {"path": checkpoints["qwen"], "seed": PLANNER_SEEDS[0]}

    # 2. job 1, every perception endpoint on the foundation family: it runs to the depth of the imagined video
    job, stages, seed = job_until(stack, one_subtask_task, video, planner, "depth")
    for stage in ("hands", "keyframes", "abstract", "observe", "plan", "imagine", "track", "depth"):
        assert stage in stages, (stage, stages)
    timings = job["subtasks"][0]["timings"]
    assert {"imagine", "track", "depth"} <= set(timings), timings
    print(f"job 1 (planner seed {seed}): {outcome(job)}; stages {stages}; timings {timings}")

    # 3. job 2, objects from the tabletop segmentation: on through the grasp to the trajectory
    stack.kill("perception")
    stack.restart("perception", {"PERCEPTION_OBJECTS_BACKEND": "reference"})
    assert wait_ready(stack, "perception")["backend"] == FOUNDATION_PERCEPTION.replace("grounded-sam2", "tabletop")
    job, stages, seed = job_until(stack, one_subtask_task, video, planner, "trajectory")
    timings = job["subtasks"][0]["timings"]
    assert {"imagine", "track", "depth", "grasp", "trajectory"} <= set(timings), timings
    with httpx.Client(timeout=30) as http:
        evaluation = http.get(f"{stack.url('robot')}/v1/sim/evaluation",
                              headers={SERVICE_TOKEN_HEADER: stack.service_token}).json()
    print(f"job 2 (planner seed {seed}): {outcome(job)}; stages {stages}; timings {timings}; the simulator's "
          f"scorer says {[s['success'] for s in evaluation['subtasks']]}")

    # 4. nothing failed for its form anywhere
    check_logs(stack)
