"""What appeared between two depth images of a fixed camera: the verifier's change evidence.

A pick-and-place seen by the same camera before and after the motion (the arm at home in both) changes the depth only
where something moved: where the target was, the surface behind it now shows (farther), and where it came to rest,
its own surface (nearer). ``appeared_points`` returns the base-frame points of the nearer part, cleaned of the
one-pixel rims a depth edge leaves when anything shifts by a millimetre.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from supermimic.geometry.lift import depth_to_points


@dataclass(frozen=True)
class ChangeParams:
    nearer_m: float = 0.015  # a pixel whose depth came this much nearer shows something that was not there, m (the
    #                          sensor's noise at a metre is a few mm; a real structured-light camera's, up to 1 cm)
    opening_px: int = 5  # square kernel of the morphological opening that removes edge rims, pixels
    min_region_px: int = 120  # connected appeared regions smaller than this (after the opening) are noise, pixels


def appeared_points(depth_before: np.ndarray, depth_after: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray,
                    params: ChangeParams = ChangeParams()) -> np.ndarray:
    """Base-frame points (N, 3), metres, of the pixels valid in both depth images that came nearer by more than
    ``params.nearer_m``, kept in connected regions of at least ``params.min_region_px`` after an opening. Both images
    must come from the same camera pose (the caller checks)."""
    b, a = np.asarray(depth_before, dtype=float), np.asarray(depth_after, dtype=float)
    if b.shape != a.shape:
        raise ValueError(f"depth images differ in size: {b.shape} before, {a.shape} after")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(a) & (a > 0) & np.isfinite(b) & (b > 0)
        nearer = valid & (b - a > params.nearer_m)
    k = np.ones((params.opening_px, params.opening_px), np.uint8)
    mask = cv2.morphologyEx(nearer.astype(np.uint8), cv2.MORPH_OPEN, k)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)  # an opening only removes pixels
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= params.min_region_px)
    keep = np.isin(labels, big[big > 0])
    if not keep.any():
        return np.zeros((0, 3))
    pts, _ = depth_to_points(np.where(keep, a, 0.0), K, T_base_cam)
    return pts


class DepthChange:
    """The depth evidence of one motion, from two depth images of one camera pose (base frame, metres), each part
    computed when first asked for: ``appeared`` (N, 3), the surface that came nearer (``appeared_points``), and
    ``before`` (M, 3), every valid pixel of the image before the motion (what already lay where the target was put)."""

    def __init__(self, depth_before: np.ndarray, depth_after: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray,
                 params: ChangeParams = ChangeParams()) -> None:
        self._b, self._a = np.asarray(depth_before, dtype=float), np.asarray(depth_after, dtype=float)
        if self._b.shape != self._a.shape:
            raise ValueError(f"depth images differ in size: {self._b.shape} before, {self._a.shape} after")
        self._K, self._T, self._params = K, T_base_cam, params

    @property
    def shape(self) -> tuple[int, ...]:
        """The depth images' size (H, W)."""
        return self._a.shape

    def surface(self, mask: np.ndarray, after: bool = True, erode_px: int = 1) -> np.ndarray:
        """Base-frame points (N, 3), metres, of ``mask``'s pixels (H x W, the images' size) in the depth image after
        the motion (``after``) or before it. The mask is first eroded by ``erode_px`` pixels: a segment's rim pixels
        often lie on what is behind it (a bin's floor behind a thing lying across its wall)."""
        m = np.asarray(mask, bool)
        if m.shape != self._a.shape:
            raise ValueError(f"mask is {m.shape}, the depth images {self._a.shape}")
        if erode_px > 0:
            k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
            m = cv2.erode(m.astype(np.uint8), k).astype(bool)
        return depth_to_points(np.where(m, self._a if after else self._b, 0.0), self._K, self._T)[0]

    @cached_property
    def appeared(self) -> np.ndarray:
        return appeared_points(self._b, self._a, self._K, self._T, self._params)

    @cached_property
    def before(self) -> np.ndarray:
        return depth_to_points(self._b, self._K, self._T)[0]


def surface_top(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, percentile: float = 98.0) -> float | None:
    """The height (z, m) of the highest surface among ``points`` over the x/y box (``lo``, ``hi``), as their
    ``percentile``-th z (a few stray pixels at depth edges do not raise it); None with no point there."""
    if not len(points):
        return None
    over = np.all((points[:, :2] >= lo[:2]) & (points[:, :2] <= hi[:2]), axis=1)
    return float(np.percentile(points[over, 2], percentile)) if over.any() else None


@dataclass(frozen=True)
class KeptParams:
    """When what a verified step left in view is gone: the loop's check that a later motion did not undo it."""

    farther_m: float = 0.01  # a pixel whose depth fell away by more than this no longer shows what lay there, m (the
    #                          thinnest thing a step moves, an eraser lying flat, is 2 cm high; sensor noise, mm)
    gone_share: float = 0.5  # what lay in a region is gone when more than this share of its pixels fell away: a thing
    #                          nudged by a centimetre uncovers a sliver of its region, one carried off uncovers it all
    erode_px: int = 2  # the region's rim is left out, pixels: a millimetre's shift flips the depth at an edge
    min_pixels: int = 30  # a region with fewer valid pixels than this (after the erosion) cannot be judged


def fallen_away(depth_since: np.ndarray, depth_now: np.ndarray, region: np.ndarray,
                params: KeptParams = KeptParams()) -> tuple[float, int]:
    """(the share of ``region``'s pixels whose depth fell away by more than ``params.farther_m`` between two depth
    images of one camera pose, the number of pixels judged). ``region`` (bool, H x W) is where something lay in
    ``depth_since``, its rim eroded by ``params.erode_px``; pixels without a return in either image are not judged.
    Something put on it or in front of it later only comes nearer: what falls away is uncovered."""
    s, n = np.asarray(depth_since, dtype=float), np.asarray(depth_now, dtype=float)
    if s.shape != n.shape or region.shape != s.shape:
        raise ValueError(f"sizes differ: depth {s.shape} then, {n.shape} now, region {region.shape}")
    r = region.astype(np.uint8)
    if params.erode_px > 0:
        r = np.asarray(cv2.erode(r, np.ones((2 * params.erode_px + 1,) * 2, np.uint8)), np.uint8)
    with np.errstate(invalid="ignore"):
        judged = r.astype(bool) & np.isfinite(s) & (s > 0) & np.isfinite(n) & (n > 0)
        fell = judged & (n - s > params.farther_m)
    count = int(judged.sum())
    return (float(fell.sum()) / count if count else 0.0), count
