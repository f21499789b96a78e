"""Path refinement (paper, Action Executor): minimise w_s·C_smooth + w_c·C_coll over the 3D waypoints, with
C_smooth = Σ_m (1 - cos θ_m) over the angles between consecutive segments and
C_coll = Σ_m (min_j ||p_m - o_j|| + φ)⁻¹ over obstacle points o_j from a KD-tree, by a gradient-based local solver.

Additions to the paper's cost, each with its own weight (see :class:`RefineWeights`):
- ``clearance``: Σ max(0, φ - d_m)² / φ², a hinge that makes φ a clearance (the paper's term alone is bounded by 1/φ
  and never forces a distance);
- ``fidelity``: Σ ||p_m - p_m⁰||² / h², keeps the imagined path's shape (path guidance) instead of collapsing to the
  chord; h is the densification step;
- ``spacing``: Σ ||p_{m+1} - p_m||² / h², an elastic band that keeps the dense points evenly spread so the angles stay
  defined;
- ``endpoint``: ||p_0 - a||² + ||p_N - b||² (over h²) when the endpoints are not held fixed exactly.
Initialisation: dense points closer than 1.2·φ to an obstacle are first raised until clear, with ramps on both sides
(tabletop clutter is passed over), so the local solver starts in free space.
Obstacles farther than ``cutoff`` are ignored (their distance is capped), so the cloud is cropped to the path's
neighbourhood and reduced to one point per ``voxel`` before the KD-tree (scipy cKDTree) is built, once per call; the
hinge and the reported clearance add the voxel's half diagonal, so clearances hold for the raw points. Workspace
bounds are box bounds of the solver (scipy L-BFGS-B with the analytic gradient).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # optional: without it the solver runs on the BLAS's default threads
    ThreadpoolController = None

_blas: Any = None


def single_thread_blas() -> contextlib.AbstractContextManager[Any]:
    """L-BFGS-B calls BLAS on vectors of a few hundred entries, where a multi-threaded BLAS on a busy machine spends
    ten times the work in thread hand-offs; run the solver on one BLAS thread."""
    global _blas
    if ThreadpoolController is None:
        return contextlib.nullcontext()
    if _blas is None:
        _blas = ThreadpoolController()  # after scipy is imported, so its BLAS is found
    return _blas.limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class RefineWeights:
    """w_s and w_c of the paper, plus the weights of the added terms (see the module docstring)."""

    smooth: float = 1.0
    collision: float = 0.02
    clearance: float = 50.0
    fidelity: float = 0.003
    spacing: float = 0.2
    endpoint: float = 100.0


@dataclass
class RefineResult:
    """The refined dense path and how it was obtained. Distances in metres, base frame."""

    path: np.ndarray
    initial: np.ndarray
    cost_initial: float
    cost_final: float
    min_clearance: float
    in_workspace: bool
    iterations: int
    converged: bool


def densify(points: np.ndarray, step: float, max_points: int = 400) -> np.ndarray:
    """Resample a polyline at (at most) ``step`` spacing, keeping every original vertex, so collision is checked along
    the segments and not only at the waypoints."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return p.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    total = float(seg.sum())
    step = max(step, total / max(max_points - 1, 1), 1e-9)
    out = [p[:1]]
    for a, b, length in zip(p[:-1], p[1:], seg, strict=True):
        n = max(int(np.ceil(length / step)), 1)
        t = (np.arange(1, n + 1) / n)[:, None]
        out.append(a + t * (b - a))
    return np.concatenate(out)


def voxel_downsample(points: np.ndarray, voxel: float, lo: np.ndarray | None = None,
                     hi: np.ndarray | None = None) -> np.ndarray:
    """One point (the voxel's centre) per occupied ``voxel``-sized cube; distances change by at most voxel·√3/2.

    Besides shrinking the tree, this removes the exact duplicate coordinates of planar faces that make a KD-tree's
    queries tens of times slower."""
    if voxel <= 0 or not len(points):
        return points
    if lo is None or hi is None:
        lo, hi = points.min(axis=0), points.max(axis=0)
    base = np.floor(np.asarray(lo) / voxel)
    # points lie in [lo, hi] (the caller cropped to it); the spare cell absorbs rounding at the top edge, and
    # truncation toward zero absorbs it at the bottom
    k = (points * (1.0 / voxel) - base).astype(np.int64)
    span = np.floor(np.asarray(hi) / voxel).astype(np.int64) - base.astype(np.int64) + 2
    flat = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
    if int(np.prod(span)) <= 64_000_000:
        # occupancy grid: a scatter and a scan, no sort
        occ = np.zeros(int(np.prod(span)), dtype=bool)
        occ[flat] = True
        u = np.flatnonzero(occ)
    else:
        u = np.unique(flat)
    cells = np.stack(np.unravel_index(u, tuple(int(x) for x in span)), axis=1)
    return (cells + base + 0.5) * voxel


