"""A re-found target's share outside a walled destination is measured on its own depth points when its axis-aligned
box says too much lies outside: the box of a bottle lying at a slant in a bin reaches past the walls along a whole side
where only its two ends do (tidy_up 2404, 2406: a false failure, then a retry that moved the wrong thing). A thing
propped on the wall half outside keeps failing on its points."""

from __future__ import annotations

import numpy as np
from sm_planner.planning import VerifyParams, outside_share, verify_step
from supermimic.appearance import describe_region
from supermimic.codec import mask_to_rle
from supermimic.contracts import Box3D, ExecuteResult, SceneObject, Subtask
from supermimic.geometry.change import DepthChange

H, W, F = 240, 320, 400.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
# a camera 1 m above the table looking straight down: base x = camera x, base y = -camera y, base z = 1 - depth
T_DOWN = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])
# the bin: an opening 20 x 10 cm with 1 cm walls, 9 cm tall, centred at the base origin
OPENING = Box3D(min=[-0.10, -0.05, 0.0], max=[0.10, 0.05, 0.08])
OUTER_HALF = np.array([0.11, 0.06])
WALL_TOP = 0.09


def _pixels_xy() -> np.ndarray:
    """Base x/y of every pixel at table height (the camera looks straight down, so x/y hardly depend on height)."""
    v, u = np.mgrid[0:H, 0:W] + 0.5
    return np.stack([(u - K[0, 2]) / F, -(v - K[1, 2]) / F], axis=-1)


def _in_bar(xy: np.ndarray, centre, length: float, width: float, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    d = xy - np.asarray(centre)
    along, across = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
    return (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)


def _scene(bar_after: np.ndarray, bar_height: float, size: tuple[float, float]):
    """Depth and colour before (the bar, ``size`` long and wide, on the table beside the bin) and after (``bar_after``,
    its pixels), and the segments: the bin, and the bar with the mask, centroid and axis-aligned extent of its own
    points."""
    xy = _pixels_xy()
    bin_outer = np.all(np.abs(xy) <= OUTER_HALF, axis=-1)
    bin_open = (np.abs(xy[..., 0]) <= OPENING.max[0]) & (np.abs(xy[..., 1]) <= OPENING.max[1])
    bar_before = _in_bar(xy, (0.0, 0.2), *size, 0.0)
    views = []
    for bar in (bar_before, bar_after):
        depth = np.full((H, W), 1.0)
        depth[bin_outer & ~bin_open] = 1.0 - WALL_TOP
        depth[bar] = 1.0 - bar_height
        rgb = np.full((H, W, 3), 200, np.uint8)
        rgb[bin_outer] = (30, 30, 30)
        rgb[bar] = (20, 180, 40)
        views.append((depth, rgb, bar))
    change = DepthChange(views[0][0], views[1][0], K, T_DOWN)

    def thing(oid: str, mask: np.ndarray, rgb: np.ndarray, depth_after: bool) -> SceneObject:
        pts = change.surface(mask, after=depth_after)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        lo[2] = 0.0  # a segment's box reaches down to the table
        return SceneObject(id=oid, mask=mask_to_rle(mask), box=[0.0, 0.0, 1.0, 1.0], centroid=list((lo + hi) / 2),
                           extent=list(hi - lo), appearance=describe_region(rgb, mask), top_z=float(hi[2]))

    bin_ = SceneObject(id="bin", mask=mask_to_rle(bin_outer), box=[0.0, 0.0, 1.0, 1.0], centroid=[0, 0, WALL_TOP / 2],
                       extent=[*(2 * OUTER_HALF), WALL_TOP], appearance=describe_region(views[0][1], bin_outer),
                       is_receptacle=True, opening=OPENING, top_z=WALL_TOP)
    before = [bin_, thing("bottle", bar_before, views[0][1], False)]
    after = [bin_.model_copy(update={"id": "bin-a"}), thing("bottle-a", bar_after, views[1][1], True)]
    return views[0][1], views[1][1], before, after, change


EXECUTION = ExecuteResult(command_id="j:0:1", status="completed", reached=True, grasp_detected=True,
                          grip_width_closed=0.03, grip_width_min_carry=0.03, release_position=[0.0, 0.0, 0.2])
STEP = Subtask(index=0, desc="put the green object in the black container", obj="bottle", loc="bin", guide="g")


def _verify(bar: np.ndarray, height: float, size: tuple[float, float], with_depth: bool = True):
    rgb_b, rgb_a, before, after, change = _scene(bar, height, size)
    v = verify_step(STEP, rgb_b, rgb_a, before, after, holding_after=False, execution=EXECUTION,
                    change=(lambda: change) if with_depth else None)
    return v, after[1]


def test_a_bottle_lying_at_a_slant_in_the_bin_passes_on_its_points_though_its_box_reaches_past_the_walls():
    p = VerifyParams()
    size = (0.24, 0.04)
    bar = _in_bar(_pixels_xy(), (0.0, 0.0), *size, 35.0)  # its two ends reach over the long walls
    v, seen = _verify(bar, 0.05, size)
    box_share = outside_share(seen, -OUTER_HALF, OUTER_HALF)
    assert box_share > p.footprint_outside_share, box_share  # the box alone fails it
    assert v.success and v.object_id_after == "bottle-a", v.reason
    # without depth, the box is all there is: the same scene fails, as before
    v, _ = _verify(bar, 0.05, size, with_depth=False)
    assert not v.success and "of its footprint lies outside" in v.reason, v.reason


def test_a_thing_propped_on_the_wall_half_outside_fails_on_its_points_too():
    xy = _pixels_xy()
    half_out = _in_bar(xy, (0.0, OUTER_HALF[1] + 0.01), 0.05, 0.05, 0.0)  # its centre just beyond the long wall
    v, _ = _verify(half_out, 0.10, (0.05, 0.05))
    assert not v.success and "surface" in v.reason and "outside the destination's walls" in v.reason, v.reason
    slanted = _in_bar(xy, (0.0, OUTER_HALF[1] + 0.01), 0.08, 0.05, 30.0)  # at a slant, across the wall
    v, _ = _verify(slanted, 0.10, (0.08, 0.05))
    assert not v.success and "surface" in v.reason, v.reason
