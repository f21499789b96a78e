"""Ramer–Douglas–Peucker simplification of the imagined object track (paper, FDP: "the track is simplified to sparse
waypoints with RDP")."""

from __future__ import annotations

import numpy as np


def _line_distances(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Distance of each point to the infinite line through its row of ``start`` and ``end`` (all (M, D)).

    Where start == end the distance to ``start`` is used, as the ``rdp`` package's ``pldist`` does; the arithmetic
    follows ``pldist`` so that threshold comparisons come out the same.
    """
    seg = end - start
    rel = start - points
    if points.shape[1] == 2:
        num = np.abs(seg[:, 0] * rel[:, 1] - seg[:, 1] * rel[:, 0])
    else:
        c = np.cross(seg, rel)
        num = np.sqrt(np.sum(c * c, axis=1))
    seg_len = np.sqrt(np.sum(seg * seg, axis=1))
    degenerate = seg_len == 0
    out = np.divide(num, seg_len, out=np.zeros_like(num), where=~degenerate)
    if degenerate.any():
        out[degenerate] = np.sqrt(np.sum(rel[degenerate] ** 2, axis=1))
    return out


def rdp(points: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a polyline with Ramer–Douglas–Peucker; return ``(simplified, kept_indices)``.

    A point between the ends of a span is kept when its distance to the chord exceeds ``epsilon``; the farthest one
    (first on ties) splits the span in two (paper, FDP: the dense track is simplified to sparse waypoints with RDP).
    The split tree is processed level by level with an explicit work list: every open span of a level is handled in
    one vectorised pass, so there is no recursion and no per-span Python loop. A span's split does not depend on the
    order spans are visited, so the result equals the recursive definition (and the ``rdp`` package).
    The endpoints are always kept. ``kept_indices`` are ascending indices into ``points``, so the frame of each
    waypoint (and its depth) can be looked up.

    points: (N, 2) or (N, 3); epsilon: same units as the points, >= 0.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must be (N, 2) or (N, 3), got shape {pts.shape}")
    if not np.isfinite(epsilon) or epsilon < 0:
        raise ValueError(f"epsilon must be finite and >= 0, got {epsilon}")
    n = len(pts)
    if n <= 2:
        return pts.copy(), np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    lo = np.array([0])
    hi = np.array([n - 1])
    while lo.size:
        open_ = hi - lo >= 2
        lo, hi = lo[open_], hi[open_]
        if not lo.size:
            break
        counts = hi - lo - 1
        offsets = np.concatenate(([0], np.cumsum(counts)[:-1]))
        span = np.repeat(np.arange(lo.size), counts)
        interior = np.arange(span.size) - offsets[span] + lo[span] + 1
        d = _line_distances(pts[interior], pts[lo[span]], pts[hi[span]])
        dmax = np.maximum.reduceat(d, offsets)
        first = np.where(d == dmax[span], np.arange(d.size), d.size)
        split = interior[np.minimum.reduceat(first, offsets)]
        cut = dmax > epsilon
        keep[split[cut]] = True
        lo = np.concatenate((lo[cut], split[cut]))
        hi = np.concatenate((split[cut], hi[cut]))
    idx = np.flatnonzero(keep)
    return pts[idx], idx
