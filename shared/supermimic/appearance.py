"""Appearance descriptors and their similarity: how an object of the demo is found again in the robot's scene.

One descriptor for every service: perception describes the objects it segments with it, and the planner describes the
demo's regions and re-describes scene objects with it, so both sides of a match are computed the same way.

The descriptor follows ``AppearanceDescriptor``: an L1-normalised hue-saturation histogram (OpenCV HSV, hue 0-180,
saturation 0-256), the mean RGB, the pixel area and the box aspect. Similarity leans on colour, since demo and robot
cameras differ in distance (area) and viewpoint (aspect).
"""

from __future__ import annotations

import colorsys

import numpy as np

from supermimic.contracts import AppearanceDescriptor

HIST_BINS = (12, 4)  # hue x saturation; coarse on purpose so lighting changes between scenes do not dominate


def describe_region(image: np.ndarray, mask: np.ndarray, bins: tuple[int, int] = HIST_BINS,
                    extent_m: list[float] | None = None) -> AppearanceDescriptor:
    """Descriptor of the pixels of ``image`` (H, W, 3 RGB uint8) under the boolean ``mask``; ``extent_m`` is the
    object's metric size when the caller knows it (perception, from depth)."""
    import cv2

    m = np.asarray(mask, dtype=bool)
    if m.shape != image.shape[:2]:
        raise ValueError(f"mask {m.shape} does not match image {image.shape[:2]}")
    area = int(m.sum())
    if area == 0:
        return AppearanceDescriptor(
            hist=[0.0] * (bins[0] * bins[1]), hist_bins=list(bins), mean_rgb=[0.0, 0.0, 0.0], area_px=0.0, aspect=1.0,
            extent_m=extent_m,
        )
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1], m.astype(np.uint8), list(bins), [0, 180, 0, 256]).ravel()
    hist = hist / max(float(hist.sum()), 1.0)
    vs, us = np.nonzero(m)
    w, h = us.max() - us.min() + 1, vs.max() - vs.min() + 1
    mean_rgb = image[m].reshape(-1, 3).mean(axis=0)
    return AppearanceDescriptor(
        hist=[float(x) for x in hist],
        hist_bins=list(bins),
        mean_rgb=[float(x) for x in mean_rgb],
        area_px=float(area),
        aspect=float(w / h),
        extent_m=extent_m,
    )


def similarity(a: AppearanceDescriptor, b: AppearanceDescriptor) -> float:
    """In [0, 1]: Bhattacharyya coefficient of the histograms blended with a mean-colour term.

    The colour term covers achromatic objects (white bowl vs grey plate), which the hue histogram hardly separates.
    """
    col = 1.0 - min(1.0, float(np.linalg.norm(np.subtract(a.mean_rgb, b.mean_rgb))) / 200.0)
    if a.hist_bins != b.hist_bins or len(a.hist) != len(b.hist) or sum(a.hist) <= 0 or sum(b.hist) <= 0:
        return col
    ha, hb = np.asarray(a.hist, float), np.asarray(b.hist, float)
    bc = float(np.sum(np.sqrt(ha / ha.sum() * hb / hb.sum())))
    return 0.6 * bc + 0.4 * col


_HUES = [
    (15, "red"), (40, "orange"), (70, "yellow"), (160, "green"), (200, "cyan"), (260, "blue"), (320, "purple"),
    (345, "pink"), (361, "red"),
]


def colour_name(rgb: list[float] | np.ndarray) -> str:
    """A plain colour word for a mean RGB (0-255), for guides and descriptions."""
    r, g, b = (float(x) / 255.0 for x in rgb)
    h, s, v = colorsys.rgb_to_hsv(r, g, b)
    if v < 0.22:
        return "black"
    if s < 0.18:
        return "white" if v > 0.75 else "grey"
    if s < 0.45 and v < 0.6 and 0.03 < h < 0.15:
        return "brown"
    deg = h * 360.0
    return next(name for limit, name in _HUES if deg < limit)
