"""The grasp sampler measures the grip height from what the object stands on: a cube stacked on a block is gripped
above the block's top, so the fingers do not close on the block too (tower_and_basket: 9 to 11 of 20 trials carried
the block off with the cube); a thing whose lower part a wall hides, or a ball, still stands on the table; a thing
propped on a tray's walls does not stand on them when the caller names the tray a receptacle."""

from __future__ import annotations

import numpy as np
import pytest
from sm_perception.algorithms.grasps import GripperGeometry, RestParams, resting_height
from sm_perception.backends.reference import AntipodalGrasps, border_cloud, object_and_scene_clouds, table_height
from sm_perception.settings import Settings
from supermimic.geometry.collision import GripperModel

from .scenes import _box, render_parts

BLOCK_TOP = 0.05


def _bin(cx, cy, sx=0.16, sy=0.16, wall=0.01, height=0.08, floor=0.01):
    """A walled receptacle: a floor ``floor`` thick and four walls, ``sx`` by ``sy`` outside."""
    return [
        _box((sx, sy, floor), (cx, cy, floor / 2)),
        _box((wall, sy, height), (cx - sx / 2 + wall / 2, cy, height / 2)),
        _box((wall, sy, height), (cx + sx / 2 - wall / 2, cy, height / 2)),
        _box((sx, wall, height), (cx, cy - sy / 2 + wall / 2, height / 2)),
        _box((sx, wall, height), (cx, cy + sy / 2 - wall / 2, height / 2)),
    ]


def _ball(radius, centre):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=30)
    m.translate(np.asarray(centre))
    return m


@pytest.fixture(scope="module")
def scene():
    """A 4 cm cube on a 5.6 cm block 5 cm tall; the same cube on the table; a cube in a bin whose front wall hides
    its lower half; a ball; at 640 x 480."""
    parts = {
        "block": [_box((0.056, 0.056, BLOCK_TOP), (0.50, -0.12, BLOCK_TOP / 2))],
        "stacked": [_box((0.04, 0.04, 0.04), (0.50, -0.12, BLOCK_TOP + 0.02))],
        "alone": [_box((0.04, 0.04, 0.04), (0.42, 0.10, 0.02))],
        "bin": _bin(0.62, 0.10),
        "in_bin": [_box((0.04, 0.04, 0.06), (0.60, 0.10, 0.01 + 0.03))],
        "ball": [_ball(0.025, (0.40, -0.02, 0.025))],
    }
    return render_parts(parts, ["bin"], 480, 640, 0.0, 0)


def _clouds(scene, name):
    mask = scene.seg == scene.names.index(name)
    obj, others = object_and_scene_clouds(scene.depth, scene.K, scene.T_base_cam, mask)
    table_z = table_height(others)
    obj = obj[obj[:, 2] > table_z + 0.004]
    return obj, border_cloud(scene.depth, scene.K, scene.T_base_cam, mask), table_z, mask


def test_a_stacked_cube_rests_on_the_block_top(scene):
    obj, border, table_z, _ = _clouds(scene, "stacked")
    assert abs(resting_height(obj, border, table_z) - BLOCK_TOP) < 0.004


@pytest.mark.parametrize("name", ["alone", "in_bin", "ball"])
def test_things_on_the_table_or_hidden_low_rest_on_the_table(scene, name):
    obj, border, table_z, _ = _clouds(scene, name)
    if name == "in_bin":  # its lower part is hidden: its lowest seen points lie well above the bin's floor
        assert np.percentile(obj[:, 2], 1) - table_z > RestParams().min_rest_m
    assert resting_height(obj, border, table_z) == table_z


