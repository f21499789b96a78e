"""Reference planning (appearance assignment), verification and grasp choice."""

from __future__ import annotations

import numpy as np
import pytest
from sm_planner.planning import PlanningError, plan_subtasks, select_grasp, verify_placement
from supermimic.contracts import GraspCandidate, Subtask
from synthetic import OBJECTS, robot_scene
from test_planner_abstraction import parse

NAMES = ["red", "blue", "green", "white", "black", "cyan"]


@pytest.fixture(scope="module")
def baseline(demo):
    from sm_planner.abstraction import baseline_plan

    return baseline_plan(parse(demo))


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_plan_maps_the_demo_onto_a_new_layout(baseline, demo, seed):
    rgb, objects, ids = robot_scene(NAMES + ["orange"], seed=seed, tint=6)  # a distractor and another white balance
    subtasks = plan_subtasks(baseline, rgb, objects, [])
    assert [(ids[s.obj], ids[s.loc]) for s in subtasks] == demo.sequence
    assert [s.step for s in subtasks] == [0, 1, 2, 3] and [s.index for s in subtasks] == [0, 1, 2, 3]
    assert subtasks[0].guide == "a robot arm picks up the red object and places it in the white container"


def test_replan_returns_remaining_steps_with_fresh_ids(baseline):
    rgb, objects, ids = robot_scene(NAMES, seed=7, placed={"red": "cyan", "blue": "black"})
    subtasks = plan_subtasks(baseline, rgb, objects, done_steps=[0, 1, 2])
    assert len(subtasks) == 1 and subtasks[0].step == 3 and subtasks[0].index == 0
    assert (ids[subtasks[0].obj], ids[subtasks[0].loc]) == ("green", "white")
    assert subtasks[0].obj in {o.id for o in objects}


def test_labels_name_objects_in_the_guide(baseline):
    rgb, objects, ids = robot_scene(NAMES, seed=3)
    for o in objects:
        o.label = {"red": "red_cube", "white": "white_plate"}.get(ids[o.id])
    s = plan_subtasks(baseline, rgb, objects, [])[0]
    assert s.guide == "a robot arm picks up the red cube and places it in the white plate"


def test_missing_object_is_an_error(baseline):
    rgb, objects, _ = robot_scene(["blue", "green", "white", "black", "cyan"], seed=3)
    with pytest.raises(PlanningError) as err:
        plan_subtasks(baseline, rgb, [o for o in objects if not o.is_receptacle][:1], [])
    assert err.value.code == "unmatched_objects"
    with pytest.raises(PlanningError):
        plan_subtasks(baseline, rgb, [], [])


def test_a_step_whose_object_is_out_of_view_waits_for_the_others(baseline, demo):
    """The first step's object is hidden (behind a box, say): the other steps are planned with the right objects, none
    of them given the hidden one's step, and only when nothing else is left does the planner refuse that step."""
    first_obj = demo.sequence[0][0]
    rgb, objects, ids = robot_scene([n for n in NAMES if n != first_obj], seed=3)
    visible = [i for i, (o, _) in enumerate(demo.sequence) if o != first_obj]
    assert 0 < len(visible) < len(demo.sequence) - 1  # the hidden object has two steps here
    subtasks = plan_subtasks(baseline, rgb, objects, [])
    assert [s.step for s in subtasks] == visible
    assert [(ids[s.obj], ids[s.loc]) for s in subtasks] == [demo.sequence[i] for i in visible]
    with pytest.raises(PlanningError) as err:
        plan_subtasks(baseline, rgb, objects, visible)
    assert err.value.code == "unmatched_objects" and err.value.details["step"] == 0


