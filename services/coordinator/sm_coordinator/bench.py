"""Coordinator benchmark: `python -m sm_coordinator.bench` prints a Markdown table.

- job API latency, p50/p99, of ``GET /v1/jobs/{id}`` at a steady 50 requests per second;
- orchestration overhead per subtask with instant service doubles: the job's wall time minus the time spent inside
  stages (service calls and the trajectory maths), per subtask, in ms;
- jobs per second that one worker process completes with instant doubles.

It starts its own redis-server (AOF, fsync every second), the instant doubles from ``tests/coordinator/doubles``
(in this process), the API (``python -m sm_coordinator``, no workers) and one worker process.
Targets: p99 < 10 ms, overhead < 20 ms per subtask.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[3]
KEY = "bench-key"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(url, timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{url} did not become ready")


def _finish(http: httpx.Client, job_id: str, timeout_s: float = 120) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = http.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job
        time.sleep(0.01)
    raise RuntimeError(f"job {job_id} did not finish")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sm_coordinator.bench")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of the 50 req/s latency run")
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--subtasks", type=int, default=5, help="M of the overhead jobs")
    parser.add_argument("--jobs", type=int, default=20, help="jobs for the throughput run")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO / "tests" / "coordinator"))
    try:
        import doubles as d
    except ImportError as exc:
        raise SystemExit(f"the instant service doubles live in tests/coordinator/doubles: {exc}") from exc
    from supermimic import codec
    from supermimic.artifacts import BLOB_ROOTS_ENV

    tmp = Path(tempfile.mkdtemp(prefix="sm-coord-bench-"))
    procs: list[subprocess.Popen] = []
    servers = []
    try:
        redis_port = _port()
        procs.append(subprocess.Popen(
            [shutil.which("redis-server") or "redis-server", "--port", str(redis_port), "--dir", str(tmp),
             "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        world = d.World(M=args.subtasks)
        os.environ[BLOB_ROOTS_ENV] = str(tmp / "artifacts")  # the doubles here read what the coordinator sends by URI
        apps = {"perception": d.perception_app(world), "planner": d.planner_app(world),
                "videogen": d.videogen_app(world), "robot": d.robot_app(world)}
        servers = [d.DoubleServer(app).start() for app in apps.values()]
        api_port = _port()
        env = {**os.environ, "COORDINATOR_API_KEYS": KEY, "COORDINATOR_REDIS_URL": f"redis://127.0.0.1:{redis_port}/0",
               "COORDINATOR_ARTIFACT_ROOT": str(tmp / "artifacts"), "COORDINATOR_PORT": str(api_port),
               "COORDINATOR_WORKERS": "0", "COORDINATOR_LOG_LEVEL": "WARNING", "COORDINATOR_BLOCK_MS": "50",
               "COORDINATOR_GENERATION_POLL_S": "0.01", "COORDINATOR_TRAJECTORY_FN": d.trajectory_fn_path(),
               "PYTHONPATH": f"{REPO / 'tests' / 'coordinator'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        for name, server in zip(apps, servers):
            env[f"COORDINATOR_{name.upper()}_URL"] = server.url
        procs.append(subprocess.Popen([sys.executable, "-m", "sm_coordinator"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        base = f"http://127.0.0.1:{api_port}"
        _wait_http(f"{base}/readyz")
        procs.append(subprocess.Popen([sys.executable, "-m", "sm_coordinator", "worker", "--count", "1"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        rng = np.random.default_rng(0)
        demo = codec.encode_mp4([rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(8)], fps=8.0)
        http = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {KEY}"}, timeout=30)

        def submit() -> str:
            resp = http.post("/v1/jobs", data={"setting": "video"}, files={"video": ("d.mp4", demo, "video/mp4")})
            resp.raise_for_status()
            return resp.json()["id"]

        # 1. orchestration overhead per subtask (warm-up job first: imports, connections)
        _finish(http, submit())
        overheads, per_subtask = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            job = _finish(http, submit())
            wall = time.perf_counter() - t0
            staged = sum(sum(s["timings"].values()) for s in job["subtasks"])
            m = max(1, job["result"]["M"])
            overheads.append((job["completed_at"] - job["started_at"] - staged) / m * 1000)
            per_subtask.append(wall / m * 1000)

        # 2. GET /v1/jobs/{id} latency at a steady rate, while nothing else runs
        job_id = submit()
        _finish(http, job_id)
        lat = []
        n = int(args.seconds * args.rate)
        start = time.perf_counter()
        for i in range(n):
            target = start + i / args.rate
            delay = target - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            t0 = time.perf_counter()
            http.get(f"/v1/jobs/{job_id}").raise_for_status()
            lat.append((time.perf_counter() - t0) * 1000)

        # 3. throughput of one worker with instant doubles
        world.M = 1
        t0 = time.perf_counter()
        ids = [submit() for _ in range(args.jobs)]
        for i in ids:
            _finish(http, i)
        jobs_per_s = args.jobs / (time.perf_counter() - t0)

        lat_a = np.asarray(lat)
        print("| metric | value | target |")
        print("| --- | --- | --- |")
        print(f"| GET /v1/jobs/{{id}} p50 at {args.rate:.0f} req/s ({n} requests) | {np.percentile(lat_a, 50):.2f} ms | |")
        print(f"| GET /v1/jobs/{{id}} p99 at {args.rate:.0f} req/s | {np.percentile(lat_a, 99):.2f} ms | < 10 ms |")
        print(f"| orchestration overhead per subtask (M={args.subtasks}, instant doubles) | "
              f"{np.median(overheads):.1f} ms | < 20 ms |")
        print(f"| wall time per subtask incl. instant service calls and trajectory maths | "
              f"{np.median(per_subtask):.1f} ms | |")
        print(f"| jobs/s, one worker, M=1, instant doubles ({args.jobs} jobs) | {jobs_per_s:.2f} | |")
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for s in servers:
            s.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
