"""Scale-out on loopback: two coordinators, two videogen and two perception replicas behind HAProxy (round-robin),
one real Redis, two simulated arms, the reference backends.

Six one-subtask jobs are submitted at once through the coordinators' balancer. While the first generation runs, the
videogen replica running it is SIGKILLed: its generation must be taken over by the other replica and finish there,
once, and every job must succeed. HAProxy's own counters tell what the coordinators' clients got back from videogen:
never a 404 or a 5xx. The killed replica is then started again and answers for every generation as the survivor does.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx
import pytest
import redis
from supermimic.service import SERVICE_TOKEN_HEADER
from supermimic.stack import DEMO_CACHE, Stack, free_port, write_task_prefix

pytestmark = pytest.mark.slow

API_KEY = "scaleout-key"
JOBS = 6
GEN_PREFIX = "sm:videogen:gen:"



@pytest.fixture(scope="module")
def one_step_task(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_task_prefix("meal_prep", 1, tmp_path_factory.mktemp("task"))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, one_step_task: Path):
    run_dir = tmp_path_factory.mktemp("scaleout")
    env = {
        "ROBOT_SCORING": "true",
        "ROBOT_SEED": "1000",
        "ROBOT_SIM_RESET_PER_JOB": "true",  # each job finds the table as laid out: the lab resets it between jobs
        "COORDINATOR_WORKERS": "3",
        "VIDEOGEN_LEASE_S": "2",
        "VIDEOGEN_BLOCK_MS": "200",
    }
    with Stack(run_dir, free_port(), str(one_step_task), env, port_offset=2000,
              replicas={"coordinator": 2, "videogen": 2, "perception": 2}, robots=2).running(API_KEY, 300) as s:
        yield s


def generations(r: redis.Redis) -> dict[str, dict]:
    return {key[len(GEN_PREFIX):]: json.loads(raw)["generation"]
            for key in r.scan_iter(f"{GEN_PREFIX}*") if (raw := r.get(key))}


def kill_replica_mid_generation(stack: Stack, r: redis.Redis, timeout_s: float = 240) -> tuple[str, str]:
    """SIGKILL the videogen replica running the first generation seen past its first step: (generation, replica)."""
    pids = {stack.process(name).pid: name for name in stack.replica_urls("videogen")}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for gid, gen in generations(r).items():
            if gen["status"] == "running" and gen["progress"]["step"] >= 1:
                pid = int(gen["worker"].split("/")[0].rsplit("-", 1)[1])
                stack.kill(pids[pid])
                return gid, pids[pid]
        time.sleep(0.01)
    raise AssertionError("no generation was seen running")


def test_six_jobs_through_balanced_replicas_survive_a_videogen_kill(stack: Stack, one_step_task: Path) -> None:
    from sm_robot.demo.render import cached_demo

    video = Path(cached_demo(str(one_step_task), 3, DEMO_CACHE).video_path).read_bytes()
    r = redis.Redis.from_url(stack.redis_url, decode_responses=True)
    public = stack.url("coordinator")  # the coordinators' balancer
    headers = {"Authorization": f"Bearer {API_KEY}"}
    internal = {SERVICE_TOKEN_HEADER: stack.service_token}
    before = stack.balancer_stats()  # the probes of the start-up (503 until a replica was up) are not the jobs'
    with httpx.Client(timeout=60) as http:
        ids = []
        for _ in range(JOBS):
            sent = http.post(f"{public}/v1/jobs", headers=headers, data={"setting": "video"},
                             files={"video": ("demo.mp4", video, "video/mp4")})
            assert sent.status_code == 202, sent.text
            ids.append(sent.json()["id"])

        killed_gen, killed = kill_replica_mid_generation(stack, r)

        jobs: dict[str, dict] = {}
        deadline = time.monotonic() + 600
        while len(jobs) < JOBS and time.monotonic() < deadline:
            for job_id in set(ids) - set(jobs):
                job = http.get(f"{public}/v1/jobs/{job_id}", headers=headers).json()
                if job["status"] in ("succeeded", "failed", "cancelled"):
                    jobs[job_id] = job
            time.sleep(0.5)
        after = stack.balancer_stats()
        stats = {name: {k: after[name][k] - before[name][k] for k in after[name]} for name in after}

        outcomes = {j: (job["status"], job.get("error"), [(s["status"], s.get("reason")) for s in job["subtasks"]])
                    for j, job in jobs.items()}
        assert len(jobs) == JOBS, f"jobs not finished: {set(ids) - set(jobs)}"
        assert all(job["status"] == "succeeded" and job["result"]["task_succeeded"] for job in jobs.values()), outcomes
        assert {job["robot"] for job in jobs.values()} == {"arm1", "arm2"}, "both arms ran jobs"

        # What the coordinators' clients got from videogen, counted by the balancer: no 404, no 5xx.
        assert stats["videogen"]["4xx"] == 0 and stats["videogen"]["5xx"] == 0, stats
        assert stats["videogen"]["requests"] >= 3 * JOBS, stats  # a POST, polls and a fetch per job
        assert all(stats[name]["5xx"] == 0 for name in ("coordinator", "perception")), stats

        # The killed replica's generation finished on the other one, and was recorded finished once.
        survivor = next(name for name in stack.replica_urls("videogen") if name != killed)
        record = generations(r)[killed_gen]
        assert record["status"] == "succeeded" and record["attempts"] == 2, record
        assert record["worker"].split("/")[0].endswith(f"-{stack.process(survivor).pid}"), record
        finished = [line for name in stack.replica_urls("videogen")
                    for line in (stack.run_dir / "logs" / f"{name}.log").read_text(errors="replace").splitlines()
                    if "generation finished" in line and killed_gen in line]
        assert len(finished) == 1, finished
        assert len({job["id"] for job in jobs.values()}) == JOBS

        # Started again, the killed replica answers for every generation exactly as the survivor does.
        stack.restart(killed)
        stack.wait_ready(120)
        urls = stack.replica_urls("videogen")
        for gid in generations(r):
            a = http.get(f"{urls[killed]}/v1/generations/{gid}", headers=internal)
            b = http.get(f"{urls[survivor]}/v1/generations/{gid}", headers=internal)
            assert a.status_code == b.status_code == 200 and a.json() == b.json(), gid
        frames = [http.get(f"{u}/v1/generations/{killed_gen}/video", params={"format": "frames"}, headers=internal)
                  for u in urls.values()]
        assert frames[0].status_code == 200 and frames[0].content == frames[1].content
    r.close()