def test_an_object_a_finished_step_put_in_place_is_not_taken_for_another(baseline, demo):
    """The last step's object is out of view, and the block that an earlier, verified step put in place looks just
    like it: that block is where its own step left it, so it is not planned again as the missing one."""
    from supermimic.codec import rle_to_mask

    last_obj = demo.sequence[-1][0]
    other = next(o for o, _ in demo.sequence if o not in (last_obj, demo.sequence[0][0]))
    rgb, objects, ids = robot_scene([n for n in NAMES if n != last_obj], seed=3)
    by_name = {ids[o.id]: o for o in objects}
    rgb = rgb.copy()
    rgb[rle_to_mask(by_name[other].mask)] = OBJECTS[last_obj]  # the finished block looks just like the missing one
    steps = list(range(len(demo.sequence)))
    done = steps[:-1]
    ref_other = next(baseline.refs(i)[0] for i, (o, _) in enumerate(demo.sequence) if o == other)
    twin = baseline.model_copy(deep=True)  # and so it did in the demo
    last_look = twin.steps[-1].object.appearance
    for st in twin.steps:
        if st.object.ref == ref_other:
            st.object.appearance = last_look
    taken = plan_subtasks(twin, rgb, objects, done)  # no memory: the look-alike is taken
    assert [ids[s.obj] for s in taken] == [other]
    memory = {ref_other: list(by_name[other].centroid)}
    with pytest.raises(PlanningError) as err:
        plan_subtasks(twin, rgb, objects, done, memory)
    assert err.value.code == "unmatched_objects" and err.value.details["step"] == steps[-1]
    # a thing that looks like the missing object, not like the finished one, is not claimed by where that one lies
    rgb2, objects2, ids2 = robot_scene(NAMES, seed=3)
    near = {ids2[o.id]: o for o in objects2}
    memory2 = {ref_other: list(near[last_obj].centroid)}  # the finished block was seen right where this one is
    assert [ids2[s.obj] for s in plan_subtasks(baseline, rgb2, objects2, done, memory2)] == [last_obj]


def _subtask(ids, obj, loc):
    inv = {v: k for k, v in ids.items()}
    return Subtask(index=0, desc="x", obj=inv[obj], loc=inv[loc], guide="g")


def test_verify_success_and_failure():
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    ok, reason, target, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert ok, reason
    assert ids_a[target] == "red"
    rgb_w, wrong, _ = robot_scene(NAMES, seed=3, placed={"red": "black"})
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_w, before, wrong, holding_after=False)
    assert not ok and "outside" in reason
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=True)
    assert not ok and "holding" in reason
    ok, _, _, _ = verify_placement(st, rgb_b, rgb_a, before, [o for o in after if ids_a[o.id] != "red"], False)
    assert not ok
    with pytest.raises(PlanningError):
        verify_placement(Subtask(index=0, desc="x", obj="nope", loc="nada", guide="g"), rgb_b, rgb_a, before, after,
                         False)


def test_verify_fails_a_target_perched_on_something_in_the_destination():
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    red = next(o for o in after if ids_a[o.id] == "red")
    rim = next(o for o in after if ids_a[o.id] == "white").opening.max[2]
    red.top_z = rim + 0.005  # resting inside: its top just above the rim
    assert verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)[0]
    red.top_z = rim + 0.024 + 0.03  # more than its own size above the rim: on top of something
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "rests on something else" in reason


def test_verify_does_not_take_a_thing_far_larger_than_the_target_for_it():
    """A segment in the destination that looks like the target but whose bounding box is more than twice the
    target's is not the target re-found (tidy_up 1014: a strip of the basket's wall passed as the eraser)."""
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    red = next(o for o in after if ids_a[o.id] == "red")
    own = np.asarray(next(o for o in before if ids_b[o.id] == "red").extent)
    red.extent = (own * 1.8).tolist()  # seen larger (less occluded, say): still the target
    assert verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)[0]
    red.extent = (own * [6.0, 1.2, 1.2]).tolist()  # a long strip: not the target
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "not found" in reason


def test_verify_does_not_take_a_look_alike_that_was_already_there_for_the_target():
    """A red-painted blue block already lies in the white plate; the red block is put in the black plate instead. The
    block in the white plate has not moved, so it is the blue one: the red block is found in the black plate."""
    from supermimic.codec import rle_to_mask

    def paint(rgb, objects, ids):
        rgb = rgb.copy()
        by = {ids[o.id]: o for o in objects}
        rgb[rle_to_mask(by["blue"].mask)] = np.median(rgb[rle_to_mask(by["red"].mask)], axis=0).astype(np.uint8)
        return rgb

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3, placed={"blue": "white"})
    rgb_b = paint(rgb_b, before, ids_b)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"blue": "white", "red": "black"})
    rgb_a = paint(rgb_a, after, ids_a)
    ok, reason, target, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "outside" in reason, reason
    assert ids_a[target] == "red"


