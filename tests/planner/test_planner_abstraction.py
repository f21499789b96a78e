"""The classical demo parser on synthetic demos: events, moved objects, destinations and demo identities."""

from __future__ import annotations

import numpy as np
from sm_planner.abstraction import DemoImage, baseline_plan, find_events, hand_mask, scene_state
from sm_planner.keyframes import select_keyframes, wrist_array
from synthetic import OBJECTS, PLATES, TABLE


def parse(demo, keyframes=None):
    if keyframes is None:
        keyframes = select_keyframes(wrist_array(demo.hands), demo.fps, 4, 0.0035, 12, diagonal_px=400).indices
    frames = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(demo.frames, demo.hands, strict=True))]
    return find_events(frames, keyframes)


def colour_of(desc, palette):
    return min(palette, key=lambda k: np.linalg.norm(np.subtract(desc.mean_rgb, palette[k])))


def test_recovers_sequence_and_identities(demo):
    events = parse(demo)
    assert [(colour_of(e.object_desc, OBJECTS), colour_of(e.dest_desc, PLATES)) for e in events] == demo.sequence
    plan = baseline_plan(events)
    assert [s.object.ref for s in plan.steps] == ["o1", "o2", "o1", "o3"]  # the red block is moved twice
    assert [s.destination.ref for s in plan.steps] == ["d1", "d2", "d3", "d1"]
    assert plan.steps[0].object.text == "red object" and plan.steps[1].destination.text == "black container"
    assert all(len(s.keyframe_refs) == 2 for s in plan.steps)


def test_median_composite_removes_an_unmasked_hand(demo_no_landmarks):
    events = parse(demo_no_landmarks)
    got = [(colour_of(e.object_desc, OBJECTS), colour_of(e.dest_desc, PLATES)) for e in events]
    assert got == demo_no_landmarks.sequence


def test_extra_keyframe_mid_carry_is_skipped(demo):
    keys = select_keyframes(wrist_array(demo.hands), demo.fps, 4, 0.0035, 12, diagonal_px=400).indices
    extra = sorted(keys + [(keys[0] + keys[1]) // 2])  # a spurious pause while carrying the first object
    events = parse(demo, extra)
    assert [(colour_of(e.object_desc, OBJECTS), colour_of(e.dest_desc, PLATES)) for e in events] == demo.sequence


def test_no_event_without_change(demo):
    still = [DemoImage(i, demo.frames[0], demo.hands[0]) for i in range(60)]
    assert find_events(still, [10, 40]) == []


def test_hand_mask_covers_the_hand(demo):
    i = demo.grasps[0]
    mask = hand_mask(demo.frames[i].shape[:2], demo.hands[i])
    skin = np.all(np.abs(demo.frames[i].astype(int) - (224, 172, 140)) < 12, axis=2)
    assert mask[skin].mean() > 0.97
    assert mask.mean() < 0.5


def test_scene_state_is_hand_free(demo):
    frames = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(demo.frames, demo.hands, strict=True))]
    img, known = scene_state(frames, demo.releases[0], backwards=False, bound=demo.grasps[1])
    skin = np.all(np.abs(img.astype(int) - (224, 172, 140)) < 12, axis=2)
    assert skin.sum() == 0 and known.mean() > 0.95
    assert np.abs(img[5, 5].astype(int) - TABLE).max() < 8