def test_the_level_surface_must_surround_the_base(scene):
    """A support seen on one side only (a narrower arc than ``arc_deg``) is no support."""
    obj, border, table_z, _ = _clouds(scene, "stacked")
    centre = np.median(obj[:, :2], axis=0)
    front = np.arctan2(*(border[:, :2] - centre).T[::-1])
    one_side = border[np.abs(front - np.median(front)) < np.deg2rad(30)]
    assert resting_height(obj, one_side, table_z) == table_z
    assert resting_height(obj, border, table_z, RestParams(arc_deg=359.0)) == table_z


def _fingertip_low(candidate, open_width) -> float:
    """The lowest point of the fingertips of a candidate (base z), the fingers at ``open_width``."""
    from scipy.spatial.transform import Rotation

    g = GripperModel()
    R = Rotation.from_quat(candidate.quat).as_matrix()
    corners = [np.array([x, y, g.fingertip_below]) for lo, hi in g.finger_boxes(open_width)
               for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
    return float(min((R @ c + np.asarray(candidate.position))[2] for c in corners))


def test_the_fingers_of_a_stacked_grasp_stay_above_the_support(scene):
    backend = AntipodalGrasps(Settings())
    g = GripperModel()
    stacked = backend.grasps(scene.rgb, scene.depth, scene.K, scene.T_base_cam,
                             scene.seg == scene.names.index("stacked"), 16).candidates
    free = [c for c in stacked if c.collision_free]
    assert free, "no collision-free grasp of the stacked cube"
    for c in free:
        assert _fingertip_low(c, g.open_width) > BLOCK_TOP
    # the grip height is measured from what each cube stands on: the table for the cube alone, the block's top for
    # the stacked one (``GripperGeometry.min_grip_height`` above it, for a 4 cm cube)
    alone = backend.grasps(scene.rgb, scene.depth, scene.K, scene.T_base_cam,
                           scene.seg == scene.names.index("alone"), 16).candidates
    for cands, base in ((alone, 0.0), (free, BLOCK_TOP)):
        top_down = [c for c in cands if c.collision_free and c.approach[2] < -0.999]
        assert top_down
        for c in top_down:
            assert abs(c.position[2] - base - GripperGeometry().min_grip_height) < 0.003


def _turned(size, centre, yaw_deg):
    import open3d as o3d

    m = _box(size, centre)
    m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, np.deg2rad(yaw_deg))), center=np.asarray(centre))
    return m


def test_a_tray_s_walls_are_no_support_when_the_caller_names_the_tray():
    """Held-out irregular_traversal 2800: a cube a failed release left turned across a tray's corner, its lowest seen
    points on the two walls' tops. Those tops surround its seen side, so it was taken to stand on them, and its
    2.5 cm above them left the fingertips no room: no candidate was collision-free, twice. Told which pixels are the
    tray, the sampler measures from the table, and the walls stay obstacles for the collision check."""
    size, height, hd = 0.05, 0.026, 0.05 / np.sqrt(2)
    centre = (0.60 - (0.10 - hd + 0.01), -0.15 - (0.075 - hd + 0.01), 0.02 + height / 2)  # over the near corner
    scene = render_parts({"tray": _bin(0.60, -0.15, 0.20, 0.15, height=0.02, floor=0.005), "box": [_turned((size, size, height), centre, 45)]}, ["tray"],
                         480, 640, 0.0, 0)
    obj, border, table_z, mask = _clouds(scene, "box")
    tray = scene.seg == scene.names.index("tray")
    assert resting_height(obj, border, table_z) > table_z + 0.015  # the walls' tops, without the tray's pixels
    outside = border_cloud(scene.depth, scene.K, scene.T_base_cam, mask, exclude=tray)
    assert resting_height(obj, outside, table_z) == table_z
    backend = AntipodalGrasps(Settings())
    blind = backend.grasps(scene.rgb, scene.depth, scene.K, scene.T_base_cam, mask, 16).candidates
    told = backend.grasps(scene.rgb, scene.depth, scene.K, scene.T_base_cam, mask, 16, receptacles=tray).candidates
    assert not any(c.collision_free for c in blind)
    assert any(c.collision_free for c in told)