def test_verify_accepts_a_target_that_merged_with_what_lies_in_the_destination():
    """The red block is set down touching the blue one already in the white plate and the two segment as one: the
    blue block's segment grew by the red one's footprint, so the red one is in the plate. Without the growth, or with
    the grown segment outside the plate, the red block is simply not found."""
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3, placed={"blue": "white"})
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"blue": "white"})
    after = [o for o in after if ids_a[o.id] != "red"]
    blue = next(o for o in after if ids_a[o.id] == "blue")
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "not found" in reason
    blue.extent = [0.014 + 0.012, 0.014, 0.024]  # grown by more than half a block's footprint
    ok, reason, target, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert ok and "merged" in reason and target == blue.id, reason
    # the same growth, but the merged segment's top risen so high that the red block lies on the blue one, its centre
    # above the plate's volume (meal_prep 3414: the loaf on the cereal box standing in the bin)
    white = next(o for o in after if ids_a[o.id] == "white")
    red = next(o for o in before if ids_b[o.id] == "red")
    ceiling = white.opening.max[2] + 0.02  # the volume's top and the verifier's margin
    top_was = blue.top_z
    blue.top_z = ceiling + red.extent[2] / 2 + 0.005
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "on top of it" in reason, reason
    blue.top_z = ceiling + red.extent[2] / 2 - 0.005  # just within: the block beside it or on it, still inside
    assert verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)[0]
    blue.top_z = top_was
    far = {"min": [9.0, 9.0, 0.0], "max": [9.1, 9.1, 0.08]}  # the plate's opening, in both views, away from the blue
    for o in (next(o for o in after if ids_a[o.id] == "white"), next(o for o in before if ids_b[o.id] == "white")):
        o.opening = o.opening.model_copy(update=far)
    assert not verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)[0]


def test_select_grasp_best_feasible():
    def g(q, width=0.05, free=True):
        return GraspCandidate(position=[0.4, 0, 0.02], quat=[0, 0, 0, 1], width=width, quality=q, approach=[0, 0, -1],
                              collision_free=free)

    index, reason = select_grasp([g(0.5), g(0.9, free=False), g(0.95, width=0.2), g(0.7)], max_width=0.085)
    assert index == 3 and "0.700" in reason
    with pytest.raises(PlanningError):
        select_grasp([g(0.9, free=False)], 0.085)
    assert np.isfinite(index)


def test_memory_of_where_things_were_seen_decides_between_lookalikes(baseline, demo):
    """Two identical plates (the demo's black plate is white too) cannot be told apart by look: where the caller last
    saw each demo identity decides; with the memory swapped, so is the assignment, so the prior is really used."""
    from supermimic.codec import rle_to_mask

    rgb, objects, ids = robot_scene(NAMES, seed=3)
    by_name = {ids[o.id]: o for o in objects}
    rgb = rgb.copy()
    white = rle_to_mask(by_name["white"].mask)
    rgb[rle_to_mask(by_name["black"].mask)] = np.median(rgb[white], axis=0).astype(np.uint8)
    refs = {d: baseline.refs(i)[1] for i, (_, d) in enumerate(demo.sequence)}
    twin = baseline.model_copy(deep=True)
    white_look = next(s.destination.appearance for s in twin.steps if s.destination.ref == refs["white"])
    for s in twin.steps:
        if s.destination.ref == refs["black"]:
            s.destination.appearance = white_look
    want = list(demo.sequence)
    assert {"white", "black"} <= {d for _, d in want}

    def plan(where: dict[str, str]) -> list[tuple[str, str]]:
        memory = {refs[d]: list(by_name[where[d]].centroid) for d in ("white", "black")}
        return [(ids[s.obj], ids[s.loc]) for s in plan_subtasks(twin, rgb, objects, [], memory)]

    assert plan({"white": "white", "black": "black"}) == want
    swap = {"white": "black", "black": "white"}
    assert plan(swap) == [(o, swap.get(d, d)) for o, d in want]


