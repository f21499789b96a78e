"""The grasp sampler raises the grip point when, at the nominal height, the fingertips meet something low beside the
object at every yaw (irregular_traversal 1006: a cylinder between a plate's 2 cm wall and a cube)."""

from __future__ import annotations

import dataclasses

import numpy as np
from sm_perception.algorithms.grasps import GraspParams, sample_antipodal_grasps


def _box_points(lo, hi, step=0.004) -> np.ndarray:
    """Points on the faces of an axis-aligned box (m)."""
    axes = [np.arange(lo[i], hi[i] + 1e-9, step) for i in range(3)]
    pts = []
    for i in range(3):
        j, k = [a for a in range(3) if a != i]
        gj, gk = np.meshgrid(axes[j], axes[k], indexing="ij")
        for v in (lo[i], hi[i]):
            p = np.zeros((gj.size, 3))
            p[:, i], p[:, j], p[:, k] = v, gj.ravel(), gk.ravel()
            pts.append(p)
    return np.vstack(pts)


def _cylinder(r=0.025, h=0.065, step=0.004) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, int(2 * np.pi * r / step), endpoint=False)
    z = np.arange(0.0, h + 1e-9, step)
    side = np.column_stack([np.repeat(r * np.cos(a)[None], len(z), 0).ravel(),
                            np.repeat(r * np.sin(a)[None], len(z), 0).ravel(), np.repeat(z, len(a))])
    rr, aa = np.meshgrid(np.arange(0, r, step), a)
    cap = np.column_stack([(rr * np.cos(aa)).ravel(), (rr * np.sin(aa)).ravel(), np.full(rr.size, h)])
    return np.vstack([side, cap])


def test_a_grip_blocked_low_on_every_side_is_raised_above_the_obstacle():
    obj = _cylinder()
    wall = _box_points([0.029, -0.09, 0.0], [0.035, 0.09, 0.02])  # a plate's wall just behind it, 2 cm high
    cube = _box_points([-0.077, -0.025, 0.0], [-0.029, 0.025, 0.05])  # a cube just in front of it
    left = _box_points([-0.03, 0.03, 0.0], [0.03, 0.09, 0.02])  # and low things on either side (the plate's
    right = _box_points([-0.03, -0.09, 0.0], [0.03, -0.03, 0.02])  # corner, a lying block)
    at = np.array([0.45, 0.1, 0.0])  # in the workspace, away from the arm's mount
    obj, scene = obj + at, np.vstack([wall, cube, left, right]) + at
    view = np.array([-0.2, 0.1, 0.6])
    seen = ((obj - at)[:, :2] @ (view - at)[:2] > 0) | (obj[:, 2] > 0.064)  # one camera: the near side and the top
    obj = obj[seen]
    top_down = GraspParams(tilts_deg=(0.0,))  # a tilted approach may reach past the low things; top-down may not
    fixed = sample_antipodal_grasps(obj, scene, 0.0, view, p=dataclasses.replace(top_down, max_raises=0))
    assert fixed and not any(g.collision_free for g in fixed)
    raised = sample_antipodal_grasps(obj, scene, 0.0, view, p=top_down)
    free = [g for g in raised if g.collision_free]
    assert free, "no collision-free grasp with the grip point raised"
    nominal = min(g.position[2] for g in fixed)
    assert free[0].position[2] > nominal + 0.005
    assert free[0].position[2] <= 0.065 - GraspParams().min_below_top_m + 1e-9
    # where the nominal height is clear, it is kept (no raise is tried)
    open_table = sample_antipodal_grasps(obj, wall[:0], 0.0, view, p=top_down)
    assert open_table[0].collision_free and abs(open_table[0].position[2] - nominal) < 1e-9
