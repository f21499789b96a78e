"""The hardware setup's calibration file: camera intrinsics K, the camera pose T_base_cam, and the arm's table height,
tool frame and gripper scale. One YAML file (see ``calibration.example.yaml``), validated at start-up.

Frames: ``base`` is the xArm7 base frame (the SDK's, in metres here); ``tcp`` is the controller's tool frame after its
TCP offset; ``grip`` is our grasp frame (z points from the gripper into the object, as in simulation).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import Field, ValidationError, field_validator
from supermimic.contracts import CameraIntrinsics, Transform
from supermimic.contracts.common import Contract, Quat, Vec3


class CalibrationError(ValueError):
    """The calibration file is missing or invalid; the message names the setting that points at it."""


class CameraCalibration(Contract):
    K: CameraIntrinsics = Field(description="pinhole intrinsics of the colour image the depth is aligned to")
    T_base_cam: Transform = Field(description="maps camera-frame points (OpenCV: x right, y down, z forward) to base")
    serial: str | None = Field(default=None, description="pick this device when several are connected")
    fps: int = Field(default=30, gt=0)
    depth_max_m: float = Field(default=3.0, gt=0, description="returns beyond this are reported as 0 (no return)")


class ArmCalibration(Contract):
    table_z: float = Field(description="table surface height in the base frame, m (probe it with the closed gripper)")
    tcp_offset_mm: Annotated[list[float], Field(min_length=6, max_length=6)] | None = Field(
        default=None, description="[x, y, z (mm), roll, pitch, yaw (deg)] flange -> grip point, written to the "
        "controller at connect; None keeps the controller's (UFACTORY Studio) setting")
    grip_in_tcp_quat: Quat = Field(default=[0.0, 0.0, 0.0, 1.0],
                                   description="our grip frame expressed in the controller's TCP frame, (x, y, z, w)")
    home_position: Vec3 | None = Field(default=None, description="grip point after a pick-and-place, base frame, m")
    home_quat: Quat | None = Field(default=None, description="orientation at home; None keeps the grasp orientation")
    gripper_open_pulse: float = Field(default=850.0, description="xArm Gripper position reading when fully open")
    gripper_closed_pulse: float = Field(default=0.0, description="reading when fully closed")
    gripper_open_width: float = Field(default=0.085, gt=0, description="finger opening at the open pulse, m")
    grasp_min_width: float = Field(default=0.004, ge=0,
                                   description="closed fingers stopped wider than this are holding something, m")

    @field_validator("grip_in_tcp_quat", "home_quat")
    @classmethod
    def _unit(cls, q: list[float] | None) -> list[float] | None:
        if q is not None and not 0.99 < float(np.linalg.norm(q)) < 1.01:
            raise ValueError("quaternion must have unit norm, (x, y, z, w)")
        return q

    @field_validator("gripper_closed_pulse")
    @classmethod
    def _distinct(cls, v: float, info) -> float:
        if abs(v - info.data.get("gripper_open_pulse", 850.0)) < 1e-6:
            raise ValueError("gripper_open_pulse and gripper_closed_pulse must differ")
        return v

    def pulse_to_width(self, pulse: float) -> float:
        span = self.gripper_open_pulse - self.gripper_closed_pulse
        return float(np.clip((pulse - self.gripper_closed_pulse) / span, 0.0, 1.0) * self.gripper_open_width)

    def width_to_pulse(self, width: float) -> float:
        frac = float(np.clip(width / self.gripper_open_width, 0.0, 1.0))
        return self.gripper_closed_pulse + frac * (self.gripper_open_pulse - self.gripper_closed_pulse)


class Calibration(Contract):
    camera: CameraCalibration
    arm: ArmCalibration


def load_calibration(path: str | Path, setting: str = "ROBOT_CALIBRATION_PATH") -> Calibration:
    """Read and validate a calibration YAML; every failure names ``setting`` so the operator knows what to fix."""
    if not str(path):
        raise CalibrationError(f"{setting} is not set: the xarm backend needs a calibration YAML "
                               "(see services/robot/sm_robot/calibration.example.yaml)")
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{setting}={str(path)!r}: calibration file not found")
    try:
        raw = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{setting}={str(path)!r}: not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise CalibrationError(f"{setting}={str(path)!r}: expected a mapping with 'camera' and 'arm'")
    try:
        return Calibration.model_validate(raw)
    except ValidationError as exc:
        fields = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise CalibrationError(f"{setting}={str(path)!r}: invalid calibration: {fields}") from exc
