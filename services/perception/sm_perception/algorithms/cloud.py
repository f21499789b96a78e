"""Depth images to point clouds, and back to pixels.

Depth is float32 metres along the camera z axis, 0 (or NaN) where the sensor has no return: such pixels are masked out
of every cloud, never treated as points at the camera centre.
"""

from __future__ import annotations

import numpy as np


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Pixels with a usable sensor return: finite and positive."""
    return np.isfinite(depth) & (depth > 0)


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None, stride: int = 1):
    """Camera-frame points (N, 3) of the valid pixels, and their pixel indices (N, 2) as (v, u).

    Pinhole model with the contracts' pixel convention: pixel (u, v) has its centre at (u + 0.5, v + 0.5), so
    x = (u + 0.5 - cx) z / fx; ``project`` below is its inverse.
    """
    h, w = depth.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[::stride, ::stride]
    keep = valid_depth(z)
    if mask is not None:
        keep &= mask[::stride, ::stride]
    v, u, z = v[keep], u[keep], z[keep].astype(np.float64)
    x = (u + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v + 0.5 - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), np.stack([v, u], axis=1)


def to_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform to (N, 3) points (e.g. ``T_base_cam``: camera -> base)."""
    return points @ T[:3, :3].T + T[:3, 3]


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) -> pixel indices (N, 2) as continuous (u, v): ``round`` gives the pixel."""
    z = points_cam[:, 2]
    u = K[0, 0] * points_cam[:, 0] / z + K[0, 2] - 0.5
    v = K[1, 1] * points_cam[:, 1] / z + K[1, 2] - 0.5
    return np.stack([u, v], axis=1)
