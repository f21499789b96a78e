"""The demo parse on explicit evidence (issue 20): stacking (a destination that is an object), look-alikes, and the
last step. Fast unit tests on hand-made masks and scenes; the rendered new-task demos are in
``test_planner_new_tasks.py`` (slow)."""

from __future__ import annotations

import numpy as np
from sm_planner.abstraction import AbstractionParams, _support
from sm_planner.planning import plan_subtasks
from supermimic.appearance import describe_region
from supermimic.codec import mask_to_rle
from supermimic.contracts import BaselinePlan, ObjectDescriptor, PlanStep, SceneObject

P = AbstractionParams()


def box(h: int, w: int, top: int, bottom: int, left: int, right: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[top:bottom, left:right] = True
    return m


def test_a_landing_whose_contact_rows_rest_on_an_earlier_object_is_stacked_on_it():
    base = box(480, 640, 200, 260, 300, 360)  # a block set down earlier: its top face and front, in the image
    on_top = box(480, 640, 170, 230, 310, 350)  # a cube on it: its lowest rows lie on the block's top face
    assert _support(on_top, [("o2", base)], P) == "o2"


def test_a_landing_beside_or_behind_an_object_is_not_stacked():
    base = box(480, 640, 200, 260, 300, 360)
    beside = box(480, 640, 200, 260, 370, 420)  # on the floor next to it
    behind = box(480, 640, 140, 203, 310, 350)  # behind it: its lowest visible rows meet the block's outline
    in_front = box(480, 640, 230, 300, 300, 360)  # in front: it covers the block's front, stands on the floor
    for landing in (beside, behind, in_front):
        assert _support(landing, [("o2", base)], P) is None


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
