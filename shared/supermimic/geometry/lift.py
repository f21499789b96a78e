"""Lifting the 2D waypoints to 3D (paper, FDP: per-frame metric depth, back-projection with the camera intrinsics,
transform to the robot base frame).

Pixel convention (the one of ``supermimic.contracts``): ``uv`` are continuous image coordinates, u to the right, v
down; the integer pixel (i, j) covers [i, i+1) x [j, j+1) and its centre is (i + 0.5, j + 0.5). ``K`` maps a camera
point (x, y, z) to continuous coordinates u = fx·x/z + cx, v = fy·y/z + cy (for an ideal camera cx = W/2, cy = H/2).
Depth is camera z in metres; 0, NaN, inf and negative values are invalid.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from supermimic.contracts import CameraIntrinsics


def intrinsics_matrix(K: np.ndarray | CameraIntrinsics) -> np.ndarray:
    """3x3 K from an array or the contract model."""
    m = K.matrix() if isinstance(K, CameraIntrinsics) else np.asarray(K, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {m.shape}")
    return m


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K for the same camera at an image resized by (sx, sy); exact in continuous coordinates (edges map to edges)."""
    out = np.array(K, dtype=float)
    out[0] *= sx
    out[1] *= sy
    out[2] = [0.0, 0.0, 1.0]
    return out


def backproject(uv: np.ndarray, z: np.ndarray, K: np.ndarray | CameraIntrinsics) -> np.ndarray:
    """Inverse OpenCV pinhole: X = z·K⁻¹[u, v, 1]ᵀ (paper, FDP lifting step). uv (N, 2) continuous, z (N,) metres ->
    camera-frame points (N, 3), metres."""
    k = intrinsics_matrix(K)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    z = np.asarray(z, dtype=float).reshape(-1)
    x = (uv[:, 0] - k[0, 2] - k[0, 1] * (uv[:, 1] - k[1, 2]) / k[1, 1]) / k[0, 0] * z
    y = (uv[:, 1] - k[1, 2]) / k[1, 1] * z
    return np.stack([x, y, z], axis=1)


def project(points_cam: np.ndarray, K: np.ndarray | CameraIntrinsics) -> np.ndarray:
    """OpenCV pinhole u = K X / z; camera points (N, 3) -> continuous uv (N, 2)."""
    k = intrinsics_matrix(K)
    p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    q = p @ k.T
    return q[:, :2] / q[:, 2:3]


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform to (N, 3) points (``T_base_cam`` takes camera points to the base frame)."""
    t = np.asarray(T, dtype=float)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return p @ t[:3, :3].T + t[:3, 3]


def depth_to_points(depth: np.ndarray, K: np.ndarray | CameraIntrinsics, T_base_cam: np.ndarray | None = None,
                    stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every valid pixel of a depth image (H, W metres) at pixel centres.

    Returns (points (M, 3), flat pixel indices (M,) into the H x W image) so callers can drop masked pixels. Points are
    in the base frame when ``T_base_cam`` is given, else the camera frame. ``stride`` subsamples rows and columns.
    """
    d = np.asarray(depth, dtype=float)
    h, w = d.shape
    rows = np.arange(0, h, stride)
    cols = np.arange(0, w, stride)
    sub = d[np.ix_(rows, cols)]
    valid = np.isfinite(sub) & (sub > 0)
    r, c = np.nonzero(valid)
    vv, uu = rows[r], cols[c]
    uv = np.stack([uu + 0.5, vv + 0.5], axis=1)
    pts = backproject(uv, sub[r, c], K)
    if T_base_cam is not None:
        pts = transform_points(T_base_cam, pts)
    return pts, vv * w + uu


