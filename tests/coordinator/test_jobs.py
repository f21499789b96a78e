"""A job end to end against the doubles: POST, poll, SSE, result, artifacts; auth; idempotency; cancel; listing."""

from __future__ import annotations

import json

from conftest import ROTATED_KEY


def test_job_end_to_end(coordinator, demo_mp4, world):
    resp = coordinator.submit(demo_mp4, setting="video")
    assert resp.status_code == 202, resp.text
    job = resp.json()
    assert resp.headers["Location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued"
    assert "Retry-After" in resp.headers

    done = coordinator.wait(job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert done["result"] == {"subtasks_succeeded": 2, "M": 2, "task_succeeded": True, "not_done": [],
                              "coverage": None}
    assert [s["status"] for s in done["subtasks"]] == ["succeeded", "succeeded"]
    assert all(s["attempts"] == 1 and "execute" in s["timings"] for s in done["subtasks"])
    assert done["progress"]["percent"] == 100.0
    assert done["started_at"] <= done["completed_at"]
    final = coordinator.http.get(f"/v1/jobs/{job['id']}")
    assert "Retry-After" not in final.headers

    # One execution per subtask, fenced by (job, step, attempt).
    assert sorted(world.executions) == [f"{job['id']}:0:1", f"{job['id']}:1:1"]
    for name in ("demo.mp4", "keyframes.png", "s0a1-imagined-frames.zip", "s0a1-track.json", "s0a1-command.json",
                 "it0-obs.png", "s0a1-after.png"):
        assert name in done["artifacts"], name
        got = coordinator.http.get(done["artifacts"][name])
        assert got.status_code == 200 and got.content, name
    assert coordinator.http.get(done["artifacts"]["demo.mp4"]).content == demo_mp4

    events = coordinator.events(job["id"])
    seqs = [e["data"]["seq"] for e in events]
    assert seqs == list(range(1, len(seqs) + 1))
    kinds = [e["event"] for e in events]
    assert kinds[-1] == "job_finished" and events[-1]["data"]["status"] == "succeeded"
    started = [e["data"]["stage"] for e in events if e["event"] == "stage_started"]
    for stage in ("hands", "keyframes", "abstract", "observe", "plan", "imagine", "track", "depth", "grasp",
                  "trajectory", "execute", "verify"):
        assert stage in started, stage
    # Last-Event-ID resumes after the named event.
    resumed = coordinator.events(job["id"], last_event_id=events[4]["id"])
    assert [e["data"]["seq"] for e in resumed] == seqs[5:]


def test_auth_required_and_rotated_key(coordinator, demo_mp4):
    anon = coordinator.http.get("/v1/jobs", headers={"Authorization": ""})
    assert anon.status_code == 401 and anon.json()["code"] == "unauthorized"
    wrong = coordinator.http.post("/v1/jobs", headers={"Authorization": "Bearer nope"}, data={"setting": "video"},
                                  files={"video": ("d.mp4", demo_mp4, "video/mp4")})
    assert wrong.status_code == 401
    assert coordinator.http.get("/v1/jobs").json()["items"] == []  # nothing was created
    ok = coordinator.http.get("/v1/jobs", headers={"Authorization": f"Bearer {ROTATED_KEY}"})
    assert ok.status_code == 200
    for open_path in ("/healthz", "/readyz", "/metrics"):
        assert coordinator.http.get(open_path, headers={"Authorization": ""}).status_code == 200


def test_idempotency_key(coordinator, demo_mp4):
    headers = {"Idempotency-Key": "abc-123"}
    first = coordinator.submit(demo_mp4, headers=headers)
    again = coordinator.submit(demo_mp4, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    other = coordinator.submit(demo_mp4, headers=headers, instruction="do it differently")
    assert other.status_code == 409 and other.json()["code"] == "idempotency_conflict"
    assert len(coordinator.http.get("/v1/jobs").json()["items"]) == 1
    coordinator.wait(first.json()["id"])


def test_cancel_in_flight(coordinator, demo_mp4, world):
    world.generation_never_ends = True
    job = coordinator.submit(demo_mp4).json()
    coordinator.wait_until(lambda: coordinator.http.get(f"/v1/jobs/{job['id']}").json()["stage"] == "imagine")
    resp = coordinator.http.post(f"/v1/jobs/{job['id']}:cancel")
    assert resp.status_code == 202 and resp.json()["status"] in ("cancelling", "cancelled")
    done = coordinator.wait(job["id"])
    assert done["status"] == "cancelled"
    assert world.cancelled_generations, "videogen was not asked to cancel the in-flight generation"
    assert world.executions == []
    again = coordinator.http.post(f"/v1/jobs/{job['id']}:cancel")
    assert again.status_code == 409


def test_list_newest_first_with_status_filter(make_coordinator, demo_mp4):
    coordinator = make_coordinator(workers="0")  # nothing runs: every job stays queued
    ids = [coordinator.submit(demo_mp4).json()["id"] for _ in range(5)]
    coordinator.http.post(f"/v1/jobs/{ids[1]}:cancel")
    page = coordinator.http.get("/v1/jobs", params={"limit": 2}).json()
    assert [j["id"] for j in page["items"]] == ids[::-1][:2]
    rest = coordinator.http.get("/v1/jobs", params={"limit": 10, "cursor": page["next_cursor"]}).json()
    assert [j["id"] for j in rest["items"]] == ids[::-1][2:] and rest["next_cursor"] is None
    cancelled = coordinator.http.get("/v1/jobs", params={"status": "cancelled"}).json()["items"]
    assert [j["id"] for j in cancelled] == [ids[1]]
    bad = coordinator.http.get("/v1/jobs", params={"status": "exploded"})
    assert bad.status_code == 422 and set(bad.json()) == {"code", "message", "details"}


def test_unknown_job_and_bad_artifact_names(coordinator, demo_mp4):
    missing = coordinator.http.get("/v1/jobs/doesnotexist")
    assert missing.status_code == 404 and missing.json()["code"] == "job_not_found"
    job = coordinator.submit(demo_mp4).json()
    for name in ("..%2F..%2Fetc%2Fpasswd", "..%2Fsecret", "a%2F..%2F..%2Fx", "..hidden"):
        resp = coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/{name}")
        assert resp.status_code == 400, (name, resp.status_code)
        assert resp.json()["code"] == "invalid_artifact_name"
    assert coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/nothing.png").status_code == 404


def test_failed_verify_replans_from_new_observation(coordinator, demo_mp4, world):
    world.verify_failures = 1
    job = coordinator.submit(demo_mp4, options=json.dumps({"max_attempts_per_subtask": 2})).json()
    done = coordinator.wait(job["id"])
    assert done["status"] == "succeeded"
    assert done["result"]["subtasks_succeeded"] == 2 and done["replans"] == 1
    assert done["subtasks"][0]["attempts"] == 2
    assert sorted(world.executions) == sorted([f"{job['id']}:0:1", f"{job['id']}:0:2", f"{job['id']}:1:1"])


def test_attempts_run_out_counts_partial_success(coordinator, demo_mp4, world):
    world.verify_failures = 1
    job = coordinator.submit(demo_mp4, options=json.dumps({"max_attempts_per_subtask": 1})).json()
    done = coordinator.wait(job["id"])
    # the job ran to its end, but a step was not done: it failed, with the result and the step that failed
    assert done["status"] == "failed" and done["error"]["code"] == "subtasks_failed"
    assert done["result"] == {"subtasks_succeeded": 1, "M": 2, "task_succeeded": False, "not_done": [0],
                              "coverage": None}
    (step,) = done["error"]["details"]["steps"]
    assert step["step"] == 0 and step["status"] == "failed" and step["attempts"] == 1
    assert [s["status"] for s in done["subtasks"]] == ["failed", "succeeded"]


def test_a_step_a_later_motion_undid_is_planned_again(coordinator, demo_mp4, world):
    # step 1's motion carries off what step 0 left: the planner's still-done check finds it gone
    world.undo_checks = 1
    job = coordinator.submit(demo_mp4, options=json.dumps({"max_attempts_per_subtask": 2})).json()
    done = coordinator.wait(job["id"])
    assert world.watched == [[0], [1]]  # after step 1's motion, step 0; after step 0's second, step 1
    assert world.executions == [f"{job['id']}:0:1", f"{job['id']}:1:1", f"{job['id']}:0:2"]
    assert done["status"] == "succeeded", done["error"]
    assert [(s["status"], s["attempts"]) for s in done["subtasks"]] == [("succeeded", 2), ("succeeded", 1)]
    undone = [e["data"] for e in coordinator.events(job["id"]) if e["event"] == "subtask"
              and e["data"]["step"] == 0 and e["data"]["status"] == "pending" and e["data"]["attempts"] == 1
              and "undone" in (e["data"]["reason"] or "")]
    assert len(undone) == 1 and undone[0]["checks"][0]["name"] == "kept"
    assert undone[0]["closes_attempt"] is False
    assert "step 1, attempt 1" in undone[0]["reason"]


def test_a_step_undone_with_its_attempts_spent_fails_the_job(coordinator, demo_mp4, world):
    world.undo_checks = 1
    job = coordinator.submit(demo_mp4, options=json.dumps({"max_attempts_per_subtask": 1})).json()
    done = coordinator.wait(job["id"])
    assert world.executions == [f"{job['id']}:0:1", f"{job['id']}:1:1"]
    assert done["status"] == "failed" and done["error"]["code"] == "subtasks_failed"
    assert done["result"]["not_done"] == [0] and done["result"]["subtasks_succeeded"] == 1
    (step,) = done["error"]["details"]["steps"]
    assert step["step"] == 0 and step["status"] == "failed" and step["failed_check"] == "kept"
    assert "undone by the motion of step 1" in step["reason"]


def test_a_step_moved_within_its_destination_stays_verified(coordinator, demo_mp4, world):
    # the depth where step 0's thing lay fell away, but verified again on the scene now it is still in the bowl
    world.undo_checks, world.moved_within = 1, True
    job = coordinator.submit(demo_mp4, options=json.dumps({"max_attempts_per_subtask": 2})).json()
    done = coordinator.wait(job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert world.executions == [f"{job['id']}:0:1", f"{job['id']}:1:1"]
    assert [(s["status"], s["attempts"]) for s in done["subtasks"]] == [("succeeded", 1), ("succeeded", 1)]
    assert world.calls["verify"] == 3  # two steps, and step 0 once more
