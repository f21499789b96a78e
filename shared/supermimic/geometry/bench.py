"""Benchmark of the geometry against what a user would reach for instead. Prints a Markdown table.

Run: ``.venv/bin/python -m supermimic.geometry.bench``
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _best(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def bench_rdp(rows: list[list[str]]) -> None:
    from rdp import rdp as rdp_package

    from supermimic.geometry import rdp

    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.normal(size=(10_000, 2)), axis=0)
    ours, (_, kept) = _best(lambda: rdp(pts, 1.0), 5)
    theirs, mask = _best(lambda: rdp_package(pts, 1.0, return_mask=True), 1)
    same = np.array_equal(kept, np.flatnonzero(mask))
    rows.append(["rdp, 10k points (2D random walk, ε=1)", f"{ours * 1e3:.1f} ms", "`rdp` package (iter)",
                 f"{theirs * 1e3:.0f} ms", f"{theirs / ours:.0f}x", f"same {len(kept)} indices: {same}"])


def bench_lift(rows: list[list[str]]) -> None:
    from supermimic.geometry.lift import lift_to_3d

    rng = np.random.default_rng(1)
    h, w, n = 480, 640, 81
    K = np.array([[600.0, 0, w / 2], [0, 600.0, h / 2], [0, 0, 1]])
    depth = (1.0 + 0.01 * rng.standard_normal((n, h, w))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = 0.0
    uv = np.stack([np.linspace(100, 540, n), np.linspace(300, 200, n)], axis=1)
    masks = []
    for u, v in uv:
        m = np.zeros((h, w), bool)
        m[int(v) - 20 : int(v) + 20, int(u) - 20 : int(u) + 20] = True
        masks.append(m)
    frames = np.arange(n)
    t_win, _ = _best(lambda: lift_to_3d(uv, frames, depth, K, np.eye(4)), 3)
    t_mask, _ = _best(lambda: lift_to_3d(uv, frames, depth, K, np.eye(4), masks), 3)
    rows.append(["lift_to_3d, 81 frames 480x640, 5x5 window", f"{t_win * 1e3:.1f} ms", "", "", "", ""])
    rows.append(["lift_to_3d, 81 frames 480x640, 40x40 masks", f"{t_mask * 1e3:.1f} ms", "", "", "", ""])


def tabletop_cloud(n: int, seed: int = 2) -> np.ndarray:
    """n points on the visible faces of a cluttered tabletop (boxes between x = 0.3 and 0.6)."""
    rng = np.random.default_rng(seed)
    boxes = [((0.30, -0.15, 0.0), (0.38, -0.05, 0.12)), ((0.42, 0.0, 0.0), (0.50, 0.10, 0.08)),
             ((0.52, -0.20, 0.0), (0.60, -0.12, 0.15)), ((0.35, 0.12, 0.0), (0.45, 0.20, 0.05))]
    per = n // len(boxes)
    out = []
    for lo, hi in boxes:
        lo_, hi_ = np.asarray(lo), np.asarray(hi)
        p = rng.uniform(lo_, hi_, size=(per, 3))
        axis = rng.integers(0, 3, per)
        p[np.arange(per), axis] = np.where(rng.random(per) < 0.5, lo_[axis], hi_[axis])
        out.append(p)
    return np.concatenate(out)


def bench_refine(rows: list[list[str]]) -> None:
    from scipy.optimize import minimize

    from supermimic.geometry.refine import PathProblem, RefineWeights, refine_path, single_thread_blas

    rng = np.random.default_rng(3)
    cloud = tabletop_cloud(200_000)
    t = np.linspace(0, 1, 40)[:, None]
    wp = np.array([0.2, -0.25, 0.05]) + t * np.array([0.5, 0.45, 0.0])
    wp[:, 2] += 0.12 * np.sin(np.pi * t[:, 0])
    wp[1:-1] += rng.normal(0, 0.005, (38, 3))  # imagined-depth jitter
    ws = ([0.1, -0.4, 0.02], [0.8, 0.4, 0.45])
    weights, phi = RefineWeights(), 0.04
    refine_path(wp, cloud, weights, phi, ws)  # warm-up (thread-pool probe, imports)
    ours, res = _best(lambda: refine_path(wp, cloud, weights, phi, ws), 5)
    short, res60 = _best(lambda: refine_path(wp, cloud, weights, phi, ws, max_iter=60), 5)

    def numerical() -> tuple[float, Any]:
        problem = PathProblem(wp, cloud, weights, phi, ws)
        with single_thread_blas():
            r = minimize(problem.value, problem.x0, jac=None, method="L-BFGS-B", bounds=problem.bounds,
                         options={"maxiter": 100})
        return r.fun, r

    theirs, (fun, r) = _best(numerical, 1)
    for label, secs, rr in (("max_iter=100 (default)", ours, res), ("max_iter=60", short, res60)):
        rows.append([f"refine_path, 40 waypoints ({len(rr.path)} dense), 200k-point cloud, {label}",
                     f"{secs * 1e3:.1f} ms", "scipy L-BFGS-B, numerical gradient, same cost, max_iter=100",
                     f"{theirs * 1e3:.0f} ms", f"{theirs / secs:.0f}x",
                     f"final cost {rr.cost_final:.3f} vs {fun:.3f} (start {rr.cost_initial:.3f}); "
                     f"{rr.iterations} iterations; clearance {rr.min_clearance:.3f} m"])


def main() -> None:
    rows: list[list[str]] = []
    bench_rdp(rows)
    bench_lift(rows)
    bench_refine(rows)
    head = ["operation", "ours", "instead", "theirs", "speed-up", "notes"]
    print("| " + " | ".join(head) + " |")
    print("| " + " | ".join("---" for _ in head) + " |")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
