"""xArm7 hardware backend against a recording fake of the XArmAPI surface: call sequence and units, the same safety
layer and command fence in front of it as in simulation, stop, SDK error codes, calibration and camera loading."""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from supermimic.service import LEASE_TOKEN_HEADER

sys.path.insert(0, str(Path(__file__).parent))

from mocks.fake_xarm import FakeCamera, FakeXArmAPI, fake_xarm_factory  # noqa: E402
from sm_robot.backends import safety_limits  # noqa: E402
from sm_robot.backends.xarm import (  # noqa: E402
    XArm7Robot,
    classify_code,
    pose_from_sdk,
    pose_to_sdk,
    quat_to_rpy,
    rpy_to_quat,
)
from sm_robot.calibration import CalibrationError, load_calibration  # noqa: E402
from sm_robot.robot import CommandFence, SafetyLayer  # noqa: E402
from sm_robot.settings import Settings  # noqa: E402
from supermimic.codec import blob_depth, blob_image  # noqa: E402
from supermimic.contracts import ExecuteCommand  # noqa: E402

EXAMPLE = Path(__file__).parents[2] / "services/robot/sm_robot/calibration.example.yaml"
DOWN = [1.0, 0.0, 0.0, 0.0]  # gripper pointing down: 180 deg about base x
FAKE_API = "mocks.fake_xarm:fake_xarm_factory"
FAKE_CAMERA = "mocks.fake_xarm:FakeCamera"


@pytest.fixture(scope="module")
def calib_path(tmp_path_factory) -> Path:
    raw = yaml.safe_load(EXAMPLE.read_text())
    raw["camera"]["K"] = {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48}  # small PNGs
    p = tmp_path_factory.mktemp("calib") / "calibration.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def _settings(calib_path: Path, tmp_path: Path, **kw) -> Settings:
    return Settings(backend="xarm", calibration_path=str(calib_path), xarm_api_factory=FAKE_API, camera=FAKE_CAMERA,
                    fence_path=str(tmp_path / "fence.sqlite"), **kw)


@pytest.fixture
def robot(calib_path, tmp_path) -> SafetyLayer:
    s = _settings(calib_path, tmp_path)
    inner = XArm7Robot.from_settings(s)
    return SafetyLayer(inner, safety_limits(s, inner.table_z), CommandFence(tmp_path / "fence.sqlite"))


def _cmd(command_id: str, waypoints=None, **kw) -> ExecuteCommand:
    return ExecuteCommand(command_id=command_id, grasp={"position": [0.40, 0.0, 0.05], "quat": DOWN, "width": 0.06},
                          waypoints=waypoints or [[0.40, 0.20, 0.20], [0.40, 0.30, 0.10]], **kw)


