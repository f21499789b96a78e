"""The hand sprite: drawn where and as large as asked, and detected by the real MediaPipe model as a left hand."""

from __future__ import annotations

import numpy as np
import pytest
from sm_robot.demo.calibrate import mediapipe_wrists
from sm_robot.demo.hand import MAX_FIST_PX, composite_hand, emoji_sprite, sprite_height


def drawn_box(before: np.ndarray, after: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(np.abs(after.astype(int) - before.astype(int)).max(axis=2) > 25)
    return xs.min(), ys.min(), xs.max(), ys.max()


def test_sprite_is_skin_toned_not_yellow():
    rgba = emoji_sprite("\U0001f91a", 2)
    r, g, b = np.median(rgba[rgba[..., 3] > 250][:, :3], axis=0)
    assert r > g > b and r - b < 120  # skin: red > green > blue, unlike the default yellow emoji (r ~ g >> b)
    with pytest.raises(ValueError, match="skin tone"):
        emoji_sprite("\U0001f91a", 7)


def test_hand_is_placed_and_sized_and_the_input_is_untouched():
    bg = np.full((480, 640, 3), 120, np.uint8)
    keep = bg.copy()
    out = composite_hand(bg, (300.0, 300.0), 160.0, closed=False, noise_std=0)
    assert np.array_equal(bg, keep)
    x0, y0, x1, y1 = drawn_box(bg, out)
    assert 300 - 160 < y0 < 300 - 120  # fingertips about one hand height above the wrist
    assert x0 < 300 < x1 and y1 == 479  # the forearm runs off the bottom of the frame
    assert np.array_equal(out[:, :100], bg[:, :100])  # nothing drawn far from the hand


def test_heights_are_clamped_and_the_fist_is_small():
    assert sprite_height(400, False) == 200 and sprite_height(20, False) == 100
    assert sprite_height(190, True) <= MAX_FIST_PX


@pytest.mark.parametrize("closed", [False, True])
@pytest.mark.parametrize("tone", [1, 4])
def test_mediapipe_finds_the_wrist_where_we_put_it(closed, tone):
    rng = np.random.default_rng(tone)
    frames, truth = [], []
    for i in range(24):
        wrist = (250.0 + 5 * i, 320.0 - 2 * i)
        bg = np.full((480, 640, 3), (110, 140, 160), np.uint8)
        frames.append(composite_hand(bg, wrist, 150.0, closed=closed, tone=tone, rng=rng))
        truth.append(wrist)
    dets = mediapipe_wrists(np.stack(frames))
    found = [(d, t) for d, t in zip(dets, truth, strict=True) if d is not None]
    assert len(found) >= 0.9 * len(frames)
    err = [np.hypot(d[0] - t[0], d[1] - t[1]) for d, t in found]
    assert np.median(err) < 8.0  # the calibrated wrist offset
    assert sum(d[2] == "Left" for d, _ in found) >= 0.9 * len(found)  # MediaPipe assumes a mirrored image