def _report(ids, before, dest, **kw):
    """The robot's report of a motion that released over ``dest``'s centre, with a held grip, unless overridden."""
    from supermimic.contracts import ExecuteResult

    inv = {v: k for k, v in ids.items()}
    centre = next(o for o in before if o.id == inv[dest]).centroid
    fields = dict(command_id="j:0:1", status="completed", reached=True, grasp_detected=True, grip_width_closed=0.04,
                  grip_width_min_carry=0.039, release_position=[centre[0], centre[1], centre[2] + 0.1])
    return ExecuteResult(**{**fields, **kw})


def test_verify_step_passes_only_when_the_robot_and_the_images_agree():
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, _ = robot_scene(NAMES, seed=3, placed={"red": "white"})
    good = _report(ids_b, before, "white")
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=good)
    assert v.success, v.reason
    assert [c.name for c in v.checks] == ["at_rest", "execution", "grip", "release", "absence", "placement"]
    assert all(c.passed for c in v.checks)
    # the same images, but the fingers closed on nothing during the carry (the object slipped): not verified
    slipped = _report(ids_b, before, "white", grip_width_min_carry=0.0005)
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=slipped)
    assert not v.success and v.reason.startswith("grip:")
    # released over another receptacle: the images may have mistaken a look-alike, the arm knows where it let go
    elsewhere = _report(ids_b, before, "black")
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=elsewhere)
    assert not v.success and v.reason.startswith("release:")
    # the robot said the motion did not complete
    aborted = _report(ids_b, before, "white", status="contact_lost", message="slipped")
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=aborted)
    assert not v.success and v.reason.startswith("execution:")
    # still held after the motion
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=True, execution=good)
    assert not v.success and v.reason.startswith("at_rest:")


def test_verify_step_fails_a_target_still_lying_where_it_was():
    """Absence is its own evidence: a red thing in the destination (say a look-alike the images took for the target)
    does not verify the step while the target still lies at its old place."""
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    red_before = next(o for o in before if ids_b[o.id] == "red")
    stay = red_before.model_copy(update={"id": "still-there"})
    v = verify_step(st, rgb_b, rgb_b, before, after + [stay], holding_after=False,
                    execution=_report(ids_b, before, "white"))
    assert not v.success and v.reason.startswith("absence:"), v.reason


def test_a_look_alike_neighbour_near_the_targets_old_place_is_that_neighbour_not_the_target():
    """A thing 28 mm from where the target lay, looking like it, that lay 7 mm from there before the motion as an
    object of its own, is that neighbour still where it lay (its segment shifts as the target beside it leaves), not
    the target left behind (irregular_traversal 2901 failed a done step on a look-alike 30 mm away). The target's
    own segment, still at its old place, keeps failing the step."""
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    red_before = next(o for o in before if ids_b[o.id] == "red")
    at = np.asarray(red_before.centroid)
    neighbour = red_before.model_copy(update={"id": "neighbour", "centroid": (at + [0.035, 0.0, 0.0]).tolist()})
    shifted = red_before.model_copy(update={"id": "neighbour-after", "centroid": (at + [0.028, 0.0, 0.0]).tolist()})
    report = _report(ids_b, before, "white")
    v = verify_step(st, rgb_b, rgb_b, before + [neighbour], after + [shifted], holding_after=False, execution=report)
    absence = next(c for c in v.checks if c.name == "absence")
    assert absence.passed and "neighbour" in absence.detail, absence.detail
    # without the neighbour in the scene before, the same thing is a look-alike at the target's place: failed
    v = verify_step(st, rgb_b, rgb_b, before, after + [shifted], holding_after=False, execution=report)
    assert not v.success and v.reason.startswith("absence:"), v.reason
    # the target itself still there, beside the neighbour: failed
    stay = red_before.model_copy(update={"id": "still-there"})
    v = verify_step(st, rgb_b, rgb_b, before + [neighbour], after + [shifted, stay], holding_after=False,
                    execution=report)
    assert not v.success and v.reason.startswith("absence:"), v.reason


