"""One robot, one job at a time: jobs wait in line for the robot's lease, every robot call carries the lease's
fencing token, a dead worker's lease lapses to the next job, and a superseded token cannot move the arm."""

from __future__ import annotations

import concurrent.futures
import json
import time

import httpx
import pytest
from conftest import worker_process
from doubles import DoubleServer, World, robot_app


def _blocks(log: list[tuple[str, int | None, str]]) -> list[tuple[int, str]]:
    """The robot's calls as runs of one lease token: [(token, holder job), ...] in order."""
    runs: list[tuple[int, str]] = []
    holder: dict[int, str] = {}
    for call, token, detail in log:
        assert token is not None, f"{call} without a lease token"
        if call == "lease":
            holder[token] = detail.partition("/")[0]
        if call == "execute":
            assert detail.startswith(holder[token]), f"token {token} of {holder[token]} moved for {detail}"
        if not runs or runs[-1][0] != token:
            runs.append((token, holder[token]))
    return runs


@pytest.mark.parametrize("n", [2, 5])
def test_concurrent_jobs_on_one_robot_run_one_at_a_time(make_coordinator, demo_mp4, world, n):
    world.execute_delay_s = 0.3
    coordinator = make_coordinator(workers=str(n))
    with concurrent.futures.ThreadPoolExecutor(n) as pool:
        ids = [r.json()["id"] for r in pool.map(lambda _: coordinator.submit(demo_mp4), range(n))]
    seen_waiting: dict[str, set[int]] = {i: set() for i in ids}
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        jobs = {i: coordinator.http.get(f"/v1/jobs/{i}").json() for i in ids}
        for i, j in jobs.items():
            if j["status"] == "waiting_for_robot":
                seen_waiting[i].add(j["queue_position"])
        if all(j["status"] in ("succeeded", "failed", "cancelled") for j in jobs.values()):
            break
        time.sleep(0.05)
    assert all(j["status"] == "succeeded" for j in jobs.values()), {i: j["error"] for i, j in jobs.items()}
    assert all(j["robot"] == "robot" and j["queue_position"] is None for j in jobs.values())

    runs = _blocks(world.robot_log)
    tokens = [t for t, _ in runs]
    assert tokens == sorted(tokens) and len(set(tokens)) == len(tokens) == n  # one unbroken run per job, in order
    assert sorted(job for _, job in runs) == sorted(ids)
    assert world.stale_refused == []
    # the line: all but the first job waited, and the places they were shown count down to 1
    waited = [places for places in seen_waiting.values() if places]
    assert len(waited) >= n - 1 and all(1 in places and max(places) <= n - 1 for places in waited)
    # each job's executions happened under its own token only: its 2 subtasks, once each
    for job_id in ids:
        assert sorted(c for c in world.executions if c.startswith(job_id)) == [f"{job_id}:0:1", f"{job_id}:1:1"]
    events = coordinator.events(runs[-1][1])
    assert any(e["event"] == "job" and e["data"].get("status") == "waiting_for_robot" for e in events)


def test_worker_killed_holding_the_robot_frees_it_after_the_lease(make_coordinator, demo_mp4, world, tmp_path):
    # Each motion lasts long enough that the first job still holds the robot while a second worker process starts
    # and the second job is submitted: at 1.5 s, on a loaded 2-core machine the first job had finished by then, and
    # the second never waited.
    world.execute_delay_s = 4.0
    coordinator = make_coordinator(workers="0", robot_lease_s="2.0")
    holder = worker_process(coordinator.env, tmp_path / "w1.log")
    waiter = None
    try:
        first = coordinator.submit(demo_mp4).json()["id"]
        coordinator.wait_until(lambda: len(world.executions) == 1, timeout_s=60)
        waiter = worker_process(coordinator.env, tmp_path / "w2.log")
        second = coordinator.submit(demo_mp4).json()["id"]
        coordinator.wait(second, statuses=("waiting_for_robot",), timeout_s=30)
        holder.kill()  # mid-motion, holding the robot's lease
        holder.wait(timeout=10)
        killed_at = time.monotonic()
        done_second = coordinator.wait(second, timeout_s=60)
        done_first = coordinator.wait(first, timeout_s=90)  # reclaimed by the surviving worker, after the second
    finally:
        for p in (holder, waiter):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert done_second["status"] == "succeeded", (done_second["error"], (tmp_path / "w2.log").read_text()[-2000:])
    assert done_first["status"] == "succeeded", (done_first["error"], (tmp_path / "w2.log").read_text()[-2000:])
    assert done_second["started_at"] >= time.time() - (time.monotonic() - killed_at) - 0.5  # only after the kill
    runs = _blocks(world.robot_log)
    assert [job for _, job in runs] == [first, second, first]  # the dead worker's job resumed with a new token
    assert [t for t, _ in runs] == sorted(t for t, _ in runs)
    assert sorted(world.executions) == sorted([f"{first}:0:1", f"{first}:1:1", f"{second}:0:1", f"{second}:1:1"])


