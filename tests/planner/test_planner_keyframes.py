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


# --- MediaPipe-like tracks: jitter on a still hand, a wrist jump when the hand changes shape, the grip aperture ---

GRASP, RELEASE = 52, 103  # the first frame closed / open, in the middle of 15-frame pauses, as the demo renderer has


def hand_landmarks(wrist: np.ndarray, aperture: np.ndarray, size: float = 58.0) -> np.ndarray:
    """(T, 21, 2) landmarks: middle knuckle ``size`` px above the wrist, thumb and index tips ``aperture`` hand sizes
    apart; the other landmarks sit on the knuckle (only 0, 4, 8 and 9 matter to the cue)."""
    t_len = len(wrist)
    lm = np.repeat(wrist[:, None, :], 21, axis=1) + np.array([0.0, -size])
    lm[:, 0] = wrist
    lm[:, 4] = wrist + np.stack([-aperture * size / 2, np.full(t_len, -1.5 * size)], 1)
    lm[:, 8] = wrist + np.stack([aperture * size / 2, np.full(t_len, -1.5 * size)], 1)
    return lm


def mediapipe_like(seed: int = 0, jump_px: float = 9.0, jitter_px: float = 2.0):
    """One pick-and-place as the demo renderer draws it and as MediaPipe reports it: rest, reach, a 15-frame grasp
    pause, carry, a 15-frame release pause, retreat, rest. While closed, the wrist alternates by ±``jitter_px`` frame
    to frame (MediaPipe's fist); at the grasp and the release the wrist landmark jumps by ``jump_px`` (its place on the
    hand moves with the hand's shape). Returns (wrist, landmarks, closed)."""
    rng = np.random.default_rng(seed)
    dwells = [(0, 20), (GRASP - 7, GRASP + 7), (RELEASE - 7, RELEASE + 7), (140, 160)]
    points = [(320, 300), (220, 260), (430, 330), (320, 300)]
    wrist = track(dwells, points, 161, noise=0.4, seed=seed)
    closed = np.zeros(161, bool)
    closed[GRASP:RELEASE] = True
    offset = np.where(closed[:, None], [jump_px * 0.6, jump_px * 0.8], 0.0)  # the fist's wrist sits elsewhere
    alternate = np.where(np.arange(161) % 2 == 0, 1.0, -1.0)[:, None] * jitter_px * closed[:, None]
    wrist = wrist + offset + alternate * rng.uniform(0.6, 1.0, (161, 2))
    aperture = np.where(closed, 0.37, 1.27) + rng.normal(0, 0.06, 161)
    return wrist, hand_landmarks(wrist, aperture), closed


def test_jittered_track_with_a_shape_jump_gives_keyframes_at_the_grip_changes():
    from sm_planner.keyframes import GripCue, KeyframeParams

    wrist, lm, _ = mediapipe_like()
    p = KeyframeParams()
    bare = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, diagonal_px=800)
    # the failure measured on the renderer with MediaPipe: the picks land at a pause's ends, not at its event
    assert len(bare.indices) == 2 and max(abs(k - t) for k, t in zip(bare.indices, (GRASP, RELEASE))) >= 4
    res = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, diagonal_px=800, smooth_sigma_s=p.smooth_sigma_s,
                           landmarks_px=lm, grip=GripCue())
    assert res.indices == [GRASP, RELEASE]
    assert res.grip_changes == [GRASP, RELEASE]
    assert res.aperture is not None and res.aperture[GRASP - 3] > 1.0 > 0.6 > res.aperture[GRASP + 3]


def test_smoothing_alone_keeps_a_jittered_pause_whole_and_centred():
    from sm_planner.keyframes import KeyframeParams

    wrist, _, _ = mediapipe_like(jump_px=0.0, jitter_px=3.0)
    p = KeyframeParams()
    raw = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, diagonal_px=800)
    smooth = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, diagonal_px=800,
                              smooth_sigma_s=p.smooth_sigma_s)
    # ±3 px alternating jitter on the closed hand is a mean step of about 5 px/frame, over ε = 2.8 px/frame: the
    # pauses' closed halves are not still to the raw track
    assert (raw.speed[GRASP + 2:RELEASE - 2] > raw.epsilon_px).all() or len(raw.indices) < 2
    assert len(smooth.indices) == 2
    assert all(abs(k - t) <= 3 for k, t in zip(smooth.indices, (GRASP, RELEASE), strict=True))


def test_smooth_track_keeps_still_points_and_segments_apart():
    from sm_planner.keyframes import smooth_track

    p = np.zeros((40, 2))
    p[::2] += 2.0  # alternating jitter about (1, 1)
    p[15:20] = np.nan  # two segments: never smoothed across the gap
    p[20:] = [100.0, 50.0]
    out = smooth_track(p, sigma_frames=2.0)
    assert np.isnan(out[15:20]).all() and np.isfinite(out[:15]).all() and np.isfinite(out[20:]).all()
    assert np.abs(out[3:12] - 1.0).max() < 0.1  # the jitter averages out around its centre
    assert np.allclose(out[20:], [100.0, 50.0])  # an end is not pulled towards zero or towards the other segment
    assert np.array_equal(smooth_track(p, 0.0), p, equal_nan=True)


