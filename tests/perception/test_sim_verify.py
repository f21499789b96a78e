"""The planner's reference verifier on the robot simulator's renders, segmented by the reference perception: its verdict
on a placement agrees with the scorer's (ground truth read here, in the test, only)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from supermimic.codec import rle_to_mask
from supermimic.contracts import Subtask
from supermimic.geometry.change import DepthChange

from .scenes import iou

pytestmark = pytest.mark.slow


def _view(world):
    """The reference segmentation of ``world`` now, with its RGB, depth and camera."""
    from sm_perception.backends.reference import TabletopObjects
    from sm_perception.settings import Settings

    rgb, depth = world.render_rgbd()
    K, T = world.camera.K.matrix(), np.asarray(world.camera.T_base_cam, float)
    return TabletopObjects(Settings()).objects(rgb, depth, K, T, None).objects, rgb, depth, K, T


def _id_of(objects, truth_mask) -> str:
    return objects[int(np.argmax([iou(rle_to_mask(o.mask), truth_mask) for o in objects]))].id


def _verify_put(world, thing: str, dest: str, pose, quat, setup=None):
    """Segment the scene, put ``thing`` at ``pose`` (kinematically, then let it settle), segment again and verify the
    step 'put ``thing`` in ``dest``' on the two views: (the verifier's result, the scorer's verdict)."""
    from sm_planner.planning import VerifyParams, verify_step

    world.reset(0)
    if setup is not None:
        setup(world)
        world.settle(1.0)
    before, rgb_b, d_b, K, T = _view(world)
    truth = world.segmentation()
    sub = Subtask(index=0, step=0, desc=f"put the {thing} in the {dest}", obj=_id_of(before, truth[thing]),
                  loc=_id_of(before, truth[dest]), guide="")
    world.set_object_pose(thing, pose, quat=tuple(quat))
    world.settle(1.5)
    after, rgb_a, d_a, _, _ = _view(world)
    v = verify_step(sub, rgb_b, rgb_a, before, after, holding_after=False, params=VerifyParams(),
                    change=lambda: DepthChange(d_b, d_a, K, T))
    return v, world.placement(thing) == dest


def test_a_bottle_leaning_out_over_the_bins_wall_from_inside_is_in_the_bin(sim_worlds):
    """tidy_up 3215 (held out): the bottle lay in the bin on the can, its neck 4.5 cm out over the front wall; the
    scorer passed it, the verifier failed it as 'propped on the wall, half outside', and the retry found no grasp."""
    world = sim_worlds("tidy_up")
    box = world.receptacle_volume("trash_bin")
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    c = (lo + hi) / 2

    def can_at_the_back(w):
        w.set_object_pose("can", [c[0] - 0.04, c[1] - 0.03, lo[2] + 0.05])

    v, truth = _verify_put(world, "bottle", "trash_bin", [hi[0] - 0.05, c[1] - 0.04, lo[2] + 0.09],
                           Rotation.from_euler("yz", [70, 20], degrees=True).as_quat(), setup=can_at_the_back)
    assert truth
    placement = next(ch for ch in v.checks if ch.name == "placement")
    assert placement.passed, placement.detail


def test_a_carton_lying_across_the_bins_wall_is_not_in_the_bin(sim_worlds):
    """Its centre over the wall or past it: not within the walls, however high it lies (tidy_up 2406, held out)."""
    world = sim_worlds("tidy_up")
    box = world.receptacle_volume("trash_bin")
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    c = (lo + hi) / 2
    v, truth = _verify_put(world, "milk", "trash_bin", [c[0], lo[1] - 0.01, lo[2] + 0.1],
                           Rotation.from_euler("yz", [60, 90], degrees=True).as_quat())
    placement = next(ch for ch in v.checks if ch.name == "placement")
    assert not truth
    assert not placement.passed, placement.detail
