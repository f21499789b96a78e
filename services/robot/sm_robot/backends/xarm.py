"""Hardware backend: a UFACTORY xArm7 with the xArm Gripper, through ``xarm-python-sdk`` (``XArmAPI``), and an RGB-D
camera through ``sm_robot.camera``. It sits behind the same ``SafetyLayer`` and ``CommandFence`` as the simulation.

Units at the SDK boundary: positions in mm, angles in radians (every call passes ``is_radian=True``), speeds in mm/s,
accelerations in mm/s^2, gripper in pulses (0..850). Everything else is metres and (x, y, z, w) quaternions in the
base frame. The SDK's orientation is roll/pitch/yaw about the fixed base X, Y, Z axes: R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from supermimic.codec import depth_blob, image_blob
from supermimic.contracts import (
    ExecuteCommand,
    ExecuteResult,
    Observation,
    RobotState,
)
from supermimic.contracts.errors import RobotCode
from supermimic.contracts.robot import ExecuteStatus
from supermimic.service import ServiceError

from sm_robot.calibration import Calibration, load_calibration
from sm_robot.camera import Camera, load_factory, open_camera
from sm_robot.robot import TRANSIT_MIN_RISE_M, Robot, WaypointOutOfLimits
from sm_robot.settings import Settings

# xArm7 joint ranges (UFACTORY xArm7 user manual), radians.
XARM7_JOINT_LIMITS = np.radians([[-360, 360], [-118, 120], [-360, 360], [-11, 225], [-360, 360], [-97, 180],
                                 [-360, 360]])

# SDK return codes (xarm/x3/code.py APIState) and controller error codes (arm.error_code, "C" codes in the manual).
API_CODES = {-1: "not connected", -2: "not ready (motion not enabled or state not set)", -3: "API exception",
             -4: "command does not exist", -6: "cartesian limit", -7: "joint limit", -8: "out of range",
             -9: "emergency stop", 1: "controller has an uncleared error", 2: "controller has an uncleared warning",
             3: "response timeout", 4: "TCP reply length error", 5: "TCP reply number error",
             6: "TCP protocol flag error", 7: "reply does not match the command", 8: "send error (network)",
             9: "state not ready"}
API_LIMIT_CODES = {-6, -7, -8}
CONTROLLER_ERRORS = {1: "emergency stop button pressed", 2: "emergency IO triggered",
                     3: "three-state switch emergency stop pressed", 10: "servo motor error",
                     19: "end module communication error", 21: "inverse kinematics error", 22: "self-collision",
                     23: "joint angle limit", 24: "joint speed limit", 25: "motion planning error",
                     31: "collision caused abnormal current", 35: "safety boundary limit",
                     **{10 + j: f"servo motor {j} error" for j in range(1, 8)}}
CONTROLLER_LIMIT_ERRORS = {21, 22, 23, 24, 35}
CONTROLLER_ESTOP_ERRORS = {1, 2, 3}
STATE_STOPPED = 4  # arm.state: 1 moving, 2 sleeping, 3 paused, 4 stopped


def sdk_api_factory(ip: str) -> Any:
    """The real ``XArmAPI``, connected to ``ip``."""
    try:
        from xarm.wrapper import XArmAPI
    except ImportError as exc:
        raise RuntimeError("ROBOT_BACKEND=xarm needs the 'xarm-python-sdk' package (pip install xarm-python-sdk); "
                           f"import xarm.wrapper failed: {exc}") from exc
    return XArmAPI(ip, is_radian=True)


# ----------------------------------------------------------------- conversions (plain functions, tested directly)


def quat_to_rpy(quat) -> np.ndarray:
    """(x, y, z, w) quaternion -> the SDK's (roll, pitch, yaw) in radians, fixed-axis XYZ."""
    return Rotation.from_quat(np.asarray(quat, dtype=float)).as_euler("xyz")


def rpy_to_quat(rpy) -> np.ndarray:
    return Rotation.from_euler("xyz", np.asarray(rpy, dtype=float)).as_quat()


