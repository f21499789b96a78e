"""The verifier's change evidence: what appeared in the depth image decides where a target that the segmentation did
not find on its own came to rest."""

from __future__ import annotations

import numpy as np
from supermimic.geometry.change import ChangeParams, appeared_points, surface_top
from synthetic import robot_scene
from test_planner_planning import NAMES, _report, _subtask

F = 500.0
K = np.array([[F, 0, 160.0], [0, F, 120.0], [0, 0, 1.0]])
# a camera 1 m above the table looking straight down: base x = camera x, base y = -camera y, base z = 1 - depth
T_DOWN = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])


def _table(h: int = 240, w: int = 320) -> np.ndarray:
    return np.full((h, w), 1.0)


def _box(depth: np.ndarray, x: float, y: float, half_m: float, height: float) -> None:
    """A box ``height`` tall whose top face, ``half_m`` half-size, is centred over base (x, y)."""
    d = 1.0 - height
    u, v = F * x / d + K[0, 2], F * -y / d + K[1, 2]
    hp = half_m * F / d
    depth[int(round(v - hp)) : int(round(v + hp)), int(round(u - hp)) : int(round(u + hp))] = d


def test_appeared_points_are_the_new_surface_without_edge_rims_or_specks():
    before, after = _table(), _table()
    _box(after, 0.05, 0.02, 0.02, 0.06)  # 6 cm tall: it came to rest here
    after[60, 10:300] = 0.9  # a one-pixel rim along a depth edge
    after[200:206, 20:26] = 0.95  # a 6 x 6 px speck
    pts = appeared_points(before, after, K, T_DOWN)
    assert 400 <= len(pts) <= 480, len(pts)  # the top face, 21 x 21 px; neither the rim nor the speck
    assert np.allclose(np.median(pts, axis=0), [0.05, 0.02, 0.06], atol=0.004), np.median(pts, axis=0)
    # a surface that came nearer by less than the threshold (sensor noise, a shadow-free re-render) is no change
    assert len(appeared_points(before, before - 0.5 * ChangeParams().nearer_m, K, T_DOWN)) == 0
    # what went away (the target's old place, farther now) is not what appeared
    gone = _table()
    _box(before, -0.1, 0.0, 0.02, 0.06)
    assert len(appeared_points(before, gone, K, T_DOWN)) == 0


def _scene():
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    st = _subtask(ids_b, "red", "white")
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"red": "white"})
    hidden = [o for o in after if ids_a[o.id] != "red"]  # the target merged into something, not segmented on its own
    dest = next(o for o in before if o.id == st.loc)
    return st, rgb_b, rgb_a, before, hidden, ids_b, dest


def _points_over(dest, share_inside: float, n: int = 400, top: float = 0.02) -> np.ndarray:
    """``n`` appeared points, ``share_inside`` of them over the destination's opening, the rest 5 cm beyond its wall."""
    lo, hi = np.asarray(dest.opening.min), np.asarray(dest.opening.max)
    rng = np.random.default_rng(0)
    k = int(round(share_inside * n))
    inside = rng.uniform(lo[:2], hi[:2], (k, 2))
    outside = np.column_stack([rng.uniform(hi[0] + 0.04, hi[0] + 0.06, n - k), rng.uniform(lo[1], hi[1], n - k)])
    xy = np.vstack([inside, outside])
    return np.column_stack([xy, rng.uniform(0.005, top, n)])


class _Seen:
    """A test double of ``DepthChange``: fixed points that appeared, and the surface before the motion (none in view
    unless given)."""

    def __init__(self, appeared: np.ndarray, before: np.ndarray | None = None):
        self.appeared = appeared
        self.before = np.zeros((0, 3)) if before is None else before


def _seen(appeared: np.ndarray, before: np.ndarray | None = None) -> _Seen:
    return _Seen(appeared, before)


def _rim(dest) -> float:
    return dest.top_z if dest.top_z is not None else float(dest.opening.max[2])


def test_a_target_merged_in_its_destination_passes_on_what_appeared_there():
    """Not re-found on its own (merged with what already stands in the bin, or with the bin's wall it leans on), with
    the robot's evidence all good: what appeared lies in the destination's footprint, so it rests there (tidy_up 1001:
    a milk carton leaning inside the bin, merged with the bin's segment, failed as 'reaches beyond its footprint' and
    the retry found no such carton)."""
    from sm_planner.planning import verify_step

    st, rgb_b, rgb_a, before, hidden, ids_b, dest = _scene()
    ex = _report(ids_b, before, "white")
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(_points_over(dest, 1.0)))
    assert v.success and "rests in destination" in v.reason, v.reason
    # the robot's evidence still counts: the fingers closed on nothing
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False,
                    execution=_report(ids_b, before, "white", grip_width_min_carry=0.0),
                    change=lambda: _seen(_points_over(dest, 1.0)))
    assert not v.success


