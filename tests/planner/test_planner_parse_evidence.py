"""The demo parse on explicit evidence (issue 20): stacking (a destination that is an object), look-alikes, and the
last step. Fast unit tests on hand-made masks and scenes; the rendered new-task demos are in
``test_planner_new_tasks.py`` (slow)."""

from __future__ import annotations

import numpy as np
from sm_planner.abstraction import (
    AbstractionParams,
    PickPlaceEvent,
    _grown_into_unseen,
    _reseen,
    _source_at,
    _support,
    _without_reseen,
    baseline_plan,
)
from sm_planner.planning import plan_subtasks
from supermimic.appearance import describe_region
from supermimic.codec import mask_to_rle
from supermimic.contracts import BaselinePlan, HandFrame, ObjectDescriptor, PlanStep, SceneObject

P = AbstractionParams()


def box(h: int, w: int, top: int, bottom: int, left: int, right: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[top:bottom, left:right] = True
    return m


def test_a_landing_whose_contact_rows_rest_on_an_earlier_object_is_stacked_on_it():
    base = box(480, 640, 200, 260, 300, 360)  # a block set down earlier: its top face and front, in the image
    on_top = box(480, 640, 170, 230, 310, 350)  # a cube on it: its lowest rows lie on the block's top face
    assert _support(on_top, [("o2", base)], P) == "o2"


def test_a_cube_as_wide_as_the_block_it_sits_on_is_stacked_on_it():
    """Only the top outline is an occlusion edge: the block's sides are not (tower_and_basket, every demo: a cube as
    wide as the block lost its band's ends to an inset from the sides, 0.99 -> 0.75 of the band, and was taken as set
    on the spot under the block)."""
    base = box(480, 640, 200, 260, 300, 360)
    on_top = box(480, 640, 170, 230, 300, 360)
    assert _support(on_top, [("o2", base)], P) == "o2"


def test_a_landing_beside_or_behind_an_object_is_not_stacked():
    base = box(480, 640, 200, 260, 300, 360)
    beside = box(480, 640, 200, 260, 370, 420)  # on the floor next to it
    behind = box(480, 640, 140, 203, 310, 350)  # behind it: its lowest visible rows meet the block's outline
    in_front = box(480, 640, 230, 300, 300, 360)  # in front: it covers the block's front, stands on the floor
    for landing in (beside, behind, in_front):
        assert _support(landing, [("o2", base)], P) is None


def test_a_thing_set_where_a_picked_object_stood_does_not_rest_on_the_landing_that_took_its_pixels():
    """A cup set beside a look-alike cup the hand hid: both were seen as the one landing. When the look-alike is
    picked up, the pixels it left are no longer that landing's, so a carton then set where it stood, behind the
    first cup, is on the plate, not on the cup (stack_and_sort, 3 of 10 demos)."""
    h, w = 240, 320
    img = np.full((h, w, 3), 150, np.uint8)
    plate, bowl = box(h, w, 100, 200, 60, 200), box(h, w, 100, 200, 230, 310)
    img[plate], img[bowl] = (240, 130, 30), (240, 240, 240)
    cup = box(h, w, 130, 170, 120, 150)  # the cup set down
    hidden = box(h, w, 100, 131, 100, 140)  # the look-alike behind it, seen with it as one landing
    carton = box(h, w, 95, 128, 105, 135)  # set later where the look-alike stood

    def event(k: int, source: np.ndarray, landing: np.ndarray, region: np.ndarray, colour) -> PickPlaceEvent:
        vs, us = np.nonzero(landing)
        seen = img.copy()
        seen[landing] = colour
        su = np.nonzero(source)
        return PickPlaceEvent(grasp=100 * k, release=100 * k + 40, source_mask=source, dest_mask=landing,
                              source_px=np.array([su[1].mean(), su[0].mean()]) if source.any() else np.array([5.0, 5.0]),
                              dest_px=np.array([us.mean(), vs.mean()]), object_desc=describe_region(seen, landing),
                              dest_desc=describe_region(img, region), dest_region=region,
                              evidence={"source_seen": bool(source.any())})

    far = box(h, w, 10, 30, 10, 30)
    steps = [event(0, far, hidden, plate, (120, 50, 170)),  # the look-alike set on the plate
             event(1, box(h, w, 10, 30, 40, 60), cup | hidden, plate, (110, 40, 160)),  # the cup, merged with it
             event(2, hidden, box(h, w, 140, 170, 250, 280), bowl, (120, 50, 170)),  # the look-alike to the bowl
             event(3, box(h, w, 10, 40, 280, 300), carton, plate, (230, 230, 250))]
    plan = baseline_plan(steps)
    assert plan.steps[2].object.ref == plan.steps[0].object.ref  # the look-alike moved again
    assert plan.steps[3].destination.is_receptacle and plan.steps[3].destination.ref == plan.steps[0].destination.ref


def _picked(source: np.ndarray, look) -> PickPlaceEvent:
    vs, us = np.nonzero(source)
    centre = np.array([us.mean(), vs.mean()])
    return PickPlaceEvent(grasp=0, release=1, source_mask=source, dest_mask=np.zeros_like(source), source_px=centre,
                          dest_px=centre, object_desc=look, dest_desc=look, evidence={"source_seen": True})


def test_an_object_moved_again_left_the_place_it_was_released_at():
    """A thing picked where an earlier step released one is that one again only if its source covers that place (the
    object left it); a loaf picked from behind a tall box set down earlier overlaps the box's pixels, but leaves them."""
    img = np.zeros((480, 640, 3), np.uint8)
    released = box(480, 640, 150, 260, 100, 160)  # a tall box set down earlier
    again = box(480, 640, 152, 258, 100, 160)  # the same box picked up again
    behind = box(480, 640, 140, 160, 110, 150)  # a loaf behind it: only its top shows above the box
    look = describe_region(img, released)
    diag = float(np.hypot(480, 640))
    assert _source_at(_picked(again, look), released, diag, P) is not None
    assert _source_at(_picked(behind, look), released, diag, P) is None


def test_an_earlier_landing_seen_again_is_cut_out_of_this_steps_landing():
    """The hand lingered over the bowl between the lemon's release and the ball's grasp beside it, hiding the lemon:
    the lemon "appears" again after the ball's release, merged with the ball. The ball is what is left."""
    h, w = 240, 320
    before = np.full((h, w, 3), 200, np.uint8)  # a pale receptacle floor
    after = before.copy()
    lemon, ball = box(h, w, 100, 130, 100, 130), box(h, w, 100, 130, 130, 160)
    after[lemon] = (230, 200, 30)
    after[ball] = (200, 30, 30)
    known_b = np.ones((h, w), bool)
    known_b[90:140, 90:140] = False  # the hand, in every frame before the grasp
    known_a = np.ones((h, w), bool)
    look = describe_region(after, lemon)
    diag = float(np.hypot(h, w))
    cut = _reseen([(lemon, look)], before, known_b, diag, P)
    out = _without_reseen([lemon | ball], cut, after, known_a, 20, P)
    assert len(out) == 1 and (out[0] & ball).sum() > 0.8 * ball.sum() and not (out[0] & lemon).any()
    assert _without_reseen([lemon], cut, after, known_a, 20, P) == []
    # the lemon seen in the before state (nothing hid it): what changed there is not it, and nothing is cut
    shown = before.copy()
    shown[lemon] = (230, 200, 30)
    cut = _reseen([(lemon, look)], shown, np.ones((h, w), bool), diag, P)
    assert len(_without_reseen([lemon | ball], cut, after, known_a, 20, P)[0].nonzero()[0]) == int((lemon | ball).sum())


def test_a_cube_set_on_the_block_the_hand_hid_is_what_differs_from_the_block():
    """The hand lingered over the green block after its release and hid it from the before state, then set the red
    cube on it: the block "appears" again, merged with the cube, and the cube covers the block's top, so cutting the
    block's whole landing out leaves only a sliver of the cube. The cube is the part unlike the block's colour
    (tower_and_basket, half the demos of a fresh block lost their stacking step)."""
    h, w = 240, 320
    before = np.full((h, w, 3), 170, np.uint8)
    block = box(h, w, 100, 160, 100, 160)  # the block's landing: its top face and its front
    cube = box(h, w, 93, 128, 110, 150)  # on it, covering the top face, rising a little above the block
    after = before.copy()
    after[block] = (40, 150, 50)
    after[cube] = (200, 30, 30)
    look = describe_region(after, block)  # the block as it landed
    known_b = np.ones((h, w), bool)
    known_b[80:170, 90:170] = False  # the hand, in every frame before the grasp
    cut = _reseen([(block, look)], before, known_b, float(np.hypot(h, w)), P)
    assert _without_reseen([block | cube], cut, after, np.ones((h, w), bool), 300, P) == []  # no colours: a sliver
    out = _without_reseen([block | cube], cut, after, np.ones((h, w), bool), 300, P, [look.mean_rgb])
    assert len(out) == 1 and (out[0] & cube).sum() > 0.9 * cube.sum() and not (out[0] & block & ~cube).any()


def test_a_cube_rising_well_above_the_hidden_block_keeps_its_part_over_the_block():
    """As above, but the cube rises far enough above the block's outline that the part left outside the cut is a
    thing of its own: the cube's landing still takes in its pixels over the block's top, which are unlike the block
    (tower_and_basket demos 8404 and 8405: a 200 px strip of a 1250 px cube was taken for the landing, and the
    stacking step read as the cube set on the spot under the block)."""
    h, w = 240, 320
    before = np.full((h, w, 3), 170, np.uint8)
    block = box(h, w, 100, 160, 100, 160)
    cube = box(h, w, 75, 130, 110, 150)  # 25 rows above the block's outline, 30 rows over its top
    after = before.copy()
    after[block] = (40, 150, 50)
    after[cube] = (200, 30, 30)
    look = describe_region(after, block)
    known_b = np.ones((h, w), bool)
    known_b[60:170, 90:170] = False
    known_a = np.ones((h, w), bool)
    cut = _reseen([(block, look)], before, known_b, float(np.hypot(h, w)), P)
    sliver = _without_reseen([block | cube], cut, after, known_a, 300, P)  # no colours: only what rises above
    assert len(sliver) == 1 and sliver[0].sum() < 0.6 * cube.sum()
    out = _without_reseen([block | cube], cut, after, known_a, 300, P, [look.mean_rgb])
    assert len(out) == 1 and (out[0] & cube).sum() > 0.9 * cube.sum() and not (out[0] & block & ~cube).any()


def _scene(i: int, colour: tuple[int, int, int], xy: tuple[float, float], receptacle: bool) -> SceneObject:
    img = np.zeros((40, 40, 3), np.uint8)
    img[:] = colour
    m = np.ones((40, 40), bool)
    return SceneObject(id=f"obj_{i}", mask=mask_to_rle(m), box=[0, 0, 40, 40], centroid=[xy[0], xy[1], 0.02],
                       extent=[0.05, 0.05, 0.05], appearance=describe_region(img, m), is_receptacle=receptacle,
                       opening={"min": [xy[0] - 0.08, xy[1] - 0.08, 0], "max": [xy[0] + 0.08, xy[1] + 0.08, 0.1]}
                       if receptacle else None)


def test_a_stacking_destination_is_planned_onto_the_scene_object_its_own_steps_move():
    blue, yellow, black = (30, 70, 220), (240, 200, 30), (20, 20, 20)
    look = {c: _scene(0, c, (0, 0), False).appearance for c in (blue, yellow, black)}

    def desc(c, ref, rec):
        return ObjectDescriptor(text="x", appearance=look[c], is_receptacle=rec, ref=ref)

    plan = BaselinePlan(source="reference", steps=[
        PlanStep(object=desc(blue, "o1", False), destination=desc(black, "d1", True)),
        PlanStep(object=desc(yellow, "o2", False), destination=desc(blue, "o1", False)),  # onto the blue block
    ])
    objects = [_scene(0, yellow, (0.4, 0.1), False), _scene(1, blue, (0.5, -0.1), False),
               _scene(2, black, (0.45, 0.25), True)]
    steps = plan_subtasks(plan, None, objects, [])
    assert [(s.obj, s.loc) for s in steps] == [("obj_1", "obj_2"), ("obj_0", "obj_1")]


def _hand(aperture: float) -> HandFrame:
    """Landmarks whose thumb and index tips lie ``aperture`` hand sizes apart (wrist to middle knuckle: 10 px)."""
    lm = np.full((21, 2), 100.0)  # the wrist (0) at (100, 100)
    lm[9] = (100.0, 90.0)
    lm[4], lm[8] = (100.0 - 5 * aperture, 80.0), (100.0 + 5 * aperture, 80.0)
    return HandFrame(index=0, detected=True, wrist_px=[100.0, 100.0], landmarks_px=lm.tolist())


def test_the_grip_pairs_a_grasp_with_the_release_where_the_hand_opens(monkeypatch):
    """Keyframes 10 (the hand closes), 30 (a pause mid-carry, still closed), 50 (opens), 70 (closes), 90 (opens).
    With the images unable to tell (every pair would pass), the hand's grip pairs 10 with 50 and 70 with 90: a
    release starts no event, and a keyframe after which the hand still holds is not a release (stack_and_sort, a
    pause mid-carry taken as the release, and the release after it as the next grasp)."""
    from sm_planner import abstraction

    closed = [(10, 50), (70, 90)]
    img = np.zeros((8, 8, 3), np.uint8)
    frames = [abstraction.DemoImage(t, img, _hand(0.4 if any(a < t <= b for a, b in closed) else 1.3))
              for t in range(101)]

    def any_pair(frames, grasp, release, **_):
        z = np.zeros((8, 8), bool)
        look = describe_region(img, ~z)
        return PickPlaceEvent(grasp=grasp, release=release, source_mask=z, dest_mask=z, source_px=np.zeros(2),
                              dest_px=np.ones(2), object_desc=look, dest_desc=look)

    monkeypatch.setattr(abstraction, "detect_event", any_pair)
    events = abstraction.find_events(frames, [10, 30, 50, 70, 90])
    assert [(e.grasp, e.release) for e in events] == closed
    # with a wrist track only (no landmarks), nothing tells a pause from a release: the images decide alone
    bare = [abstraction.DemoImage(f.index, img, HandFrame(index=f.index, detected=True, wrist_px=[100.0, 100.0]))
            for f in frames]
    assert [(e.grasp, e.release) for e in abstraction.find_events(bare, [10, 30, 50, 70, 90])] == [(10, 30), (50, 70)]


def test_a_release_the_grip_does_not_show_still_pairs_when_the_images_show_no_other(monkeypatch):
    """A real hand let a big cube drop into a plate from a grip it kept (ORION's breakfast demo: the aperture 1.5
    hand sizes after the release, 2.5 before the wide-open grasp): the grip reads "still holding". With the images
    showing an event at that pair only, the pair is kept; the grip only orders which pair is tried first."""
    from sm_planner import abstraction

    img = np.zeros((8, 8, 3), np.uint8)
    frames = [abstraction.DemoImage(t, img, _hand(2.5 if t <= 10 else 1.5)) for t in range(61)]

    def only(pair):
        def detect(frames, grasp, release, **_):
            if (grasp, release) != pair:
                return None
            z = np.zeros((8, 8), bool)
            look = describe_region(img, ~z)
            return PickPlaceEvent(grasp=grasp, release=release, source_mask=z, dest_mask=z, source_px=np.zeros(2),
                                  dest_px=np.ones(2), object_desc=look, dest_desc=look)
        return detect

    monkeypatch.setattr(abstraction, "detect_event", only((10, 40)))
    assert [(e.grasp, e.release) for e in abstraction.find_events(frames, [10, 40])] == [(10, 40)]


def test_a_landing_that_swallowed_an_earlier_one_is_not_stacked_on_it():
    """A change merged with the whole of an earlier landing (the after scene showed that object gone) is no evidence
    of resting on it: a thing set on another covers the other's top, not all of it."""
    base = box(480, 640, 200, 260, 300, 340)  # a cylinder: its pixels
    merged = box(480, 640, 170, 262, 298, 342)  # a cube set behind it, merged with all of its pixels
    assert _support(merged, [("o2", base)], P) is None


def test_a_landing_the_before_state_saw_only_a_sliver_of_is_grown_over_the_unseen_place():
    """The hand rested over the first destination from the start and hid most of it through the carry: only slivers
    of the block that landed there changed between states both seen. The landing is the block: the pixels touching
    the sliver, unseen before or changed, that look like it; not the spot beside it, nor a thing that does not touch
    it (tower_and_basket 8208: a 134 px landing, so the cube set on the block was not stacked on it)."""
    h, w = 240, 320
    after = np.full((h, w, 3), 170, np.uint8)
    spot = box(h, w, 90, 190, 80, 200)
    after[spot] = (250, 120, 185)
    block = box(h, w, 110, 160, 110, 160)
    after[block] = (60, 120, 70)
    after[box(h, w, 110, 160, 150, 160)] = (65, 65, 57)  # its shaded side: within the colour distance of its mean
    far = box(h, w, 110, 160, 230, 260)  # a look-alike outside the landing's connected region
    after[far] = (60, 120, 70)
    unseen = box(h, w, 60, 240, 115, 270)  # the forearm's strip, never free before the grasp
    sliver = block & ~unseen
    change = sliver | box(h, w, 110, 160, 150, 160)
    grown = _grown_into_unseen(sliver, after, change, unseen, P)
    assert (grown & block).sum() == block.sum() and not (grown & ~block).any()
    assert (_grown_into_unseen(sliver, after, change, np.zeros((h, w), bool), P) == sliver).all()


def test_a_thing_picked_beside_a_landing_the_hand_hid_is_not_that_landing_moved_again():
    """The hand sets a red block on the spot and lingers over it until it grasps the red can standing right in front
    of it: the before state of the can's grasp takes the block's pixels from before the block came (the empty spot),
    so the block "appears" there in the same change as the can vanishes. That change, taken whole as the can's source,
    covered the block's landing, and the can was read as the block moved again; the block's own second move then
    became a new object (plates_and_loaf 8411, with MediaPipe wrists: wrong, and not flagged). The earlier landing
    seen again is cut out of the source candidates: three steps, the block twice."""
    from scenes import FAR, FLOOR, centre, demo, path, rect
    from sm_planner.abstraction import find_events

    g1, r1, g2, r2, g3, r3 = 15, 35, 55, 75, 90, 108
    spot = rect(100, 160, 150, 220)
    block_src, block_spot, block_end = rect(40, 60, 40, 60), rect(110, 130, 175, 195), rect(195, 215, 40, 60)
    can_src, can_end = rect(130, 170, 173, 197), rect(60, 100, 262, 290)
    red, can_red = (200, 30, 30), (185, 35, 45)

    def draw(t: int) -> np.ndarray:
        img = np.full((240, 320, 3), FLOOR, np.uint8)
        img[spot] = (240, 240, 240)
        img[block_src if t < g1 else block_spot if r1 <= t < g3 else block_end if t >= r3 else np.zeros_like(spot)] = red
        img[can_src if t < g2 else can_end if t >= r2 else np.zeros_like(spot)] = can_red
        return img

    stops = [(0, FAR), (5, FAR), (g1, centre(block_src)), (r1, centre(block_spot)), (g2 - 4, centre(block_spot)),
             (g2, centre(can_src)), (r2, centre(can_end)), (g3, centre(block_spot)), (r3, centre(block_end)),
             (119, FAR)]
    lingers = rect(100, 132, 165, 205)  # the hand over the block, from its release until it drops to the can
    frames = demo(draw, lambda t: path(t, stops), lambda t: lingers if r1 <= t <= g2 else None)
    events = find_events(frames, [g1, r1, g2, r2, g3, r3])
    assert [(e.grasp, e.release) for e in events] == [(g1, r1), (g2, r2), (g3, r3)]
    refs = [s.object.ref for s in baseline_plan(events).steps]
    assert refs[0] == refs[2] != refs[1], refs
    assert not (events[1].source_mask & block_spot).any()  # the can's source: the can, not the block
