"""Contract models: validation, frames and units, and serialisation round trips."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from supermimic import codec
from supermimic.contracts import (
    Blob,
    Box3D,
    CameraIntrinsics,
    ExecuteCommand,
    GraspPose,
    Observation,
    RobotState,
    Subtask,
    Trajectory3D,
    Transform,
)


def _observation() -> Observation:
    return Observation(
        rgb=codec.image_blob(np.zeros((4, 6, 3), np.uint8)),
        depth=codec.depth_blob(np.ones((4, 6), np.float32)),
        K=CameraIntrinsics(fx=500, fy=500, cx=3, cy=2, width=6, height=4),
        T_base_cam=Transform.from_array(np.eye(4)),
        robot_state=RobotState(joint_positions=[0.0] * 7, ee_position=[0.4, 0, 0.3], ee_quat=[1, 0, 0, 0], gripper_width=0.08),
        timestamp=1.5,
    )


def test_observation_round_trip_through_json() -> None:
    obs = _observation()
    again = Observation.model_validate_json(obs.model_dump_json())
    assert again == obs
    assert np.array_equal(codec.blob_depth(again.depth), np.ones((4, 6), np.float32))
    assert again.K.matrix()[0, 0] == 500


def test_blob_needs_exactly_one_source() -> None:
    with pytest.raises(ValidationError, match="exactly one"):
        Blob(media_type="image/png")
    with pytest.raises(ValidationError, match="exactly one"):
        Blob(media_type="image/png", data="AA==", uri="file:///x")


def test_transform_must_be_rigid() -> None:
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValidationError, match="orthonormal"):
        Transform.from_array(bad)
    with pytest.raises(ValidationError, match="last row"):
        Transform(matrix=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]])


def test_unknown_fields_are_rejected_with_their_path() -> None:
    with pytest.raises(ValidationError) as err:
        Subtask(index=0, desc="d", obj="o1", loc="o2", guide="g", colour="red")
    assert err.value.errors()[0]["loc"] == ("colour",)


def test_vectors_have_fixed_length_and_frames_are_named() -> None:
    with pytest.raises(ValidationError):
        GraspPose(position=[0, 0], quat=[0, 0, 0, 1], width=0.05)
    with pytest.raises(ValidationError):
        Trajectory3D(frame="world", points=[[0, 0, 0]])
    traj = Trajectory3D(frame="base", points=[[0.1, 0.2, 0.3]], frame_indices=[4])
    assert traj.units == "m"


def test_execute_command_needs_an_id_and_waypoints() -> None:
    grasp = GraspPose(position=[0.4, 0, 0.05], quat=[1, 0, 0, 0], width=0.06)
    with pytest.raises(ValidationError):
        ExecuteCommand(command_id="", grasp=grasp, waypoints=[[0.4, 0, 0.2]])
    with pytest.raises(ValidationError):
        ExecuteCommand(command_id="j:0:1", grasp=grasp, waypoints=[])


def test_box3d_contains() -> None:
    box = Box3D(min=[0, 0, 0], max=[1, 1, 1])
    assert box.contains([0.5, 0.5, 0.5]) and not box.contains([1.2, 0.5, 0.5])
    assert box.contains([1.05, 0.5, 0.5], margin=0.1)
