"""One appearance descriptor for every service: perception's objects and the planner's demo regions compare alike."""

from __future__ import annotations

import numpy as np


def test_perception_describes_objects_with_the_shared_descriptor():
    from sm_perception.algorithms.appearance import describe_appearance
    from supermimic.appearance import describe_region, similarity

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    rgb[10:30, 20:44] = (200, 40, 30)
    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:44] = True
    a = describe_appearance(rgb, mask, extent_m=[0.05, 0.04, 0.03])
    b = describe_region(rgb, mask, extent_m=[0.05, 0.04, 0.03])
    assert a == b
    assert a.aspect == 24 / 20 and a.area_px == 480 and a.extent_m == [0.05, 0.04, 0.03]
    assert similarity(a, b) == 1.0
    other = describe_region(rgb, ~mask)
    assert similarity(a, other) < 0.7