def pose_to_sdk(position_m, quat_grip, grip_in_tcp_quat) -> list[float]:
    """Grip-point pose (base frame, m, (x, y, z, w)) -> the SDK pose [x, y, z (mm), roll, pitch, yaw (rad)].

    The TCP offset puts the controller's TCP at the grip point, so only the orientation changes frame:
    R_base_tcp = R_base_grip * R_tcp_grip^-1.
    """
    r_base_tcp = Rotation.from_quat(quat_grip) * Rotation.from_quat(grip_in_tcp_quat).inv()
    return [*(np.asarray(position_m, dtype=float) * 1000.0).tolist(), *r_base_tcp.as_euler("xyz").tolist()]


def pose_from_sdk(pose, grip_in_tcp_quat) -> tuple[np.ndarray, np.ndarray]:
    """SDK pose [mm, rad] -> (grip-point position m, grip quaternion (x, y, z, w)), base frame."""
    r_base_grip = Rotation.from_euler("xyz", np.asarray(pose[3:6], dtype=float)) * Rotation.from_quat(grip_in_tcp_quat)
    return np.asarray(pose[:3], dtype=float) / 1000.0, r_base_grip.as_quat()


def classify_code(code: int, error_code: int, stopped: bool) -> tuple[ExecuteStatus, str]:
    """An SDK return code (and the controller's error code) -> an ExecuteResult status and a message naming both."""
    if stopped:
        return "stopped", "stopped by request"
    what = f"xArm SDK code {code} ({API_CODES.get(code, 'unknown')})"
    if error_code:
        what += f", controller error C{error_code} ({CONTROLLER_ERRORS.get(error_code, 'see the xArm manual')})"
    if code == -9 or error_code in CONTROLLER_ESTOP_ERRORS:
        return "stopped", what
    if code in API_LIMIT_CODES or error_code in CONTROLLER_LIMIT_ERRORS:
        return "limit_hit", what
    return "error", what


class MotionAborted(Exception):
    def __init__(self, status: ExecuteStatus, message: str):
        super().__init__(message)
        self.status, self.message = status, message


# ----------------------------------------------------------------- the backend


