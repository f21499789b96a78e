"""Keyframe selection by hand stationarity (Super-Mimic, HIT, keyframe criterion), with the hand's grip as a cue.

A frame t is a candidate when the mean wrist speed over the window W_t = [t-Δt, t+Δt] is below ε:

    mean_{i in W_t} ||p_i - p_{i-1}||_2 < ε

Candidates form runs; each run contributes one keyframe, and the survivors are thinned to a minimum frame gap.

Why more than the bare criterion (measured on the demo renderer with MediaPipe, issue 20): on a still hand MediaPipe's
wrist landmark jitters (a fist's wrist alternates by ±2-3 px frame to frame, a mean step of about 3.4 px/frame against
ε = 2.8 px/frame at 640x480), and at the very frame the hand closes or opens its wrist landmark jumps by 4-11 px,
because the landmark's place on the hand moves with the hand's shape. The jitter broke dwells into pieces; the jump,
right at the grasp or release, made the most stationary frame of a dwell one of its ends, 5-6 frames from the event.
Two mechanisms answer them:

- **Smoothing** (``smooth_sigma_s``): the track is smoothed with a Gaussian of standard deviation ``smooth_sigma_s``
  seconds before its speed is taken. Frame-to-frame jitter has no lasting displacement and averages out; a moving
  hand's path does not. The kernel is symmetric, so a dwell's centre does not shift.
- **The grip cue** (``GripCue``, only when the 21 landmarks are known): the grip aperture, the thumb tip to index
  tip distance (landmarks 4 and 8) in hand sizes (wrist to middle-finger knuckle, landmarks 0 and 9), drops when a
  hand closes on an object and rises when it lets go. A grip change is a frame where the mean aperture over the
  ``span_s`` after it differs from the mean over the ``span_s`` before it by at least ``min_change`` hand sizes, and
  by more than at any frame within ``span_s`` of it. A stationary run holding grip changes (within the half window
  Δt of its ends, the frames its windows averaged) contributes those frames
  (the grasp or release itself) instead of its most stationary frame; a run without one contributes its most
  stationary frame, the centre of its near-minimal plateau, so detector jitter on a still hand does not pull the pick
  towards the run's edge. A grip change outside every stationary run (a hand shape flickering during a carry) is not
  a keyframe: the paper's criterion still decides where the hand paused. Thinning keeps grip changes first.

No-hand rule: a gap of at most ``max_interp_gap`` frames between two detections is linearly interpolated (a detector
dropout while the hand is still); a longer gap, or missing frames at either end, is excluded: its speed is reported
as -1 and it can never be a keyframe, and windows only average the valid steps they contain.

Rest rule: a stationary run that touches the first or last valid frame is the hand resting before or after the task,
not an interaction, so it yields no keyframe, unless the hand closes or opens in it (a demo that starts with the hand
on its first object).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

REFERENCE_FPS = 30.0
THUMB_TIP, INDEX_TIP, WRIST, MIDDLE_MCP = 4, 8, 0, 9


@dataclass(frozen=True)
class GripCue:
    """When the hand closes (grasp) or opens (release), from the grip aperture (see the module docstring)."""

    # Aperture change, in hand sizes (wrist to middle-finger knuckle), that marks a grasp or a release. A grasp
    # closes thumb and index from a pre-shape wider than the object onto it, a release opens them as far: on the demo
    # renderer the aperture goes 1.27 (open) -> 0.37 (fist), medians; MediaPipe's frame-to-frame aperture noise on a
    # still open hand is ±0.15 (5th-95th percentile 1.11-1.41). 0.3 hand sizes is about 3 cm on an adult hand.
    min_change: float = 0.3
    # Seconds each side of a frame over which the aperture is averaged: long enough to outvote a one-frame flicker of
    # the detected hand shape, short enough to stay inside a grasp pause (0.25 s each side of the event on the renderer).
    span_s: float = 0.1


@dataclass(frozen=True)
class KeyframeParams:
    """Everything ``select_keyframes`` needs besides the track; the planner service's defaults. Built from the
    planner's settings by ``Settings.keyframe_params``."""

    window: int = 4  # half window Δt, frames
    epsilon: float = 0.0035  # ε, fraction of the image diagonal per frame at 30 fps
    min_gap: int = 20  # frames between keyframes
    max_interp_gap: int = 6  # frames: no-hand runs up to this long are interpolated
    # Standard deviation of the Gaussian the wrist track is smoothed with, seconds: 1 frame at 30 fps. MediaPipe's
    # jitter on a still fist alternates frame to frame (a period of 2 frames), which a σ of one frame attenuates
    # about 140-fold (exp(-π²σ²/2) at that frequency) while spreading a movement by only ±3 frames, inside the half
    # window Δt. A wider kernel flattens a short reach's speed below ε and merges its pause into the rest before it:
    # on the sidecar's exact wrist track (seeds 7000-7002), σ = 2 frames lost 1 of 40 Tidy Up events so, 3 frames
    # lost 3 of 40; 1 frame lost none.
    smooth_sigma_s: float = 1 / 30
    grip: GripCue | None = field(default_factory=GripCue)  # None: the wrist alone decides


