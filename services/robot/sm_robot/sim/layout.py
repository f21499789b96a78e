"""Layout sampling: where a seed puts a task's receptacles and objects on the table, and laying a scene out so.

``sample_layout`` is a pure function of the task and the seed (base frame, metres); ``lay_out`` applies a layout to
a built scene.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from sm_robot.sim.rotations import yaw_quat
from sm_robot.tasks.spec import TaskSpec, footprint_radius

if TYPE_CHECKING:
    from sm_robot.sim.scene import Scene

RECEPTACLE_FLOOR_LIFT = 0.006  # a receptacle's floor top sits this far above the table, so the two never z-fight, m
OBJECT_DROP = 0.002  # an object starts this far above the table and settles onto it, m


def sample_layout(task: TaskSpec, seed: int) -> dict[str, tuple[float, float, float]]:
    """Seeded non-overlapping layout: {name: (x, y, yaw)} in the base frame, receptacles first. Never fails.

    Tries the task's own layout rules first; when a seed leaves no room, it retries with seeds derived from ``seed``
    and then relaxes ``min_gap`` step by step (deterministically), so every seed gives the same layout every time.
    """
    lay = task.layout
    for tier, gap_scale in enumerate((1.0, 1.0, 0.75, 0.5, 0.25, 0.0)):
        rng = np.random.default_rng(seed if tier == 0 else [seed, tier])
        placed: dict[str, tuple[float, float, float]] = {}
        rects: list[tuple[float, float, float, float]] = []  # receptacle (cx, cy, half x, half y) with walls
        for rec in task.receptacles:
            j = lay.receptacle_jitter
            cx, cy = rec.anchor[0] + rng.uniform(-j, j), rec.anchor[1] + rng.uniform(-j, j)
            placed[rec.name] = (cx, cy, 0.0)
            rects.append((cx, cy, rec.size[0] / 2 + 0.01, rec.size[1] / 2 + 0.01))
        for _attempt in range(100 if tier == 0 else 40):  # restart when an early choice leaves no room for a later one
            objects = _place_objects(task, rng, rects, lay.min_gap * gap_scale)
            if objects is not None:
                return {**placed, **objects}
    return {**placed, **_grid_objects(task, rects)}


def _grid_objects(task: TaskSpec, rects) -> dict[str, tuple[float, float, float]]:
    """Last resort: objects on a deterministic grid over the region, first free cells first (may touch)."""
    lay = task.layout
    xs = np.linspace(*lay.region_x, 9)
    ys = np.linspace(*lay.region_y, 15)
    cells = [(float(x), float(y)) for x in xs for y in ys if math.hypot(x, y) <= lay.reach]
    out: dict[str, tuple[float, float, float]] = {}
    used: list[tuple[float, float, float]] = []
    for obj in task.objects:
        r = footprint_radius(obj)

        def clearance(c, r=r):
            d_obj = min((math.hypot(c[0] - x, c[1] - y) - r - ur for x, y, ur in used), default=1.0)
            d_rec = min((max(abs(c[0] - cx) - hx, abs(c[1] - cy) - hy) - r for cx, cy, hx, hy in rects), default=1.0)
            return min(d_obj, d_rec)

        best = max(cells, key=clearance)
        used.append((best[0], best[1], r))
        out[obj.name] = (best[0], best[1], 0.0)
    return out


def _place_objects(task: TaskSpec, rng: np.random.Generator, rects,
                   min_gap: float) -> dict[str, tuple[float, float, float]] | None:
    lay = task.layout
    placed: dict[str, tuple[float, float, float]] = {}
    circles: list[tuple[float, float, float]] = []
    for obj in task.objects:
        r = footprint_radius(obj)
        for _ in range(500):
            x, y = rng.uniform(*lay.region_x), rng.uniform(*lay.region_y)
            if math.hypot(x, y) > lay.reach:
                continue
            if any(math.hypot(x - cx, y - cy) < r + cr + min_gap for cx, cy, cr in circles):
                continue
            if any(abs(x - cx) < hx + r + min_gap and abs(y - cy) < hy + r + min_gap for cx, cy, hx, hy in rects):
                continue
            break
        else:
            return None
        circles.append((x, y, r))
        placed[obj.name] = (x, y, float(rng.uniform(-math.pi, math.pi)) if lay.yaw else 0.0)
    return placed


def lay_out(scene: Scene, layout: dict[str, tuple[float, float, float]]) -> None:
    """Move the receptacles (fixed bodies) and place the objects (upright, at rest) where ``layout`` says."""
    for rec in scene.task.receptacles:
        x, y, _ = layout[rec.name]
        scene.move_receptacle(rec.name, [x, y, scene.table_z + RECEPTACLE_FLOOR_LIFT])
    for name in scene.object_names:
        x, y, yaw = layout[name]
        scene.set_object_pose(name, [x, y, scene.table_z + scene.object_bottom(name) + OBJECT_DROP], yaw_quat(yaw))