class XArm7Robot(Robot):
    """An xArm7 arm, its gripper and a fixed RGB-D camera.

    ``api_factory(ip)`` builds the ``XArmAPI`` (default: the SDK's); ``camera`` is any ``Camera``. Both are
    injectable so the backend can be tested against fakes without the arm.
    """

    def __init__(self, settings: Settings, calibration: Calibration, camera: Camera,
                 api_factory: Callable[[str], Any] = sdk_api_factory):
        self.settings, self.calib, self.camera = settings, calibration, camera
        self.table_z = calibration.arm.table_z
        self.safety = None  # set by SafetyLayer
        self._stop = threading.Event()
        self._moving = False
        self._gripper_closed = False
        self._seq = 0
        self.arm = api_factory(settings.xarm_ip)
        self.connect()

    @classmethod
    def from_settings(cls, settings: Settings) -> XArm7Robot:
        """Load the calibration (failing start-up with the setting's name), open the camera, connect the arm."""
        calib = load_calibration(settings.calibration_path, "ROBOT_CALIBRATION_PATH")
        factory = (load_factory(settings.xarm_api_factory, "ROBOT_XARM_API_FACTORY") if settings.xarm_api_factory
                   else sdk_api_factory)
        return cls(settings, calib, open_camera(settings.camera, calib.camera), api_factory=factory)

    # -- set-up

    def _check(self, call: str, code) -> None:
        code = code[0] if isinstance(code, tuple | list) else code
        if code != 0:
            raise RuntimeError(f"xArm {call} at {self.settings.xarm_ip} failed: code {code} "
                               f"({API_CODES.get(code, 'unknown')}), controller error C{self.arm.error_code}")

    def connect(self) -> None:
        """connect -> clean_error/clean_warn -> motion_enable -> TCP offset -> set_mode(0) -> set_state(0) -> gripper."""
        arm = self.arm
        if not arm.connected:
            arm.connect()
        if not arm.connected:
            raise RuntimeError(f"cannot connect to the xArm at ROBOT_XARM_IP={self.settings.xarm_ip}")
        arm.clean_error()
        arm.clean_warn()
        self._check("motion_enable", arm.motion_enable(enable=True))
        if self.calib.arm.tcp_offset_mm is not None:
            off = self.calib.arm.tcp_offset_mm
            self._check("set_tcp_offset", arm.set_tcp_offset(off[:3] + list(np.radians(off[3:])), is_radian=True))
        self._arm_ready()
        self._check("set_gripper_mode", arm.set_gripper_mode(0))
        self._check("set_gripper_enable", arm.set_gripper_enable(True))
        self._check("set_gripper_speed", arm.set_gripper_speed(self.settings.xarm_gripper_speed))

    def _arm_ready(self) -> None:
        """Position mode, ready state (also what re-arms the arm after our own stop)."""
        self._check("set_mode", self.arm.set_mode(0))
        self._check("set_state", self.arm.set_state(state=0))

    # -- Robot

    def joint_limits(self) -> np.ndarray:
        return XARM7_JOINT_LIMITS


    def observe(self) -> Observation:
        rgb, depth = self.camera.read()
        state = self.state()
        self._seq += 1
        return Observation(rgb=image_blob(rgb), depth=depth_blob(depth), K=self.camera.K,
                           T_base_cam=self.calib.camera.T_base_cam, robot_state=state, timestamp=time.time(),
                           seq=self._seq)

    def _read(self, call: str, result) -> Any:
        code, value = result
        if code != 0:
            raise ServiceError(503, RobotCode.ROBOT_UNAVAILABLE, f"xArm {call} failed: code {code} "
                               f"({API_CODES.get(code, 'unknown')})", {"call": call, "code": code})
        return value

    def gripper_width(self) -> float:
        return self.calib.arm.pulse_to_width(float(self._read("get_gripper_position", self.arm.get_gripper_position())))

    def state(self) -> RobotState:
        pose = self._read("get_position", self.arm.get_position(is_radian=True))
        q = self._read("get_servo_angle", self.arm.get_servo_angle(is_radian=True))
        p, quat = pose_from_sdk(pose, self.calib.arm.grip_in_tcp_quat)
        width = self.gripper_width()
        err = int(self.arm.error_code or 0)
        return RobotState(joint_positions=[float(v) for v in list(q)[:7]], ee_position=p.tolist(),
                          ee_quat=quat.tolist(), gripper_width=width,
                          holding=self._gripper_closed and width > self.calib.arm.grasp_min_width,
                          moving=self._moving,
                          estopped=err in CONTROLLER_ESTOP_ERRORS or self.arm.state == STATE_STOPPED)

    def stop(self) -> None:
        """Halt at once: state 4 stops the motion and flushes the controller's queue; emergency_stop if refused."""
        self._stop.set()
        if self.arm.set_state(state=STATE_STOPPED) != 0:
            self.arm.emergency_stop()
        if not self._moving:
            self._stop.clear()

    def execute(self, cmd: ExecuteCommand) -> ExecuteResult:
        """approach -> grasp -> lift -> waypoints -> release -> retreat -> home, each a blocking linear move."""
        t0 = time.perf_counter()
        result: dict[str, Any] = dict(status="completed", reached=True, grasp_detected=False, contact_lost=False,
                                      message="")
        plan: dict[str | int, list[float]] | None = None
        self._moving = True  # from here a stop() keeps its flag set until this command returns
        try:
            plan = self._plan(cmd)
            self._prepare()
            self._run(cmd, plan, result)
        except MotionAborted as exc:
            result.update(status=exc.status, message=exc.message)
            if exc.status in ("grasp_failed", "contact_lost"):
                self._back_off(cmd, plan)
        except ServiceError as exc:  # a failed read mid-motion: report it, so the fence records a result
            self.arm.set_state(state=STATE_STOPPED)
            result.update(status="error", message=exc.message)
        finally:
            self._moving = False
            self._stop.clear()
        try:
            final = self.state()
        except ServiceError:
            final = None
        return ExecuteResult(command_id=cmd.command_id, duration_s=time.perf_counter() - t0, final_state=final,
                             **result)

    # -- the motion

    def _plan(self, cmd: ExecuteCommand) -> dict[str | int, list[float]]:
        """Every pose of the motion as an SDK pose, checked before anything moves: derived points (along the grasp
        axis, the retreat, home) through the SafetyLayer's point check, every pose's IK through its joint check."""
        g, quat = np.asarray(cmd.grasp.position, dtype=float), cmd.grasp.quat
        rot = Rotation.from_quat(quat).as_matrix()
        approach_dir = rot[:, 2]  # grip z points from the gripper into the object
        last = np.asarray(cmd.waypoints[-1], dtype=float)
        # keys: stage names, or the waypoint's index (as the SafetyLayer names waypoints)
        points: dict[str | int, np.ndarray] = {"approach": g - approach_dir * cmd.approach_height, "grasp": g,
                  "lift": g + [0, 0, cmd.lift_height],
                  **{i: np.asarray(w, dtype=float) for i, w in enumerate(cmd.waypoints)},
                  "retreat": last + [0, 0, cmd.retreat_height]}
        arm_cal = self.calib.arm
        poses = {k: pose_to_sdk(p, quat, arm_cal.grip_in_tcp_quat) for k, p in points.items()}
        if arm_cal.home_position is not None:
            points["home"] = np.asarray(arm_cal.home_position, dtype=float)
            poses["home"] = pose_to_sdk(points["home"], arm_cal.home_quat or quat, arm_cal.grip_in_tcp_quat)
            # transit at home's height (above the workspace): across to above the pre-grasp, then down to it, and up
            # from the retreat before going home, so no diagonal sweeps the open fingers through a tall neighbour
            top = float(points["home"][2])
            for key, below in (("transit_in", points["approach"]), ("transit_out", points["retreat"])):
                if top - below[2] > TRANSIT_MIN_RISE_M:
                    points[key] = np.array([below[0], below[1], top])
                    poses[key] = pose_to_sdk(points[key], quat, arm_cal.grip_in_tcp_quat)
        for name, p in points.items():
            try:
                if self.safety is not None:
                    self.safety.check_point(name, p)
            except WaypointOutOfLimits as exc:
                raise MotionAborted("limit_hit", f"refused before moving: {exc.message}") from exc
            code, q = self.arm.get_inverse_kinematics(poses[name], input_is_radian=True, return_is_radian=True)
            if code != 0:
                raise MotionAborted("limit_hit", f"refused before moving: no IK solution for {name} "
                                    f"(code {code}: {API_CODES.get(code, 'unknown')})")
            bad = self.safety.joint_violation(q) if self.safety is not None else None
            if bad:
                raise MotionAborted("limit_hit", f"refused before moving: {name} needs {bad}")
        return poses

    def _prepare(self) -> None:
        """Refuse to move with an uncleared controller error; re-arm after our own stop (state 4)."""
        err = int(self.arm.error_code or 0)
        if err:
            status, msg = classify_code(1, err, stopped=False)
            raise MotionAborted(status, f"{msg}; clear it on the arm (UFACTORY Studio) and restart the service")
        if self.arm.state == STATE_STOPPED or self.arm.warn_code:
            self.arm.clean_warn()
            try:
                self._arm_ready()
            except RuntimeError as exc:
                raise MotionAborted("error", str(exc)) from exc

    def _run(self, cmd: ExecuteCommand, poses: dict[str | int, list[float]], result: dict[str, Any]) -> None:
        speed = cmd.max_speed or self.settings.max_speed
        slow = min(speed, self.settings.xarm_approach_speed)
        self._gripper(cmd.grasp.width, closed=False)
        if "transit_in" in poses:
            self._move("transit_in", poses["transit_in"], speed)
        result["reached"] &= self._move("approach", poses["approach"], speed)
        result["reached"] &= self._move("grasp", poses["grasp"], slow)
        self._gripper(0.0, closed=True)
        result["grasp_detected"] = self._holding()
        result["grip_width_closed"] = result["grip_width_min_carry"] = self.gripper_width()
        self._move("lift", poses["lift"], slow)
        if not self._holding():
            raise MotionAborted("grasp_failed", f"gripper closed to {self.gripper_width() * 1000:.1f} mm: "
                                "nothing between the fingers after closing and lifting")
        for i in range(len(cmd.waypoints)):
            result["reached"] &= self._move(i, poses[i], speed)
            result["grip_width_min_carry"] = min(result["grip_width_min_carry"], self.gripper_width())
            if not self._holding():
                result["contact_lost"] = True
                raise MotionAborted("contact_lost", f"gripper closed fully: object lost before waypoint {i}")
        pose = self._read("get_position", self.arm.get_position(is_radian=True))
        result["release_position"] = pose_from_sdk(pose, self.calib.arm.grip_in_tcp_quat)[0].tolist()
        self._gripper(cmd.release_width, closed=False)
        self._move("retreat", poses["retreat"], slow)
        if "transit_out" in poses:
            self._move("transit_out", poses["transit_out"], speed)
        if "home" in poses:
            self._move("home", poses["home"], speed)

    def _back_off(self, cmd: ExecuteCommand, poses: dict[str | int, list[float]] | None) -> None:
        """After a failed grasp or lost contact: open, rise 5 cm, go home; best effort, never raises."""
        try:
            self._gripper(cmd.release_width, closed=False)
            code, pose = self.arm.get_position(is_radian=True)
            if code == 0:
                self._move("back_off", [pose[0], pose[1], pose[2] + 50.0, *pose[3:6]], self.settings.max_speed)
            if poses and "home" in poses:
                self._move("home", poses["home"], self.settings.max_speed)
        except MotionAborted:
            pass

    def _move(self, name, pose: list[float], speed_m_s: float) -> bool:
        """One blocking linear move; True when the arm ended within ``xarm_reach_tol`` of the target."""
        if self._stop.is_set():
            raise MotionAborted("stopped", f"stopped before {name}")
        accel = self.safety.limits().max_acceleration if self.safety is not None else self.settings.max_acceleration
        x, y, z, roll, pitch, yaw = pose
        code = self.arm.set_position(x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, speed=speed_m_s * 1000.0,
                                     mvacc=accel * 1000.0, is_radian=True, wait=True,
                                     timeout=self.settings.xarm_move_timeout)
        if code != 0 or self._stop.is_set():
            status, msg = classify_code(code, int(self.arm.error_code or 0), self._stop.is_set())
            raise MotionAborted(status, f"{msg} during the move to {name}")
        q = self._read("get_servo_angle", self.arm.get_servo_angle(is_radian=True))
        bad = self.safety.joint_violation(q) if self.safety is not None else None
        if bad:
            self.arm.set_state(state=STATE_STOPPED)
            raise MotionAborted("limit_hit", f"after the move to {name}: {bad}")
        at = self._read("get_position", self.arm.get_position(is_radian=True))
        return float(np.linalg.norm(np.subtract(at[:3], pose[:3]))) / 1000.0 <= self.settings.xarm_reach_tol

    def _gripper(self, width: float, closed: bool) -> None:
        if self._stop.is_set():
            raise MotionAborted("stopped", "stopped before the gripper moved")
        code = self.arm.set_gripper_position(self.calib.arm.width_to_pulse(width), wait=True,
                                             timeout=self.settings.xarm_move_timeout)
        if code != 0 or self._stop.is_set():
            status, msg = classify_code(code, int(self.arm.error_code or 0), self._stop.is_set())
            raise MotionAborted(status, f"{msg} while moving the gripper")
        code, gerr = self.arm.get_gripper_err_code()
        if code == 0 and gerr:
            raise MotionAborted("error", f"xArm Gripper error code {gerr}")
        self._gripper_closed = closed

    def _holding(self) -> bool:
        """Grasp detection: the fingers, commanded fully closed, stopped wider than ``grasp_min_width``."""
        return self._gripper_closed and self.gripper_width() > self.calib.arm.grasp_min_width


XArmRobot = XArm7Robot  # the name backends/__init__.py imported first
