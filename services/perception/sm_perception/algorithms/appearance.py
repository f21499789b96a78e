"""Appearance descriptor of a segmented object: what the planner matches across the demo and the robot's scene."""

from __future__ import annotations

import cv2
import numpy as np
from supermimic.contracts import AppearanceDescriptor

HIST_BINS = (12, 4)  # hue x saturation; coarse on purpose so lighting changes between scenes do not dominate


def mask_box(mask: np.ndarray) -> list[float]:
    """(u0, v0, u1, v1) of a non-empty mask, u1/v1 exclusive."""
    vs, us = np.nonzero(mask)
    return [float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)]


def describe_appearance(rgb: np.ndarray, mask: np.ndarray, extent_m: list[float] | None = None) -> AppearanceDescriptor:
    """L1-normalised HS histogram, mean RGB, pixel area and box aspect of ``mask`` in ``rgb``, plus its metric extent when known."""
    m8 = mask.astype(np.uint8)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1], m8, list(HIST_BINS), [0, 180, 0, 256]).ravel()
    hist = hist / max(float(hist.sum()), 1.0)
    u0, v0, u1, v1 = mask_box(mask)
    mean = rgb[mask].reshape(-1, 3).mean(axis=0)
    return AppearanceDescriptor(
        hist=[float(x) for x in hist],
        hist_bins=list(HIST_BINS),
        mean_rgb=[float(x) for x in mean],
        area_px=float(mask.sum()),
        aspect=float((u1 - u0) / max(v1 - v0, 1.0)),
        extent_m=extent_m,
    )
