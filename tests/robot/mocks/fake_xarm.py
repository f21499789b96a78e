"""A small fake of the ``XArmAPI`` surface the xArm7 backend uses, recording every call, and a fake RGB-D camera.

Motion is instantaneous: ``set_position`` teleports the pose. Closing the gripper stops at ``object_pulse`` when an
object is between the fingers (``None``: nothing there, it closes fully). ``fail`` scripts SDK errors per method.
"""

from __future__ import annotations

import math
import threading

import numpy as np

MOTION_CALLS = {"set_position", "set_servo_angle", "set_gripper_position", "move_gohome", "set_servo_cartesian"}


class FakeXArmAPI:
    def __init__(self, port=None, is_radian=False, **kwargs):
        self.port, self.is_radian = port, is_radian
        self.calls: list[tuple[str, tuple, dict]] = []
        self.connected = True
        self.error_code = 0
        self.warn_code = 0
        self.state = 0
        self.mode = 0
        self.pose = [300.0, 0.0, 300.0, math.pi, 0.0, 0.0]  # mm, rad
        self.angles = [0.0, 0.2, 0.0, 1.0, 0.0, 0.8, 0.0]
        self.ik_angles = list(self.angles)
        self.gripper_pulse = 850.0
        self.object_pulse: float | None = 300.0  # ~30 mm object between the fingers
        self.drop_after_moves: int | None = None  # the object slips out after this many set_position calls
        self.fail: dict[str, list[int]] = {}  # method -> return codes to give on its next calls
        self.fail_error_code = 0  # controller error raised together with a scripted failure
        self.block_moves = False  # set_position waits until set_state(4) (a stop) arrives
        self.move_started = threading.Event()
        self._stopped = threading.Event()
        self._moves = 0

    # -- bookkeeping

    def _rec(self, name, *args, **kwargs):
        self.calls.append((name, args, kwargs))
        codes = self.fail.get(name)
        if codes:
            code = codes.pop(0)
            if code == 1:
                self.error_code = self.fail_error_code
            return code
        return 0

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def motion_calls(self) -> list[tuple[str, tuple, dict]]:
        return [c for c in self.calls if c[0] in MOTION_CALLS]

    # -- set-up

    def connect(self, *a, **k):
        self._rec("connect")
        self.connected = True

    def disconnect(self):
        self._rec("disconnect")
        self.connected = False

    def clean_error(self):
        self.error_code = 0
        return self._rec("clean_error")

    def clean_warn(self):
        self.warn_code = 0
        return self._rec("clean_warn")

    def motion_enable(self, enable=True, servo_id=None):
        return self._rec("motion_enable", enable=enable)

    def set_mode(self, mode=0):
        self.mode = mode
        return self._rec("set_mode", mode)

    def set_state(self, state=0):
        code = self._rec("set_state", state=state)
        self.state = state
        if state == 4:
            self._stopped.set()
        else:
            self._stopped.clear()
        return code

    def emergency_stop(self):
        self.state = 4
        self._stopped.set()
        return self._rec("emergency_stop")

    def set_tcp_offset(self, offset, is_radian=None, **kwargs):
        return self._rec("set_tcp_offset", offset, is_radian=is_radian)

    # -- arm

    def set_position(self, x=None, y=None, z=None, roll=None, pitch=None, yaw=None, radius=None, speed=None,
                     mvacc=None, mvtime=None, relative=False, is_radian=None, wait=False, timeout=None, **kwargs):
        code = self._rec("set_position", x=x, y=y, z=z, roll=roll, pitch=pitch, yaw=yaw, speed=speed, mvacc=mvacc,
                         is_radian=is_radian, wait=wait, timeout=timeout)
        if code != 0:
            return code
        if self.state == 4:
            return 9  # state not ready: a stopped arm refuses motion until set_state(0)
        if self.block_moves:
            self.move_started.set()
            self._stopped.wait(10)
            return 0
        self.pose = [x, y, z, roll, pitch, yaw]
        self.angles = list(self.ik_angles)
        self._moves += 1
        if self.drop_after_moves is not None and self._moves >= self.drop_after_moves:
            self.object_pulse = None
            if self.gripper_pulse < 850 and self.gripper_pulse > 0:
                self.gripper_pulse = 0.0
        return 0

    def get_position(self, is_radian=None):
        self._rec("get_position", is_radian=is_radian)
        return 0, list(self.pose)

    def get_servo_angle(self, servo_id=None, is_radian=None):
        self._rec("get_servo_angle", is_radian=is_radian)
        return 0, list(self.angles)

    def get_inverse_kinematics(self, pose, input_is_radian=None, return_is_radian=None):
        code = self._rec("get_inverse_kinematics", pose, input_is_radian=input_is_radian,
                         return_is_radian=return_is_radian)
        return code, list(self.ik_angles)

    # -- gripper

    def set_gripper_mode(self, mode):
        return self._rec("set_gripper_mode", mode)

    def set_gripper_enable(self, enable):
        return self._rec("set_gripper_enable", enable)

    def set_gripper_speed(self, speed):
        return self._rec("set_gripper_speed", speed)

    def set_gripper_position(self, pos, wait=False, speed=None, auto_enable=False, timeout=None, **kwargs):
        code = self._rec("set_gripper_position", pos, wait=wait, timeout=timeout)
        if code != 0:
            return code
        if self.object_pulse is not None and pos < self.object_pulse < self.gripper_pulse:
            self.gripper_pulse = float(self.object_pulse)  # fingers stop on the object
        else:
            self.gripper_pulse = float(pos)
        return 0

    def get_gripper_position(self):
        self._rec("get_gripper_position")
        return 0, self.gripper_pulse

    def get_gripper_err_code(self):
        self._rec("get_gripper_err_code")
        return 0, 0


def fake_xarm_factory(ip: str) -> FakeXArmAPI:
    return FakeXArmAPI(ip, is_radian=True)


class FakeCamera:
    """A flat table 1 m away with a colour gradient, at the calibration's resolution."""

    def __init__(self, calib):
        self.calib, self.K = calib, calib.K
        self.reads = 0

    def read(self):
        self.reads += 1
        h, w = self.K.height, self.K.width
        rgb = np.zeros((h, w, 3), np.uint8)
        rgb[..., 0] = np.linspace(0, 255, w, dtype=np.uint8)[None, :]
        rgb[..., 1] = np.linspace(0, 255, h, dtype=np.uint8)[:, None]
        return rgb, np.full((h, w), 1.0, np.float32)

    def close(self):
        pass