def test_grip_changes_ignore_a_one_frame_flicker_and_small_changes():
    from sm_planner.keyframes import GripCue, grip_changes

    a = np.full(120, 1.2)
    a[40:80] = 0.4  # closed from 40, open again from 80
    a[20] = 0.3  # the detector saw a fist for one frame
    a[100:] = 1.0  # the open hand relaxes by 0.2 hand sizes: not a grip change
    a[60:63] = np.nan  # a short dropout while closed
    assert grip_changes(a, 30, GripCue()) == [40, 80]
    assert grip_changes(a, 30, GripCue(min_change=1.0)) == []
    assert grip_changes(np.full(120, np.nan), 30, GripCue()) == []


def test_a_grip_change_during_motion_is_not_a_keyframe():
    from sm_planner.keyframes import GripCue, KeyframeParams

    wrist, lm, closed = mediapipe_like()
    aperture = np.where(closed, 0.37, 1.27)
    aperture[75:85] = 1.27  # the fist looks open for ten frames mid-carry
    lm = hand_landmarks(wrist, aperture)
    p = KeyframeParams()
    res = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, diagonal_px=800,
                           smooth_sigma_s=p.smooth_sigma_s, landmarks_px=lm, grip=GripCue())
    assert 75 in res.grip_changes and 85 in res.grip_changes
    assert res.indices == [GRASP, RELEASE]


def test_a_grasp_in_the_opening_rest_is_kept():
    """A demo that starts with the hand already on its first object: the rest rule would drop that pause, but the
    hand closes in it, so it is an interaction."""
    from sm_planner.keyframes import GripCue, KeyframeParams

    wrist, lm, closed = mediapipe_like()
    wrist, lm = wrist[GRASP - 7:], lm[GRASP - 7:]  # the video starts 7 frames before the grasp
    p = KeyframeParams()
    kw = dict(diagonal_px=800, smooth_sigma_s=p.smooth_sigma_s)
    without = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, **kw)
    assert without.indices == [RELEASE - GRASP + 7] or abs(without.indices[0] - (RELEASE - GRASP + 7)) <= 5
    res = select_keyframes(wrist, 30, p.window, p.epsilon, p.min_gap, landmarks_px=lm, grip=GripCue(), **kw)
    assert res.indices == [7, RELEASE - GRASP + 7]


def test_track_keyframes_uses_landmarks_when_the_track_has_them():
    from sm_planner.keyframes import landmark_array, track_keyframes
    from sm_planner.settings import Settings
    from supermimic.contracts import HandFrame

    wrist, lm, _ = mediapipe_like()
    with_lm = [HandFrame(index=i, detected=True, wrist_px=w.tolist(), landmarks_px=m.tolist())
               for i, (w, m) in enumerate(zip(wrist, lm, strict=True))]
    wrist_only = [HandFrame(index=i, detected=True, wrist_px=w.tolist()) for i, w in enumerate(wrist)]
    params = Settings().keyframe_params(min_gap=None)
    assert params.min_gap == Settings().keyframe_min_gap
    assert Settings().keyframe_params(window=7).window == 7
    assert landmark_array(wrist_only) is None
    res = track_keyframes(with_lm, 30, 640, 480, params)
    assert res.indices == [GRASP, RELEASE] and res.grip_changes == [GRASP, RELEASE]
    assert track_keyframes(wrist_only, 30, 640, 480, params).grip_changes == []
    with pytest.raises(ValueError):
        select_keyframes(wrist, 30, 4, 0.0035, 20, landmarks_px=lm[:10], grip=None)


def test_keyframes_route_answers_the_grip_changes():
    import time

    from fastapi.testclient import TestClient
    from sm_planner.app import create_app
    from sm_planner.settings import Settings
    from supermimic.contracts import HandFrame, Keyframes, WristTrack

    wrist, lm, _ = mediapipe_like(seed=3)
    frames = [HandFrame(index=i, detected=True, wrist_px=w.tolist(), landmarks_px=m.tolist())
              for i, (w, m) in enumerate(zip(wrist, lm, strict=True))]
    body = {"track": WristTrack(fps=30, width=640, height=480, frames=frames).model_dump(mode="json")}
    with TestClient(create_app(Settings())) as c:
        for _ in range(100):
            if c.get("/readyz").status_code == 200:
                break
            time.sleep(0.05)
        r = c.post("/v1/keyframes", json=body)
    assert r.status_code == 200, r.text
    kf = Keyframes.model_validate(r.json())
    assert kf.indices == [GRASP, RELEASE] and kf.grip_changes == [GRASP, RELEASE]


def test_smoothing_keeps_the_length_of_a_run_shorter_than_its_kernel():
    """A valid run of 2 samples under a kernel of 7 (σ = 2 frames): each run keeps its own length and its values
    (found by Schemathesis: np.convolve's "same" mode returned the kernel's length and the route answered 500)."""
    from sm_planner.keyframes import smooth_track

    p = np.array([[1.0, 2.0], [1.0, 2.0], [np.nan, np.nan], [5.0, 5.0], [np.nan, np.nan], [3.0, 4.0], [3.0, 4.0],
                  [3.0, 4.0]])
    out = smooth_track(p, 2.0)
    assert out.shape == p.shape
    assert np.allclose(out[[0, 1, 3, 5, 6, 7]], p[[0, 1, 3, 5, 6, 7]]) and np.isnan(out[[2, 4]]).all()
