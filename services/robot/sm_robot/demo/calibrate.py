"""Calibrate the hand sprite's wrist point against MediaPipe's wrist landmark.

`python -m sm_robot.demo.calibrate` composites each sprite (open hand, fist) over a plain background at several
positions, sizes and skin tones, runs MediaPipe Hands in video (tracking) mode, and prints the mean offset of the
detected wrist from the sprite anchor as a fraction of the sprite size: the constants of `hand.WRIST_OFFSET`.
"""

from __future__ import annotations

import numpy as np

from sm_robot.demo import hand


def mediapipe_wrists(frames: np.ndarray) -> list[tuple[float, float, str] | None]:
    """Per frame: MediaPipe's wrist pixel (u, v) and handedness label, or None where no hand is detected.

    Video (tracking) mode, one hand, the bundled full-complexity landmark model.
    """
    import mediapipe as mp

    out: list[tuple[float, float, str] | None] = []
    with mp.solutions.hands.Hands(static_image_mode=False, max_num_hands=1, model_complexity=1) as hands:
        for frame in frames:
            res = hands.process(np.ascontiguousarray(frame))
            if not res.multi_hand_landmarks:
                out.append(None)
                continue
            lm = res.multi_hand_landmarks[0].landmark[0]
            label = res.multi_handedness[0].classification[0].label
            h, w = frame.shape[:2]
            out.append((lm.x * w, lm.y * h, label))
    return out


def measure_offsets(closed: bool, tone: int, n: int = 60, seed: int = 0) -> tuple[np.ndarray, float]:
    """Wrist offsets (fraction of sprite w, h) with the current constants zeroed, and the detection rate."""
    rng = np.random.default_rng(seed)
    char = hand.FIST if closed else hand.RAISED_BACK_OF_HAND
    saved = hand.WRIST_OFFSET[char]
    hand.WRIST_OFFSET[char] = (0.0, 0.0)
    try:
        frames, anchors, sizes = [], [], []
        u, v = 320.0, 300.0
        height = 150.0
        for _ in range(n):
            # A slow random walk, as in a demo, so tracking mode is exercised.
            u = float(np.clip(u + rng.normal(0, 6), 150, 490))
            v = float(np.clip(v + rng.normal(0, 4), 220, 400))
            height = float(np.clip(height + rng.normal(0, 2), 110, 190))
            bg = np.full((480, 640, 3), rng.integers(90, 200, 3), np.uint8)
            frames.append(hand.composite_hand(bg, (u, v), height, closed, tone, rng=rng))
            h = hand.sprite_height(height, closed)
            sprite = hand.emoji_sprite(char, tone)
            anchors.append((u, v))
            sizes.append((h * sprite.shape[1] / sprite.shape[0], h))
        dets = mediapipe_wrists(np.stack(frames))
    finally:
        hand.WRIST_OFFSET[char] = saved
    offs = [
        ((d[0] - a[0]) / s[0], (d[1] - a[1]) / s[1]) for d, a, s in zip(dets, anchors, sizes, strict=True) if d
    ]
    rate = sum(d is not None for d in dets) / len(dets)
    return np.array(offs).reshape(-1, 2), rate


def main() -> None:
    for closed in (False, True):
        for tone in sorted(hand.SKIN_TONES):
            offs, rate = measure_offsets(closed, tone)
            mean = offs.mean(axis=0) if len(offs) else np.full(2, np.nan)
            std = offs.std(axis=0) if len(offs) else np.full(2, np.nan)
            name = "fist" if closed else "open"
            print(f"{name} tone {tone}: detected {rate:.0%}, offset (fraction of w, h) {mean.round(3)} std {std.round(3)}")


if __name__ == "__main__":
    main()