def test_verify_step_takes_a_target_hidden_in_the_destination_only_on_the_robots_evidence():
    """Not re-found after the motion: with the grip held through the carry and the release over the opening, it lies
    hidden in the destination; without that evidence (the fingers closed on nothing) it is not verified."""
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    hidden = [o for o in after if ids_a[o.id] != "red"]
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success and "hidden" in v.reason, v.reason
    slipped = _report(ids_b, before, "white", grip_width_min_carry=0.0)
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=slipped)
    assert not v.success
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=None)
    assert not v.success and "not found" in v.reason


def test_verify_refinds_the_destination_where_it_stood_though_its_look_changed():
    """Receptacles stay put: a bin whose look changed (a tall carton now stands in it) is still the bin where it was,
    not the other receptacle that now looks more like it did (tidy_up 1003: a false failure that sent the robot back
    for a carton already in its bin)."""
    from supermimic.codec import rle_to_mask

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    white = next(o for o in after if ids_a[o.id] == "white")
    black = next(o for o in after if ids_a[o.id] == "black")
    red = next(o for o in after if ids_a[o.id] == "red")
    rgb_a = rgb_a.copy()
    plate = rle_to_mask(white.mask) & ~rle_to_mask(red.mask)
    white_colour = rgb_a[plate].mean(axis=0).astype(np.uint8)
    rgb_a[plate] = (120, 80, 40)  # the white one now looks brown (what stands in it) ...
    rgb_a[rle_to_mask(black.mask)] = white_colour  # ... and the other one, 15 cm away, looks as the white one did
    black.centroid = [white.centroid[0] + 0.15, white.centroid[1], black.centroid[2]]
    ok, reason, target, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert ok and ids_a[target] == "red", reason


def test_a_hidden_target_is_not_assumed_when_something_in_the_destination_rose():
    """Not re-found after the motion, with the robot's evidence all good: had the target landed on top of something
    already in the destination, that thing's segment now rises higher (the two merged), so it is not taken as hidden
    (meal_prep 1007: a loaf on the cereal box, above the bin's rim, passed as hidden)."""
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white", "blue": "white"})
    blue_b = next(o for o in before if ids_b[o.id] == "blue")
    blue_b.centroid = list(next(o for o in after if ids_a[o.id] == "blue").centroid)  # it already lay in the white one
    blue_b.top_z = 0.03
    hidden = [o for o in after if ids_a[o.id] != "red"]
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success and "hidden" in v.reason, v.reason
    risen = next(o for o in hidden if ids_a[o.id] == "blue")
    risen.top_z = 0.03  # as it was: nothing rose
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success, v.reason
    risen.top_z = 0.03 + 0.14  # the target sits on it: the merged segment rises above the rim (8 cm) too
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert not v.success and "rises higher" in v.reason, v.reason


def test_a_hidden_target_is_not_assumed_when_the_destinations_segment_reaches_over_its_wall():
    """Not re-found after the motion, with the robot's evidence all good: a target propped on the destination's wall
    (over the rim, half outside) merges into the receptacle's own segment and stretches its footprint outwards
    (tidy_up 2002: a milk carton leaning on the bin's wall passed as hidden inside). A segment grown only upwards (a
    thing standing inside, merged with it) leaves the footprint as it was, and the target may be hidden."""
    from sm_planner.planning import verify_step

    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    hidden = [o for o in after if ids_a[o.id] != "red"]
    white_b = next(o for o in before if ids_b[o.id] == "white")
    white_a = next(o for o in hidden if ids_a[o.id] == "white")
    white_a.centroid, white_a.extent = list(white_b.centroid), list(white_b.extent)
    white_a.top_z = (white_b.top_z or white_b.centroid[2] + white_b.extent[2] / 2) + 0.07  # taller, same footprint
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success and "hidden" in v.reason, v.reason
    # the carton leans out over one wall: the merged segment reaches 4 cm beyond it, its centre 2 cm out
    white_a.extent = [white_b.extent[0], white_b.extent[1] + 0.04, white_b.extent[2]]
    white_a.centroid = [white_b.centroid[0], white_b.centroid[1] - 0.02, white_b.centroid[2]]
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=_report(ids_b, before, "white"))
    assert not v.success and "beyond its footprint" in v.reason, v.reason


