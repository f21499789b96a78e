"""Scripted pick-and-place from the simulator's TRUE poses. For tests and the benchmark only: it proves the body
(controller, gripper physics, task layout) works, so the pipeline can be judged fairly. The pipeline never uses it.
"""

from __future__ import annotations

import math

import numpy as np
from sm_robot.sim.world import SimWorld, quat_to_mat, top_down_quat
from sm_robot.tasks.spec import footprint_radius
from supermimic.contracts import ExecuteCommand, GraspPose

MIN_GRIP_ABOVE_TABLE = 0.026  # lower and the fingertips push bread away and lemons roll
# The gripper's palm and inner knuckles start 36 mm above the grip point: grasp tall objects (milk, bottle, cereal)
# at most this far below their top, or the palm lands on them and pushes them over.
PALM_CLEARANCE = 0.030


def object_extents(world: SimWorld, name: str) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(local x axis in base xy, local y axis in base xy, half extent along x, along y) of the object's collision
    geoms, plus their top and bottom heights in the base frame."""
    _, q = world.object_pose(name)
    rot = quat_to_mat(q)
    pts = world.collision_corners(name)
    centre, _ = world.object_pose(name)
    local = (pts - centre) @ rot
    return rot, local.min(axis=0), local.max(axis=0), float(pts[:, 2].max()), float(pts[:, 2].min())


def free_spot(world: SimWorld, obj: str, dest: str) -> np.ndarray:
    """The point of the destination's floor (base frame) farthest from the objects already in it, centre first on
    ties, keeping the carried object's footprint inside the walls."""
    centre, _ = world.object_pose(dest)
    rec = world.task.receptacle(dest)
    r = footprint_radius(world.task.object(obj))
    box = world.receptacle_volume(dest)
    others = []
    for name in world.object_names:
        if name == obj:
            continue
        p, _ = world.object_pose(name)
        if box.contains(p):
            others.append((p[:2], footprint_radius(world.task.object(name))))
    if not others:
        return centre
    _, _, _, top, bottom = object_extents(world, obj)
    # Tall objects (milk, bottle) hang below the fingers and can tip over a wall when released next to it.
    wall = 0.01 + 0.15 * max(0.0, (top - bottom) - 0.06)
    hx, hy = max(0.0, rec.size[0] / 2 - r - wall), max(0.0, rec.size[1] / 2 - r - wall)
    gx, gy = np.meshgrid(np.linspace(-hx, hx, 9), np.linspace(-hy, hy, 9))
    cand = centre[:2] + np.stack([gx.ravel(), gy.ravel()], axis=1)
    clear = np.min([np.linalg.norm(cand - p, axis=1) - pr - r for p, pr in others], axis=0)
    # Prefer any spot with 2 cm of clearance nearest the centre; else the most clearance there is.
    ok = clear >= 0.02
    dist = np.linalg.norm(cand - centre[:2], axis=1)
    best = int(np.argmin(np.where(ok, dist, np.inf))) if ok.any() else int(np.argmax(clear))
    return np.array([cand[best][0], cand[best][1], centre[2]])


def scripted_command(world: SimWorld, obj: str, dest: str, command_id: str = "scripted") -> ExecuteCommand:
    """A top-down grasp across the object's narrower horizontal side, carried above the destination and released."""
    centre, _ = world.object_pose(obj)
    rot, lo, hi, top, bottom = object_extents(world, obj)
    ext = hi - lo
    axis_local = 0 if ext[0] <= ext[1] else 1  # fingers close across the narrow side
    axis = rot[:, axis_local]
    theta = math.atan2(axis[1], axis[0])
    yaw = theta - math.pi / 2
    yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2  # the two-finger grasp is symmetric under 180 degrees
    grip_z = max(min(centre[2], top - 0.02), top - PALM_CLEARANCE, world.table_z + MIN_GRIP_ABOVE_TABLE + 0.004)
    grasp = [float(centre[0]), float(centre[1]), float(grip_z)]
    below_grip = grip_z - bottom
    if dest in world.receptacle_names:
        dpos = free_spot(world, obj, dest)
        rim = dpos[2] + world.task.receptacle(dest).size[2]
    else:  # stacking: onto the middle of the other object's top face
        dpos, _ = world.object_pose(dest)
        rim = float(world.collision_corners(dest)[:, 2].max())
    release_z = rim + below_grip + 0.025
    carry_z = max(release_z, grip_z + 0.12)
    waypoints = [
        [float(dpos[0]), float(dpos[1]), float(carry_z)],
        [float(dpos[0]), float(dpos[1]), float(release_z)],
    ]
    return ExecuteCommand(command_id=command_id, grasp=GraspPose(position=grasp, quat=top_down_quat(yaw).tolist(),
                                                                 width=0.085), waypoints=waypoints)