def _rot(roll, pitch, yaw) -> np.ndarray:
    """The xArm convention written out: fixed-axis roll about X, then pitch about Y, then yaw about Z."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


# ------------------------------------------------------------------ conversions


def test_rpy_matches_the_sdk_fixed_axis_convention():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        roll, pitch, yaw = quat_to_rpy(q)
        np.testing.assert_allclose(_rot(roll, pitch, yaw), Rotation.from_quat(q).as_matrix(), atol=1e-9)
        back = rpy_to_quat([roll, pitch, yaw])
        assert abs(abs(float(np.dot(back, q))) - 1.0) < 1e-9
    # the xArm's "tool pointing down" home orientation is roll = 180 deg
    roll, pitch, yaw = quat_to_rpy(DOWN)
    assert abs(abs(roll) - math.pi) < 1e-9 and abs(pitch) < 1e-9 and abs(yaw) < 1e-9


def test_pose_conversion_metres_to_mm_and_grip_frame():
    pose = pose_to_sdk([0.3, -0.1, 0.2], DOWN, [0, 0, 0, 1])
    np.testing.assert_allclose(pose[:3], [300.0, -100.0, 200.0])
    np.testing.assert_allclose(_rot(*pose[3:]), np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    # a grip frame yawed 90 deg in the TCP frame: converting there and back is the identity
    g_in_t = Rotation.from_euler("z", 90, degrees=True).as_quat()
    q = Rotation.from_euler("xyz", [2.5, 0.3, -1.0]).as_quat()
    p, q2 = pose_from_sdk(pose_to_sdk([0.4, 0.1, 0.05], q, g_in_t), g_in_t)
    np.testing.assert_allclose(p, [0.4, 0.1, 0.05])
    assert abs(abs(float(np.dot(q, q2))) - 1.0) < 1e-9
    tcp = Rotation.from_euler("xyz", pose_to_sdk([0, 0, 0], q, g_in_t)[3:]).as_matrix()
    np.testing.assert_allclose(tcp @ Rotation.from_quat(g_in_t).as_matrix(), Rotation.from_quat(q).as_matrix(),
                               atol=1e-9)


def test_classify_sdk_codes():
    assert classify_code(-7, 0, False)[0] == "limit_hit"
    assert classify_code(1, 22, False)[0] == "limit_hit"
    assert "C22" in classify_code(1, 22, False)[1] and "self-collision" in classify_code(1, 22, False)[1]
    assert classify_code(1, 1, False)[0] == "stopped"
    assert classify_code(-1, 0, False) == ("error", "xArm SDK code -1 (not connected)")
    assert classify_code(1, 31, False)[0] == "error"
    assert classify_code(0, 0, True)[0] == "stopped"


# ------------------------------------------------------------------ the backend behind the safety layer


def test_connect_sequence(robot):
    arm: FakeXArmAPI = robot.inner.arm
    assert arm.port == Settings().xarm_ip
    names = arm.names()
    order = ["clean_error", "clean_warn", "motion_enable", "set_tcp_offset", "set_mode", "set_state",
             "set_gripper_mode", "set_gripper_enable"]
    assert [n for n in names if n in order] == order
    assert arm.mode == 0 and arm.state == 0
    offset = next(c for c in arm.calls if c[0] == "set_tcp_offset")
    np.testing.assert_allclose(offset[1][0], [0, 0, 172.0, 0, 0, 0])
    assert offset[2]["is_radian"] is True


def test_execute_drives_the_expected_calls_in_sdk_units(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.calls.clear()
    res = robot.execute(_cmd("seq-1"))
    assert res.status == "completed", res.message
    assert res.reached and res.grasp_detected and not res.duplicate
    motion = arm.motion_calls()
    assert [c[0] for c in motion] == ["set_gripper_position", "set_position", "set_position", "set_position",
                                      "set_gripper_position", "set_position", "set_position", "set_position",
                                      "set_gripper_position", "set_position", "set_position", "set_position"]
    grip = [c[1][0] for c in motion if c[0] == "set_gripper_position"]
    np.testing.assert_allclose(grip, [0.06 / 0.085 * 850, 0.0, 0.08 / 0.085 * 850])  # open, close, release
    moves = [c[2] for c in motion if c[0] == "set_position"]
    xyz = [[m["x"], m["y"], m["z"]] for m in moves]
    # across at home's height to above the pre-grasp, down to it; up from the retreat to home's height, then home
    np.testing.assert_allclose(xyz, [[400, 0, 380], [400, 0, 150], [400, 0, 50], [400, 0, 170], [400, 200, 200],
                                     [400, 300, 100], [400, 300, 200], [400, 300, 380], [300, 0, 380]], atol=1e-9)
    for m in moves:
        assert m["is_radian"] is True and m["wait"] is True
        np.testing.assert_allclose(_rot(m["roll"], m["pitch"], m["yaw"]), np.diag([1.0, -1.0, -1.0]), atol=1e-9)
        assert m["mvacc"] == pytest.approx(2500.0)  # 2.5 m/s^2
    speeds = [m["speed"] for m in moves]
    assert speeds == pytest.approx([500, 500, 50, 50, 500, 500, 50, 500, 500])  # 0.5 m/s, slow 0.05 m/s near the object
    # every pose was checked through IK before the first motion
    first_motion = arm.names().index("set_gripper_position")
    # approach, grasp, lift, 2 waypoints, retreat, home and the two transit poses
    assert arm.names()[:first_motion].count("get_inverse_kinematics") == 9
    assert res.final_state is not None and res.final_state.ee_position == pytest.approx([0.30, 0.0, 0.38])
    # proprioception for the verifier: the grip after closing and through the carry, and where it let go
    assert res.grip_width_closed is not None and res.grip_width_min_carry is not None
    assert 0 < res.grip_width_min_carry <= res.grip_width_closed
    assert res.release_position == pytest.approx([0.40, 0.30, 0.10])


def test_max_speed_is_capped_by_the_safety_layer(robot):
    from supermimic.service import ServiceError

    arm: FakeXArmAPI = robot.inner.arm
    arm.calls.clear()
    with pytest.raises(ServiceError) as exc:
        robot.execute(_cmd("fast", max_speed=2.0))
    assert exc.value.status == 422 and exc.value.details["limit"] == "max_speed"
    assert arm.motion_calls() == []
    arm.calls.clear()
    assert robot.execute(_cmd("slowish", max_speed=0.2)).status == "completed"
    assert max(c[2]["speed"] for c in arm.motion_calls() if c[0] == "set_position") == pytest.approx(200)


def test_grasp_failed_when_the_gripper_closes_fully(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.object_pulse = None
    res = robot.execute(_cmd("empty"))
    assert res.status == "grasp_failed" and not res.grasp_detected
    assert "nothing between the fingers" in res.message
    assert arm.gripper_pulse > 0  # opened again while backing off


def test_contact_lost_during_the_carry(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.drop_after_moves = 5  # transit, approach, grasp, lift, first waypoint
    res = robot.execute(_cmd("slip"))
    assert res.status == "contact_lost" and res.contact_lost and res.grasp_detected


def test_sdk_error_code_becomes_a_clear_result(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.fail["set_position"] = [0, 0, 1]  # (transit, approach) the grasp descent hits a controller error
    arm.fail_error_code = 22
    res = robot.execute(_cmd("collide"))
    assert res.status == "limit_hit"
    assert "C22" in res.message and "self-collision" in res.message and "grasp" in res.message
    # the controller error stays until cleared on the arm: the next command refuses without moving
    arm.calls.clear()
    res2 = robot.execute(_cmd("after-error"))
    assert res2.status == "limit_hit" and "clear it on the arm" in res2.message
    assert arm.motion_calls() == []


def test_disconnect_code_is_an_error(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.fail["set_position"] = [-1]
    res = robot.execute(_cmd("netdown"))
    assert res.status == "error" and "not connected" in res.message


def test_ik_joint_limit_refuses_before_any_motion(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.ik_angles = [0.0, 0.2, 0.0, math.radians(-30), 0.0, 0.8, 0.0]  # joint 4 below its -11 deg limit
    arm.calls.clear()
    res = robot.execute(_cmd("bad-ik"))
    assert res.status == "limit_hit" and "joint 3" in res.message
    assert arm.motion_calls() == []


def test_stop_halts_a_running_motion(robot):
    arm: FakeXArmAPI = robot.inner.arm
    arm.block_moves = True
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("res", robot.execute(_cmd("stopme"))))
    t.start()
    assert arm.move_started.wait(5)
    robot.stop()
    t.join(5)
    assert not t.is_alive()
    assert out["res"].status == "stopped"
    assert ("set_state", (), {"state": 4}) in arm.calls
    stop_at = arm.calls.index(("set_state", (), {"state": 4}))
    assert not [c for c in arm.calls[stop_at:] if c[0] == "set_position"]  # nothing moved after the stop
    # the next command re-arms (set_state(0)) and runs
    arm.block_moves = False
    assert robot.execute(_cmd("after-stop")).status == "completed"
    assert arm.state == 0


def test_a_retried_command_waits_for_itself_and_another_is_refused(robot):
    """A client that times out and sends the same command id again gets the first run's result once it ends (the arm
    moves once); a different command meanwhile is refused with 409 busy."""
    from supermimic.service import ServiceError

    arm: FakeXArmAPI = robot.inner.arm
    arm.block_moves = True
    out: dict = {}
    first = threading.Thread(target=lambda: out.setdefault("first", robot.execute(_cmd("once"))))
    first.start()
    assert arm.move_started.wait(5)
    again = threading.Thread(target=lambda: out.setdefault("again", robot.execute(_cmd("once"))))
    again.start()
    with pytest.raises(ServiceError) as err:
        robot.execute(_cmd("other"))
    assert err.value.status == 409 and err.value.code == "busy"
    time.sleep(0.2)
    assert again.is_alive()  # waiting for the running command, not refused
    robot.stop()
    first.join(5)
    again.join(5)
    assert out["again"].duplicate and out["again"].status == out["first"].status
    stop_at = arm.calls.index(("set_state", (), {"state": 4}))
    assert not [c for c in arm.calls[stop_at:] if c[0] == "set_position"]  # the retry did not move the arm again


# ------------------------------------------------------------------ through the HTTP API


@pytest.fixture(scope="module")
def api(calib_path, tmp_path_factory):
    from fastapi.testclient import TestClient
    from sm_robot.app import create_app

    s = _settings(calib_path, tmp_path_factory.mktemp("xarm_api"))
    with TestClient(create_app(s), headers={LEASE_TOKEN_HEADER: "1"}) as c:  # the test holds the robot's lease 1
        deadline = time.monotonic() + 30
        while c.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, c.get("/readyz").json()
            time.sleep(0.05)
        yield c


def _arm(api) -> FakeXArmAPI:
    return api.app.state.service.backend.robot.inner.arm


def test_api_observation_from_the_camera(api):
    obs = api.get("/v1/observation").json()
    rgb, depth = blob_image(_blob(obs["rgb"])), blob_depth(_blob(obs["depth"]))
    assert rgb.shape == (48, 64, 3) and depth.shape == (48, 64)
    assert np.allclose(depth, 1.0)
    assert obs["K"]["fx"] == 60.0
    assert obs["T_base_cam"]["matrix"][0][3] == pytest.approx(1.10)
    assert obs["robot_state"]["ee_position"] == pytest.approx([0.3, 0.0, 0.3])


def _blob(d):
    from supermimic.contracts.common import Blob

    return Blob.model_validate(d)


def test_api_out_of_workspace_is_422_and_nothing_moves(api):
    arm = _arm(api)
    arm.calls.clear()
    body = _cmd("oow", waypoints=[[0.40, 0.20, 0.20], [0.40, 0.90, 0.10]]).model_dump()
    r = api.post("/v1/execute", json=body)
    assert r.status_code == 422
    err = r.json()
    assert err["code"] == "waypoint_out_of_limits"
    assert err["details"]["waypoint"] == 1 and err["details"]["limit"] == "workspace.max.y"
    assert arm.motion_calls() == []
    below = _cmd("low", waypoints=[[0.40, 0.20, 0.005]]).model_dump()
    r = api.post("/v1/execute", json=below)
    assert r.status_code == 422 and r.json()["details"]["limit"] == "min_height"
    assert arm.motion_calls() == []


def test_api_repeated_command_id_does_not_move_again(api):
    arm = _arm(api)
    arm.calls.clear()
    body = _cmd("once").model_dump()
    first = api.post("/v1/execute", json=body).json()
    assert first["status"] == "completed" and not first["duplicate"]
    n = len(arm.motion_calls())
    assert n > 0
    second = api.post("/v1/execute", json=body).json()
    assert second["duplicate"] and second["status"] == "completed"
    assert len(arm.motion_calls()) == n


def test_api_stop_reaches_the_arm(api):
    arm = _arm(api)
    arm.calls.clear()
    r = api.post("/v1/stop")
    assert r.status_code == 200 and r.json()["estopped"] is True
    assert ("set_state", (), {"state": 4}) in arm.calls
    assert api.post("/v1/execute", json=_cmd("rearm").model_dump()).json()["status"] == "completed"
    assert api.get("/v1/state").json()["estopped"] is False


def test_lease_fences_motion_and_survives_a_restart(calib_path, tmp_path):
    """Only the newest registered lease moves the arm: an older token is a coded 409, none a 428, and the robot
    remembers the newest token across a restart."""
    from fastapi.testclient import TestClient
    from sm_robot.app import create_app

    def serve():
        c = TestClient(create_app(_settings(calib_path, tmp_path)))
        c.__enter__()
        deadline = time.monotonic() + 30
        while c.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, c.get("/readyz").json()
            time.sleep(0.05)
        return c

    c = serve()
    try:
        arm = _arm(c)
        assert c.get("/v1/lease").json() == {"token": 0, "holder": ""}
        r = c.post("/v1/execute", json=_cmd("no-lease").model_dump())
        assert r.status_code == 428 and r.json()["code"] == "lease_required"
        assert c.post("/v1/lease", json={"token": 7, "holder": "job-a/w1"}).json() == {"token": 7, "holder": "job-a/w1"}
        assert c.post("/v1/execute", json=_cmd("a-1").model_dump(), headers={LEASE_TOKEN_HEADER: "7"}).json()["status"] \
            == "completed"
        assert c.post("/v1/lease", json={"token": 8, "holder": "job-b/w2"}).status_code == 200
        arm.calls.clear()
        stale = c.post("/v1/execute", json=_cmd("a-2").model_dump(), headers={LEASE_TOKEN_HEADER: "7"})
        assert stale.status_code == 409
        assert stale.json()["code"] == "stale_lease"
        assert stale.json()["details"] == {"token": 7, "current": 8, "holder": "job-b/w2"}
        assert arm.motion_calls() == []
        again = c.post("/v1/lease", json={"token": 7, "holder": "job-a/w1"})
        assert again.status_code == 409 and again.json()["code"] == "stale_lease"
        assert c.post("/v1/lease", json={"token": 0}).status_code == 422
    finally:
        c.__exit__(None, None, None)
    c = serve()  # the same fence store, as after a restart
    try:
        assert c.get("/v1/lease").json() == {"token": 8, "holder": "job-b/w2"}
        stale = c.post("/v1/execute", json=_cmd("a-3").model_dump(), headers={LEASE_TOKEN_HEADER: "7"})
        assert stale.status_code == 409 and stale.json()["code"] == "stale_lease"
        ok = c.post("/v1/execute", json=_cmd("b-1").model_dump(), headers={LEASE_TOKEN_HEADER: "8"})
        assert ok.status_code == 200 and ok.json()["status"] == "completed"
    finally:
        c.__exit__(None, None, None)


def test_api_reset_is_refused_on_hardware(api):
    r = api.post("/v1/reset", json={"task": "meal_prep", "seed": 0})
    assert r.status_code == 409 and r.json()["code"] == "reset_unsupported"


def test_api_demos_are_simulation_only(api):
    r = api.post("/v1/demos", json={"task": "meal_prep", "seed": 0})
    assert r.status_code == 404 and r.json()["code"] == "not_found" and "simulation" in r.json()["message"]


# ------------------------------------------------------------------ calibration and camera


def test_example_calibration_loads():
    cal = load_calibration(EXAMPLE)
    assert cal.camera.K.width == 640 and cal.arm.table_z == 0.0
    assert cal.arm.pulse_to_width(850) == pytest.approx(0.085)
    assert cal.arm.width_to_pulse(0.0425) == pytest.approx(425)


def test_bad_calibration_fails_naming_the_setting(tmp_path):
    with pytest.raises(CalibrationError, match="ROBOT_CALIBRATION_PATH is not set"):
        load_calibration("")
    with pytest.raises(CalibrationError, match="ROBOT_CALIBRATION_PATH=.*not found"):
        load_calibration(tmp_path / "nope.yaml")
    raw = yaml.safe_load(EXAMPLE.read_text())
    raw["camera"]["T_base_cam"]["matrix"][0][0] = 2.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(CalibrationError, match=r"ROBOT_CALIBRATION_PATH=.*camera\.T_base_cam\.matrix.*orthonormal"):
        load_calibration(bad)
    bad.write_text("camera: [1, 2\n")
    with pytest.raises(CalibrationError, match="ROBOT_CALIBRATION_PATH=.*not valid YAML"):
        load_calibration(bad)


def test_service_start_up_fails_on_a_missing_calibration(tmp_path):
    from fastapi.testclient import TestClient
    from sm_robot.app import create_app

    s = _settings(tmp_path / "missing.yaml", tmp_path)
    with TestClient(create_app(s)) as c:
        deadline = time.monotonic() + 10
        while "error" not in (body := c.get("/readyz").json()):
            assert time.monotonic() < deadline, body
            time.sleep(0.05)
        assert c.get("/readyz").status_code == 503
        assert "ROBOT_CALIBRATION_PATH" in body["error"]


def test_missing_sdks_are_named(calib_path, tmp_path):
    from sm_robot.camera import CameraMissing, open_camera

    cal = load_calibration(calib_path)
    for kind, package in (("orbbec", "pyorbbecsdk"), ("realsense", "pyrealsense2")):
        try:
            __import__(package)
        except ImportError:
            with pytest.raises(CameraMissing, match=f"ROBOT_CAMERA={kind} needs the '{package}' package"):
                open_camera(kind, cal.camera)
    with pytest.raises(ValueError, match="ROBOT_CAMERA must be"):
        open_camera("kinect", cal.camera)
    assert isinstance(open_camera(FAKE_CAMERA, cal.camera), FakeCamera)
    try:
        import xarm.wrapper  # noqa: F401
    except ImportError:
        s = _settings(calib_path, tmp_path).model_copy(update={"xarm_api_factory": ""})
        with pytest.raises(RuntimeError, match="xarm-python-sdk"):
            XArm7Robot.from_settings(s)


def test_camera_frame_must_match_calibration(calib_path):
    from sm_robot.camera import check_frame

    K = load_calibration(calib_path).camera.K
    rgb, depth = FakeCamera(load_calibration(calib_path).camera).read()
    with pytest.raises(RuntimeError, match="depth frame"):
        check_frame(rgb, depth[:-1], K, 3.0)
    depth = depth.copy()
    depth[0, 0], depth[0, 1], depth[0, 2] = np.nan, -1.0, 9.0
    _, d = check_frame(rgb, depth, K, 3.0)
    assert d[0, 0] == d[0, 1] == d[0, 2] == 0.0 and d[1, 1] == 1.0


def test_fake_factory_is_the_sdk_shape():
    arm = fake_xarm_factory("10.0.0.1")
    assert arm.port == "10.0.0.1" and arm.is_radian is True


def test_a_second_robot_service_on_the_same_store_refuses_to_start(calib_path, tmp_path):
    from sm_robot.backends import RobotService

    first = RobotService(_settings(calib_path, tmp_path))
    with pytest.raises(RuntimeError, match="one arm is driven by one robot service"):
        RobotService(_settings(calib_path, tmp_path))
    first.close()
    RobotService(_settings(calib_path, tmp_path)).close()  # free again once the first is gone