def test_verify_takes_a_fixed_destinations_extent_from_both_views():
    """Blocks already on a plate hide part of it, so the plate's segment after the motion is smaller than the plate:
    a target set down near its edge lies outside the after view's opening but inside the before view's. The
    destination stays put, so the union of the two views is where things put in it rest. A target outside both
    views is still outside."""
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    red = next(o for o in after if ids_a[o.id] == "red")
    white_a = next(o for o in after if ids_a[o.id] == "white")
    white_b = next(o for o in before if ids_b[o.id] == "white")
    assert verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)[0]
    # The after view loses the plate's part beyond the red block (hidden), by 3 cm past the block's centre.
    lo, hi = list(white_a.opening.min), list(white_a.opening.max)
    hi[0] = red.centroid[0] - 0.03
    white_a.opening = white_a.opening.model_copy(update={"min": lo, "max": hi})
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert ok, reason
    # Seen that small in both views, the block is outside.
    white_b.opening = white_b.opening.model_copy(update={"min": list(white_b.opening.min), "max": hi})
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
    assert not ok and "outside" in reason, reason


def _thing(oid, img, rect, xyz, extent, opening=None, top=None):
    from supermimic.appearance import describe_region
    from supermimic.codec import mask_to_rle
    from supermimic.contracts import SceneObject

    mask = np.zeros(img.shape[:2], bool)
    u0, v0, u1, v1 = rect
    mask[v0:v1, u0:u1] = True
    return SceneObject(id=oid, mask=mask_to_rle(mask), box=[float(u0), float(v0), float(u1), float(v1)],
                       centroid=list(xyz), extent=list(extent), appearance=describe_region(img, mask),
                       is_receptacle=opening is not None, opening=opening, top_z=top)


def _stacking_scene():
    """A bin (walls 10 cm high) with a tall box standing in it, and a flat spot with a block on it; a loaf and a cube
    on the table. Each thing has its own colour, so appearance matching is unambiguous."""
    from supermimic.contracts import Box3D

    img = np.zeros((60, 100, 3), np.uint8)
    paint = {"bin": (20, 40, 200), "box": (200, 40, 20), "spot": (15, 15, 15), "base": (30, 80, 220),
             "loaf": (150, 90, 40), "cube": (240, 200, 20)}
    rects = {"bin": (0, 0, 30, 30), "box": (10, 5, 20, 20), "spot": (40, 0, 70, 30), "base": (50, 10, 60, 20),
             "loaf": (75, 40, 90, 50), "cube": (10, 40, 20, 50)}
    for n, (u0, v0, u1, v1) in rects.items():
        img[v0:v1, u0:u1] = paint[n]
    objs = [
        _thing("bin", img, rects["bin"], (0.5, 0.0, 0.05), (0.2, 0.2, 0.1),
               Box3D(min=[0.42, -0.08, 0.0], max=[0.58, 0.08, 0.2]), top=0.10),
        _thing("box", img, rects["box"], (0.52, 0.01, 0.09), (0.05, 0.15, 0.18), top=0.18),  # bottom 10 cm below the rim
        _thing("spot", img, rects["spot"], (0.5, 0.3, 0.002), (0.14, 0.14, 0.004),
               Box3D(min=[0.44, 0.24, 0.0], max=[0.56, 0.36, 0.104]), top=0.004),
        _thing("base", img, rects["base"], (0.5, 0.3, 0.025), (0.07, 0.07, 0.05), top=0.05),  # on the flat spot
        _thing("loaf", img, rects["loaf"], (0.4, -0.2, 0.03), (0.08, 0.05, 0.06), top=0.06),
        _thing("cube", img, rects["cube"], (0.4, 0.2, 0.02), (0.04, 0.04, 0.04), top=0.04),
    ]
    return img, objs


def test_container_of_is_a_walled_receptacle_holding_the_object_below_its_rim():
    from sm_planner.planning import container_of

    _, objs = _stacking_scene()
    by = {o.id: o for o in objs}
    assert container_of(by["box"], objs).id == "bin"
    assert container_of(by["base"], objs) is None  # on a flat spot: its bottom is not below the spot's top
    assert container_of(by["loaf"], objs) is None  # on the table, outside every opening