@dataclass(frozen=True)
class KeyframeResult:
    indices: list[int]
    speed: np.ndarray  # windowed mean speed per frame, px/frame, -1 where excluded
    epsilon_px: float
    grip_changes: list[int] = field(default_factory=list)  # frames where the hand closed or opened
    aperture: np.ndarray | None = None  # grip aperture per frame, hand sizes, NaN where unknown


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


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def smooth_track(p: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing (standard deviation ``sigma_frames``, truncated at 3σ) of each run of valid rows on its own;
    near a run's ends the kernel is renormalised over the samples it covers, so an end is not pulled towards zero."""
    out = np.array(p, dtype=float, copy=True)
    if sigma_frames <= 0:
        return out
    r = max(1, int(np.ceil(3 * sigma_frames)))
    kernel = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    for a, b in _runs(np.isfinite(out).all(axis=1)):
        seg, n = out[a:b], b - a
        # the centred n samples of the full convolution: "same" would return the kernel's length for a run shorter
        # than the kernel
        norm = np.convolve(np.ones(n), kernel, mode="full")[r : r + n]
        out[a:b] = np.stack([np.convolve(seg[:, k], kernel, mode="full")[r : r + n] / norm for k in range(2)], axis=1)
    return out


def grip_aperture(landmarks_px: np.ndarray) -> np.ndarray:
    """(T, 21, 2) landmarks, NaN where unknown -> (T,) thumb-index tip distance in hand sizes, NaN where unknown."""
    lm = np.asarray(landmarks_px, dtype=float)
    size = np.linalg.norm(lm[:, WRIST] - lm[:, MIDDLE_MCP], axis=1)
    gap = np.linalg.norm(lm[:, THUMB_TIP] - lm[:, INDEX_TIP], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(size > 1e-6, gap / size, np.nan)


def grip_changes(aperture: np.ndarray, fps: float, cue: GripCue) -> list[int]:
    """Frames where the hand closes or opens: the first frame of the new grip (see the module docstring)."""
    a = np.asarray(aperture, dtype=float)
    t_len = len(a)
    h = max(1, round(cue.span_s * fps))
    if t_len < 2 * h:
        return []
    # a one-frame flicker of the detected shape must not move a span's mean: median of three first
    padded = np.concatenate([[a[0]], a, [a[-1]]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all three unknown: the median is unknown
        med = np.nanmedian(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)
    ok = np.isfinite(med)
    v = np.where(ok, med, 0.0)
    cs, cn = np.concatenate([[0.0], np.cumsum(v)]), np.concatenate([[0], np.cumsum(ok)])
    change = np.zeros(t_len)
    for t in range(h, t_len - h + 1):
        nb, na = cn[t] - cn[t - h], cn[t + h] - cn[t]
        if 2 * nb >= h and 2 * na >= h:  # each side must see the hand in at least half its frames
            change[t] = (cs[t + h] - cs[t]) / na - (cs[t] - cs[t - h]) / nb
    mag = np.abs(change)
    out = []
    for t in np.flatnonzero(mag >= cue.min_change):
        lo, hi = max(0, t - h), min(t_len, t + h + 1)
        if mag[t] >= mag[lo:hi].max() and not (out and t - out[-1] <= h):  # a tie keeps the earlier frame
            out.append(int(t))
    return out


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
    smooth_sigma_s: float = 0.0,
    landmarks_px: np.ndarray | None = None,
    grip: GripCue | None = None,
) -> KeyframeResult:
    """Keyframe indices by the stationarity criterion, plus the speed curve.

    ``wrist_px``: (T, 2) wrist pixel positions, NaN rows where no hand was detected. ``epsilon`` is a fraction of the
    image diagonal ``diagonal_px`` per frame at 30 fps (so one default works across resolutions and frame rates); with
    ``diagonal_px=None`` it is taken as px/frame as is. ``window`` is the half window Δt in frames.
    ``smooth_sigma_s`` > 0 smooths the track first; ``landmarks_px`` (T, 21, 2), NaN where unknown, with ``grip``
    turns on the grip cue. See the module docstring.
    """
    p = np.asarray(wrist_px, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"wrist_px must have shape (T, 2), got {p.shape}")
    if fps <= 0 or window < 1 or min_gap < 1 or epsilon <= 0:
        raise ValueError("fps, window, min_gap and epsilon must be positive")
    if smooth_sigma_s < 0:
        raise ValueError("smooth_sigma_s must be >= 0")
    t_len = len(p)
    if landmarks_px is not None and np.shape(landmarks_px) != (t_len, 21, 2):
        raise ValueError(f"landmarks_px must have shape ({t_len}, 21, 2), got {np.shape(landmarks_px)}")
    eps_px = float(epsilon * diagonal_px * REFERENCE_FPS / fps) if diagonal_px else float(epsilon)
    speed_out = np.full(t_len, -1.0)
    if t_len < 2:
        return KeyframeResult([], speed_out, eps_px)

    p = interpolate_gaps(p, max_interp_gap)
    with np.errstate(over="ignore", invalid="ignore"):
        p = smooth_track(p, smooth_sigma_s * fps)
    valid = np.isfinite(p).all(axis=1)
    # step[i] = ||p_i - p_{i-1}|| for i >= 1; valid only when both ends are.
    step = np.zeros(t_len)
    step_ok = np.zeros(t_len, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        step[1:] = np.linalg.norm(np.nan_to_num(p[1:] - p[:-1]), axis=1)
    step_ok[1:] = valid[1:] & valid[:-1]

    with np.errstate(over="ignore", invalid="ignore"):
        csum = np.concatenate([[0.0], np.cumsum(np.where(step_ok, step, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(step_ok)])
    lo = np.clip(np.arange(t_len) - window, 0, t_len - 1)
    hi = np.clip(np.arange(t_len) + window, 0, t_len - 1) + 1
    n = ccount[hi] - ccount[lo]
    with np.errstate(over="ignore", invalid="ignore"):
        mean = np.where(n > 0, (csum[hi] - csum[lo]) / np.maximum(n, 1), np.inf)
    # a window must see at least half its steps, otherwise the speed is unknown
    usable = valid & (n >= max(1, window))
    usable &= np.isfinite(mean)  # coordinates so large their differences overflow: the speed is unknown
    speed_out = np.where(usable, mean, -1.0)

    aperture = grip_aperture(landmarks_px) if landmarks_px is not None else None
    changes = grip_changes(aperture, fps, grip) if aperture is not None and grip is not None else []

    candidate = usable & (mean < eps_px)
    first_valid, last_valid = (np.flatnonzero(usable)[[0, -1]] if usable.any() else (0, -1))
    picks: list[tuple[int, int]] = []  # (0 for a grip change, 1 for a plateau centre; frame)
    claimed: set[int] = set()
    for start, stop in _runs(candidate):
        run = np.arange(start, stop)
        # the run's windows saw the hand slow over [start - Δt, stop - 1 + Δt]: a grip change there happened during
        # the pause (a shape jump or jitter at the event itself can lift the event's own window over ε)
        inside = [c for c in changes if start - window <= c <= stop - 1 + window and c not in claimed]
        claimed.update(inside)
        if inside:
            picks += [(0, c) for c in inside]
            continue
        if skip_rest and (start <= first_valid or stop - 1 >= last_valid):
            continue
        # the most stationary frame: the centre of the run's near-minimal plateau
        floor = float(mean[run].min())
        plateau = run[mean[run] <= floor + 0.25 * (eps_px - floor)]
        picks.append((1, int(plateau[len(plateau) // 2])))

    kept: list[int] = []
    for _, i in sorted(picks, key=lambda k: (k[0], mean[k[1]], k[1])):
        if all(abs(i - k) >= min_gap for k in kept):
            kept.append(i)
    return KeyframeResult(sorted(kept), speed_out, eps_px, changes, aperture)


def wrist_array(frames: Sequence) -> np.ndarray:
    """``HandFrame`` list -> (T, 2) wrist pixels with NaN rows where no hand was detected."""
    out = np.full((len(frames), 2), np.nan)
    for i, f in enumerate(frames):
        if f.detected and f.wrist_px is not None:
            out[i] = f.wrist_px
        elif f.detected and f.landmarks_px:
            out[i] = f.landmarks_px[0]
    return out


def landmark_array(frames: Sequence) -> np.ndarray | None:
    """``HandFrame`` list -> (T, 21, 2) landmarks with NaN where unknown, or None when no frame has them (a track of
    wrists only, such as the demo renderer's ground truth)."""
    out = np.full((len(frames), 21, 2), np.nan)
    seen = False
    for i, f in enumerate(frames):
        if f.detected and f.landmarks_px:
            out[i] = f.landmarks_px
            seen = True
    return out if seen else None


def track_keyframes(frames: Sequence, fps: float, width: int, height: int, params: KeyframeParams) -> KeyframeResult:
    """Keyframes of a ``WristTrack``'s frames with ``params``: the service's one way in."""
    return select_keyframes(
        wrist_array(frames), fps, params.window, params.epsilon, params.min_gap,
        diagonal_px=float(np.hypot(width, height)), max_interp_gap=params.max_interp_gap,
        smooth_sigma_s=params.smooth_sigma_s, landmarks_px=landmark_array(frames), grip=params.grip,
    )
