"""The Rerun recording of every job (``recording.rrd``): read back with the pinned rerun-sdk, its entities, timelines
and their data; the partial recording of a running job; a recorder that fails never fails the job; a reclaimed job's
stored recording carried into the new stream."""

from __future__ import annotations

import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
from supermimic.contracts import HandFrame, Keyframes, WristTrack

rr = pytest.importorskip("rerun")
from conftest import worker_process  # noqa: E402  (at import, as test_failures does: later, another conftest holds the name)
from rerun.chunk import RrdReader  # noqa: E402

ATTEMPT_ENTITIES = [
    "summary", "world/cloud", "world/camera", "world/camera/rgb", "world/imagination", "world/imagination/rgb",
    "world/imagination/box", "world/imagination/centroid", "world/paths/raw", "world/paths/refined",
    "world/grasps/candidates", "world/grasps/chosen", "world/robot/commanded_waypoints", "world/robot/reported_ee",
]
DEMO_ENTITIES = ["demo/video", "demo/video/wrist", "demo/video/wrist_track", "demo/wrist_speed", "demo/epsilon",
                 "demo/keyframes"]


def read_rrd(payload: bytes, tmp_path: Path, name: str = "recording.rrd"):
    """The file's recording as (entity path -> its chunks' rows as one list of dicts), and the chunk store."""
    path = tmp_path / name
    path.write_bytes(payload)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a partial file has no footer: Rerun says so, and reads it to its end
        reader = RrdReader(path)
    (entry,) = reader.recordings()
    store = reader.stream(store=entry).collect()
    rows: dict[str, list[dict]] = {}
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        keep = [n for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")]  # wall-clock ns
        rows.setdefault(chunk.entity_path, []).extend(pa.Table.from_batches([batch]).select(keep).to_pylist())
    return entry, store.schema(), rows


def column(rows: list[dict], name: str) -> list:
    return [r[name] for r in rows if r.get(name) is not None]


def text(rows: list[dict]) -> str:
    """The last text of a document entity."""
    return column(rows, "TextDocument:text")[-1][0]


def timed(rows: list[dict], timeline: str, name: str) -> dict[int, object]:
    return {r[timeline]: r[name] for r in rows if r.get(timeline) is not None and r.get(name) is not None}


def test_a_job_is_recorded_for_rerun_on_one_timeline_per_attempt(coordinator, demo_mp4, tmp_path):
    job = coordinator.wait(coordinator.submit(demo_mp4, setting="video").json()["id"])
    assert job["status"] == "succeeded", job["error"]
    get = lambda name: coordinator.http.get(job["artifacts"][name])  # noqa: E731
    manifest = get("recording.json").json()
    assert manifest["status"] == "complete" and manifest["final"] and manifest["errors"] == []
    assert manifest["logged"] == ["demo", "baseline", "s0a1", "s1a1", "outcome"]
    assert get("recording.rrd").headers["content-type"] == "application/octet-stream"

    entry, schema, rows = read_rrd(get("recording.rrd").content, tmp_path)
    assert (entry.application_id, entry.recording_id) == ("super-mimic", job["id"])
    finished = RrdReader(tmp_path / "recording.rrd")
    assert len(finished.store()) > 0  # a finished file has its footer (an index of its chunks)
    assert finished.blueprints()  # the default layout went along
    paths = set(schema.entity_paths())
    expected = {f"/{p}" for p in DEMO_ENTITIES + ["plan/baseline", "job/outcome", "recording"]}
    expected |= {f"/attempts/{k}/{p}" for k in ("s0a1", "s1a1") for p in ATTEMPT_ENTITIES}
    assert expected <= paths, sorted(expected - paths)
    assert {c.name for c in schema.index_columns()} >= {"demo_frame", "s0a1", "s1a1"}

    # the demo: every frame (8 of them) on demo_frame, the wrist in each, the two keyframes the double picks
    frames = timed(rows["/demo/video"], "demo_frame", "EncodedImage:blob")  # each row holds a batch of one
    assert sorted(frames) == list(range(8))
    assert cv2.imdecode(np.array(frames[5][0], np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)  # JPEG, full size
    wrist = timed(rows["/demo/video/wrist"], "demo_frame", "Points2D:positions")
    assert wrist[3] == [[3.0, 10.0]]  # the double's wrist is at (i, 10) in frame i
    assert [r["demo_frame"] for r in rows["/demo/keyframes"]] == [0, 7]
    assert len(column(rows["/demo/wrist_speed"], "Scalars:scalars")) == 8
    assert "thing 0" in text(rows["/plan/baseline"])

    for k in ("s0a1", "s1a1"):
        a = {p: rows[f"/attempts/{k}/{p}"] for p in ATTEMPT_ENTITIES}
        on = lambda entity, comp: timed(a[entity], k, comp)  # noqa: E731, B023
        # each attempt is on its own timeline only
        assert all(r.get("s1a1" if k == "s0a1" else "s0a1") is None for p in ATTEMPT_ENTITIES for r in a[p])
        cloud = on("world/cloud", "Points3D:positions")
        assert sorted(cloud) == [0, 12] and all(len(c) > 100 for c in cloud.values())  # before at 0, after at T = 12
        before = np.array(cloud[0])
        assert np.allclose(before[:, 2], 0.0, atol=1e-5)  # the double's table: depth 1 m under a camera at z = 1 m
        colors = on("world/cloud", "Points3D:colors")[0]
        assert len(colors) == len(before)
        assert len(on("world/imagination/rgb", "EncodedImage:blob")) == 12  # the double imagines 12 frames
        assert sorted(on("world/imagination/centroid", "Points2D:positions")) == list(range(12))
        raw, refined = on("world/paths/raw", "LineStrips3D:strips"), on("world/paths/refined", "LineStrips3D:strips")
        assert len(raw[0]) == 1 and len(raw[0][0]) >= 2 and len(refined[0]) == 1 and len(refined[0][0]) >= 2
        trajectory = get(f"{k}-trajectory.json").json()
        assert np.allclose(refined[0][0], trajectory["refined_path"]["points"], atol=1e-5)
        assert len(on("world/grasps/candidates", "Arrows3D:vectors")[0]) == 1
        assert len(on("world/grasps/chosen", "Points3D:positions")[0]) == 1
        command = get(f"{k}-command.json").json()
        commanded = on("world/robot/commanded_waypoints", "LineStrips3D:strips")[0][0]
        assert np.allclose(commanded, [command["grasp"]["position"], *command["waypoints"]], atol=1e-5)
        reported = on("world/robot/reported_ee", "Points3D:positions")
        assert np.allclose(reported[0], [[0.3, 0.0, 0.4]])  # the double's end effector before the motion
        assert np.allclose(reported[12], [[0.3, 0.0, 0.4]])  # and after (its observation's robot state)
        summary = on("summary", "TextDocument:text")[0][0]
        assert "succeeded" in summary and "commanded" in summary
    assert "succeeded" in text(rows["/job/outcome"])


def test_a_running_jobs_partial_recording_is_stored_after_each_attempt(coordinator, demo_mp4, world, tmp_path):
    world.execute_delay_s = 1.5  # the second attempt's motion leaves time to read the first attempt's recording
    job_id = coordinator.submit(demo_mp4, setting="video").json()["id"]

    def manifest() -> dict:
        r = coordinator.http.get(f"/v1/jobs/{job_id}/artifacts/recording.json")
        return r.json() if r.status_code == 200 else {}

    coordinator.wait_until(lambda: "s0a1" in manifest().get("logged", []), timeout_s=30)
    partial, running = coordinator.http.get(f"/v1/jobs/{job_id}/artifacts/recording.rrd"), manifest()
    assert coordinator.http.get(f"/v1/jobs/{job_id}").json()["status"] == "running"
    assert running["status"] == "recording" and not running["final"]
    _, schema, rows = read_rrd(partial.content, tmp_path, "partial.rrd")  # no footer yet: read to its last message
    paths = set(schema.entity_paths())
    assert "/attempts/s0a1/world/paths/refined" in paths and "/demo/video" in paths
    if "s1a1" not in running["logged"]:
        assert not any(p.startswith("/attempts/s1a1") for p in paths)
    job = coordinator.wait(job_id)
    assert job["status"] == "succeeded" and manifest()["status"] == "complete"


def test_a_recorder_that_fails_never_fails_the_job(coordinator, demo_mp4, tmp_path, monkeypatch):
    from sm_coordinator import recording

    def broken(rec, ev, params):
        raise RuntimeError("the recorder broke")

    monkeypatch.setattr(recording, "log_attempt", broken)
    job = coordinator.wait(coordinator.submit(demo_mp4, setting="video").json()["id"])
    assert job["status"] == "succeeded", job["error"]
    manifest = coordinator.http.get(job["artifacts"]["recording.json"]).json()
    assert manifest["status"] == "incomplete" and manifest["final"]
    assert manifest["logged"] == ["demo", "baseline", "outcome"]
    assert manifest["errors"] == ["s0a1: RuntimeError: the recorder broke", "s1a1: RuntimeError: the recorder broke"]
    _, schema, rows = read_rrd(coordinator.http.get(job["artifacts"]["recording.rrd"]).content, tmp_path)
    assert "/demo/video" in schema.entity_paths()
    assert "incomplete" in text(rows["/recording"])


def test_recording_can_be_switched_off(make_coordinator, demo_mp4):
    coordinator = make_coordinator(recording="false")
    job = coordinator.wait(coordinator.submit(demo_mp4, setting="video").json()["id"])
    assert job["status"] == "succeeded" and not {"recording.rrd", "recording.json"} & set(job["artifacts"])


def test_a_reclaimed_job_carries_its_stored_recording_into_the_new_stream(tmp_path):
    """What ``Recorder.open`` does for a reclaimed job: the stored (footerless) recording is streamed into the new
    one, whose parts follow it in the same recording."""
    from sm_coordinator import recording

    frames = np.zeros((4, 24, 32, 3), np.uint8)
    hands = WristTrack(fps=4.0, width=32, height=24, frames=[
        HandFrame(index=i, detected=i != 2, wrist_px=[4.0 * i, 6.0] if i != 2 else None) for i in range(4)])
    for spool in ("a", "b"):
        (tmp_path / spool).mkdir()
    first = recording.JobRecording("job1", tmp_path / "a")
    recording.log_demo(first.stream, frames, 4.0, hands, Keyframes(indices=[1], speed=[0, 1, -1, 2], epsilon_px=1.5),
                       recording.RecordingParams())
    stored = first.snapshot()  # what the job had stored after its last attempt when its worker died
    second = recording.JobRecording("job1", tmp_path / "b", previous=stored)
    recording.log_outcome(second.stream, "succeeded", None)
    entry, schema, rows = read_rrd(second.finish(), tmp_path)
    assert entry.recording_id == "job1"
    assert {"/demo/video", "/demo/video/wrist", "/demo/keyframes", "/job/outcome"} <= set(schema.entity_paths())
    assert sorted(timed(rows["/demo/video"], "demo_frame", "EncodedImage:blob")) == [0, 1, 2, 3]
    wrist = rows["/demo/video/wrist"]
    assert sorted(timed(wrist, "demo_frame", "Points2D:positions")) == [0, 1, 3]  # frame 2: no hand, cleared
    assert json.dumps(column(rows["/demo/wrist_speed"], "Scalars:scalars")) == "[[0.0], [1.0], [2.0]]"


def test_a_reclaimed_jobs_recording_holds_what_both_workers_recorded(make_coordinator, demo_mp4, world, tmp_path):
    """A worker killed mid-attempt: the worker that reclaims the job carries the stored recording (the demo) into its
    own stream, skips what it holds, and records the attempts."""

    world.execute_delay_s = 1.0
    coordinator = make_coordinator(workers="0")
    first = worker_process(coordinator.env, tmp_path / "w1.log")
    job_id = coordinator.submit(demo_mp4).json()["id"]
    try:
        coordinator.wait_until(lambda: len(world.executions) == 1, timeout_s=60)
        first.kill()  # mid-execute of the first attempt
        first.wait(timeout=10)
        stored = coordinator.http.get(f"/v1/jobs/{job_id}/artifacts/recording.json").json()
        assert stored["logged"] == ["demo", "baseline"] and not stored["final"]
        second = worker_process(coordinator.env, tmp_path / "w2.log")
        try:
            job = coordinator.wait(job_id, timeout_s=90)
        finally:
            second.kill()
            second.wait(timeout=10)
    finally:
        if first.poll() is None:
            first.kill()
    assert job["status"] == "succeeded", job["error"]
    manifest = coordinator.http.get(job["artifacts"]["recording.json"]).json()
    assert manifest["status"] == "complete" and manifest["logged"] == ["demo", "baseline", "s0a1", "s1a1", "outcome"]
    _, schema, rows = read_rrd(coordinator.http.get(job["artifacts"]["recording.rrd"]).content, tmp_path)
    assert {"/demo/video", "/attempts/s0a1/world/paths/refined", "/attempts/s1a1/world/paths/refined"} <= set(
        schema.entity_paths())
    # the demo was logged once, by the first worker: the second carried it over and did not log it again
    assert sorted(timed(rows["/demo/video"], "demo_frame", "EncodedImage:blob")) == list(range(8))
    assert len(rows["/demo/video"]) == 8
    # the killed worker's spool was removed by the one that reclaimed the job, and that one's at the job's end
    assert not list(Path(tempfile.gettempdir()).glob(f"sm-recording-{job_id}-*"))


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_a_finished_recording_leaves_no_thread_behind(tmp_path):
    """Rerun keeps a stream's native threads until orphaned recordings are cleaned up, and ``send_blueprint`` of
    rerun-sdk leaves a blueprint stream behind on every call; a worker records one job after another: each finished
    recording and each layout sent must give its threads back."""
    from sm_coordinator import recording

    def threads() -> int:
        return len(os.listdir("/proc/self/task"))

    (tmp_path / "warm").mkdir()
    recording.JobRecording("warm", tmp_path / "warm").finish()  # the SDK starts its own threads with its first stream
    before = threads()
    for i in range(4):
        spool = tmp_path / f"job{i}"
        spool.mkdir()
        rec = recording.JobRecording(f"job{i}", spool)
        for k in range(3):  # a layout after each attempt, as Recorder.attempt sends
            recording.send_blueprint(rec.stream, recording.blueprint([f"s{a}a1" for a in range(k + 1)]))
        recording.log_outcome(rec.stream, "succeeded", None)
        assert rec.finish()
    settled = time.monotonic() + 5  # a native thread being joined may still be listed for a moment
    while threads() > before and time.monotonic() < settled:
        time.sleep(0.05)
    assert threads() <= before


def test_two_jobs_of_one_worker_never_enter_rerun_s_registry_at_once(tmp_path, monkeypatch):
    """Two jobs of one worker process, each on its own event-loop thread, once hung for good: one in rerun's
    ``new_blueprint``, the other in ``flush_and_cleanup_orphaned_recordings``. Every call that enters rerun's
    process-wide registry of recordings (a new stream, a blueprint, the clean-up) holds ``RERUN_REGISTRY``: two
    threads recording jobs side by side are never inside two of those calls at once."""
    import threading

    import rerun_bindings
    from sm_coordinator import recording

    inside, most, lock = [0], [0], threading.Lock()

    def counted(fn):
        def call(*args, **kwargs):
            with lock:
                inside[0] += 1
                most[0] = max(most[0], inside[0])
            try:
                time.sleep(0.002)  # long enough for the other thread to arrive
                return fn(*args, **kwargs)
            finally:
                with lock:
                    inside[0] -= 1
        return call

    for name in ("new_blueprint", "flush_and_cleanup_orphaned_recordings"):
        monkeypatch.setattr(rerun_bindings, name, counted(getattr(rerun_bindings, name)))
    errors: list[BaseException] = []

    def jobs(k: int) -> None:
        try:
            for i in range(6):
                spool = tmp_path / f"w{k}-job{i}"
                spool.mkdir()
                rec = recording.JobRecording(f"w{k}-job{i}", spool)
                for a in range(3):
                    recording.send_blueprint(rec.stream, recording.blueprint([f"s{j}a1" for j in range(a + 1)]))
                assert rec.finish()
        except BaseException as exc:  # noqa: BLE001 (re-raised below, in the test's thread)
            errors.append(exc)

    workers = [threading.Thread(target=jobs, args=(k,), daemon=True) for k in (0, 1)]
    for t in workers:
        t.start()
    for t in workers:
        t.join(timeout=120)
    assert not errors, errors
    assert not any(t.is_alive() for t in workers), "a recording thread hung"
    assert most[0] == 1, most[0]
