"""A re-found target rests in a walled destination only when it lies within the walls: its centroid within the opening
(and ``margin_m``) is not enough, and the destination's own segment after the motion, grown by the target touching it,
does not stretch the destination over the target."""

from __future__ import annotations

import numpy as np
from sm_planner.planning import VerifyParams, destination_volume, verify_placement, verify_step
from supermimic.contracts import Box3D
from synthetic import robot_scene
from test_planner_planning import NAMES, _report, _subtask


def _placed_at(dx: float):
    """The red block put in the white plate, its centre ``dx`` m beyond the plate's +x opening edge (negative: inside)."""
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    dest = next(o for o in before if o.id == st.loc)
    edge = dest.opening.max[0]
    after = [o.model_copy(update={"centroid": [edge + dx, dest.centroid[1], o.centroid[2]]}) if ids_a[o.id] == "red"
             else o for o in after]
    return st, rgb_b, rgb_a, before, after, ids_a, ids_b, dest


def test_a_target_propped_on_the_wall_half_outside_fails_though_its_centre_is_within_the_margin():
    """irregular_traversal 2006, 2008 (held out): a cube tilted on a plate's wall, half outside, was re-found with its
    centroid within the opening widened by ``margin_m`` and passed."""
    p = VerifyParams()
    st, rgb_b, rgb_a, before, after, ids_a, _, _ = _placed_at(0.005)  # 1.4 cm block: 86 % of it beyond the edge
    assert 0.005 < p.margin_m  # the centroid rule alone passes it
    ok, reason, target, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False, params=p)
    assert not ok and "outside the destination's walls" in reason, reason
    assert ids_a[target] == "red"


def test_a_target_flush_against_the_inner_wall_passes():
    for dx in (-0.0075, -0.02):  # its side at the edge, and well inside
        st, rgb_b, rgb_a, before, after, _, _, _ = _placed_at(dx)
        ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
        assert ok, (dx, reason)
    # just over the threshold: 4 mm of the 14 mm block (29 %) beyond the wall fails, 2 mm (14 %) passes
    for dx, want in ((-0.003, False), (-0.005, True)):
        st, rgb_b, rgb_a, before, after, _, _, _ = _placed_at(dx)
        ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False)
        assert ok is want, (dx, reason)


def test_a_flat_destination_may_be_overhung():
    """Without walls (no opening volume: a flat plate, or a block stacked on), a thing resting on it may overhang."""
    st, rgb_b, rgb_a, before, after, ids_a, _, dest = _placed_at(0.005)
    flat = [o.model_copy(update={"opening": None}) if o.id in (st.loc,) else o for o in before]
    flat_a = [o.model_copy(update={"opening": None}) if ids_a[o.id] == "white" else o
              for o in after]
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, flat, flat_a, holding_after=False)
    assert ok, reason


def test_the_destination_segment_grown_over_the_target_outside_does_not_take_it_in():
    """A cube set down on the table against a plate's outer wall merges partly into the plate's segment after the
    motion, which then reaches over it; the union of the two views of the plate took the cube in (a false success).
    The after view does not widen the destination into the target's footprint."""
    st, rgb_b, rgb_a, before, after, ids_a, ids_b, dest = _placed_at(0.03)  # beyond the margin: outside
    grow = 0.045

    def grown(o):
        op = o.opening
        return o.model_copy(update={
            "centroid": [o.centroid[0] + grow / 2, o.centroid[1], o.centroid[2]],
            "extent": [o.extent[0] + grow, o.extent[1], o.extent[2]],
            "opening": Box3D(min=op.min, max=[op.max[0] + grow, op.max[1], op.max[2]])})

    after = [grown(o) if ids_a[o.id] == "white" else o for o in after]
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=_report(ids_b, before, "white"))
    assert not v.success and "outside destination" in v.reason, v.reason
    # grown where the target does not lie, the after view still counts (it may be less occluded than the first)
    st, rgb_b, rgb_a, before, after, ids_a, ids_b, dest = _placed_at(-0.02)
    after = [grown(o) if ids_a[o.id] == "white" else o for o in after]
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success, v.reason