def turning_angles(path: np.ndarray) -> np.ndarray:
    """θ_m between consecutive segments (radians); zero-length segments are skipped."""
    p = np.asarray(path, dtype=float)
    s = np.diff(p, axis=0)
    s = s[np.linalg.norm(s, axis=1) > 1e-12]
    if len(s) < 2:
        return np.zeros(0)
    a, b = s[:-1], s[1:]
    c = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.arccos(np.clip(c, -1.0, 1.0))


def _as_bounds(workspace: object) -> tuple[np.ndarray, np.ndarray] | None:
    if workspace is None:
        return None
    if hasattr(workspace, "min") and hasattr(workspace, "max"):
        lo, hi = np.asarray(workspace.min, dtype=float), np.asarray(workspace.max, dtype=float)  # type: ignore[attr-defined]
    else:
        lo, hi = (np.asarray(v, dtype=float) for v in workspace)  # type: ignore[attr-defined]
    return lo, hi


class PathProblem:
    """The refinement problem on one dense path: variables, bounds and the cost with its analytic gradient.

    Built once per call: crops the obstacle cloud, applies the exclusions and builds the KD-tree. ``cost(x)`` returns
    (J, ∇J) for the flattened free points ``x``.
    """

    def __init__(
        self,
        waypoints: np.ndarray,
        obstacle_cloud: np.ndarray,
        weights: RefineWeights,
        phi: float,
        workspace: object = None,
        fixed_endpoints: bool = True,
        *,
        step: float = 0.01,
        cutoff: float = 0.15,
        voxel: float = 0.005,
        exclude_mask: np.ndarray | None = None,
        exclude_points: np.ndarray | None = None,
        exclude_radius: float = 0.0,
        lift_clear: bool = True,
    ) -> None:
        if phi <= 0:
            raise ValueError(f"phi must be > 0, got {phi}")
        wp = np.asarray(waypoints, dtype=float).reshape(-1, 3)
        if len(wp) < 2 or not np.all(np.isfinite(wp)):
            raise ValueError("waypoints must be at least two finite 3D points")
        self.w, self.phi, self.cutoff, self.fixed = weights, float(phi), float(cutoff), fixed_endpoints
        self.h = float(step)
        self.voxel = float(voxel)
        self.slack = float(voxel) * np.sqrt(3.0) / 2 if voxel > 0 else 0.0  # voxel centre to any point inside
        self.start, self.end = wp[0].copy(), wp[-1].copy()
        dense = densify(wp, step)
        self.bounds_box = _as_bounds(workspace)
        if self.bounds_box is not None:
            dense = np.clip(dense, *self.bounds_box)
            dense[0], dense[-1] = (wp[0], wp[-1]) if fixed_endpoints else (dense[0], dense[-1])
        self.tree = self._build_tree(dense, obstacle_cloud, exclude_mask, exclude_points, exclude_radius)
        if lift_clear and self.tree is not None:
            dense = self._lift_clear(dense)
        self.initial = dense
        self.x0 = (dense[1:-1] if fixed_endpoints else dense).ravel().copy()
        self.ref = dense.copy()
        self.bounds: list[tuple[float, float]] | None = None
        if self.bounds_box is not None:
            lo, hi = self.bounds_box
            n = len(self.x0) // 3
            self.bounds = list(zip(np.tile(lo, n), np.tile(hi, n), strict=True))

    def _build_tree(self, dense: np.ndarray, cloud: np.ndarray, exclude_mask: np.ndarray | None,
                    exclude_points: np.ndarray | None, exclude_radius: float) -> cKDTree | None:
        o = np.asarray(cloud, dtype=float).reshape(-1, 3)
        # obstacles beyond cutoff of the path's box (plus room for the path to move) never matter; NaN fails too
        margin = self.cutoff + 0.1
        lo, hi = dense.min(axis=0) - margin, dense.max(axis=0) + margin
        if self.bounds_box is not None:
            lo, hi = np.maximum(lo, self.bounds_box[0] - self.cutoff), np.minimum(hi, self.bounds_box[1] + self.cutoff)
        keep = (o[:, 0] >= lo[0]) & (o[:, 0] <= hi[0])
        for axis in (1, 2):
            keep &= (o[:, axis] >= lo[axis]) & (o[:, axis] <= hi[axis])
        if exclude_mask is not None:
            keep &= ~np.asarray(exclude_mask, dtype=bool).reshape(-1)
        o = voxel_downsample(o[keep], self.voxel, lo, hi)
        if exclude_points is not None and exclude_radius > 0 and len(o):
            ex = np.asarray(exclude_points, dtype=float).reshape(-1, 3)
            if len(ex):
                d, _ = cKDTree(ex).query(o, k=1, distance_upper_bound=exclude_radius)
                o = o[~np.isfinite(d)]
        self.obstacles = o
        return cKDTree(o) if len(o) else None

    def nearest(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (capped at ``cutoff``, inf beyond) and offset p - o to the nearest obstacle."""
        if self.tree is None:
            return np.full(len(pts), np.inf), np.zeros_like(pts)
        d, j = self.tree.query(pts, k=1, distance_upper_bound=self.cutoff)
        near = np.isfinite(d)
        off = np.zeros_like(pts)
        off[near] = pts[near] - self.obstacles[j[near]]
        return d, off

    def _lift_clear(self, dense: np.ndarray) -> np.ndarray:
        """Initialisation: raise the points that are within φ of an obstacle until they clear it (tabletop clutter is
        passed over), with a ramp on both sides, so the local solver starts in the free space."""
        p = dense.copy()
        free = slice(1, -1) if self.fixed else slice(None)
        top = self.bounds_box[1][2] if self.bounds_box is not None else np.inf
        target = 1.2 * self.phi + self.slack
        raise_z = np.zeros(len(p))
        for _ in range(200):
            d, _ = self.nearest(p)
            bad = np.zeros(len(p), dtype=bool)
            bad[free] = (d < target)[free] & (p[free, 2] < top)
            if not bad.any():
                break
            raise_z[bad] += 0.01
            p[bad, 2] = np.minimum(p[bad, 2] + 0.01, top)
        if raise_z.any():
            # ramp: each point rises at least as much as its neighbours within the ramp length minus the distance
            ramp = int(np.ceil(2 * self.phi / self.h)) + 1
            pos = np.arange(len(p))
            r = np.max(raise_z[None, :] * np.clip(1 - np.abs(pos[:, None] - pos[None, :]) / (ramp + 1), 0, 1), axis=1)
            r[0] = r[-1] = 0.0 if self.fixed else r[0]
            p = dense.copy()
            p[:, 2] = np.minimum(dense[:, 2] + r, max(top, dense[:, 2].max()))
            if self.fixed:
                p[0], p[-1] = dense[0], dense[-1]
        return p

    def full(self, x: np.ndarray) -> np.ndarray:
        inner = x.reshape(-1, 3)
        return np.vstack([self.start, inner, self.end]) if self.fixed else inner

    def cost(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        w, phi, h = self.w, self.phi, self.h
        p = self.full(x)
        g = np.zeros_like(p)
        # C_smooth = Σ (1 - cos θ_m) over consecutive segments a = p_m - p_{m-1}, b = p_{m+1} - p_m
        s = np.diff(p, axis=0)
        ln = np.sqrt(np.sum(s * s, axis=1) + 1e-18)
        a, b, la, lb = s[:-1], s[1:], ln[:-1, None], ln[1:, None]
        cos = np.sum(a * b, axis=1, keepdims=True) / (la * lb)
        j_smooth = float(np.sum(1.0 - cos))
        dca = b / (la * lb) - cos * a / la**2
        dcb = a / (la * lb) - cos * b / lb**2
        g[:-2] += w.smooth * dca
        g[1:-1] += w.smooth * (dcb - dca)
        g[2:] -= w.smooth * dcb
        # C_coll = Σ (min_j ||p_m - o_j|| + φ)⁻¹ (distance capped at the cutoff) and the clearance hinge
        d, off = self.nearest(p)
        near = np.isfinite(d)
        dc = np.where(near, d, self.cutoff)
        j_coll = float(np.sum(1.0 / (dc + phi)))
        unit = np.zeros_like(p)
        unit[near] = off[near] / np.maximum(d[near], 1e-12)[:, None]
        viol = np.maximum(phi + self.slack - dc, 0.0)
        j_clear = float(np.sum(viol**2)) / phi**2
        dd = -w.collision / (dc + phi) ** 2 - w.clearance * 2.0 * viol / phi**2
        g += dd[:, None] * unit
        # fidelity to the imagined path and elastic spacing (both per h² so they do not depend on units of the step)
        dev = p - self.ref
        j_fid = float(np.sum(dev * dev)) / h**2
        g += w.fidelity * 2.0 * dev / h**2
        j_sp = float(np.sum(s * s)) / h**2
        gs = w.spacing * 2.0 * s / h**2
        g[:-1] -= gs
        g[1:] += gs
        total = w.smooth * j_smooth + w.collision * j_coll + w.clearance * j_clear + w.fidelity * j_fid
        total += w.spacing * j_sp
        if not self.fixed:
            ea, eb = p[0] - self.start, p[-1] - self.end
            total += w.endpoint * float(ea @ ea + eb @ eb) / h**2
            g[0] += w.endpoint * 2.0 * ea / h**2
            g[-1] += w.endpoint * 2.0 * eb / h**2
            return total, g.ravel()
        return total, g[1:-1].ravel()

    def value(self, x: np.ndarray) -> float:
        return self.cost(x)[0]

    def min_clearance(self, path: np.ndarray) -> float:
        """Smallest distance from the path (densified at half the step) to a raw obstacle point, as a lower bound
        (voxel distance minus the half diagonal), capped at ``cutoff``."""
        d, _ = self.nearest(densify(path, self.h / 2, max_points=4000))
        d = np.where(np.isfinite(d), d - self.slack, self.cutoff)
        return float(d.min()) if len(d) else float("inf")

    def inside(self, path: np.ndarray, tol: float = 1e-6) -> bool:
        """Every free point inside the workspace (fixed endpoints are the caller's)."""
        if self.bounds_box is None:
            return True
        lo, hi = self.bounds_box
        free = path[1:-1] if self.fixed else path
        return bool(np.all(free >= lo - tol) and np.all(free <= hi + tol))


def refine_path(
    waypoints: np.ndarray,
    obstacle_cloud: np.ndarray,
    weights: RefineWeights | None = None,
    phi: float = 0.04,
    workspace: object = None,
    fixed_endpoints: bool = True,
    *,
    step: float = 0.01,
    cutoff: float = 0.15,
    voxel: float = 0.005,
    exclude_mask: np.ndarray | None = None,
    exclude_points: np.ndarray | None = None,
    exclude_radius: float = 0.0,
    max_iter: int = 100,
) -> RefineResult:
    """Refine 3D waypoints (base frame, m) against an obstacle cloud (M, 3) by minimising
    w_s·Σ(1 - cos θ_m) + w_c·Σ(min_j ||p_m - o_j|| + φ)⁻¹ (paper, Action Executor) plus the terms of the module
    docstring, with L-BFGS-B and the analytic gradient.

    The path is densified at ``step`` first; ``workspace`` is a ``Box3D`` or ``(lo, hi)`` and bounds every point;
    ``fixed_endpoints`` holds the first and last waypoint exactly. Obstacles are dropped where ``exclude_mask`` is
    True and within ``exclude_radius`` of ``exclude_points`` (the carried object and the gripper).
    """
    problem = PathProblem(
        waypoints, obstacle_cloud, weights or RefineWeights(), phi, workspace, fixed_endpoints, step=step,
        cutoff=cutoff, voxel=voxel, exclude_mask=exclude_mask, exclude_points=exclude_points,
        exclude_radius=exclude_radius,
    )
    c0 = problem.value(problem.x0)
    if problem.x0.size == 0:
        path = problem.full(problem.x0)
        return RefineResult(path, problem.initial, c0, c0, problem.min_clearance(path), problem.inside(path), 0, True)
    with single_thread_blas():
        res = minimize(problem.cost, problem.x0, jac=True, method="L-BFGS-B", bounds=problem.bounds,
                       options={"maxiter": max_iter})
    x = res.x if res.fun <= c0 else problem.x0
    path = problem.full(x)
    return RefineResult(
        path=path,
        initial=problem.initial,
        cost_initial=float(c0),
        cost_final=float(min(res.fun, c0)),
        min_clearance=problem.min_clearance(path),
        in_workspace=problem.inside(path),
        iterations=int(res.nit),
        converged=bool(res.success),
    )
