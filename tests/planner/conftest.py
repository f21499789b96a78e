"""Planner test fixtures: synthetic demos (session-cached), robot-side scenes, observations and the app."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from supermimic.codec import depth_blob, image_blob  # noqa: E402
from supermimic.contracts import CameraIntrinsics, Observation, RobotState, Transform  # noqa: E402
from synthetic import render  # noqa: E402

SEQUENCE = [("red", "white"), ("blue", "black"), ("red", "cyan"), ("green", "white")]


def observation(rgb: np.ndarray, holding: bool = False) -> Observation:
    h, w = rgb.shape[:2]
    return Observation(
        rgb=image_blob(rgb),
        depth=depth_blob(np.full((h, w), 0.8, np.float32)),
        K=CameraIntrinsics(fx=300.0, fy=300.0, cx=w / 2, cy=h / 2, width=w, height=h),
        T_base_cam=Transform.from_array(np.eye(4)),
        robot_state=RobotState(joint_positions=[0.0] * 7, ee_position=[0.3, 0.0, 0.3], ee_quat=[0, 0, 0, 1],
                               gripper_width=0.08, holding=holding),
        timestamp=0.0,
    )


@pytest.fixture(scope="session")
def demo():
    return render(SEQUENCE, seed=1)


@pytest.fixture(scope="session")
def demo_no_landmarks():
    return render(SEQUENCE, seed=2, landmarks=False)
