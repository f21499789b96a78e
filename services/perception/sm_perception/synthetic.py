"""Synthetic clips for perception's benchmarks (``sm_bench.perception`` and ``sm_perception.bench_gpu``): no
simulator, no other service."""

from __future__ import annotations

import cv2
import numpy as np


def lift_carry_place_video(t_count: int, h: int = 480, w: int = 640, radius: int = 40, seed: int = 0):
    """Frames (T, H, W, 3) of a textured disc lifted (grows), carried and placed, and its frame-0 mask."""
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(cv2.resize(rng.integers(60, 160, (h // 8, w // 8, 3)).astype(np.uint8), (w, h)), (9, 9), 0)
    size = 4 * radius
    obj = cv2.resize(rng.integers(0, 255, (size // 4, size // 4, 3)).astype(np.uint8), (size, size))
    yy, xx = np.mgrid[0:size, 0:size]
    disc = ((xx - size / 2) ** 2 + (yy - size / 2) ** 2 <= radius**2).astype(np.uint8)
    frames, mask0 = [], None
    for t in range(t_count):
        f = t / max(t_count - 1, 1)
        s = 1 + 0.3 * np.sin(np.pi * f)
        c = np.array([0.3 * w + 0.4 * w * f, 0.6 * h - 0.2 * h * np.sin(np.pi * f)])
        M = np.array([[s, 0, c[0] - s * size / 2], [0, s, c[1] - s * size / 2]])
        m = cv2.warpAffine(disc, M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
        img = bg.copy()
        img[m] = cv2.warpAffine(obj, M, (w, h))[m]
        frames.append(img)
        mask0 = m if mask0 is None else mask0
    return np.stack(frames), mask0