def _stacked(top_above: float):
    """The red block put on the blue one (a destination that is no receptacle: stacking), its top ``top_above`` m
    above the blue block's top after the motion, its centre over the blue block's."""
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "blue")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3)
    base = next(o for o in before if o.id == st.loc)
    base_top = base.centroid[2] + base.extent[2] / 2
    height = next(o for o in before if o.id == st.obj).extent[2]
    # the segment's box reaches down to the table whatever the thing stands on, as perception's does
    top = base_top + top_above
    after = [o.model_copy(update={"centroid": [base.centroid[0] + 0.004, base.centroid[1], top / 2],
                                  "extent": [o.extent[0], o.extent[1], top], "top_z": top})
             if ids_a[o.id] == "red" else o for o in after]
    return st, rgb_b, rgb_a, before, after, height


def test_a_thing_stacked_on_another_passes_and_one_set_down_beside_it_does_not():
    """tower_and_basket 3103 (own task file, robot seed 3103): the cube set down beside the block, on the spot under
    it, lay within ``margin_m`` of the block's footprint and passed as stacked. On the block, its centre (its top less
    half its height) lies above the block's top; beside it, below."""
    p = VerifyParams()
    for on in (0.024, 0.016):  # its whole height above the block's top; a little sunk in, as a tilted one
        st, rgb_b, rgb_a, before, after, height = _stacked(on)
        ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False, params=p)
        assert ok, (on, reason)
    assert height == 0.024
    for beside in (0.0, -0.006):  # its top level with the block's, or lower: its centre 12-18 mm below that top
        st, rgb_b, rgb_a, before, after, _ = _stacked(beside)
        ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False, params=p)
        assert not ok and "not on it" in reason, (beside, reason)


def _pushed_in(before_dx: float, after_dx: float):
    """The red block seen ``before_dx`` m beyond the white plate's +x opening edge before the motion (a failed attempt
    left it there) and ``after_dx`` after it: the scene of ``_placed_at``, with the block's old place moved too."""
    st, rgb_b, rgb_a, before, after, ids_a, ids_b, dest = _placed_at(after_dx)
    edge = dest.opening.max[0]
    before = [o.model_copy(update={"centroid": [edge + before_dx, dest.centroid[1], o.centroid[2]]})
              if o.id == st.obj else o for o in before]
    return st, rgb_b, rgb_a, before, after, ids_a, ids_b


def test_a_target_pushed_a_short_way_off_the_wall_into_the_destination_is_not_still_where_it_lay():
    """irregular_traversal 2608 (held out): a retry pushed the cube its first attempt had left on the tray's wall
    27 mm into the tray. The placement passed, and the absence check failed the step on the cube itself, found
    within ``still_m`` of its old place: a false failure on a done table."""
    p = VerifyParams()
    st, rgb_b, rgb_a, before, after, ids_a, ids_b = _pushed_in(0.005, -0.02)  # 25 mm, propped before, inside after
    assert 0.025 <= p.still_m
    v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False, execution=_report(ids_b, before, "white"))
    assert v.success, v.reason
    assert ids_a[v.object_id_after] == "red"
    absence = next(c for c in v.checks if c.name == "absence")
    assert "the target itself" in absence.detail and "25 mm" in absence.detail, absence.detail


