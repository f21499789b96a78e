"""From the object's refined path to the gripper's pick-and-place command (paper, Action Executor: "the robot
executes the path" holding the grasp the planner chose)."""

from __future__ import annotations

import numpy as np

from supermimic.contracts import Box3D, ExecuteCommand, GraspCandidate, GraspPose, SceneObject

from .rdp import rdp


def release_point(destination: SceneObject, obj: SceneObject | None, clearance: float,
                  aim: np.ndarray | None = None, margin: float = 0.02) -> np.ndarray:
    """Where the carried object's centroid is released (base frame, m): above the destination's opening.

    xy: ``aim`` (the imagined final point) clamped into the opening shrunk by ``margin`` plus the object's half width
    (its centre without ``aim``),
    so the imagination chooses where in the receptacle and the geometry guarantees it is inside. z: the destination's
    rim (``top_z``; the opening box's top, or the box's, when it is unknown) plus the object's half height (its
    centroid is that far above its bottom) plus ``clearance``.
    """
    if destination.opening is not None:
        lo, hi = np.asarray(destination.opening.min), np.asarray(destination.opening.max)
    else:
        c, e = np.asarray(destination.centroid), np.asarray(destination.extent)
        lo, hi = c - e / 2, c + e / 2
    hi = hi.copy()
    if destination.top_z is not None:
        hi[2] = destination.top_z
    centre = (lo + hi) / 2
    # Keep the whole object inside, not just its centroid: a release at the edge leaves it on the wall.
    object_half_xy = float(np.max(obj.extent[:2])) / 2 if obj is not None else 0.0
    half = np.maximum((hi - lo) / 2 - margin - object_half_xy, 0.0)
    xy = centre[:2] if aim is None or not np.all(np.isfinite(aim)) else np.clip(aim[:2], centre[:2] - half[:2],
                                                                              centre[:2] + half[:2])
    half_height = float(obj.extent[2]) / 2 if obj is not None else 0.0
    return np.array([xy[0], xy[1], hi[2] + half_height + clearance])


def plan_pick_and_place(
    grasp: GraspCandidate | GraspPose,
    refined_path: np.ndarray,
    release_pose: np.ndarray,
    approach: float,
    lift_height: float,
    *,
    command_id: str,
    object_point: np.ndarray | None = None,
    retreat_height: float = 0.10,
    release_width: float = 0.08,
    max_gripper_width: float | None = None,
    max_speed: float | None = None,
    simplify_m: float = 0.004,
) -> ExecuteCommand:
    """Turn the OBJECT's path into the GRIPPER's pick-and-place command.

    The object is carried rigidly and its orientation is kept (a 2D track gives no rotation), so the grip point keeps
    its grasp-time offset from the object: g_t = p_t + (grasp.position - p_0), with p_0 = ``object_point`` (the
    object's centroid at rest; ``refined_path[0]`` when omitted), and the gripper keeps ``grasp.quat`` throughout.
    ``release_pose`` is the grip point at release (base frame, m), placed above the destination's opening; the last
    waypoint is exactly there. The robot lifts straight up by ``lift_height`` after closing (less when the path never
    rises that high), so the leading points below the lift's top are dropped: the vertical lift and a straight move
    to the first point above it replace them. The rest is simplified with 3D RDP at ``simplify_m``. ``approach`` is the pre-grasp height above the grasp (and the approach
    and retreat happen straight above the object and the release point).
    """
    path = np.asarray(refined_path, dtype=float).reshape(-1, 3)
    g = np.asarray(grasp.position, dtype=float)
    p0 = path[0] if object_point is None else np.asarray(object_point, dtype=float)
    grip = path + (g - p0)
    grip[-1] = np.asarray(release_pose, dtype=float)
    # the robot lifts straight up first; the leading points below the lift's top are replaced by that lift and a
    # straight move from its top to the first point at or above it (which is higher than what it replaces)
    lift = float(np.clip(grip[1:, 2].max() - g[2], 0.0, lift_height)) if len(grip) > 1 else 0.0
    above = np.flatnonzero(grip[1:, 2] >= g[2] + lift - 1e-9) + 1 if len(grip) > 1 else np.array([0])
    grip = grip[int(above[0]):]
    if len(grip) > 2:
        grip, _ = rdp(grip, simplify_m)
    width = float(grasp.width)
    if isinstance(grasp, GraspCandidate):
        width += 0.02  # open a little wider than the measured object width before closing
    if max_gripper_width is not None:
        width = min(width, max_gripper_width)
    return ExecuteCommand(
        command_id=command_id,
        grasp=GraspPose(position=g.tolist(), quat=list(grasp.quat), width=max(width, 0.0)),
        waypoints=grip.tolist(),
        approach_height=approach,
        lift_height=lift,
        release_width=release_width,
        retreat_height=retreat_height,
        max_speed=max_speed,
    )


def shifted_box(box: Box3D, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds for the object's point when the grip point (offset from it by ``offset``) must stay inside ``box``."""
    return np.asarray(box.min) - offset, np.asarray(box.max) - offset
