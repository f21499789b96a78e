"""Scripted pick-and-place from the simulator's TRUE poses. For tests and the benchmark only: it proves the body
(controller, gripper physics, task layout) works, so the pipeline can be judged fairly. The pipeline never uses it.
"""

from __future__ import annotations

import math

import numpy as np
from sm_robot.sim.world import SimWorld, quat_to_mat, top_down_quat
from supermimic.contracts import ExecuteCommand, GraspPose

MIN_GRIP_ABOVE_TABLE = 0.026  # lower and the fingertips push bread away and lemons roll


def object_extents(world: SimWorld, name: str) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(local x axis in base xy, local y axis in base xy, half extent along x, along y) of the object's collision
    geoms, plus their top and bottom heights in the base frame."""
    _, q = world.object_pose(name)
    rot = quat_to_mat(q)
    m, d = world.model, world.data
    pts = []
    for g in world._object_geoms[name]:
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        r = world._T_base_world[:3, :3] @ d.geom_xmat[g].reshape(3, 3)
        c = world._to_base(d.geom_xpos[g]) + r @ m.geom_aabb[g][:3]
        h = m.geom_aabb[g][3:]
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    pts.append(c + r @ (h * [sx, sy, sz]))
    pts = np.array(pts)
    centre, _ = world.object_pose(name)
    local = (pts - centre) @ rot
    return rot, local.min(axis=0), local.max(axis=0), float(pts[:, 2].max()), float(pts[:, 2].min())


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
    grip_z = max(min(centre[2], top - 0.02), world.table_z + MIN_GRIP_ABOVE_TABLE + 0.004)
    grasp = [float(centre[0]), float(centre[1]), float(grip_z)]
    below_grip = grip_z - bottom
    rec = world.task.receptacle(dest)
    dpos, _ = world.object_pose(dest)
    rim = dpos[2] + rec.size[2]
    release_z = rim + below_grip + 0.025
    carry_z = max(release_z, grip_z + 0.12)
    waypoints = [
        [float(dpos[0]), float(dpos[1]), float(carry_z)],
        [float(dpos[0]), float(dpos[1]), float(release_z)],
    ]
    return ExecuteCommand(command_id=command_id, grasp=GraspPose(position=grasp, quat=top_down_quat(yaw).tolist(),
                                                                 width=0.085), waypoints=waypoints)
