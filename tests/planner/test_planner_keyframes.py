"""select_keyframes on synthetic wrist tracks with known dwells."""

from __future__ import annotations

import numpy as np
import pytest
from sm_planner.keyframes import interpolate_gaps, select_keyframes, wrist_array


def track(dwells: list[tuple[int, int]], points: list[tuple[float, float]], t_len: int, noise: float = 0.3,
          seed: int = 0, scale: float = 1.0) -> np.ndarray:
    """Wrist pixels that rest at ``points[k]`` during ``dwells[k]`` = [first, last] and move linearly between."""
    rng = np.random.default_rng(seed)
    keys_t, keys_p = [], []
    for (a, b), p in zip(dwells, points, strict=True):
        keys_t += [a, b]
        keys_p += [p, p]
    t = np.arange(t_len)
    out = np.stack([np.interp(t, keys_t, [p[0] for p in keys_p]), np.interp(t, keys_t, [p[1] for p in keys_p])], 1)
    return out * scale + rng.normal(0, noise, out.shape) * scale


DWELLS = [(0, 20), (45, 59), (95, 109), (140, 154), (190, 204), (240, 260)]
POINTS = [(160, 130), (60, 60), (250, 70), (80, 180), (260, 190), (160, 130)]
CENTRES = [52, 102, 147, 197]  # interior dwells; the first and last are rests


def test_finds_one_keyframe_per_interior_dwell():
    res = select_keyframes(track(DWELLS, POINTS, 261), fps=30, window=4, epsilon=0.0035, min_gap=12, diagonal_px=400)
    assert len(res.indices) == len(CENTRES)
    assert all(abs(k - c) <= 3 for k, c in zip(res.indices, CENTRES, strict=True))
    assert len(res.speed) == 261 and res.epsilon_px == pytest.approx(1.4)
    assert all(res.speed[k] < res.epsilon_px for k in res.indices)


def test_rest_rule_can_be_disabled():
    res = select_keyframes(track(DWELLS, POINTS, 261), fps=30, window=4, epsilon=0.0035, min_gap=12,
                           diagonal_px=400, skip_rest=False)
    assert len(res.indices) == len(CENTRES) + 2
    assert res.indices[0] < 21 and res.indices[-1] > 239


def test_epsilon_is_scale_aware():
    small = select_keyframes(track(DWELLS, POINTS, 261), 30, 4, 0.0035, 12, diagonal_px=400)
    big = select_keyframes(track(DWELLS, POINTS, 261, scale=3.0), 30, 4, 0.0035, 12, diagonal_px=1200)
    assert big.epsilon_px == pytest.approx(3 * small.epsilon_px)
    assert all(abs(a - b) <= 2 for a, b in zip(small.indices, big.indices, strict=True))
    assert len(small.indices) == len(big.indices)


def test_epsilon_in_pixels_without_diagonal():
    p = track(DWELLS, POINTS, 261)
    assert select_keyframes(p, 30, 4, 1.4, 12).indices == select_keyframes(p, 30, 4, 0.0035, 12, diagonal_px=400).indices


def test_min_gap_keeps_the_more_stationary_of_close_dwells():
    dwells = [(0, 20), (45, 55), (62, 72), (110, 130)]
    points = [(0, 0), (100, 0), (104, 0), (200, 0)]
    p = track(dwells, points, 131, noise=0.0)
    p[62:73] += np.random.default_rng(1).normal(0, 0.4, (11, 2))  # the second dwell jitters
    res = select_keyframes(p, 30, 3, 0.0035, 30, diagonal_px=400)
    assert len(res.indices) == 1 and 45 <= res.indices[0] <= 55


def test_short_dropout_is_interpolated_long_gap_excluded():
    p = track(DWELLS, POINTS, 261)
    p[50:54] = np.nan  # detector dropout inside a dwell
    p[170:186] = np.nan  # hand out of view mid-motion
    res = select_keyframes(p, 30, 4, 0.0035, 12, diagonal_px=400, max_interp_gap=6)
    assert np.all(res.speed[170:186] == -1)
    assert any(abs(k - 52) <= 3 for k in res.indices)
    assert not any(170 <= k < 186 for k in res.indices)
    filled = interpolate_gaps(p, 6)
    assert np.isfinite(filled[50:54]).all() and np.isnan(filled[170:186]).all()


def test_no_hand_at_all_gives_no_keyframes():
    res = select_keyframes(np.full((50, 2), np.nan), 30, 4, 0.0035, 12, diagonal_px=400)
    assert res.indices == [] and np.all(res.speed == -1)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError):
        select_keyframes(np.zeros((10, 3)), 30, 4, 0.01, 12)
    with pytest.raises(ValueError):
        select_keyframes(np.zeros((10, 2)), 0, 4, 0.01, 12)


def test_synthetic_demo_events_within_five_frames(demo):
    res = select_keyframes(wrist_array(demo.hands), demo.fps, 4, 0.0035, 12, diagonal_px=400)
    truth = sorted(demo.grasps + demo.releases)
    hit = [any(abs(k - t) <= 5 for k in res.indices) for t in truth]
    assert all(hit)
    assert len(res.indices) <= 1.2 * len(truth)


def test_default_min_gap_drops_a_second_pause_right_after_a_grasp():
    """A hand that settles on an object, shifts 15 px and settles again 17 frames later (a tracker's jitter on a
    pausing hand, as MediaPipe gives on the Tidy Up demos) gives one keyframe with the service's default gap, where the
    earlier 12-frame gap gave two and shifted every grasp/release pairing after it."""
    from sm_planner.settings import Settings

    dwells = [(0, 20), (40, 53), (59, 71), (110, 124), (160, 180)]
    points = [(160, 130), (60, 60), (75, 60), (250, 70), (160, 130)]
    wrist = track(dwells, points, 181, noise=0.1)
    two = select_keyframes(wrist, fps=30, window=4, epsilon=0.0035, min_gap=12, diagonal_px=400)
    assert len(two.indices) == 3  # the double pause, then the release
    s = Settings()
    one = select_keyframes(wrist, 30, s.keyframe_window, s.keyframe_epsilon, s.keyframe_min_gap, diagonal_px=400)
    assert len(one.indices) == 2
    assert abs(one.indices[1] - 117) <= 3
