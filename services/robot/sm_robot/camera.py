"""The real RGB-D camera behind one small interface, with Orbbec (Femto Bolt, the paper's camera) and RealSense
adapters. Each adapter imports its SDK only when built, so the service runs without either installed.

Every adapter returns depth aligned to the colour image, in metres along the optical axis, 0 where there is no return,
at the resolution of the calibration's K (a mismatch is an error, not a silent rescale: K would be wrong).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
from supermimic.contracts import CameraIntrinsics

from sm_robot.calibration import CameraCalibration


@runtime_checkable
class Camera(Protocol):
    K: CameraIntrinsics

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 H x W x 3, depth float32 H x W metres) of one synchronised, aligned frame pair."""
        ...

    def close(self) -> None: ...


class CameraMissing(RuntimeError):
    """The camera's SDK package is not installed."""


def _require(module: str, package: str, kind: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise CameraMissing(f"ROBOT_CAMERA={kind} needs the '{package}' package (pip install {package}); "
                            f"import {module} failed: {exc}") from exc


def check_frame(rgb: np.ndarray, depth: np.ndarray, K: CameraIntrinsics, depth_max_m: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Validate shapes against K and clean depth: NaN, negative and too-far returns become 0 (no return)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != (K.height, K.width):
        raise RuntimeError(f"colour frame is {rgb.shape}, calibration K expects ({K.height}, {K.width}, 3)")
    if depth.shape != (K.height, K.width):
        raise RuntimeError(f"depth frame is {depth.shape}, calibration K expects ({K.height}, {K.width}); "
                           "is depth aligned to colour?")
    d = np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    d[(d < 0) | (d > depth_max_m)] = 0.0
    return np.ascontiguousarray(rgb, dtype=np.uint8), d


class OrbbecCamera:
    """Orbbec (Femto Bolt / Femto Mega / Astra 2) through ``pyorbbecsdk``: colour RGB + depth, software-aligned to
    colour. Depth frames carry their own scale (mm per unit)."""

    def __init__(self, calib: CameraCalibration):
        ob = _require("pyorbbecsdk", "pyorbbecsdk", "orbbec")
        self._ob, self.calib, self.K = ob, calib, calib.K
        if calib.serial:
            ctx = ob.Context()
            device = ctx.query_devices().get_device_by_serial_number(calib.serial)
            self._pipeline = ob.Pipeline(device)
        else:
            self._pipeline = ob.Pipeline()
        config = ob.Config()
        colour = self._pipeline.get_stream_profile_list(ob.OBSensorType.COLOR_SENSOR)
        config.enable_stream(colour.get_video_stream_profile(self.K.width, self.K.height, ob.OBFormat.RGB, calib.fps))
        depth = self._pipeline.get_stream_profile_list(ob.OBSensorType.DEPTH_SENSOR)
        config.enable_stream(depth.get_default_video_stream_profile())
        self._pipeline.start(config)
        self._align = ob.AlignFilter(align_to_stream=ob.OBStreamType.COLOR_STREAM)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        for _ in range(30):  # the first frames after start may arrive without one of the two streams
            frames = self._pipeline.wait_for_frames(1000)
            if frames is None:
                continue
            frames = self._align.process(frames)
            if frames is None:
                continue
            frames = frames.as_frame_set()
            colour, depth = frames.get_color_frame(), frames.get_depth_frame()
            if colour is None or depth is None:
                continue
            rgb = np.asanyarray(colour.get_data(), dtype=np.uint8).reshape(colour.get_height(), colour.get_width(), 3)
            raw = np.frombuffer(depth.get_data(), dtype=np.uint16).reshape(depth.get_height(), depth.get_width())
            depth_m = raw.astype(np.float32) * (float(depth.get_depth_scale()) / 1000.0)
            return check_frame(rgb, depth_m, self.K, self.calib.depth_max_m)
        raise RuntimeError("Orbbec camera delivered no colour+depth frame pair in 30 tries")

    def close(self) -> None:
        self._pipeline.stop()


class RealSenseCamera:
    """Intel RealSense (D4xx) through ``pyrealsense2``: rgb8 colour + z16 depth, aligned to colour by ``rs.align``."""

    def __init__(self, calib: CameraCalibration):
        rs = _require("pyrealsense2", "pyrealsense2", "realsense")
        self.calib, self.K = calib, calib.K
        self._pipeline = rs.pipeline()
        config = rs.config()
        if calib.serial:
            config.enable_device(calib.serial)
        config.enable_stream(rs.stream.color, self.K.width, self.K.height, rs.format.rgb8, calib.fps)
        config.enable_stream(rs.stream.depth, self.K.width, self.K.height, rs.format.z16, calib.fps)
        profile = self._pipeline.start(config)
        self._scale = float(profile.get_device().first_depth_sensor().get_depth_scale())  # metres per unit
        self._align = rs.align(rs.stream.color)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        frames = self._align.process(self._pipeline.wait_for_frames(5000))
        colour, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not colour or not depth:
            raise RuntimeError("RealSense camera delivered no colour+depth frame pair")
        rgb = np.asanyarray(colour.get_data())
        depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * self._scale
        return check_frame(rgb, depth_m, self.K, self.calib.depth_max_m)

    def close(self) -> None:
        self._pipeline.stop()


CAMERAS: dict[str, Callable[[CameraCalibration], Camera]] = {"orbbec": OrbbecCamera, "realsense": RealSenseCamera}


def load_factory(spec: str, setting: str) -> Callable:
    """``module:callable`` -> the callable (the hook tests and other hardware use to plug in their own driver)."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"{setting}={spec!r}: expected 'module:callable'")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"{setting}={spec!r}: cannot load it: {exc}") from exc


def open_camera(kind: str, calib: CameraCalibration) -> Camera:
    """``kind`` is ``orbbec``, ``realsense`` or ``module:callable`` (a factory taking the camera calibration)."""
    if kind in CAMERAS:
        return CAMERAS[kind](calib)
    if ":" in kind:
        return load_factory(kind, "ROBOT_CAMERA")(calib)
    raise ValueError(f"ROBOT_CAMERA must be 'orbbec', 'realsense' or 'module:callable', got {kind!r}")
