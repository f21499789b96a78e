"""Keyframe selection by wrist stationarity (Super-Mimic, HIT, keyframe criterion).

A frame t is a candidate when the mean wrist speed over the window W_t = [t-Δt, t+Δt] is below ε:

    mean_{i in W_t} ||p_i - p_{i-1}||_2 < ε

Candidates form runs; each run contributes its most stationary frame (the centre of its near-minimal plateau), and the survivors are thinned to a minimum
frame gap (the more stationary of two close keyframes wins).

No-hand rule: a gap of at most ``max_interp_gap`` frames between two detections is linearly interpolated (a detector
dropout while the hand is still); a longer gap, or missing frames at either end, is excluded: its speed is reported
as -1 and it can never be a keyframe, and windows only average the valid steps they contain.

Rest rule: a stationary run that touches the first or last valid frame is the hand resting before or after the task,
not an interaction, so it yields no keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REFERENCE_FPS = 30.0


@dataclass(frozen=True)
class KeyframeResult:
    indices: list[int]
    speed: np.ndarray  # windowed mean speed per frame, px/frame, -1 where excluded
    epsilon_px: float


def interpolate_gaps(wrist_px: np.ndarray, max_interp_gap: int) -> np.ndarray:
    """(T, 2) with NaN rows for no hand -> short interior gaps linearly filled, long and edge gaps left NaN."""
    p = np.array(wrist_px, dtype=float, copy=True)
    valid = np.isfinite(p).all(axis=1)
    idx = np.flatnonzero(valid)
    for a, b in zip(idx[:-1], idx[1:], strict=False):
        gap = b - a - 1
        if 0 < gap <= max_interp_gap:
            w = np.linspace(0.0, 1.0, gap + 2)[1:-1, None]
            p[a + 1 : b] = (1 - w) * p[a] + w * p[b]
    return p


def select_keyframes(
    wrist_px: np.ndarray,
    fps: float,
    window: int,
    epsilon: float,
    min_gap: int,
    *,
    diagonal_px: float | None = None,
    max_interp_gap: int = 6,
    skip_rest: bool = True,
) -> KeyframeResult:
    """Keyframe indices by the stationarity criterion, plus the speed curve.

    ``wrist_px``: (T, 2) wrist pixel positions, NaN rows where no hand was detected. ``epsilon`` is a fraction of the
    image diagonal ``diagonal_px`` per frame at 30 fps (so one default works across resolutions and frame rates); with
    ``diagonal_px=None`` it is taken as px/frame as is. ``window`` is the half window Δt in frames.
    """
    p = np.asarray(wrist_px, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"wrist_px must have shape (T, 2), got {p.shape}")
    if fps <= 0 or window < 1 or min_gap < 1 or epsilon <= 0:
        raise ValueError("fps, window, min_gap and epsilon must be positive")
    t_len = len(p)
    eps_px = float(epsilon * diagonal_px * REFERENCE_FPS / fps) if diagonal_px else float(epsilon)
    speed_out = np.full(t_len, -1.0)
    if t_len < 2:
        return KeyframeResult([], speed_out, eps_px)

    p = interpolate_gaps(p, max_interp_gap)
    valid = np.isfinite(p).all(axis=1)
    # step[i] = ||p_i - p_{i-1}|| for i >= 1; valid only when both ends are.
    step = np.zeros(t_len)
    step_ok = np.zeros(t_len, dtype=bool)
    step[1:] = np.linalg.norm(np.nan_to_num(p[1:] - p[:-1]), axis=1)
    step_ok[1:] = valid[1:] & valid[:-1]

    csum = np.concatenate([[0.0], np.cumsum(np.where(step_ok, step, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(step_ok)])
    lo = np.clip(np.arange(t_len) - window, 0, t_len - 1)
    hi = np.clip(np.arange(t_len) + window, 0, t_len - 1) + 1
    n = ccount[hi] - ccount[lo]
    mean = np.where(n > 0, (csum[hi] - csum[lo]) / np.maximum(n, 1), np.inf)
    # a window must see at least half its steps, otherwise the speed is unknown
    usable = valid & (n >= max(1, window))
    usable &= np.isfinite(mean)  # coordinates so large their differences overflow: the speed is unknown
    speed_out = np.where(usable, mean, -1.0)

    candidate = usable & (mean < eps_px)
    first_valid, last_valid = (np.flatnonzero(usable)[[0, -1]] if usable.any() else (0, -1))
    picks: list[int] = []
    t = 0
    while t < t_len:
        if not candidate[t]:
            t += 1
            continue
        start = t
        while t < t_len and candidate[t]:
            t += 1
        run = np.arange(start, t)
        if skip_rest and (start <= first_valid or t - 1 >= last_valid):
            continue
        # the most stationary frame: the centre of the run's near-minimal plateau, so detector jitter on a still
        # hand does not pull the pick towards the run's edge
        floor = float(mean[run].min())
        plateau = run[mean[run] <= floor + 0.25 * (eps_px - floor)]
        picks.append(int(plateau[len(plateau) // 2]))

    kept: list[int] = []
    for i in sorted(picks, key=lambda k: (mean[k], k)):
        if all(abs(i - k) >= min_gap for k in kept):
            kept.append(i)
    return KeyframeResult(sorted(kept), speed_out, eps_px)


def wrist_array(frames: list) -> np.ndarray:
    """``HandFrame`` list -> (T, 2) wrist pixels with NaN rows where no hand was detected."""
    out = np.full((len(frames), 2), np.nan)
    for i, f in enumerate(frames):
        if f.detected and f.wrist_px is not None:
            out[i] = f.wrist_px
        elif f.detected and f.landmarks_px:
            out[i] = f.landmarks_px[0]
    return out
