"""Failures: bad uploads, a worker process killed mid-job, Redis restarted mid-job, services down, fifty jobs."""

from __future__ import annotations

import concurrent.futures
import json
import time
from pathlib import Path

import pytest
import redis
from conftest import worker_process
from supermimic.contracts.errors import CommonCode, PerceptionCode


def _job_keys(url: str) -> list[bytes]:
    return [k for k in redis.Redis.from_url(url).keys("*:job:*")]


@pytest.mark.parametrize("case", ["empty", "truncated", "not_a_video", "oversize", "no_instruction", "one_frame"])
def test_bad_uploads_get_4xx_and_leave_no_job(coordinator, demo_mp4, case, redis_url):
    import numpy as np
    from supermimic import codec

    setting, payload, instruction = "video", demo_mp4, None
    if case == "empty":
        payload = b""
    elif case == "truncated":
        payload = demo_mp4[: len(demo_mp4) // 3]
    elif case == "not_a_video":
        payload = b"%PDF-1.4 definitely not a video" * 20
    elif case == "oversize":
        payload = demo_mp4 + b"\0" * (2 * 1024 * 1024)  # the test coordinator's upload limit is 1 MB
    elif case == "no_instruction":
        setting = "video_constraints"
    elif case == "one_frame":
        payload = codec.encode_mp4([np.zeros((48, 64, 3), np.uint8)], fps=8.0)
    resp = coordinator.submit(payload, setting=setting, instruction=instruction)
    assert 400 <= resp.status_code < 500, (case, resp.status_code, resp.text)
    body = resp.json()
    assert set(body) == {"code", "message", "details"} and body["message"]
    assert coordinator.http.get("/v1/jobs").json()["items"] == []
    assert _job_keys(redis_url) == []


def test_short_language_needs_no_video_and_video_setting_needs_one(make_coordinator):
    coordinator = make_coordinator(workers="0")
    assert coordinator.submit(None, setting="video").status_code == 422
    resp = coordinator.submit(None, setting="short_language", instruction="put the lemon in the bowl")
    assert resp.status_code == 202 and resp.json()["setting"] == "short_language"
    bad = coordinator.submit(None, setting="short_language", instruction="x", options=json.dumps({"seed": "x"}))
    assert bad.status_code == 422 and bad.json()["code"] == "invalid_options"


def test_worker_killed_mid_job_is_reclaimed_and_robot_moves_once_per_attempt(make_coordinator, demo_mp4, world,
                                                                             tmp_path):
    world.execute_delay_s = 1.0
    coordinator = make_coordinator(workers="0")
    first = worker_process(coordinator.env, tmp_path / "w1.log")
    job = coordinator.submit(demo_mp4).json()
    try:
        coordinator.wait_until(lambda: len(world.executions) == 1, timeout_s=60)
        first.kill()  # mid-execute: the robot double is still "moving"
        first.wait(timeout=10)
        assert coordinator.http.get(f"/v1/jobs/{job['id']}").json()["status"] == "running"
        second = worker_process(coordinator.env, tmp_path / "w2.log")
        try:
            done = coordinator.wait(job["id"], timeout_s=90)
        finally:
            second.kill()
            second.wait(timeout=10)
    finally:
        if first.poll() is None:
            first.kill()
    assert done["status"] == "succeeded", (done["error"], (tmp_path / "w2.log").read_text()[-2000:])
    assert done["result"]["subtasks_succeeded"] == 2
    assert sorted(world.executions) == [f"{job['id']}:0:1", f"{job['id']}:1:1"]  # once per attempt, never twice
    assert world.duplicates == [f"{job['id']}:0:1"]  # the reclaimed job re-sent the fenced id; the robot refused
    # checkpointed stages were not redone: one imagination per attempt
    assert world.calls["generate"] == 2 and world.calls["hands"] == 1


def test_redis_restarted_mid_job(coordinator, demo_mp4, world, redis_server):
    world.execute_delay_s = 0.5
    job = coordinator.submit(demo_mp4).json()
    coordinator.wait_until(lambda: len(world.executions) == 1, timeout_s=60)
    redis_server.restart()  # SIGKILL; AOF with fsync always brings every job back
    done = coordinator.wait(job["id"], timeout_s=90)
    assert done["status"] == "succeeded", done["error"]
    assert done["result"]["subtasks_succeeded"] == 2
    assert len(set(world.executions)) == len(world.executions) == 2
    events = coordinator.events(job["id"])
    seqs = [e["data"]["seq"] for e in events]
    assert seqs == list(range(1, len(seqs) + 1))


def test_service_down_then_back_within_budget(coordinator, demo_mp4, doubles):
    planner = doubles["planner"]
    planner.stop()
    try:
        job = coordinator.submit(demo_mp4).json()
        time.sleep(1.5)
        assert coordinator.http.get(f"/v1/jobs/{job['id']}").json()["status"] == "running"
    finally:
        planner.start()
    done = coordinator.wait(job["id"], timeout_s=60)
    assert done["status"] == "succeeded", done["error"]


def test_service_down_past_budget_fails_job_clearly(make_coordinator, demo_mp4, doubles):
    coordinator = make_coordinator(service_retry_budget_s="1.0")
    robot = doubles["robot"]
    robot.stop()
    try:
        job = coordinator.submit(demo_mp4).json()
        other = coordinator.submit(demo_mp4).json()
        done = coordinator.wait(job["id"], timeout_s=60)
    finally:
        robot.start()
    assert done["status"] == "failed"
    err = done["error"]
    assert err["code"] == "service_unavailable" and err["service"] == "robot" and err["retryable"] is True
    assert err["stage"] == "observe" and "robot" in err["message"]
    assert coordinator.wait(other["id"], timeout_s=60)["status"] in ("failed", "succeeded")


def test_short_language_job_skips_the_demo(coordinator, world):
    world.M = 1
    job = coordinator.submit(None, setting="short_language", instruction="tidy up").json()
    done = coordinator.wait(job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert "hands" not in world.calls and "abstract" not in world.calls


def test_service_4xx_is_not_retried_and_fails_the_stage(coordinator, demo_mp4, world):
    world.reject_grasps = CommonCode.INVALID_REQUEST
    job = coordinator.submit(demo_mp4).json()
    done = coordinator.wait(job["id"])
    assert done["status"] == "failed"
    err = done["error"]
    assert err == {"code": "invalid_request", "stage": "grasp", "service": "perception", "retryable": False,
                   "message": err["message"], "details": {}}
    assert "fewer than 50 valid depth points" in err["message"]
    assert world.calls["grasps"] == 1  # not retried


def test_attempt_level_refusal_fails_the_attempt_not_the_job(coordinator, demo_mp4, world):
    world.M = 1
    world.reject_grasps = PerceptionCode.INSUFFICIENT_POINTS
    job = coordinator.submit(demo_mp4).json()
    done = coordinator.wait(job["id"])
    # the job ran to its end but did not do its one step: it failed, and says which step and why
    assert done["status"] == "failed" and done["error"]["code"] == "subtasks_failed"
    assert done["result"] == {"subtasks_succeeded": 0, "M": 1, "task_succeeded": False, "not_done": [0],
                              "coverage": None}
    record = done["subtasks"][0]
    assert record["status"] == "failed" and "insufficient_points" in record["reason"]
    assert [d["step"] for d in done["error"]["details"]["steps"]] == [0]
    assert world.calls["grasps"] == record["attempts"] == 2  # each attempt asked once, none retried


def test_a_refused_path_keeps_its_intermediates(make_coordinator, demo_mp4, world):
    """A carry the geometry refuses still leaves its trajectory artifact (the paths, the refused command, the
    contact), and the attempt's record shows its paths: which part hit what is read from the job, not guessed."""
    world.M = 1
    coordinator = make_coordinator(trajectory_fn="doubles:refusing_trajectory")
    job = coordinator.submit(demo_mp4).json()
    done = coordinator.wait(job["id"])
    assert done["status"] == "failed" and done["error"]["code"] == "subtasks_failed"
    assert "path_infeasible" in done["subtasks"][0]["reason"]
    get = lambda name: coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/{name}")  # noqa: E731
    trajectory = get("s0a1-trajectory.json").json()
    assert trajectory["refusal"] == "the palm would reach an obstacle"
    assert len(trajectory["refined_path"]["points"]) >= 2
    attempt = get("s0a1-attempt.json").json()
    assert attempt["executed"] is False and attempt["paths"] is not None
    assert world.executions == []  # nothing refused reaches the robot


def test_fifty_jobs_at_once(make_coordinator, demo_mp4, world):
    world.M = 1
    coordinator = make_coordinator(workers="8")
    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        resps = list(pool.map(lambda _: coordinator.submit(demo_mp4), range(50)))
    assert all(r.status_code == 202 for r in resps)
    ids = [r.json()["id"] for r in resps]
    assert len(set(ids)) == 50
    for job_id in ids:
        assert coordinator.wait(job_id, timeout_s=180)["status"] == "succeeded"
    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        streams = list(pool.map(coordinator.events, ids))
    for events in streams:
        seqs = [e["data"]["seq"] for e in events]
        assert seqs == list(range(1, len(seqs) + 1)), "lost or duplicated events"
        assert len({e["id"] for e in events}) == len(events)
        assert [e["event"] for e in events].count("job_finished") == 1
    assert len(world.executions) == 50 == len(set(world.executions))


def test_job_delivered_too_often_goes_to_dead_letter(make_coordinator, demo_mp4, redis_url):
    idle = make_coordinator(workers="0")
    prefix = idle.env["COORDINATOR_KEY_PREFIX"]
    job = idle.submit(demo_mp4).json()
    r = redis.Redis.from_url(redis_url, decode_responses=True)
    r.xgroup_create(f"{prefix}:queue", "workers", id="0", mkstream=True)
    # A consumer that takes the job and dies without acking: delivery 1.
    assert r.xreadgroup("workers", "dead-consumer", {f"{prefix}:queue": ">"}, count=1)
    coordinator = make_coordinator(max_deliveries="1")
    done = coordinator.wait(job["id"], timeout_s=30)
    assert done["status"] == "failed" and done["error"]["code"] == "too_many_deliveries"
    assert r.lrange(f"{prefix}:dead", 0, -1) == [job["id"]]


def test_finished_jobs_expire_with_their_artifacts(make_coordinator, demo_mp4, world):
    world.M = 1
    # 5 s: long enough that the folder is still there when the job is seen finished, on a loaded machine too (0.5 s
    # raced the check below under load)
    coordinator = make_coordinator(retention_s="5")
    job = coordinator.submit(demo_mp4).json()
    assert coordinator.wait(job["id"])["status"] == "succeeded"
    folder = Path(coordinator.env["COORDINATOR_ARTIFACT_ROOT"]) / job["id"]
    assert folder.is_dir()
    coordinator.wait_until(lambda: coordinator.http.get(f"/v1/jobs/{job['id']}").status_code == 404, timeout_s=60)
    assert not folder.exists()


def test_unmatched_step_is_given_up_and_the_rest_planned(coordinator, demo_mp4, world):
    world.M = 3
    world.unmatched_step = 1
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "failed" and done["error"]["code"] == "subtasks_failed"
    assert done["result"] == {"subtasks_succeeded": 2, "M": 3, "task_succeeded": False, "not_done": [1],
                              "coverage": None}
    (missing,) = done["error"]["details"]["steps"]
    assert missing["step"] == 1 and missing["reason"].startswith("planning failure: unmatched_objects")
    assert len(world.executions) == 2  # step 1 never moved the robot
    # every step has its record, the one given up too, with why
    records = {r["subtask"]["step"]: r for r in done["subtasks"]}
    assert sorted(records) == [0, 1, 2]
    assert records[1]["status"] == "failed" and records[1]["attempts"] == 0
    assert records[1]["reason"].startswith("planning failure: unmatched_objects")
    assert [records[k]["status"] for k in (0, 2)] == ["succeeded", "succeeded"]


def test_a_plan_that_misses_a_demo_event_is_not_a_success(coordinator, demo_mp4, world):
    # every planned step is verified, but the demo showed a change no step accounts for: the parse lost a step
    world.M = 1
    world.unexplained = [[40.0, 30.0]]
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "failed" and done["error"]["code"] == "plan_incomplete"
    assert done["error"]["stage"] == "abstract"
    assert done["result"]["subtasks_succeeded"] == 1 and done["result"]["task_succeeded"] is False
    assert done["result"]["coverage"]["unexplained"] == [[40.0, 30.0]]


def test_plan_incomplete_says_which_evidence_found_the_missed_event():
    """The job's message names what the coverage check found: keyframes the hand carried between that no step uses,
    or changes no step accounts for (tuning-block tidy_up 1008 said "0 change(s) ... at px []" for the first)."""
    from sm_coordinator.pipeline import coverage_gap
    from supermimic.contracts import PlanCoverage

    carried = coverage_gap(PlanCoverage(complete=False, keyframes=10, unpaired_carries=[[233, 283]], implied_steps=5))
    assert "233-283" in carried and "5 steps implied, 4 parsed" in carried and "change" not in carried
    changed = coverage_gap(PlanCoverage(complete=False, unexplained=[[40.0, 30.0]]))
    assert "1 change(s)" in changed and "[[40.0, 30.0]]" in changed and "keyframes" not in changed


def test_the_verifier_is_given_the_robots_report_and_the_record_keeps_its_checks(coordinator, demo_mp4, world):
    world.M = 1
    world.verify_failures = 1
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "succeeded", done["error"]  # the retry was verified
    assert len(world.verify_executions) == 2
    assert all(e is not None and e["command_id"].endswith((":0:1", ":0:2")) for e in world.verify_executions)
    (record,) = done["subtasks"]
    assert [c["name"] for c in record["checks"]] == ["grip", "placement"] and record["checks"][1]["passed"]


def test_a_service_slower_than_its_deadline_is_deadline_exceeded_not_unavailable(make_coordinator, demo_mp4, world):
    world.M = 1
    world.verify_delay_s = 3.0  # the planner answers, but later than the per-call timeout
    coordinator = make_coordinator(service_timeout_s="0.5", service_retry_budget_s="1.5")
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"], timeout_s=60)
    err = done["error"]
    assert done["status"] == "failed" and err["code"] == "deadline_exceeded", err
    assert err["service"] == "planner" and err["stage"] == "verify" and err["retryable"] is False
    assert "did not answer in time" in err["message"]


def test_a_generation_videogen_forgot_is_submitted_again(coordinator, demo_mp4, world):
    """videogen restarted between the POST and the poll (it keeps generations in memory): the job submits the same
    request again and goes on, instead of failing with videogen's 404."""
    world.forget_generations = 1
    job = coordinator.submit(demo_mp4).json()
    done = coordinator.wait(job["id"], timeout_s=60)
    assert done["status"] == "succeeded", done["error"]
    assert world.calls["generate"] == 3  # two subtasks, one of them imagined twice


def test_a_generation_lost_every_time_fails_the_job_with_the_code(make_coordinator, demo_mp4, world):
    world.forget_generations = 10
    coordinator = make_coordinator(generation_resubmits="1")
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"], timeout_s=60)
    assert done["status"] == "failed" and done["error"]["code"] == "not_found"
    assert done["error"]["service"] == "videogen" and world.calls["generate"] == 2  # the first try and one resubmit
