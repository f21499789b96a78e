"""The reference algorithms on synthetic data with known truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sm_perception.algorithms.cloud import backproject, to_frame
from sm_perception.algorithms.depth import align_depth, apply_alignment, scale_cue_depth
from sm_perception.algorithms.grasps import GripperGeometry, sample_antipodal_grasps
from sm_perception.algorithms.hands import Detection, pick_demonstrating_hand
from sm_perception.algorithms.table import segment_tabletop
from sm_perception.algorithms.track import track_object

from .scenes import iou


def test_align_depth_recovers_known_scale_and_shift():
    rng = np.random.default_rng(0)
    reference = rng.uniform(0.5, 2.0, (60, 80)).astype(np.float32)
    scale, shift = 2.5, -0.3
    relative = (reference - shift) / scale
    reference_noisy = reference.copy()
    reference_noisy[::7, ::5] = 0.0  # sensor holes: masked out, never fitted
    reference_noisy[3, 3] = np.nan
    moving = np.zeros_like(reference, bool)
    moving[10:30, 10:30] = True
    relative_moved = relative.copy()
    relative_moved[moving] *= 0.5  # the moving object disagrees; the static mask excludes it
    a, b = align_depth(relative_moved, reference_noisy, ~moving)
    assert a == pytest.approx(scale, rel=0.01)
    assert b == pytest.approx(shift, abs=0.01 * abs(shift))
    metric = apply_alignment(relative, a, b)
    assert np.allclose(metric, reference, atol=1e-3)


def test_align_depth_refuses_too_few_pixels():
    with pytest.raises(ValueError, match="static pixels"):
        align_depth(np.ones((4, 4)), np.zeros((4, 4)))


def test_track_holds_through_lift_carry_place(motion):
    poses = track_object(motion.frames, motion.mask0)
    assert len(poses) == len(motion.frames)
    assert not any(p.lost for p in poses)
    err = [np.linalg.norm(p.centroid - c) for p, c in zip(poses, motion.centroids)]
    assert np.mean(err) <= 3.0
    scale_err = [abs(p.scale / s - 1) for p, s in zip(poses, motion.scales)]
    assert max(scale_err) < 0.01
    ious = [iou(p.mask, m) for p, m in zip(poses, motion.masks)]
    assert min(ious) > 0.8


def test_track_measures_the_scale_of_a_textureless_object():
    """A uniformly red cube face (no corners for Lucas-Kanade) lifts toward the camera and lands farther away: masked
    template matching alone cannot see its scale (a smaller copy fits its interior as well); the colour blob can."""
    rng = np.random.default_rng(3)
    h, w, n = 240, 320, 40
    table = rng.normal(150, 6, (h, w, 3)).clip(0, 255).astype(np.uint8)
    t = np.linspace(0, 1, n)
    scales = 1.0 + 0.2 * np.sin(np.pi * t) - 0.15 * t  # up to ~1.15 mid-way, 0.85 at the end
    centres = np.stack([60 + 180 * t, 170 - 60 * np.sin(np.pi * t)], axis=1)
    frames, half = [], 14.0
    for c, sc in zip(centres, scales, strict=True):
        f = table.copy()
        r = half * sc
        cv2.rectangle(f, (int(round(c[0] - r)), int(round(c[1] - r))), (int(round(c[0] + r)), int(round(c[1] + r))),
                      (200, 30, 30), -1)
        frames.append(f)
    frames = np.stack(frames)
    mask0 = np.zeros((h, w), bool)
    r0 = int(round(half))
    mask0[int(centres[0][1]) - r0:int(centres[0][1]) + r0 + 1, int(centres[0][0]) - r0:int(centres[0][0]) + r0 + 1] = True
    poses = track_object(frames, mask0)
    assert not any(p.lost for p in poses)
    scale_err = [abs(p.scale / s - 1) for p, s in zip(poses, scales, strict=True)]
    assert max(scale_err) < 0.05, np.round(scale_err, 3)
    assert np.mean([np.linalg.norm(p.centroid - c) for p, c in zip(poses, centres, strict=True)]) < 2.0


def test_track_follows_a_thing_whose_look_changes_as_it_turns():
    """A cube turned out of the image plane shows other faces: here its face darkens to half its brightness over the
    carry (turning from the light). Frame 0's look no longer fits it past mid-way (the frames were lost,
    irregular_traversal 2300); the last frame tracked well does, and the cube is followed to the end."""
    rng = np.random.default_rng(5)
    h, w, n = 240, 320, 40
    table = rng.normal(150, 6, (h, w, 3)).clip(0, 255).astype(np.uint8)
    t = np.linspace(0, 1, n)
    centres = np.stack([60 + 180 * t, 170 - 60 * np.sin(np.pi * t)], axis=1)
    frames, half = [], 14
    for c, k in zip(centres, 1.0 - 0.5 * t, strict=True):
        f = table.copy()
        u, v = int(round(c[0])), int(round(c[1]))
        cv2.rectangle(f, (u - half, v - half), (u + half, v + half), (int(200 * k), int(30 * k), int(30 * k)), -1)
        frames.append(f)
    frames = np.stack(frames)
    mask0 = np.zeros((h, w), bool)
    u0, v0 = int(round(centres[0][0])), int(round(centres[0][1]))
    mask0[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1] = True
    poses = track_object(frames, mask0)
    assert not any(p.lost for p in poses), [round(p.confidence, 2) for p in poses]
    assert max(np.linalg.norm(p.centroid - c) for p, c in zip(poses, centres, strict=True)) < 2.0


def test_track_flags_a_vanished_target(motion):
    frames = motion.frames.copy()
    frames[20:] = frames[-1]
    frames[20:, motion.masks[-1]] = 128  # the object is gone from frame 20 on
    poses = track_object(frames, motion.mask0)
    assert all(not p.lost for p in poses[:15])
    assert any(p.lost or p.occluded for p in poses[20:])


def test_scale_cue_depth_within_1cm_at_1m(motion):
    t_count, h, w, _ = motion.frames.shape
    v, u = np.mgrid[0:h, 0:w]
    background = (1.0 + 0.0002 * (v - h / 2)).astype(np.float32)  # a slightly tilted table at ~1 m
    object_depth = 0.97 + 0.00005 * (u - w / 2)  # the object's visible surface, 3 cm in front
    reference = np.where(motion.mask0, object_depth, background).astype(np.float32)
    reference[::11, ::13] = 0.0  # sensor holes
    poses = track_object(motion.frames, motion.mask0)
    c0 = poses[0].centroid
    depth = scale_cue_depth(reference, motion.mask0, [(p.centroid, p.scale, p.angle) for p in poses], c0)
    assert depth.shape == (t_count, h, w) and depth.dtype == np.float32
    errors = []
    for t in range(t_count):
        inner = cv2.erode(motion.masks[t].astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        valid = inner & (depth[t] > 0)
        # the truth: the frame-0 surface moved rigidly towards the camera by the factor 1 / s_t
        s = motion.scales[t]
        truth = 0.97 / s
        errors.append(np.abs(depth[t][valid] - truth).mean())
        static = ~cv2.dilate(motion.masks[t].astype(np.uint8) | motion.mask0.astype(np.uint8),
                             np.ones((9, 9), np.uint8)).astype(bool)
        keep = static & (reference > 0)
        assert np.allclose(depth[t][keep], reference[keep])
    assert max(errors) < 0.01


def test_segment_tabletop_finds_every_object_once(scene):
    segments, table_z = segment_tabletop(scene.depth, scene.K, scene.T_base_cam)
    assert table_z == pytest.approx(scene.table_z, abs=0.005)
    assert len(segments) == len(scene.names)
    matched = []
    for i, name in enumerate(scene.names):
        truth = scene.seg == i
        scores = [iou(s.mask, truth) for s in segments]
        best = int(np.argmax(scores))
        assert scores[best] >= 0.7, (name, scores)
        matched.append(best)
        assert segments[best].is_receptacle == scene.receptacle[i], name
        if scene.receptacle[i]:
            lo, hi = (np.asarray(x) for x in segments[best].opening)
            assert np.all(hi > lo) and hi[2] > segments[best].top_z
    assert len(set(matched)) == len(scene.names)


def test_grasps_fit_the_gripper_and_are_collision_free(scene):
    g = GripperGeometry()
    all_pts, pix = backproject(scene.depth, scene.K)
    labels = scene.seg[pix[:, 0], pix[:, 1]]
    base = to_frame(all_pts, scene.T_base_cam)
    for i, name in enumerate(scene.names):
        if scene.receptacle[i]:
            continue
        obj = base[labels == i]
        others = base[(labels != i) & (base[:, 2] > scene.table_z + 0.005)]
        grasps = sample_antipodal_grasps(obj, others, scene.table_z, scene.T_base_cam[:3, 3], g)
        assert grasps, name
        top = grasps[0]
        assert top.collision_free, name
        assert top.width <= g.max_opening
        assert np.allclose(top.approach, [0, 0, -1], atol=1e-6), name  # top-down preferred
        assert np.isclose(np.linalg.norm(top.quat), 1.0)
        assert np.allclose(top.rotation[:, 2], top.approach)
        # the grip point sits inside the object's footprint and below its top
        lo, hi = obj.min(axis=0), obj.max(axis=0)
        assert np.all(top.position[:2] > lo[:2] - 0.005) and np.all(top.position[:2] < hi[:2] + 0.005), name
        assert scene.table_z < top.position[2] < hi[2]


def test_grasps_reject_objects_wider_than_the_opening(scene):
    all_pts, pix = backproject(scene.depth, scene.K)
    base = to_frame(all_pts, scene.T_base_cam)
    labels = scene.seg[pix[:, 0], pix[:, 1]]
    narrow = GripperGeometry(max_opening=0.03)
    can = base[labels == scene.names.index("can")]
    assert sample_antipodal_grasps(can, np.zeros((0, 3)), scene.table_z, scene.T_base_cam[:3, 3], narrow) == []


def _det(u: float, v: float, label: str = "Right") -> Detection:
    pts = np.tile([u, v], (21, 1)).astype(float)
    return Detection(pts, label, 0.9)


def test_pick_demonstrating_hand_takes_the_hand_that_moves_most():
    frames = []
    for t in range(20):
        still = _det(50, 200, "Left")
        moving = _det(300 + 10 * t, 100 + 3 * t, "Right")
        frames.append([still, moving] if t % 2 else [moving, still])
    frames.append([])
    chosen = pick_demonstrating_hand(frames)
    assert chosen[-1] is None
    assert all(c is not None and c.handedness == "Right" for c in chosen[:-1])


def test_pick_demonstrating_hand_with_one_hand_keeps_all():
    frames = [[_det(10 * t, 10)] if t != 3 else [] for t in range(8)]
    chosen = pick_demonstrating_hand(frames)
    assert [c is None for c in chosen] == [t == 3 for t in range(8)]


def test_pick_demonstrating_hand_keeps_the_hand_from_a_stale_spurious_track():
    """A spurious second hand seen for two frames (a brown loaf taken for a fist) must not take the real hand's
    detections later because its gate has grown with its age: measured on a meal_prep demo, where it cost the hand for
    three seconds, the two keyframes there and the hand mask of the end scene."""
    frames: list[list[Detection]] = []
    for t in range(60):
        hand = _det(100 + 8 * t, 200)
        if t in (38, 39):  # the detector misses the hand, then finds it again past the loaf
            frames.append([])
        else:
            frames.append([hand, _det(400, 260)] if t in (10, 11) else [hand])
    chosen = pick_demonstrating_hand(frames)
    for t, c in enumerate(chosen):
        if t in (38, 39):
            assert c is None
        else:
            assert c is not None and abs(c.landmarks[0, 0] - (100 + 8 * t)) < 1e-9, t


def _sized(u: float, v: float, size: float, label: str) -> Detection:
    """A hand whose landmarks span a box ``size`` px across (its diagonal), wrist at (u, v)."""
    pts = np.tile([u, v], (21, 1)).astype(float)
    pts[1:] += np.linspace(0.0, size / np.sqrt(2.0), 20)[:, None]
    return Detection(pts, label, 0.9)


def test_a_hand_passing_over_a_small_still_false_hand_keeps_its_track():
    """A still, small false hand (a picture on a box, 43 px) seen beside the real one (115 px) for the whole second
    half: the real hand's path crosses it, and by wrist distance alone the two tracks swapped there, so the chosen
    track was the false hand before the crossing (meal_prep demo 7209 lost its first two steps). Hands of such
    different sizes are not linked."""
    frames: list[list[Detection]] = []
    for t in range(80):
        hand = _sized(100 + 5 * t, 270, 115 + 30 * (t % 20 > 10), "Left")  # opening and closing as it goes
        frames.append([hand, _sized(300, 272, 43, "Right")] if t >= 30 else [hand])
    chosen = pick_demonstrating_hand(frames)
    for t, c in enumerate(chosen):
        assert c is not None and abs(c.landmarks[0, 0] - (100 + 5 * t)) < 1e-9, t