def read_depth(depth: np.ndarray, uv: np.ndarray, mask: np.ndarray | None = None, window: int = 2) -> float:
    """Robust depth of one waypoint: the median of the valid pixels of ``mask`` (the object's pixels in that frame) or,
    without a usable mask, of the (2·window+1)² pixels around the pixel containing ``uv``. NaN when none is valid.

    The median ignores the mask's edge pixels that fall on the background, and invalid (0/NaN) sensor pixels.
    """
    d = np.asarray(depth)
    if mask is not None and mask.shape == d.shape:
        vals = d[mask]
        vals = vals[np.isfinite(vals) & (vals > 0)]
        if vals.size:
            return float(np.median(vals))
    h, w = d.shape
    u, v = int(np.floor(uv[0])), int(np.floor(uv[1]))
    if not (-window <= u < w + window and -window <= v < h + window):
        return float("nan")
    patch = d[max(v - window, 0) : min(v + window + 1, h), max(u - window, 0) : min(u + window + 1, w)]
    vals = patch[np.isfinite(patch) & (patch > 0)]
    return float(np.median(vals)) if vals.size else float("nan")


def lift_to_3d(
    track_px: np.ndarray,
    frame_indices: Sequence[int] | np.ndarray,
    depth_video: np.ndarray,
    K: np.ndarray | CameraIntrinsics,
    T_base_cam: np.ndarray,
    masks: Sequence[np.ndarray | None] | None = None,
    *,
    depth_indices: Sequence[int] | np.ndarray | None = None,
    window: int = 2,
    reference_point: np.ndarray | None = None,
) -> np.ndarray:
    """Lift 2D waypoints to base-frame 3D points: p_base = T_base_cam · z·K⁻¹[u, v, 1]ᵀ (paper, FDP: "each waypoint
    is lifted to 3D with the camera intrinsics").

    track_px (N, 2): continuous pixel coordinates of the object in frame ``frame_indices[i]`` of the imagined video.
    depth_video (T, H, W): metres; ``depth_video[j]`` is video frame ``depth_indices[j]`` (frame j when omitted).
    A waypoint whose frame has no depth uses the nearest frame that has. ``masks[i]`` (H, W bool), when given, is
    the object's mask in that frame and the depth is its median (see :func:`read_depth`).

    What the point is: the median depth is the depth of the object's *visible surface*, and the track's pixel is its
    image centroid, so the lifted point sits on the camera-facing surface, not at the object's 3D centre, and the
    offset between the two depends on the object's size and the view, not on time (the object is carried rigidly).
    With ``reference_point`` (the object's base-frame centroid at frame 0 as measured on the sensor, e.g.
    ``SceneObject.centroid``) that constant offset is removed: every point is translated so that the first valid
    point equals ``reference_point``. The result is then the path of the object's centroid, which
    :func:`supermimic.geometry.pick_place.plan_pick_and_place` turns into the grip point's path by the grasp's fixed
    offset from that centroid (the grasp point is above the centroid by the object's grasp height).

    Returns (N, 3) base-frame points; rows are NaN where no valid depth was found.
    """
    uv = np.asarray(track_px, dtype=float).reshape(-1, 2)
    frames = np.asarray(frame_indices, dtype=int).reshape(-1)
    if len(frames) != len(uv):
        raise ValueError(f"{len(uv)} waypoints but {len(frames)} frame indices")
    video = np.asarray(depth_video)
    if video.ndim == 2:
        video = video[None]
    if video.ndim != 3:
        raise ValueError(f"depth_video must be (T, H, W), got {video.shape}")
    d_idx = np.arange(len(video)) if depth_indices is None else np.asarray(depth_indices, dtype=int)
    if len(d_idx) != len(video):
        raise ValueError(f"{len(video)} depth frames but {len(d_idx)} depth indices")
    if masks is not None and len(masks) != len(uv):
        raise ValueError(f"{len(uv)} waypoints but {len(masks)} masks")
    # nearest depth frame for each waypoint frame
    slot = np.abs(frames[:, None] - d_idx[None, :]).argmin(axis=1)
    z = np.array([
        read_depth(video[slot[i]], uv[i], None if masks is None else masks[i], window) for i in range(len(uv))
    ])
    pts = transform_points(T_base_cam, backproject(uv, np.where(np.isfinite(z), z, 1.0), K))
    pts[~np.isfinite(z)] = np.nan
    if reference_point is not None:
        valid = np.flatnonzero(np.isfinite(z))
        if valid.size:
            pts += np.asarray(reference_point, dtype=float) - pts[valid[0]]
    return pts


def look_at(eye: np.ndarray, target: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_base_cam`` of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target`` (base frame)."""
    z = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T