def test_a_job_whose_lease_was_superseded_cannot_move_the_arm(make_coordinator, demo_mp4, world, doubles):
    world.execute_delay_s = 1.0
    coordinator = make_coordinator()
    job = coordinator.submit(demo_mp4).json()["id"]
    coordinator.wait_until(lambda: len(world.executions) == 1, timeout_s=60)
    # another holder registers a newer lease with the robot (as a second coordinator with its own Redis would)
    newer = world.lease_mark + 10
    r = httpx.post(f"{doubles['robot'].url}/v1/lease", json={"token": newer, "holder": "intruder/x"})
    assert r.status_code == 200
    done = coordinator.wait(job, timeout_s=60)
    assert done["status"] == "failed"
    assert done["error"]["code"] == "stale_lease" and done["error"]["service"] == "robot"
    assert world.stale_refused and all(t < newer for t in world.stale_refused)
    assert world.executions == [f"{job}:0:1"]  # the second subtask never moved


def test_a_job_names_its_robot_or_takes_any_free_one(make_coordinator, demo_mp4, world, doubles):
    other_world = World()
    other = DoubleServer(robot_app(other_world)).start()
    try:
        world.execute_delay_s = other_world.execute_delay_s = 0.5
        coordinator = make_coordinator(robots=f"left={doubles['robot'].url},right={other.url}")
        unknown = coordinator.submit(demo_mp4, options=json.dumps({"robot": "middle"}))
        assert unknown.status_code == 422 and unknown.json()["code"] == "unknown_robot"
        assert unknown.json()["details"]["robots"] == ["left", "right"]
        named = coordinator.submit(demo_mp4, options=json.dumps({"robot": "left"})).json()["id"]
        coordinator.wait(named, statuses=("running",), timeout_s=30)
        anyone = coordinator.submit(demo_mp4).json()["id"]
        done = {i: coordinator.wait(i, timeout_s=60) for i in (named, anyone)}
    finally:
        other.stop()
    assert all(d["status"] == "succeeded" for d in done.values()), {i: d["error"] for i, d in done.items()}
    assert done[named]["robot"] == "left" and done[anyone]["robot"] == "right"  # left was busy: any free one
    assert {c.partition(":")[0] for c in world.executions} == {named}
    assert {c.partition(":")[0] for c in other_world.executions} == {anyone}


def test_a_waiting_job_can_be_cancelled(make_coordinator, demo_mp4, world):
    world.execute_delay_s = 1.0
    coordinator = make_coordinator()
    first = coordinator.submit(demo_mp4).json()["id"]
    second = coordinator.submit(demo_mp4).json()["id"]
    coordinator.wait(second, statuses=("waiting_for_robot",), timeout_s=30)
    assert coordinator.http.post(f"/v1/jobs/{second}:cancel").status_code == 202
    assert coordinator.wait(second, timeout_s=30)["status"] == "cancelled"
    assert coordinator.wait(first, timeout_s=60)["status"] == "succeeded"
    assert not any(c.startswith(second) for c in world.executions)
