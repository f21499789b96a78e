"""Fixtures: the four service doubles (session), a coordinator on a real Redis (per test), a demo video."""

from __future__ import annotations

import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from doubles import DoubleServer, World, perception_app, planner_app, robot_app, trajectory_fn_path, videogen_app  # noqa: E402
from supermimic import codec  # noqa: E402

API_KEY = "test-key-1"
ROTATED_KEY = "test-key-2"  # the same owner's second key
OTHER_KEY = "test-key-other"  # another lab member
ADMIN_KEY = "test-key-admin"
HERE = Path(__file__).parent


@pytest.fixture(scope="session")
def world() -> World:
    return World()


@pytest.fixture(scope="session")
def doubles(world: World) -> Iterator[dict[str, DoubleServer]]:
    servers = {
        "perception": DoubleServer(perception_app(world)).start(),
        "planner": DoubleServer(planner_app(world)).start(),
        "videogen": DoubleServer(videogen_app(world)).start(),
        "robot": DoubleServer(robot_app(world)).start(),
    }
    yield servers
    for s in servers.values():
        s.stop()


@pytest.fixture
def coordinator_env(redis_url: str, doubles: dict[str, DoubleServer], tmp_path: Path, world: World) -> dict[str, str]:
    """COORDINATOR_* settings for this test (also handed to worker subprocesses)."""
    world.reset()
    env = {
        "COORDINATOR_API_KEYS": f"tester={API_KEY},tester={ROTATED_KEY},other={OTHER_KEY},ops={ADMIN_KEY}:admin",
        "COORDINATOR_REDIS_URL": redis_url,
        "COORDINATOR_ARTIFACT_ROOT": str(tmp_path / "artifacts"),
        "COORDINATOR_LEASE_S": "2.0",
        "COORDINATOR_BLOCK_MS": "100",
        "COORDINATOR_GENERATION_POLL_S": "0.05",
        "COORDINATOR_SERVICE_RETRY_BUDGET_S": "20",
        "COORDINATOR_MAX_UPLOAD_MB": "1",
        "COORDINATOR_WORKERS": "2",
        "COORDINATOR_KEY_PREFIX": f"t{uuid.uuid4().hex[:8]}",
        "COORDINATOR_LOG_LEVEL": "WARNING",
        "COORDINATOR_TRAJECTORY_FN": trajectory_fn_path(),
    }
    for name, server in doubles.items():
        env[f"COORDINATOR_{name.upper()}_URL"] = server.url
    return env


class Coordinator:
    def __init__(self, server: DoubleServer, env: dict[str, str]):
        self.server, self.env = server, env
        self.http = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {API_KEY}"}, timeout=30)

    def submit(self, video: bytes | None, setting: str = "video", headers: dict | None = None, **fields) -> httpx.Response:
        files = {"video": ("demo.mp4", video, "video/mp4")} if video is not None else None
        data = {"setting": setting, **{k: v for k, v in fields.items() if v is not None}}
        return self.http.post("/v1/jobs", data=data, files=files, headers=headers or {})

    def wait(self, job_id: str, statuses=("succeeded", "failed", "cancelled"), timeout_s: float = 60) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            job = self.http.get(f"/v1/jobs/{job_id}").json()
            if job["status"] in statuses:
                return job
            time.sleep(0.05)
        raise AssertionError(f"job {job_id} still {job['status']} at stage {job['stage']} after {timeout_s} s")

    def wait_until(self, check: Callable[[], bool], timeout_s: float = 30) -> None:
        deadline = time.monotonic() + timeout_s
        while not check():
            if time.monotonic() > deadline:
                raise AssertionError("condition not reached")
            time.sleep(0.02)

    def events(self, job_id: str, last_event_id: str | None = None) -> list[dict]:
        """Every SSE event of the job until the stream ends (it ends after the terminal event)."""
        from supermimic.client import parse_sse

        headers = {"Last-Event-ID": last_event_id} if last_event_id else {}
        with self.http.stream("GET", f"/v1/jobs/{job_id}/events", headers=headers, timeout=60) as resp:
            assert resp.status_code == 200, resp.read()
            return list(parse_sse(resp.iter_lines()))


@pytest.fixture
def make_coordinator(coordinator_env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[..., Coordinator]]:
    started: list[Coordinator] = []

    def make(**overrides: str) -> Coordinator:
        from sm_coordinator.app import create_app
        from sm_coordinator.settings import Settings

        env = {**coordinator_env, **{f"COORDINATOR_{k.upper()}": str(v) for k, v in overrides.items()}}
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        app = create_app(Settings())
        coord = Coordinator(DoubleServer(app).start(), env)
        coord.wait_until(lambda: coord.http.get("/readyz").status_code == 200)
        started.append(coord)
        return coord

    yield make
    for c in started:
        c.http.close()
        c.server.stop()


@pytest.fixture
def coordinator(make_coordinator: Callable[..., Coordinator]) -> Coordinator:
    return make_coordinator()


@pytest.fixture(scope="session")
def demo_mp4() -> bytes:
    rng = np.random.default_rng(0)
    frames = [np.clip(rng.normal(128, 20, (48, 64, 3)) + i * 8, 0, 255).astype(np.uint8) for i in range(8)]
    return codec.encode_mp4(frames, fps=8.0)


def worker_process(env: dict[str, str], log_path: Path):
    """A real `python -m sm_coordinator worker` process with this test's settings."""
    import subprocess

    full = {**os.environ, **env, "PYTHONPATH": f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    log = open(log_path, "wb")
    return subprocess.Popen([sys.executable, "-m", "sm_coordinator", "worker", "--count", "1"], env=full,
                            stdout=log, stderr=subprocess.STDOUT)
