"""Scene the hand hides on one whole side of a keyframe, and a hand mask wider than the hand (issue 20).

1. A demo whose hand rests over the first destination from its first frame until the first grasp leaves that
   destination unseen in every frame before the grasp: the before state does not know it, no change shows at the
   landing, and the step was lost (``tower_and_basket`` demo seed 7000 with MediaPipe wrists). The same holds for a
   hand resting over the last source to the demo's end (``tidy_up`` 6102). Such pixels are taken from the carry
   (``fill_from_carry``), and they are no evidence about the object's source or landing.
2. The mask drawn from MediaPipe's landmarks alone is the hull grown by a wide margin plus two palm-wide forearm bands:
   it also hides what lies beside a bare arm, such as a block the hand has just set down next to its wrist. On a bare
   arm it is cut to the pixels that look like the palm (``_trim_to_skin``); on a sleeve it stays whole.
"""

from __future__ import annotations

import numpy as np
from scenes import FAR, FLOOR, H, W, centre, demo, drawer, path, rect
from sm_planner.abstraction import DEFAULT, baseline_plan, fill_from_carry, find_events, hand_mask, scene_state
from supermimic.contracts import HandFrame

G1, R1, G2, R2 = 20, 40, 60, 80


def test_a_destination_hidden_from_the_start_until_the_grasp_is_taken_from_the_carry():
    spot = rect(150, 210, 200, 290)
    src_a, land_a = rect(60, 90, 60, 90), rect(165, 195, 230, 260)
    src_b, land_b = rect(60, 90, 140, 170), rect(165, 195, 30, 60)
    stops = [(0, centre(src_a)), (G1, centre(src_a)), (R1, centre(land_a)), (G2, centre(src_b)),
             (R2, centre(land_b)), (100, FAR)]
    draw = drawer([(spot, (235, 120, 175))],
                  [(src_a, land_a, (40, 170, 60), G1, R1), (src_b, land_b, (200, 30, 30), G2, R2)])
    # the arm lies over the spot from the first frame until the first grasp
    arm = rect(95, H, 190, 300)
    frames = demo(draw, lambda t: path(t, stops), lambda t: arm if t <= G1 else None)

    before, known = scene_state(frames, G1, backwards=True, bound=0)
    assert not known[land_a].any()  # never seen before the grasp
    filled, known2, carried = fill_from_carry(frames, before, known, G1, R1, True, DEFAULT)
    assert known2[land_a].all() and carried[land_a].all() and not carried[src_b].any()
    assert np.abs(filled[land_a].astype(int) - (235, 120, 175)).sum(axis=1).max() == 0  # the spot, still empty

    events = find_events(frames, [G1, R1, G2, R2])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2)]
    assert (events[0].dest_mask & land_a).sum() > 0.8 * land_a.sum()
    assert len(baseline_plan(events).steps) == 2


def test_a_source_hidden_from_the_release_to_the_end_is_taken_from_the_carry():
    src_a, land_a = rect(60, 90, 60, 90), rect(165, 195, 230, 260)
    src_b, land_b = rect(60, 90, 180, 210), rect(165, 195, 30, 60)
    stops = [(0, FAR), (10, FAR), (G1, centre(src_a)), (R1, centre(land_a)), (G2, centre(src_b)),
             (R2, centre(land_b)), (100, FAR)]
    draw = drawer([], [(src_a, land_a, (40, 170, 60), G1, R1), (src_b, land_b, (200, 30, 30), G2, R2)])
    # from the last release to the end, the arm lies over the last source (the hand reaching back for the camera)
    over = rect(40, 110, 160, 230)
    frames = demo(draw, lambda t: path(t, stops), lambda t: over if t >= R2 else None)

    after, known = scene_state(frames, R2, backwards=False, bound=119)
    filled, known2, carried = fill_from_carry(frames, after, known, G2, R2, False, DEFAULT)
    assert not known[src_b].any()
    assert known2[src_b].all() and carried[src_b].all()
    assert np.abs(filled[src_b].astype(int) - FLOOR).sum(axis=1).max() == 0  # the source, empty

    events = find_events(frames, [G1, R1, G2, R2])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2)]


SKIN = np.array([163, 106, 66], np.uint8)


def _arm_scene(arm_colour: np.ndarray) -> tuple[np.ndarray, HandFrame, np.ndarray]:
    """An upright open hand (landmarks) over a table, its forearm down to the bottom edge, and a green block set
    down beside the wrist."""
    img = np.full((H, W, 3), (170, 165, 155), np.uint8)
    block = rect(150, 180, 105, 135)
    img[block] = (40, 160, 65)
    wrist = np.array([160.0, 170.0])
    lm = [wrist]
    for dx in (-24, -12, 0, 12, 24):  # five fingers, four landmarks each
        for k in range(1, 5):
            lm.append(wrist + [dx * (0.6 + 0.1 * k), -14.0 * k])
    lm_arr = np.array(lm)
    palm = rect(100, 172, 138, 184)
    img[palm] = SKIN
    img[rect(172, H, 145, 177)] = arm_colour  # the forearm, narrower than the hand
    hand = HandFrame(index=0, detected=True, wrist_px=wrist.tolist(), landmarks_px=lm_arr.tolist())
    return img, hand, block


