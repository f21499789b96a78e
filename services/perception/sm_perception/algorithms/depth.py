"""Video depth: relative-to-metric alignment (RIGVid) and the reference backend's scale-cue depth.

``align_depth`` is the alignment both backends use: a relative depth map D_rel (known up to scale and shift) becomes
metric by the least-squares fit  min_{a,b} sum_{i in S} (a D_rel(i) + b - D_ref(i))^2  over the static pixels S of
frame 0 that have a valid sensor return (zeros and NaNs are masked out of S, never fitted).

``scale_cue_depth`` is the reference backend's depth video. Cue: the static background keeps frame 0's sensor depth;
the tracked object, moving rigidly and seen under a pinhole camera, appears s_t times larger when it is s_t times
closer, so its depth per frame is z_t = z_0 / s_t, with z_0 its sensor depth in frame 0. Limits: the cue holds for a
translation along the line of sight; it ignores out-of-plane rotation and the perspective change of an object that is
deep relative to its distance, treats the whole object as one depth ratio, and the background where the object left
is filled by inpainting the sensor depth (the table behind the object is not observed).
"""

from __future__ import annotations

import cv2
import numpy as np

from .cloud import valid_depth


def align_depth(relative: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
    """Scale a and shift b minimising sum (a relative + b - reference)^2 over ``mask`` and valid pixels of both.

    Raises ``ValueError`` if fewer than 10 pixels are usable or ``relative`` is constant over them.
    """
    if relative.shape != reference.shape:
        raise ValueError(f"relative depth {relative.shape} and reference depth {reference.shape} differ in size")
    use = valid_depth(reference) & np.isfinite(relative)
    if mask is not None:
        use &= mask
    x, y = relative[use].astype(np.float64), reference[use].astype(np.float64)
    if x.size < 10:
        raise ValueError(f"only {x.size} static pixels with valid depth; cannot align")
    A = np.stack([x, np.ones_like(x)], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    if not np.isfinite(a) or np.ptp(x) == 0:
        raise ValueError("relative depth is constant over the static pixels; cannot align")
    return float(a), float(b)


def apply_alignment(relative: np.ndarray, scale: float, shift: float) -> np.ndarray:
    """Metric depth a D_rel + b, with non-positive or non-finite results marked invalid (0)."""
    d = scale * relative.astype(np.float32) + shift
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def inpaint_depth(depth: np.ndarray, hole: np.ndarray, radius: int = 5) -> np.ndarray:
    """Fill ``hole`` (and invalid pixels inside it) from the surrounding valid depth by Telea inpainting."""
    fill = (hole | ~valid_depth(depth)).astype(np.uint8)
    out = cv2.inpaint(np.where(valid_depth(depth), depth, 0).astype(np.float32), fill, radius, cv2.INPAINT_TELEA)
    # keep the sensor's holes outside the object region invalid: only the vacated region is filled
    return np.where(hole | valid_depth(depth), out, 0.0).astype(np.float32)


def scale_cue_depth(
    reference: np.ndarray,
    mask0: np.ndarray,
    poses: list[tuple[np.ndarray, float, float] | None],
    c0: np.ndarray,
) -> np.ndarray:
    """Depth per frame (T, H, W) from frame 0's sensor depth and the object's tracked similarity per frame.

    ``poses[t]`` is (centroid (u, v), scale s_t, angle) of the object in frame t, or None when it was lost there (that
    frame then shows the background only). See the module docstring for the cue and its limits.
    """
    from .track import similarity

    h, w = reference.shape
    obj = np.where(mask0 & valid_depth(reference), reference, 0.0).astype(np.float32)
    background = inpaint_depth(reference, cv2.dilate(mask0.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool))
    out = np.empty((len(poses), h, w), dtype=np.float32)
    for t, pose in enumerate(poses):
        out[t] = background
        if pose is None:
            continue
        c, s, a = pose
        M = similarity(c0, np.asarray(c, float), s, a)
        warped = cv2.warpAffine(obj, M, (w, h), flags=cv2.INTER_NEAREST)
        on = warped > 0
        out[t][on] = warped[on] / s
    return out
