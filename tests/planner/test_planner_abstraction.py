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
    # a lone unpaired keyframe (a pause) is no missed carry: the plan still covers the demo
    from sm_planner.abstraction import plan_coverage

    frames = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(demo.frames, demo.hands, strict=True))]
    coverage = plan_coverage(frames, extra, events)
    assert coverage.complete and coverage.unpaired_carries == [] and len(coverage.keyframes_unpaired) == 1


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


def test_a_landing_in_front_of_an_earlier_plate_is_a_new_destination():
    """A cube set on the front plate rises, in the image, over the plate behind it, where an earlier step put
    something: its landing overlaps that plate's region by 40 %, but lies mostly over the plate it was released
    over, so it is a new destination; set down on the plate behind, it is the same one again."""
    import numpy as np
    from sm_planner.abstraction import PickPlaceEvent
    from supermimic.appearance import describe_region

    h, w = 240, 320
    img = np.full((h, w, 3), 150, np.uint8)
    back, front = np.zeros((h, w), bool), np.zeros((h, w), bool)
    back[40:100, 100:220], front[100:170, 100:220] = True, True
    img[back], img[front] = (240, 240, 240), (25, 25, 25)

    def event(k: int, landing: np.ndarray, region: np.ndarray) -> PickPlaceEvent:
        vs, us = np.nonzero(landing)
        cube = img.copy()
        cube[landing] = (200, 30, 30) if k == 0 else (30, 60, 220)
        return PickPlaceEvent(grasp=100 * k, release=100 * k + 40, source_mask=np.zeros((h, w), bool),
                              dest_mask=landing, source_px=np.array([20.0, 200.0 + k]),
                              dest_px=np.array([us.mean(), vs.mean()]), object_desc=describe_region(cube, landing),
                              dest_desc=describe_region(img, region), dest_region=region,
                              evidence={"source_seen": False})

    first = np.zeros((h, w), bool)
    first[60:80, 150:170] = True
    rising = np.zeros((h, w), bool)
    rising[88:118, 150:170] = True  # 12 of its 30 rows over the back plate
    plan = baseline_plan([event(0, first, back), event(1, rising, front)])
    assert [s.destination.ref for s in plan.steps] == ["d1", "d2"]
    again = np.zeros((h, w), bool)
    again[50:70, 180:200] = True
    plan = baseline_plan([event(0, first, back), event(1, again, back)])
    assert [s.destination.ref for s in plan.steps] == ["d1", "d1"]


def test_plan_coverage_flags_a_demo_event_the_parse_missed(demo):
    """The parse is checked against the demo's start and end scenes: with every event, nothing is unexplained; with
    the last event lost (its keyframes never detected), its object's move shows as an unexplained change."""
    from sm_planner.abstraction import plan_coverage

    frames = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(demo.frames, demo.hands, strict=True))]
    keys = select_keyframes(wrist_array(demo.hands), demo.fps, 4, 0.0035, 12, diagonal_px=400).indices
    events = find_events(frames, keys)
    full = plan_coverage(frames, keys, events)
    assert full.complete and full.unexplained == [] and full.keyframes_unpaired == []
    assert full.implied_steps == len(events) == len(demo.sequence)
    short = plan_coverage(frames, keys[:-2], events[:-1])
    assert not short.complete and len(short.unexplained) >= 1
    # the unexplained change lies where the lost step's object was or went
    u, v = short.unexplained[0]
    lost = events[-1]
    near = [np.hypot(*(np.array([u, v]) - p)) for p in (lost.source_px, lost.dest_px)]
    assert min(near) < 30
    # the keyframes were found but the parse lost the event between them: the hand carried between two keyframes no
    # step uses, evidence of its own
    lost_event = plan_coverage(frames, keys, events[:-1])
    assert not lost_event.complete and lost_event.unpaired_carries == [[lost.grasp, lost.release]]
    assert lost_event.implied_steps == len(events)