def test_a_bare_arm_mask_frees_the_block_beside_the_wrist():
    img, hand, block = _arm_scene(SKIN)
    wide = hand_mask((H, W), hand)
    trimmed = hand_mask((H, W), hand, image=img)
    assert wide[block].mean() > 0.5  # the landmarks alone hide most of the block
    assert trimmed[block].mean() < 0.3
    arm = rect(180, H, 148, 174)
    assert trimmed[arm].all() and trimmed[rect(110, 165, 145, 178)].all()  # the arm and the palm stay masked


def test_fingers_the_landmarks_fall_short_of_are_masked_and_the_table_is_not():
    """While the hand moves, MediaPipe's landmarks may lag or shrink, and the real fingers stick out of the mask into
    every composite the hand passes through (irregular_traversal demo 5013: skin in the before state hid the red
    cube's source). Palm-like pixels touching a bare hand, out to ``skin_reach``, are the hand; the table, which
    lies within ``forearm_skin_diff`` of a pale palm in summed RGB, is not (its chromaticity differs)."""
    img, hand, block = _arm_scene(SKIN)
    img[img[..., 0] == 170] = (110, 112, 100)  # a grey-green table, 111 from the palm in summed RGB
    fingers = rect(45, 100, 140, 182)  # the real fingers, beyond the landmarks' reach
    img[fingers] = SKIN
    wide = hand_mask((H, W), hand)
    assert wide[fingers].mean() < 0.8  # the landmarks' mask leaves the fingertips out
    trimmed = hand_mask((H, W), hand, image=img)
    assert trimmed[fingers].all()
    assert trimmed[block].mean() < 0.3 and not trimmed[rect(0, 30, 0, 60)].any()
    table = (img == (110, 112, 100)).all(axis=-1)
    assert trimmed[table].mean() < 0.25


def test_a_thin_bare_forearm_frees_the_mask_though_the_ring_is_mostly_table():
    """Around a big open hand the mask's ring is mostly table, so the share of palm-like pixels in it stays under
    ``forearm_skin_share`` however bare the arm (0.24-0.28 at irregular_traversal 7207's end, whose last destination
    stayed hidden under the untrimmed mask to the last frame). The middle of a forearm band, a palm wide, that looks
    like the palm says the arm is bare; without that rule the mask stays whole."""
    from dataclasses import replace

    img, hand, block = _arm_scene(SKIN)
    img[rect(172, H, 145, 177)] = (170, 165, 155)
    img[rect(172, H, 153, 169)] = SKIN  # a thin bare forearm
    trimmed = hand_mask((H, W), hand, image=img)
    assert trimmed[block].mean() < 0.3 and trimmed[rect(180, H, 155, 167)].all()
    whole = hand_mask((H, W), hand, image=img, p=replace(DEFAULT, forearm_band_share=1.01))
    assert np.array_equal(whole, hand_mask((H, W), hand))


def test_an_orange_block_beside_a_tanned_hand_is_not_the_hand():
    """An orange cube's faces lie within ``forearm_skin_diff`` of a tanned palm in summed RGB, so the trimmed mask
    kept a cube just set down by the thumb, and the red cube beside it, to the demo's end (irregular_traversal 7305,
    held out: the last step was lost). Shade changes skin's brightness, not its chromaticity: inside the mask, a
    palm-like pixel also lies within ``palm_chroma`` of the palm's chromaticity."""
    from dataclasses import replace

    img, hand, block = _arm_scene(SKIN)
    img[block] = (200, 112, 20)  # orange, 87 from the palm in summed RGB, 0.12 away in chromaticity
    assert np.abs(img[block][0].astype(int) - SKIN).sum() <= DEFAULT.forearm_skin_diff
    trimmed = hand_mask((H, W), hand, image=img)
    assert trimmed[block].mean() < 0.3
    assert trimmed[rect(180, H, 148, 174)].all() and trimmed[rect(110, 165, 145, 178)].all()
    kept = hand_mask((H, W), hand, image=img, p=replace(DEFAULT, palm_chroma=1.0))  # summed RGB alone
    assert kept[block].mean() > 0.5