def test_a_target_half_outside_or_on_top_of_something_fails_on_what_appeared():
    """What appeared reaches out over the wall (the target leans on it half outside), or stands higher above the rim
    than the target is large (it rests on something in the destination): not inside, though the segments alone would
    have taken it as hidden."""
    from sm_planner.planning import VerifyParams, verify_step

    st, rgb_b, rgb_a, before, hidden, ids_b, dest = _scene()
    ex = _report(ids_b, before, "white")
    assert verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex).success  # segments: hidden
    share = 1.0 - VerifyParams().change_outside_share
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(_points_over(dest, share - 0.1)))
    assert not v.success and "outside destination" in v.reason, v.reason
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(_points_over(dest, share + 0.05)))
    assert v.success, v.reason
    size = float(np.max(next(o for o in before if o.id == st.obj).extent))
    rim = _rim(dest)
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(_points_over(dest, 1.0, top=rim + size + 0.05)))
    assert not v.success and "rests on something else" in v.reason, v.reason


def test_nothing_appeared_is_a_target_hidden_behind_the_wall_and_the_arm_is_ignored():
    from sm_planner.planning import VerifyParams, verify_step

    st, rgb_b, rgb_a, before, hidden, ids_b, dest = _scene()
    ex = _report(ids_b, before, "white")
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(np.zeros((0, 3))))
    assert v.success and "hidden" in v.reason, v.reason
    high = _points_over(dest, 0.0)  # all outside the footprint, but far above the table: the arm, not a target
    high[:, 2] += float(dest.opening.min[2]) + VerifyParams().change_max_height_m + 0.05
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex, change=lambda: _seen(high))
    assert v.success and "hidden" in v.reason, v.reason


def test_what_appeared_beyond_the_wall_fails_at_any_height():
    """A fifth of what appeared beyond the walls fails whether it lies low or above the rim: a carton lying across
    the bin's wall (its centre 6 mm outside) shows its outer part above the rim, like a bottle leaning out from
    inside; the two are not told apart, and a false success is the error the loop cannot recover from."""
    from sm_planner.planning import VerifyParams, verify_step

    st, rgb_b, rgb_a, before, hidden, ids_b, dest = _scene()
    ex = _report(ids_b, before, "white")
    p, rim = VerifyParams(), _rim(dest)
    for z in (rim - 2 * p.margin_m, rim + 0.03):
        pts = _points_over(dest, 1.0 - p.change_outside_share - 0.1)
        pts[pts[:, 0] > float(dest.opening.max[0]) + p.margin_m, 2] = z
        v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex, change=lambda pts=pts: _seen(pts))
        assert not v.success and "outside destination" in v.reason, (z, v.reason)


def test_a_target_set_on_what_already_lay_in_the_destination_rests_in_it():
    """What already lay in the destination raises where the target can rest: its top may stand that much higher
    (meal_prep 1002, the loaf on the cereal box in the bin; tidy_up 1018, the carton on the bottle). What lay there is
    seen as a segment of its own, or only in the depth surface over the opening (merged into the bin's segment)."""
    from sm_planner.planning import VerifyParams, verify_step

    st, rgb_b, rgb_a, before, hidden, ids_b, dest = _scene()
    ex = _report(ids_b, before, "white")
    p, rim = VerifyParams(), _rim(dest)
    size = float(np.max(next(o for o in before if o.id == st.obj).extent))
    on_top = _points_over(dest, 1.0, top=rim + size + 0.05)
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex, change=lambda: _seen(on_top))
    assert not v.success and "rests on something else" in v.reason, v.reason  # nothing lay there: perched on what?
    # the depth surface before the motion shows something 6 cm above the rim over the opening
    lo, hi = np.asarray(dest.opening.min), np.asarray(dest.opening.max)
    rng = np.random.default_rng(1)
    xy = rng.uniform(lo[:2] + p.margin_m, hi[:2] - p.margin_m, (300, 2))
    box_top = np.column_stack([xy, np.full(len(xy), rim + 0.06)])
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(on_top, before=box_top))
    assert v.success, v.reason
    # the same surface beside the destination is no support in it
    beside = box_top + np.array([float(hi[0] - lo[0]) + 0.1, 0.0, 0.0])
    v = verify_step(st, rgb_b, rgb_a, before, hidden, holding_after=False, execution=ex,
                    change=lambda: _seen(on_top, before=beside))
    assert not v.success, v.reason
    # a segment of its own lying in the destination before does as well
    other = next(o for o in before if o.id not in (st.obj, st.loc) and not (o.is_receptacle or o.opening is not None))
    inside = other.model_copy(update={"centroid": [float(dest.centroid[0]), float(dest.centroid[1]), rim],
                                      "top_z": rim + 0.06})
    v = verify_step(st, rgb_b, rgb_a, [o if o.id != other.id else inside for o in before], hidden, holding_after=False,
                    execution=ex, change=lambda: _seen(on_top))
    assert v.success, v.reason


def test_surface_top_is_the_highest_surface_over_the_box():
    pts = np.array([[0.0, 0.0, 0.01], [0.01, 0.0, 0.05], [0.5, 0.5, 0.9]])
    assert surface_top(pts, np.array([-0.1, -0.1]), np.array([0.1, 0.1]), percentile=100) == 0.05
    assert surface_top(pts, np.array([1.0, 1.0]), np.array([2.0, 2.0])) is None
    assert surface_top(np.zeros((0, 3)), np.array([0.0, 0.0]), np.array([1.0, 1.0])) is None
