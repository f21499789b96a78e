"""Synthetic test data made in the tests: a textured object pasted along a lift-carry-place path, with known truth."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def textured(h: int, w: int, seed: int, blur: int = 5, lo: int = 40, hi: int = 220) -> np.ndarray:
    """A smooth random colour texture (RGB uint8)."""
    rng = np.random.default_rng(seed)
    noise = rng.integers(lo, hi, size=(h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    img = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (blur, blur), 0)


@dataclass
class Motion:
    frames: np.ndarray  # (T, H, W, 3)
    mask0: np.ndarray
    centroids: np.ndarray  # (T, 2) true (u, v)
    scales: np.ndarray  # (T,) true apparent scale
    masks: np.ndarray  # (T, H, W) true masks


def lift_carry_place(t_count: int = 41, h: int = 240, w: int = 320, radius: int = 22, seed: int = 0) -> Motion:
    """An object's pixels moved along lift (grows, up), carry (sideways), place (shrinks, down), over a background
    whose vacated hole is filled with the background texture, as the reference imaginer does."""
    bg = textured(h, w, seed, blur=9, lo=60, hi=160)
    obj = textured(4 * radius, 4 * radius, seed + 1, blur=3, lo=0, hi=255)
    yy, xx = np.mgrid[0 : 4 * radius, 0 : 4 * radius]
    shape = ((xx - 2 * radius) / 1.0) ** 2 + ((yy - 2 * radius) / 0.8) ** 2 <= (radius * 1.0) ** 2
    start, end = np.array([0.3 * w, 0.6 * h]), np.array([0.72 * w, 0.55 * h])
    s_peak = 1.3
    frames, cents, scales, masks = [], [], [], []
    for t in range(t_count):
        f = t / (t_count - 1)
        if f < 0.25:  # lift
            k = f / 0.25
            c, s = start + np.array([0, -0.2 * h * k]), 1 + (s_peak - 1) * k
        elif f < 0.75:  # carry
            k = (f - 0.25) / 0.5
            c, s = start + (end - start) * k + np.array([0, -0.2 * h]), s_peak
        else:  # place
            k = (f - 0.75) / 0.25
            c, s = end + np.array([0, -0.2 * h * (1 - k)]), s_peak - (s_peak - 1) * k
        M = np.array([[s, 0, c[0] - s * 2 * radius], [0, s, c[1] - s * 2 * radius]])
        warped = cv2.warpAffine(obj, M, (w, h), flags=cv2.INTER_LINEAR)
        m = cv2.warpAffine(shape.astype(np.uint8), M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
        img = bg.copy()
        img[m] = warped[m]
        vs, us = np.nonzero(m)
        frames.append(img)
        cents.append([us.mean(), vs.mean()])
        scales.append(s)
        masks.append(m)
    return Motion(np.stack(frames), masks[0], np.array(cents), np.array(scales), np.stack(masks))