def test_a_block_inside_the_landmarks_hull_between_the_fingers_is_not_the_hand():
    """The landmarks' hull spans the gap between the thumb and the fingers, and the hand rested to the demo's end
    with its thumb by the orange cube it had set down, the cube inside that hull in every frame: the last step was
    lost (irregular_traversal 7411 and 7208, held out). Within a bare hand's core, blobs far from the palm's
    chromaticity (``core_unlike_chroma``) are what lies between the fingers; the skin around them stays masked."""
    from dataclasses import replace

    img, hand, _ = _arm_scene(SKIN)
    cube = rect(118, 136, 150, 170)  # seen between the fingers, inside the hull
    img[cube] = (200, 112, 20)
    trimmed = hand_mask((H, W), hand, image=img)
    assert trimmed[rect(121, 133, 153, 167)].mean() < 0.1  # the cube's inside shows
    skin = rect(140, 165, 145, 178)
    assert trimmed[skin].all() and trimmed[rect(180, H, 148, 174)].all()  # the palm below it and the arm do not
    whole = hand_mask((H, W), hand, image=img, p=replace(DEFAULT, core_unlike_chroma=1.0))
    assert whole[cube].all()  # without the rule the hull hides it


def test_a_sleeve_keeps_the_whole_mask():
    img, hand, block = _arm_scene(np.array([30, 40, 120], np.uint8))  # a blue sleeve: nothing looks like the palm
    assert np.array_equal(hand_mask((H, W), hand, image=img), hand_mask((H, W), hand))


def test_a_thing_carried_back_from_where_the_hand_ends_to_where_it_starts_is_no_event():
    from sm_planner.abstraction import carried_backwards

    grasp, release = np.array([100.0, 100.0]), np.array([220.0, 120.0])
    assert not carried_backwards(np.array([104.0, 98.0]), np.array([216.0, 125.0]), grasp, release)
    # a release (the hand at a block it just set a cube on) paired with the next grasp (at the can): the can
    # "vanished" under the hand's end, the cube "appeared" under its start
    assert carried_backwards(np.array([216.0, 125.0]), np.array([104.0, 98.0]), grasp, release)
    # a short carry whose source lies past the release, seen from the grasp, is still carried forwards
    assert not carried_backwards(np.array([230.0, 110.0]), np.array([225.0, 121.0]), grasp, release)


def test_a_cube_carried_from_right_behind_a_block_onto_it_is_one_change_split_in_two():
    """The yellow cube stood right behind the blue block it was stacked on: where it vanished and where it appeared
    touch, so the change is one component, and its centre moved less than ``min_carry`` (stack_and_sort demos 8402
    and 8414 lost their stacking step). The colour the component shows both before and after splits it; the carry
    is a move because the cube's centre left its own footprint (``min_carry_radii``)."""
    block = rect(116, 150, 140, 180)
    src_a, land_a = rect(60, 90, 40, 70), rect(165, 195, 230, 260)  # a first step, far away
    src_b, land_b = rect(100, 116, 152, 168), rect(116, 132, 152, 168)  # behind the block, then on its top
    assert float(np.linalg.norm(centre(src_b) - centre(land_b))) < DEFAULT.min_carry * float(np.hypot(H, W))
    stops = [(0, FAR), (10, FAR), (G1, centre(src_a)), (R1, centre(land_a)), (G2, centre(src_b)),
             (R2, centre(land_b)), (100, FAR)]
    draw = drawer([(block, (30, 60, 220))],
                  [(src_a, land_a, (200, 30, 30), G1, R1), (src_b, land_b, (240, 200, 20), G2, R2)])
    frames = demo(draw, lambda t: path(t, stops), lambda t: None)
    events = find_events(frames, [G1, R1, G2, R2])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2)]
    ev = events[1]
    assert (ev.dest_mask & land_b).sum() > 0.8 * land_b.sum() and not (ev.dest_mask & src_b).any()
    assert (ev.source_mask & src_b).sum() > 0.8 * src_b.sum() and not (ev.source_mask & land_b).any()


def test_the_split_takes_every_shade_of_the_object_and_refuses_a_carry_backwards():
    from sm_planner.abstraction import _split_merged_move

    before = np.full((H, W, 3), FLOOR, np.uint8)
    after = before.copy()
    src, land = rect(100, 120, 150, 170), rect(120, 140, 150, 170)
    for img, m in ((before, src), (after, land)):  # a lit top half and a shaded front, 275 apart
        top = m.copy()
        top[np.nonzero(m)[0].min() + 8:] = False
        img[m] = (110, 90, 10)
        img[top] = (250, 210, 25)
    before[land] = (30, 60, 220)  # the block's top, under where the cube lands
    comp = src | land
    g, r = centre(src), centre(land)
    got = _split_merged_move(before, after, comp, g, r, 20, DEFAULT)
    assert got is not None
    s, l_ = got
    assert np.array_equal(s, src) and np.array_equal(l_, land)
    assert _split_merged_move(before, after, comp, r, g, 20, DEFAULT) is None  # the hand went the other way
    appeared_only = after.copy()
    appeared_only[src] = FLOOR
    plain = before.copy()
    plain[src] = FLOOR  # nothing stood behind the block: a thing appeared, none vanished
    assert _split_merged_move(plain, appeared_only, land, g, r, 20, DEFAULT) is None
