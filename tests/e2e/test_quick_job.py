"""End to end on the reference backends: real services, real Redis, the simulated xArm7 and a rendered human demo.

A two-subtask variant of Meal Preparation is written to a task file; the simulated robot renders its demo in the
analogous demo scene (``POST /v1/demos``, as the bench gets its demos), it is submitted as a `video` job, and each subtask is scored by the simulator's evaluation endpoint (which only the
scorer reads).
"""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest
from supermimic.demos import fetch_demo
from supermimic.service import SERVICE_TOKEN_HEADER
from supermimic.stack import Stack, free_port, write_task_prefix

pytestmark = pytest.mark.slow



@pytest.fixture(scope="module")
def short_task(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_task_prefix("meal_prep", 2, tmp_path_factory.mktemp("task"))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, short_task: Path):
    run_dir = tmp_path_factory.mktemp("stack")
    s = Stack(run_dir, free_port(), str(short_task), {"ROBOT_SCORING": "true"}, port_offset=1000)
    with s.running("e2e-test-key", 240):
        yield s


def test_meal_prep_job_succeeds_in_simulation(stack: Stack, short_task: Path, tmp_path: Path) -> None:
    video = fetch_demo(stack.url("robot"), str(short_task), 3, token=stack.service_token)
    headers = {"Authorization": "Bearer e2e-test-key"}
    with httpx.Client(timeout=60) as http:
        internal = {SERVICE_TOKEN_HEADER: stack.service_token}
        r = http.post(f"{stack.url('robot')}/v1/reset", json={"task": str(short_task), "seed": 1000, "scene": "robot"},
                      headers=internal)
        assert r.status_code == 200, r.text
        r = http.post(
            f"{stack.url('coordinator')}/v1/jobs",
            headers=headers,
            data={"setting": "video"},
            files={"video": ("demo.mp4", video, "video/mp4")},
        )
        assert r.status_code == 202, r.text
        job = r.json()
        deadline = time.monotonic() + 600
        while job["status"] not in ("succeeded", "failed", "cancelled") and time.monotonic() < deadline:
            time.sleep(1.0)
            job = http.get(f"{stack.url('coordinator')}/v1/jobs/{job['id']}", headers=headers).json()
        evaluation = http.get(f"{stack.url('robot')}/v1/sim/evaluation", headers=internal).json()
    verdicts = [s["success"] for s in evaluation["subtasks"]]
    assert job["status"] == "succeeded", (job.get("error"), [(s["status"], s.get("reason")) for s in job["subtasks"]])
    assert job["result"]["M"] == 2 and job["result"]["task_succeeded"]
    assert verdicts == [True, True], evaluation


def test_internal_services_refuse_every_call_without_the_token(stack: Stack) -> None:
    """The stack runs with the internal token: every /v1 route of every internal service answers 401 without it
    (and with a wrong one) before doing anything, and the probes stay open."""
    tried = 0
    with httpx.Client(timeout=30) as http:
        for service in ("planner", "videogen", "perception", "robot"):
            base = stack.url(service)
            paths = http.get(f"{base}/openapi.json").json()["paths"]
            routes = [(m.upper(), p.replace("{", "").replace("}", "")) for p, ops in paths.items() if p.startswith("/v1")
                      for m in ops]
            assert routes, service
            for method, path in routes:
                for headers in ({}, {SERVICE_TOKEN_HEADER: "not-the-token"}):
                    r = http.request(method, f"{base}{path}", json={}, headers=headers)
                    assert r.status_code == 401, (service, method, path, r.status_code, r.text[:200])
                    assert r.json()["code"] == "unauthorized"
                    tried += 1
            assert http.get(f"{base}/readyz").status_code == 200
        state = http.get(f"{stack.url('robot')}/v1/state", headers={SERVICE_TOKEN_HEADER: stack.service_token})
        assert state.status_code == 200
    assert tried >= 2 * 20
