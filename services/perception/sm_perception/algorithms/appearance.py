"""Appearance descriptor of a segmented object: what the planner matches across the demo and the robot's scene."""

from __future__ import annotations

import numpy as np
from supermimic.appearance import describe_region
from supermimic.contracts import AppearanceDescriptor


def mask_box(mask: np.ndarray) -> list[float]:
    """(u0, v0, u1, v1) of a non-empty mask, u1/v1 exclusive."""
    vs, us = np.nonzero(mask)
    return [float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)]


def describe_appearance(rgb: np.ndarray, mask: np.ndarray, extent_m: list[float] | None = None) -> AppearanceDescriptor:
    """The shared descriptor (``supermimic.appearance.describe_region``) of ``mask`` in ``rgb``, with the object's
    metric extent when known."""
    return describe_region(rgb, mask, extent_m=extent_m)
