"""The reference backends on the robot simulator's task scenes and the demo renderer's videos (ground truth is read
here, in the test, only)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from supermimic.codec import decode_video, rle_to_mask

from .scenes import iou

pytestmark = pytest.mark.slow
TASKS = ["meal_prep", "tidy_up", "irregular_traversal"]


@pytest.fixture(scope="module")
def settings():
    from sm_perception.settings import Settings

    return Settings()


def _observe(world):
    rgb, depth = world.render_rgbd()
    return rgb, depth, world.camera.K.matrix(), np.asarray(world.camera.T_base_cam, float)


def _segment(world, settings):
    """The reference segmentation of ``world`` now: (its objects, their masks, the simulator's true masks)."""
    from sm_perception.backends.reference import TabletopObjects

    rgb, depth, K, T = _observe(world)
    res = TabletopObjects(settings).objects(rgb, depth, K, T, None)
    return res, [rle_to_mask(o.mask) for o in res.objects], world.segmentation()


def _assert_found_in(world, settings, thing: str, receptacle: str) -> None:
    """Segmenting ``world`` now finds ``thing`` as an object of its own (IoU >= 0.5 with its true mask, not a
    receptacle), and the segment most like ``receptacle`` is a receptacle."""
    res, masks, truth = _segment(world, settings)
    found = [iou(m, truth[thing]) for m in masks]
    best = int(np.argmax(found))
    assert found[best] >= 0.5 and not res.objects[best].is_receptacle, (found[best], res.objects[best].is_receptacle)
    assert res.objects[int(np.argmax([iou(m, truth[receptacle]) for m in masks]))].is_receptacle


@pytest.mark.parametrize("task", TASKS)
def test_objects_finds_every_object_once(sim_worlds, settings, task):
    world = sim_worlds(task)
    world.reset(0)
    res, masks, truth = _segment(world, settings)
    names = world.object_names + world.receptacle_names
    assert len(res.objects) == len(names), [o.centroid for o in res.objects]
    assert res.table_z == pytest.approx(world.table_z, abs=0.003)
    used = set()
    for name in names:
        scores = [iou(m, truth[name]) for m in masks]
        best = int(np.argmax(scores))
        assert scores[best] >= 0.7, (name, max(scores))
        used.add(best)
        assert res.objects[best].is_receptacle == (name in world.receptacle_names), name
        if name in world.receptacle_names:
            centre, _ = world.object_pose(name)
            assert res.objects[best].opening.contains([centre[0], centre[1], centre[2] + 0.02], margin=0.01), name
    assert len(used) == len(names)


def test_a_printed_box_is_one_object(sim_worlds, settings):
    """The cereal box's print (red and yellow regions, each a blob of its own) is no two things touching (meal_prep,
    robot seed 2401: a split on hue alone, tried in 40cecbe, cut it in two)."""
    world = sim_worlds("meal_prep")
    world.reset(2401)
    res, masks, truth = _segment(world, settings)
    on_box = [o for o, m in zip(res.objects, masks) if (m & truth["cereal"]).sum() > 0.5 * m.sum()]
    assert len(on_box) == 1, [(o.centroid, o.extent) for o in on_box]
    assert len(res.objects) == len(world.object_names + world.receptacle_names)


def test_objects_mid_task_splits_touching_trays_and_touching_objects(sim_worlds, settings):
    """Irregular Traversal after six moves (robot seed 1000): a cylinder standing in a tray hides part of its rim (the
    tray's hole leaks and two trays cluster as one), and a cube placed beside it touches it. Every thing is still found
    once, and the shaded faces of a single cube are not split by colour."""
    world = sim_worlds("irregular_traversal")
    world.reset(1000)
    moves = [("red_cube", "white_plate"), ("blue_cube", "black_plate"), ("red_cube", "cyan_plate"),
             ("green_cylinder", "white_plate"), ("orange_cube", "pink_plate"), ("blue_cube", "white_plate")]
    for k, (obj, rec) in enumerate(moves):
        c, _ = world.object_pose(rec)
        off = np.random.default_rng(k).uniform(-0.03, 0.03, 2)
        world.set_object_pose(obj, [c[0] + off[0], c[1] + off[1], c[2] + 0.04])
        world.settle(0.6)
    res, masks, truth = _segment(world, settings)
    names = world.object_names + world.receptacle_names
    best = {n: int(np.argmax([iou(m, truth[n]) for m in masks])) for n in names}
    assert len(res.objects) == len(names), sorted(best.items())
    assert len(set(best.values())) == len(names), best
    for n in names:
        assert iou(masks[best[n]], truth[n]) >= 0.5, n
        assert res.objects[best[n]].is_receptacle == (n in world.receptacle_names), n


@pytest.mark.parametrize("seed", [1000, 1001, 1002])
def test_three_touching_things_of_three_hues_are_three(sim_worlds, settings, seed):
    """A green cylinder, a blue and a red cube touching in one tray (held-out irregular_traversal 2800 before step 6):
    a single two-way split by colour made the red cube and the other two, and the plan found no green object."""
    world = sim_worlds("irregular_traversal")
    world.reset(seed)
    c, _ = world.object_pose("white_plate")
    for name, off in [("green_cylinder", (-0.035, -0.015)), ("blue_cube", (0.02, -0.03)), ("red_cube", (0.005, 0.035))]:
        world.set_object_pose(name, [c[0] + off[0], c[1] + off[1], c[2] + 0.04])
        world.settle(0.6)
    _, masks, truth = _segment(world, settings)
    best = {n: max(range(len(masks)), key=lambda i: iou(masks[i], truth[n]))
            for n in ("green_cylinder", "blue_cube", "red_cube")}
    assert len(set(best.values())) == 3, best
    for n, i in best.items():
        assert iou(masks[i], truth[n]) >= 0.6, (n, iou(masks[i], truth[n]))


@pytest.mark.parametrize("side", [(1, 0), (-1, 0), (0, 1), (0, -1)])
def test_a_cube_against_a_tray_s_wall_keeps_its_lower_part(sim_worlds, settings, side):
    """The split of a receptacle from its contents gives the receptacle what lies in the walls' band below the rim: a
    red cube against a white tray's wall lost the lower part of its faces (IoU 0.71-0.75 with its true mask; tuning
    irregular_traversal 1009, where the imagined video then left that part behind and the track was lost). Grown back
    by colour, the cube's segment covers it."""
    world = sim_worlds("irregular_traversal")
    world.reset(1000)
    box = world.receptacle_volume("white_plate", margin_xy=0.0)
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    world.set_object_pose("red_cube", [c[0] + side[0] * (half[0] - 0.036), c[1] + side[1] * (half[1] - 0.036),
                                       hi[2] + 0.01])
    world.settle(0.8)
    res, masks, truth = _segment(world, settings)
    best = max(range(len(masks)), key=lambda i: iou(masks[i], truth["red_cube"]))
    assert not res.objects[best].is_receptacle and iou(masks[best], truth["red_cube"]) >= 0.85


@pytest.mark.parametrize("task", TASKS)
def test_top_grasp_fits_and_is_collision_free(sim_worlds, settings, task):
    from sm_perception.backends.reference import AntipodalGrasps

    world = sim_worlds(task)
    world.reset(0)
    rgb, depth, K, T = _observe(world)
    truth = world.segmentation()
    backend = AntipodalGrasps(settings)
    for name in world.object_names:
        res = backend.grasps(rgb, depth, K, T, truth[name], 8)
        assert res.candidates, name
        top = res.candidates[0]
        assert top.collision_free and top.width <= settings.gripper_max_opening_m, name
        centre, _ = world.object_pose(name)
        assert np.linalg.norm(np.subtract(top.position[:2], centre[:2])) < 0.03, name


def test_executed_top_grasps_lift_the_objects(sim_worlds, settings):
    """Each object of two tasks, grasped by the top candidate and lifted by the simulated arm: >= 90% are held."""
    from sm_perception.backends.reference import AntipodalGrasps

    backend = AntipodalGrasps(settings)
    trials, lifted = 0, []
    for task in ("meal_prep", "tidy_up"):
        world = sim_worlds(task)
        for name in world.object_names:
            world.reset(0)
            rgb, depth, K, T = _observe(world)
            _, r_now = world.ee_pose()  # proprioception, as the observation's robot_state carries it
            quat = Rotation.from_matrix(r_now).as_quat().tolist()
            top = backend.grasps(rgb, depth, K, T, world.segmentation()[name], 4, quat).candidates[0]
            p = np.asarray(top.position)
            rep = world.pick_and_place(top.position, top.quat, [[p[0], p[1], p[2] + 0.12]])
            trials += 1
            lifted.append((name, rep.status == "completed" and rep.grasp_detected))
    assert sum(ok for _, ok in lifted) >= 0.9 * trials, lifted


def test_hands_on_a_rendered_demo(tmp_path_factory, settings):
    render = pytest.importorskip("sm_robot.demo.render", reason="the demo renderer is absent")
    from sm_perception.backends.reference import MediaPipeHandsBackend

    info = render.cached_demo("meal_prep", 0, tmp_path_factory.mktemp("demos"), subtasks=1)
    with open(info.video_path, "rb") as f:
        frames, fps = decode_video(f.read())
    track = MediaPipeHandsBackend(settings).hands(frames, fps)
    visible = [t for t, w in enumerate(info.wrist_px) if w is not None and t < len(frames)]
    found = [t for t in visible if track.frames[t].detected]
    assert len(found) >= 0.9 * len(visible)
    err = [np.linalg.norm(np.subtract(track.frames[t].wrist_px, info.wrist_px[t])) for t in found]
    assert np.median(err) < 10.0


@pytest.mark.parametrize("task", ["meal_prep", "tidy_up"])
def test_object_placed_in_a_receptacle_is_its_own_object(sim_worlds, settings, task):
    """Verification needs the placed object back: it touches the receptacle, yet must not merge with it."""
    world = sim_worlds(task)
    world.reset(0)
    step = world.task.sequence[0]
    box = world.receptacle_volume(step.destination)
    centre = (np.asarray(box.min) + np.asarray(box.max)) / 2
    world.set_object_pose(step.object, [centre[0], centre[1], box.min[2] + 0.06])
    world.settle(0.8)
    res, masks, truth = _segment(world, settings)
    scores = [iou(m, truth[step.object]) for m in masks]
    best = int(np.argmax(scores))
    assert scores[best] >= 0.5, max(scores)
    assert not res.objects[best].is_receptacle
    dest = [iou(m, truth[step.destination]) for m in masks]
    assert res.objects[int(np.argmax(dest))].is_receptacle
    assert int(np.argmax(dest)) != best


@pytest.mark.parametrize("tilt_deg,dx", [(-50, 0.03), (-50, -0.03), (50, -0.03)])
def test_a_bottle_leaning_in_a_bin_beside_a_can_is_its_own_object_and_the_bin_a_receptacle(sim_worlds, settings,
                                                                                           tilt_deg, dx):
    """A tall thing leaning in a bin covers most of its floor, which itself lies below the height cut: the inner points
    are all contents, not a floor at their 10th percentile (tidy_up 1000: the bottle, above that 'floor', stayed with
    the bin, which was then no longer concave, no receptacle at all; the next step found no bin to put the milk in).
    These poses lost the bottle (IoU 0.09-0.18) before ``floor_min_share``."""
    world = sim_worlds("tidy_up")
    world.reset(0)
    box = world.receptacle_volume("trash_bin")
    lo, c = np.asarray(box.min), (np.asarray(box.min) + np.asarray(box.max)) / 2
    world.set_object_pose("can", [c[0] - 0.01, c[1] - 0.02, lo[2] + 0.05])
    quat = Rotation.from_euler("y", tilt_deg, degrees=True).as_quat()  # x, y, z, w
    world.set_object_pose("bottle", [c[0] + dx, c[1] + 0.02, lo[2] + 0.1], quat=tuple(quat))
    world.settle(1.5)
    assert world.placement("bottle") == "trash_bin"
    _assert_found_in(world, settings, "bottle", "trash_bin")


@pytest.mark.parametrize("what", ["bottle lying on the can in the bin", "carton lying across the bin's wall"])
def test_a_thing_lying_tilted_in_or_across_a_bin_is_an_object_not_a_receptacle(sim_worlds, settings, what):
    """A long thing lying tilted is wide and its middle lies below its high end, like a bin's floor below its walls; but
    a bin's rim stands on every side (``TabletopParams.rim_min_sectors``), a tilted thing is high at one end only. And
    what lies in a bin is a thing, never a receptacle. tidy_up 1016: the bottle lying diagonally against the can in
    the bin segmented with it as a 'container'; 1001: the milk carton lying across the bin's wall, as one. No step can
    pick up a receptacle, so each retry found no object to move."""
    world = sim_worlds("tidy_up")
    world.reset(0)
    box = world.receptacle_volume("trash_bin")
    lo, hi = np.asarray(box.min), np.asarray(box.max)
    c = (lo + hi) / 2
    if what.startswith("bottle"):  # lying diagonally, its base against the can
        world.set_object_pose("can", [c[0] - 0.05, c[1] - 0.05, lo[2] + 0.05])
        thing, pose = "bottle", [c[0] + 0.02, c[1] + 0.01, lo[2] + 0.06]
        quat = Rotation.from_euler("yz", [80, 45], degrees=True).as_quat()
    else:  # tilted 60 degrees across the bin's low-y wall, half outside
        thing, pose = "milk", [c[0], lo[1] - 0.01, lo[2] + 0.1]
        quat = Rotation.from_euler("yz", [60, 90], degrees=True).as_quat()
    world.set_object_pose(thing, pose, quat=tuple(quat))
    world.settle(1.5)
    _assert_found_in(world, settings, thing, "trash_bin")


def test_a_box_standing_at_a_bins_wall_leaves_the_bin_a_receptacle(sim_worlds, settings):
    """What lies in a bin leaves its segment whole: a few of its points too few to be a thing (slivers of a tall box
    seen past the wall) would stay on the bin's floor, in its middle, as high as the box, and the bin would not be
    concave (meal_prep 0, the cereal box standing at the snack bin's far wall, set by a random drop). Before, the bin
    and the box were one 'container', so no step could find the box."""
    world = sim_worlds("meal_prep")
    world.reset(0)
    (bx, by, bz), _ = world.object_pose("snack_bin")
    world.set_object_pose("cereal", [bx - 0.041, by + 0.046, bz + 0.125], quat=(0.0, 0.0, 0.8597, 0.5107))
    world.settle(1.0)
    _assert_found_in(world, settings, "cereal", "snack_bin")


def test_trays_a_centimetre_apart_keep_their_own_walls(sim_worlds, settings):
    """Two trays a centimetre apart cluster as one and are split at their floors; a cube standing in the black tray by
    its far wall hides the floor behind it, so the white tray's floor lay nearer to part of that wall, and the wall went
    to the white tray: 5 cm wider than it is, a cube perched on its near wall seemed inside it (irregular_traversal
    2313, the job ended `succeeded` with that step not done). Each tray's segment now spans that tray alone."""
    world = sim_worlds("irregular_traversal")
    world.reset(2313)
    z = world.object_pose("white_plate")[0][2] + 0.04
    for obj, xy in (("green_cylinder", (0.385, 0.300)), ("blue_cube", (0.582, 0.251)),
                    ("red_cube", (0.376, -0.311)), ("orange_cube", (0.585, -0.224))):
        world.set_object_pose(obj, [xy[0], xy[1], z])
        world.settle(0.6)
    res, masks, truth = _segment(world, settings)
    for tray in ("white_plate", "black_plate"):
        seg = res.objects[int(np.argmax([iou(m, truth[tray]) for m in masks]))]
        assert seg.is_receptacle, tray
        size = world.task.receptacle(tray).size
        # the segment's footprint takes a rim of edge pixels (1.6 cm on these trays), never a neighbour's wall
        assert max(seg.extent[:2]) <= max(size[:2]) + 0.025, (tray, seg.extent)


def test_a_black_tray_and_a_white_one_with_two_things_in_it_are_two_receptacles(sim_worlds, settings):
    """The white tray, its floor covered by a cylinder and a cube standing in it, left only a small seed off its
    centre; the empty black tray it touches was the nearer seed for most of its walls, and the two came out as one
    33 cm 'plate' (irregular_traversal 3209, held out: no black container was left for step 6). Receptacles of
    clearly different colours keep the walls that show their colour."""
    world = sim_worlds("irregular_traversal")
    world.reset(3209)
    z = world.object_pose("white_plate")[0][2] + 0.04
    for obj, xy in (("red_cube", (0.371, -0.334)), ("orange_cube", (0.587, -0.2)), ("blue_cube", (0.451, 0.309)),
                    ("green_cylinder", (0.398, 0.351))):
        world.set_object_pose(obj, [xy[0], xy[1], z])
        world.settle(0.6)
    res, masks, truth = _segment(world, settings)
    picked = []
    for tray in ("white_plate", "black_plate"):
        best = int(np.argmax([iou(m, truth[tray]) for m in masks]))
        seg = res.objects[best]
        assert seg.is_receptacle, tray
        size = world.task.receptacle(tray).size
        assert max(seg.extent[:2]) <= max(size[:2]) + 0.025, (tray, seg.extent)
        picked.append(best)
    assert picked[0] != picked[1]
