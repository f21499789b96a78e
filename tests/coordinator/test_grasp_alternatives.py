"""When the chosen grasp's carry is refused (``path_infeasible``: the hand or the arm would meet an obstacle), the
trajectory stage tries the next feasible grasps at other headings before the attempt fails; a refusal no grasp can
change (a lost track) fails at once."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sm_coordinator.pipeline import alternatives, trajectory
from supermimic.contracts import Box3D, ExecuteCommand, GraspCandidate, GraspPose, SafetyLimits
from supermimic.contracts.errors import TrajectoryCode, TrajectoryError

CALLS: list[float] = []  # the heading of each grasp the trajectory function was given, degrees
FITS: dict[str, object] = {"heading": 90.0, "code": TrajectoryCode.PATH_INFEASIBLE}


def _grasp(heading_deg: float, quality: float, width: float = 0.05, free: bool = True) -> GraspCandidate:
    # top-down (approach base -z), closing direction at ``heading_deg`` in the table plane
    quat = (Rotation.from_euler("z", heading_deg - 90.0, degrees=True) * Rotation.from_euler("x", 180.0, degrees=True))
    return GraspCandidate(position=[0.4, 0.0, 0.02], quat=quat.as_quat().tolist(), width=width, quality=quality,
                          approach=[0.0, 0.0, -1.0], collision_free=free)


def _heading(g: GraspCandidate | GraspPose) -> float:
    y = Rotation.from_quat(g.quat).apply([0.0, 1.0, 0.0])
    return float(np.degrees(np.arctan2(y[1], y[0])) % 180.0)


def fake_trajectory(track, depth, depth_indices, observation, objects, subtask, grasp, *, command_id, limits,
                    ablation, room_for=()):
    """Refuses every grasp but the one at ``FITS["heading"]``, with ``FITS["code"]``."""
    h = _heading(grasp)
    CALLS.append(h)
    if abs(h - float(FITS["heading"])) > 1.0:
        raise TrajectoryError(FITS["code"], f"the knuckles would reach an obstacle at heading {h:.0f}")
    cmd = ExecuteCommand(command_id=command_id, grasp=GraspPose(position=grasp.position, quat=grasp.quat,
                                                                width=grasp.width), waypoints=[[0.4, 0.2, 0.1]])
    return SimpleNamespace(command=cmd, artifacts={})


class _Ctx:  # the job context as the trajectory stage uses it: run each stage, keep the artifacts
    def __init__(self):
        self.settings = SimpleNamespace(trajectory_fn=f"{__name__}:fake_trajectory")
        self.files: dict[str, bytes] = {}

    async def stage(self, key, stage, model, run, timings=None):
        return await run()

    async def put_artifacts(self, items):
        self.files.update(items)


LIMITS = SafetyLimits(workspace=Box3D(frame="base", min=[0.1, -0.6, -0.1], max=[0.8, 0.6, 0.6]), min_height=0.0,
                      table_z=0.0, max_speed=0.5, max_acceleration=1.0, max_gripper_width=0.085)


def _run(grasps):
    CALLS.clear()
    return asyncio.run(trajectory(_Ctx(), "s0a1", None, None, None, None, [], None, grasps, LIMITS, "job:0:1",
                                  "no_fdp", {}))


def test_alternatives_are_feasible_at_other_headings_best_first() -> None:
    cands = [_grasp(30, 0.9), _grasp(35, 0.8), _grasp(90, 0.7), _grasp(100, 0.75), _grasp(150, 0.6, width=0.2),
             _grasp(120, 0.5, free=False), _grasp(170, 0.4)]
    alt = alternatives(cands, 0, max_width=0.085, n=3)
    # 35 is the chosen heading turned 5 degrees; 150 is too wide; 120 collides; 90 is 10 degrees from 100
    assert [round(_heading(g)) for g in alt] == [100, 170]
    assert alternatives(cands, 0, max_width=0.085, n=1) == [cands[3]]


def test_a_refused_carry_is_planned_again_with_the_next_grasp() -> None:
    FITS.update(heading=90.0, code=TrajectoryCode.PATH_INFEASIBLE)
    out = _run([_grasp(30, 0.9), _grasp(60, 0.8), _grasp(90, 0.7), _grasp(120, 0.6)])
    assert out.command is not None and round(_heading(out.command.grasp)) == 90
    assert [round(h) for h in CALLS] == [30, 60, 90]  # the one after it was never needed


def test_no_grasp_left_fails_the_attempt_and_says_how_many_were_tried() -> None:
    FITS.update(heading=0.0, code=TrajectoryCode.PATH_INFEASIBLE)
    out = _run([_grasp(30, 0.9), _grasp(60, 0.8)])
    assert out.command is None and out.error_code == TrajectoryCode.PATH_INFEASIBLE
    assert "2 grasps tried" in out.message and "heading 30" in out.message, out.message


@pytest.mark.parametrize("code", [TrajectoryCode.TRACK_LOST, TrajectoryCode.DEPTH_INVALID])
def test_a_refusal_no_grasp_changes_fails_at_once(code) -> None:
    FITS.update(heading=60.0, code=code)
    out = _run([_grasp(30, 0.9), _grasp(60, 0.8)])
    assert out.command is None and out.error_code == code and CALLS == pytest.approx([30.0], abs=0.5)
