"""Hand landmarks, as both perception's hand linker and the planner's demo parse read them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def hand_size(landmarks: np.ndarray | Sequence[Sequence[float]]) -> float:
    """A hand's size in pixels: the diagonal of its landmarks' bounding box (21 MediaPipe landmarks, (u, v))."""
    lm = np.asarray(landmarks, dtype=float)
    return float(np.linalg.norm(lm.max(axis=0) - lm.min(axis=0)))