def test_a_target_that_rested_in_the_destination_before_or_hardly_moved_is_still_where_it_lay():
    """The exception needs the target to have entered the destination in this motion: one that already rested in it
    before (``rests_in`` on its old place), or moved less than ``entered_min_move_m``, keeps failing the absence
    check, and so does a look-alike at the old place that is not the re-found target."""
    p = VerifyParams()
    for before_dx, after_dx in ((-0.005, -0.03),    # rested inside before, moved 25 mm within the plate
                                (0.0025, -0.005)):  # 7.5 mm, below ``entered_min_move_m``
        assert abs(before_dx - after_dx) <= p.still_m
        st, rgb_b, rgb_a, before, after, _, ids_b = _pushed_in(before_dx, after_dx)
        v = verify_step(st, rgb_b, rgb_a, before, after, holding_after=False,
                        execution=_report(ids_b, before, "white"))
        assert not v.success and v.reason.startswith("absence:"), (before_dx, after_dx, v.reason)
    assert 0.0075 < p.entered_min_move_m
    st, rgb_b, rgb_a, before, after, ids_a, ids_b = _pushed_in(0.005, -0.02)
    red_before = next(o for o in before if o.id == st.obj)
    red_after = next(o for o in after if ids_a[o.id] == "red")
    # a red thing still at the old place besides the one in the plate: the target left behind, a look-alike moved in
    stay = red_after.model_copy(update={"id": "still-there", "centroid": red_before.centroid})
    v = verify_step(st, rgb_b, rgb_a, before, after + [stay], holding_after=False,
                    execution=_report(ids_b, before, "white"))
    absence = next(c for c in v.checks if c.name == "absence")
    assert not v.success and not absence.passed, v.checks


def _surface_of(target_id: str, lo_xy, hi_xy, z_inside: float, z_beyond: float, edge: float):
    """A ``surface(thing, after)`` giving the target a grid of depth points over the x/y box (lo_xy, hi_xy): at
    ``z_inside`` up to x = ``edge`` (the walls' outer face), at ``z_beyond`` past it."""
    def surface(o, after):
        if o.id != target_id or not after:
            return None
        xs, ys = np.meshgrid(np.linspace(lo_xy[0], hi_xy[0], 40), np.linspace(lo_xy[1], hi_xy[1], 20))
        xy = np.stack([xs.ravel(), ys.ravel()], 1)
        z = np.where(xy[:, 0] > edge, z_beyond, z_inside)
        return np.column_stack([xy, z])
    return surface


def _leaning(dx: float, z_beyond_above_rim: float):
    """The 1.4 cm block ``dx`` beyond the plate's opening edge, with depth points whose part past the walls stands
    ``z_beyond_above_rim`` above the rim: (ok, reason)."""
    st, rgb_b, rgb_a, before, after, ids_a, _, dest = _placed_at(dx)
    target = next(o for o in after if ids_a[o.id] == "red")
    c, e = np.asarray(target.centroid), np.asarray(target.extent)
    rim = dest.top_z if dest.top_z is not None else float(destination_volume(dest, VerifyParams().flat_band_m)[1][2])
    surface = _surface_of(target.id, c[:2] - e[:2] / 2, c[:2] + e[:2] / 2, rim - 0.002, rim + z_beyond_above_rim,
                          dest.opening.max[0])
    ok, reason, _, _ = verify_placement(st, rgb_b, rgb_a, before, after, holding_after=False, surface=surface)
    return ok, reason


def test_a_target_leaning_out_over_the_wall_from_inside_rests_in_it():
    """tidy_up 3215, 3300 (held out): a bottle lying in the bin, its neck out over the wall, 29 % of its box past the
    walls, failed as 'propped on the wall'; the retry then found no grasp on it in the bin. Its centre lies within the
    opening and what lies past the walls stands above the rim: it leans out from inside."""
    ok, reason = _leaning(-0.003, 0.02)
    assert ok and "leaning out over its wall" in reason, reason


def test_a_target_hanging_down_past_the_wall_or_centred_on_it_is_still_propped():
    """What hangs down past the wall, below the rim, is propped on it half outside; a target whose centre lies past the
    opening's edge (within ``margin_m``: on the wall, or across it) is not within the walls however high it lies."""
    ok, reason = _leaning(-0.003, -0.03)
    assert not ok and "propped on the wall" in reason, reason
    ok, reason = _leaning(0.005, 0.02)
    assert not ok and "propped on the wall" in reason, reason