def test_a_thing_set_on_an_object_in_a_bin_goes_in_the_bin_and_one_set_on_a_block_on_a_spot_stacks():
    """The demo set the loaf on the box it had put in the bin, and the cube on the block it had put on the spot: the
    first is a step into the bin (the box is not where the loaf is meant to stay), the second a stacking step."""
    from supermimic.contracts import BaselinePlan, ObjectDescriptor, PlanStep

    img, objs = _stacking_scene()
    looks = {o.id: o.appearance for o in objs}

    def step(obj, dest, dest_ref, receptacle):
        return PlanStep(object=ObjectDescriptor(text=obj, appearance=looks[obj], is_receptacle=False, ref=obj),
                        destination=ObjectDescriptor(text=dest, appearance=looks[dest], is_receptacle=receptacle,
                                                     ref=dest_ref), keyframe_refs=[0, 1])

    plan = BaselinePlan(source="test", steps=[step("box", "bin", "bin", True), step("base", "spot", "spot", True),
                                              step("loaf", "box", "box", False), step("cube", "base", "base", False)])
    subtasks = plan_subtasks(plan, img, objs, done_steps=[0, 1])
    assert [(s.obj, s.loc) for s in subtasks] == [("loaf", "bin"), ("cube", "base")]


def test_a_destination_seen_before_is_never_another_receptacle(baseline, demo):
    """Receptacles stay put: a destination whose look changed (a plate covered by what was put on it), with a
    look-alike elsewhere, is matched where it was first seen or left out of this plan, never sent to the look-alike
    (irregular_traversal 1006: a retry carried a cube to another plate)."""
    from supermimic.codec import rle_to_mask

    rgb, objects, ids = robot_scene(NAMES, seed=3)
    by_name = {ids[o.id]: o for o in objects}
    refs = {d: baseline.refs(i)[1] for i, (_, d) in enumerate(demo.sequence)}
    dest, other = "cyan", "white"
    assert {dest, other} <= set(refs)
    looks = {n: np.median(rgb[rle_to_mask(by_name[n].mask)], axis=0).astype(np.uint8) for n in (dest, other)}
    rgb = rgb.copy()  # the two plates trade looks: the destination no longer looks like itself, the other one does
    rgb[rle_to_mask(by_name[dest].mask)] = looks[other]
    rgb[rle_to_mask(by_name[other].mask)] = looks[dest]
    step = next(i for i, (_, d) in enumerate(demo.sequence) if d == dest)

    def loc_of_step(memory):
        plan = {s.step: ids[s.loc] for s in plan_subtasks(baseline, rgb, objects, [], memory)}
        return plan.get(step)

    assert loc_of_step({}) == other  # by look alone: the look-alike
    assert loc_of_step({refs[dest]: list(by_name[dest].centroid)}) in (dest, None)  # seen before: there, or not now


