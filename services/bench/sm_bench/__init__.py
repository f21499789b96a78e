"""Benches that drive several services' code in one process, so they depend on every service (its pyproject says
so). No service imports another; these benches may, and nothing imports them.

- ``python -m sm_bench.planner``: keyframes, sequence recovery, endpoint latency and VLM request sizes, on demos
  rendered by the robot's demo renderer and scenes segmented by perception's tabletop segmentation;
- ``python -m sm_bench.perception``: frames per second and memory per perception endpoint, on rendered demos and
  simulator scenes;
- ``python -m sm_bench.segmentation``: the reference segmenter on cluttered destinations, against the simulator's
  instance masks.
"""

from __future__ import annotations

import numpy as np


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of one image (0 when both are empty)."""
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)

