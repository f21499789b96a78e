from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from supermimic.codec import blob_depth, blob_image

pytestmark = pytest.mark.slow


def _cmd(client, command_id: str, waypoints=None, obj="red_cube", dest="white_plate"):
    from sm_robot.sim.scripted import scripted_command

    world = client.app.state.service.backend.robot.inner.world
    cmd = scripted_command(world, obj, dest, command_id=command_id).model_dump()
    if waypoints is not None:
        cmd["waypoints"] = waypoints
    return cmd


def test_health_ready_openapi(client):
    assert client.get("/healthz").json()["status"] == "alive"
    assert client.get("/readyz").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for p in ["/v1/observation", "/v1/execute", "/v1/stop", "/v1/state", "/v1/limits", "/v1/reset",
              "/v1/sim/evaluation", "/v1/demos"]:
        assert p in paths


def test_observation_decodes_with_calibration(client):
    obs = client.get("/v1/observation").json()
    rgb, depth = blob_image_from(obs["rgb"]), blob_depth_from(obs["depth"])
    assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640) and depth.dtype == np.float32
    assert obs["K"]["width"] == 640 and np.asarray(obs["T_base_cam"]["matrix"]).shape == (4, 4)


def blob_image_from(d):
    from supermimic.contracts import Blob

    return blob_image(Blob.model_validate(d))


def blob_depth_from(d):
    from supermimic.contracts import Blob

    return blob_depth(Blob.model_validate(d))


def test_out_of_workspace_waypoint_is_refused_and_robot_does_not_move(client):
    before = client.get("/v1/state").json()
    r = client.post("/v1/execute", json=_cmd(client, "oob-1", waypoints=[[0.5, 0.0, 0.1], [2.0, 0.0, 0.1]]))
    assert r.status_code == 422
    body = r.json()
    assert body["code"] == "waypoint_out_of_limits" and body["details"]["waypoint"] == 1
    assert "workspace.max.x" in body["details"]["limit"]
    after = client.get("/v1/state").json()
    assert np.allclose(before["joint_positions"], after["joint_positions"], atol=1e-4)


def test_below_table_waypoint_is_refused(client):
    limits = client.get("/v1/limits").json()
    low = limits["table_z"] + limits["min_height"] / 2
    r = client.post("/v1/execute", json=_cmd(client, "low-1", waypoints=[[0.5, 0.0, low]]))
    assert r.status_code == 422 and r.json()["details"]["limit"] == "min_height"


def test_pick_place_then_repeated_id_does_not_move(client):
    client.post("/v1/reset", json={"task": "irregular_traversal", "seed": 0})
    r = client.post("/v1/execute", json=_cmd(client, "pp-1"))
    assert r.status_code == 200, r.json()
    first = r.json()
    assert first["status"] == "completed" and first["grasp_detected"] and not first["duplicate"]
    ev = client.get("/v1/sim/evaluation").json()
    assert ev["subtasks"][0]["success"], ev["subtasks"][0]
    before = client.get("/v1/state").json()
    again = client.post("/v1/execute", json=_cmd(client, "pp-1", obj="blue_cube", dest="black_plate")).json()
    assert again["duplicate"] and again["status"] == first["status"]
    after = client.get("/v1/state").json()
    assert np.allclose(before["joint_positions"], after["joint_positions"], atol=1e-4)


def test_fence_survives_a_restart(client, tmp_path):
    from sm_robot.robot import CommandFence
    from supermimic.contracts import ExecuteResult

    path = tmp_path / "f.sqlite"
    f = CommandFence(path)
    assert f.claim("x")
    f.record(ExecuteResult(command_id="x", status="completed", reached=True, grasp_detected=True))
    f.close()
    g = CommandFence(path)
    assert not g.claim("x") and g.get("x").status == "completed"


def test_stop_during_motion_halts_it(client):
    client.post("/v1/reset", json={"task": "irregular_traversal", "seed": 1})
    result = {}

    def run():
        result["r"] = client.post("/v1/execute", json=_cmd(client, "stop-1")).json()

    t = threading.Thread(target=run)
    t.start()
    deadline = time.monotonic() + 30
    while not client.get("/v1/state").json()["moving"]:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    time.sleep(0.3)
    client.post("/v1/stop")
    t.join(timeout=30)
    assert result["r"]["status"] == "stopped"
    a = client.get("/v1/state").json()["ee_position"]
    time.sleep(0.3)
    b = client.get("/v1/state").json()["ee_position"]
    assert np.allclose(a, b, atol=1e-6)  # nothing steps the simulation after the stop


def test_bad_input_gets_422_with_field_path_and_413_when_oversize(client):
    cmd = _cmd(client, "bad-1")
    cmd["grasp"]["quat"] = [0, 0, 1]
    r = client.post("/v1/execute", json=cmd)
    assert r.status_code == 422 and "grasp.quat" in r.json()["message"]
    r = client.post("/v1/execute", content=b"x" * (2 * 1024 * 1024), headers={"content-type": "application/json"})
    assert r.status_code == 413
    r = client.post("/v1/reset", json={"task": "no_such_task", "seed": 0})
    assert r.status_code == 404 and r.json()["code"] == "unknown_task"  # a task that does not exist
    r = client.post("/v1/reset", json={"task": "x" * 4000, "seed": 0})  # too long for the file system to look up
    assert r.status_code == 404 and r.json()["code"] == "unknown_task"


def test_a_demo_is_rendered_once_then_served_from_the_cache(client):
    from pathlib import Path

    from sm_robot.demo.render import DemoInfo
    from supermimic.codec import decode_video

    body = {"task": "irregular_traversal", "seed": 5, "subtasks": 1}
    t0 = time.monotonic()
    first = client.post("/v1/demos", json=body)
    render_s = time.monotonic() - t0
    assert first.status_code == 200 and first.headers["content-type"] == "video/mp4"
    frames, _fps = decode_video(first.content)
    cache = Path(client.app.state.settings.demo_cache)
    info = DemoInfo.load(next(cache.glob("irregular_traversal_seed5_n1_r*.mp4.json")))
    assert len(frames) == info.n_frames and len(info.subtasks) == 1
    t0 = time.monotonic()
    again = client.post("/v1/demos", json=body)
    assert again.status_code == 200 and again.content == first.content
    assert time.monotonic() - t0 < render_s / 2  # answered from the cache, not rendered again
    other = client.post("/v1/demos", json={**body, "seed": 6})
    assert other.status_code == 200 and other.content != first.content  # another seed, another demo scene


def test_a_demo_of_an_unknown_task_or_too_many_steps_is_refused(client):
    r = client.post("/v1/demos", json={"task": "no_such_task", "seed": 0})
    assert r.status_code == 404 and r.json()["code"] == "unknown_task"
    r = client.post("/v1/demos", json={"task": "../../etc/passwd", "seed": 0})
    assert r.status_code == 404 and r.json()["code"] == "unknown_task"
    r = client.post("/v1/demos", json={"task": "meal_prep", "seed": 0, "subtasks": 99})
    assert r.status_code == 422 and r.json()["code"] == "too_many_subtasks"
