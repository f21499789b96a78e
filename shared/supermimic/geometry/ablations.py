"""The paper's ablations of path guidance, as object paths in the base frame (m).

- ``no_path_guidance``: only the final point of the imagined track is kept; the object goes straight up, across and
  down (lift–carry–place).
- ``no_fdp``: no imagined video at all. A MOKA-style static planner picks the waypoint on the current image from a
  grid of candidate points between the object and the destination, and lifts it with the observation's depth.
"""

from __future__ import annotations

import numpy as np

from .lift import backproject, project, read_depth, transform_points


def straight_carry(start: np.ndarray, end: np.ndarray, carry_z: float) -> np.ndarray:
    """Lift–carry–place: straight up from ``start`` to ``carry_z``, across, and down to ``end`` (ablation
    ``no_path_guidance``, which keeps only the imagined track's final point ``end``)."""
    s, e = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    z = max(carry_z, s[2], e[2])
    return np.array([s, [s[0], s[1], z], [e[0], e[1], z], e])


def grid_candidates(width: int, height: int, cells: int) -> np.ndarray:
    """Centres of a ``cells`` x ``cells`` grid over the image, continuous pixel coordinates (M, 2)."""
    u = (np.arange(cells) + 0.5) * width / cells
    v = (np.arange(cells) + 0.5) * height / cells
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def static_waypoints(
    start: np.ndarray,
    end: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_base_cam: np.ndarray,
    *,
    cells: int = 8,
    carry_height: float = 0.15,
    lift_height: float = 0.12,
) -> tuple[np.ndarray, dict[str, list[float]]]:
    """Ablation ``no_fdp`` (MOKA-style): the object path from a waypoint picked on the current image.

    The object's and the destination's base points are projected into the observation; the candidate of a grid over
    the image nearest to the midpoint of the two pixels is the waypoint (MOKA asks a VLM to pick a cell; this is its
    geometric equivalent). It is lifted with the observation's depth there (the visible surface under the waypoint)
    and raised by ``carry_height``. Returns (path [start, lifted start, waypoint, end], the chosen pixels for
    the artifacts).
    """
    s, e = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    T_cam_base = np.linalg.inv(T_base_cam)
    uv = project(transform_points(T_cam_base, np.stack([s, e])), K)
    h, w = depth.shape
    cand = grid_candidates(w, h, cells)
    mid = uv.mean(axis=0)
    pick = cand[np.argmin(np.linalg.norm(cand - mid, axis=1))]
    z = read_depth(depth, pick, None, window=3)
    lifted_start = s + [0.0, 0.0, lift_height]
    if np.isfinite(z):
        surface = transform_points(T_base_cam, backproject(pick[None], np.array([z]), K))[0]
        waypoint = surface + [0.0, 0.0, carry_height]
    else:
        waypoint = (lifted_start + e) / 2
        waypoint[2] = max(lifted_start[2], e[2])
    info = {"object_px": uv[0].tolist(), "destination_px": uv[1].tolist(), "waypoint_px": pick.tolist()}
    return np.array([s, lifted_start, waypoint, e]), info
