"""An object too wide for the sampler's wanted free space each side, but not for the least, is gripped with the fingers
fully open, and scores below any grasp that has the wanted space (stack_and_sort's 7 cm block in the 85 mm gripper
got no candidate at all)."""

from __future__ import annotations

import pytest
from sm_perception.algorithms.grasps import GripperGeometry
from sm_perception.backends.reference import AntipodalGrasps
from sm_perception.settings import Settings

from .scenes import _box, render_parts


@pytest.fixture(scope="module")
def scene():
    parts = {
        "small": [_box((0.06, 0.06, 0.05), (0.45, -0.15, 0.025))],
        "wide": [_box((0.071, 0.071, 0.05), (0.45, 0.12, 0.025))],
        "too_wide": [_box((0.08, 0.08, 0.05), (0.60, -0.02, 0.025))],
    }
    return render_parts(parts, [], 480, 640, 0.0, 0)


def _grasps(scene, name):
    return AntipodalGrasps(Settings()).grasps(scene.rgb, scene.depth, scene.K, scene.T_base_cam,
                                              scene.seg == scene.names.index(name), 16).candidates


def test_a_block_near_the_opening_is_gripped_fully_open_at_a_lower_score(scene):
    g = GripperGeometry()
    wide = [c for c in _grasps(scene, "wide") if c.collision_free]
    assert wide, "no collision-free grasp of the 71 mm block"
    assert all(abs(c.width - g.max_opening) < 1e-9 for c in wide)
    small = [c for c in _grasps(scene, "small") if c.collision_free]
    assert small and all(c.width + 1e-9 < g.max_opening for c in small)
    assert max(c.quality for c in wide) < min(c.quality for c in small)


def test_a_block_wider_than_the_least_margin_allows_gets_no_grasp(scene):
    assert _grasps(scene, "too_wide") == []