def test_two_things_of_one_colour_are_told_apart_by_their_size_relative_to_the_others():
    """meal_prep 3503 (held out): the demo's red cereal box looked a little more like the brown loaf in the robot's
    scene than like the box, and the loaf a little more like the box; by colour alone the two were swapped, and the
    robot went for the loaf. Each side's areas, relative to its own median, say which is the big one."""
    from dataclasses import replace

    from sm_planner.planning import MATCH, match_scene
    from supermimic.codec import mask_to_rle
    from supermimic.contracts import AppearanceDescriptor, BaselinePlan, ObjectDescriptor, PlanStep, SceneObject

    def look(rgb, area):
        return AppearanceDescriptor(hist=[1.0] + [0.0] * 47, mean_rgb=list(rgb), area_px=area, aspect=1.0)

    def obj(i, rgb, area, xy, receptacle=False):
        return SceneObject(id=f"obj_{i}", mask=mask_to_rle(np.ones((4, 4), bool)), box=[0, 0, 4, 4],
                           centroid=[xy[0], xy[1], 0.02], extent=[0.05, 0.05, 0.05], appearance=look(rgb, area),
                           is_receptacle=receptacle,
                           opening={"min": [xy[0] - 0.08, xy[1] - 0.08, 0], "max": [xy[0] + 0.08, xy[1] + 0.08, 0.1]}
                           if receptacle else None)

    def step(rgb, area, ref):
        return PlanStep(object=ObjectDescriptor(text="x", appearance=look(rgb, area), is_receptacle=False, ref=ref),
                        destination=ObjectDescriptor(text="bin", appearance=look((20, 48, 151), 9000),
                                                     is_receptacle=True, ref="d1"))

    # the demo: a yellow and a green thing of the usual size, a red box 2.3 times their median, a brown loaf
    plan = BaselinePlan(source="reference", steps=[step((169, 137, 58), 777, "o1"), step((124, 32, 24), 2341, "o3"),
                                                   step((46, 147, 46), 1022, "o4"), step((92, 43, 32), 958, "o5")])
    objects = [obj(0, (177, 138, 47), 467, (0.3, 0.1)), obj(1, (105, 55, 34), 4243, (0.4, -0.05)),  # the box
               obj(2, (103, 41, 13), 1093, (0.6, 0.0)), obj(3, (35, 150, 34), 840, (0.5, 0.1)),  # the loaf
               obj(4, (20, 48, 151), 9000, (0.47, -0.27), receptacle=True)]
    got = match_scene(plan, None, objects).objects
    assert got["o3"][0] == "obj_1" and got["o5"][0] == "obj_2", got
    by_colour = match_scene(plan, None, objects, params=replace(MATCH, size_weight=0.0)).objects
    assert by_colour["o3"][0] == "obj_2"  # colour alone swaps them: the size is what decides


def test_a_hidden_thing_does_not_take_another_demo_things_scene_object():
    """meal_prep 3517 (held out): the red ball lay hidden behind the cereal box, and its demo ref shared the loaf's
    scene object (0.76 like it, within ``share_margin`` of the loaf's own 0.90). The loaf went into the fruit bowl as
    the ball and the job ended `succeeded` with two steps not done. Two demo refs share a scene thing only when they
    look alike in the demo itself (one thing seen twice); else the ball is out of view for now."""
    from dataclasses import replace

    from sm_planner.planning import MATCH, match_scene
    from supermimic.appearance import similarity
    from supermimic.codec import mask_to_rle
    from supermimic.contracts import AppearanceDescriptor, BaselinePlan, ObjectDescriptor, PlanStep, SceneObject

    def look(rgb, red_share=0.5):
        h = np.zeros(48)
        h[0], h[1] = red_share, 1.0 - red_share  # two neighbouring hue bins: red, and red-brown
        return AppearanceDescriptor(hist=h.tolist(), mean_rgb=list(rgb), area_px=1000, aspect=1.0)

    def step(rgb, share, ref):
        return PlanStep(object=ObjectDescriptor(text="x", appearance=look(rgb, share), is_receptacle=False, ref=ref),
                        destination=ObjectDescriptor(text="bowl", appearance=look((186, 186, 186)),
                                                     is_receptacle=True, ref="d1"))

    plan = BaselinePlan(source="reference", steps=[step((152, 26, 27), 0.8, "o2"), step((91, 40, 13), 0.2, "o5")])
    objects = [SceneObject(id="loaf", mask=mask_to_rle(np.ones((4, 4), bool)), box=[0, 0, 4, 4],
                           centroid=[0.33, -0.06, -0.09], extent=[0.05, 0.06, 0.05], appearance=look((120, 33, 20), 0.45),
                           is_receptacle=False),
               SceneObject(id="bowl", mask=mask_to_rle(np.ones((4, 4), bool)), box=[0, 0, 4, 4],
                           centroid=[0.5, 0.3, -0.09], extent=[0.2, 0.2, 0.05], appearance=look((186, 186, 186)),
                           is_receptacle=True, opening={"min": [0.42, 0.22, -0.1], "max": [0.58, 0.38, 0.0]})]
    ball, loaf = (s.object.appearance for s in plan.steps)
    assert similarity(ball, loaf) < MATCH.share_demo_similarity
    got = match_scene(plan, None, objects).objects
    assert got["o5"][0] == "loaf" and "o2" not in got, got
    loose = match_scene(plan, None, objects, params=replace(MATCH, share_demo_similarity=0.0)).objects
    assert loose["o2"][0] == "loaf"  # the share margin alone let the ball take the loaf
