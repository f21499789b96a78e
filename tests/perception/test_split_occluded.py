"""Two touching trays whose rims cluster as one (irregular_traversal 1001, step 6): a cube and a cylinder standing in
the first tray hide 12 cm of its far wall from the camera, its hole leaks through the gap, and the two trays were
one receptacle that looked like neither. The things standing in the footprint are occluders: their cells count as
solid when ``_split_wide`` looks for the trays' holes (and are never assigned to a tray)."""

from __future__ import annotations

import numpy as np
from sm_perception.algorithms.table import TabletopParams, _split_wide

STEP = 0.0025  # m between sampled points


def _rim(x0: float, x1: float, y0: float, y1: float, gap: tuple[float, float] | None = None) -> np.ndarray:
    """The top of a tray's 1 cm walls (its floor lies below the clustering cut); ``gap`` is a y-range of the wall at
    x0 that the camera does not see."""
    xs, ys = np.meshgrid(np.arange(x0, x1, STEP), np.arange(y0, y1, STEP))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    wall = 0.01
    on = (xy[:, 0] < x0 + wall) | (xy[:, 0] > x1 - wall) | (xy[:, 1] < y0 + wall) | (xy[:, 1] > y1 - wall)
    if gap is not None:
        on &= ~((xy[:, 0] < x0 + wall) & (xy[:, 1] > gap[0]) & (xy[:, 1] < gap[1]))
    return np.column_stack([xy[on], np.full(on.sum(), 0.02)])


def _disc(cx: float, cy: float, r: float) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(cx - r, cx + r, STEP), np.arange(cy - r, cy + r, STEP))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    xy = xy[np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) <= r]
    return np.column_stack([xy, np.full(len(xy), 0.05)])


def _square(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, STEP), np.arange(y0, y1, STEP))
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.05)])


def test_trays_whose_rim_is_hidden_behind_what_stands_in_them_are_still_two():
    first = _rim(0.32, 0.49, 0.19, 0.35, gap=(0.225, 0.345))  # 12 cm of its far wall hidden
    second = _rim(0.485, 0.655, 0.13, 0.30)  # touching the first
    cube = _square(0.335, 0.385, 0.225, 0.275)
    cylinder = _disc(0.36, 0.31, 0.022)
    pts = np.concatenate([first, second, cube, cylinder])
    n1, n2, n3 = len(first), len(second), len(cube)
    trays = np.arange(n1 + n2)
    occluders = [np.arange(n1 + n2, n1 + n2 + n3), np.arange(n1 + n2 + n3, len(pts))]
    p = TabletopParams()

    assert len(_split_wide(trays, pts, p)) == 1  # unseen, the gap leaks the first tray's hole into the room

    parts = _split_wide(trays, pts, p, occluders=occluders)
    assert len(parts) == 2
    firsts = [np.isin(part, np.arange(n1)).mean() for part in parts]
    assert min(firsts) < 0.05 and max(firsts) > 0.85  # each part one tray (their shared wall goes either way)
    assert not np.isin(np.concatenate(parts), np.concatenate(occluders)).any()


def test_occluders_outside_the_footprint_change_nothing():
    """Clusters elsewhere on the table fall outside the footprint's raster and are ignored."""
    first = _rim(0.32, 0.49, 0.19, 0.35)
    second = _rim(0.485, 0.655, 0.13, 0.30)
    far = _square(0.30, 0.35, -0.30, -0.25)
    pts = np.concatenate([first, second, far])
    trays = np.arange(len(first) + len(second))
    p = TabletopParams()
    plain = _split_wide(trays, pts, p)
    with_far = _split_wide(trays, pts, p, occluders=[np.arange(len(trays), len(pts))])
    assert len(plain) == len(with_far) == 2
    assert all(np.array_equal(a, b) for a, b in zip(plain, with_far, strict=True))


def test_a_split_stands_only_when_its_parts_lie_side_by_side():
    """Two receptacles cannot share a footprint: parts whose x/y boxes overlap are pieces of one bin (pockets between
    its rim and the things leaning in it), not two trays."""
    from sm_perception.algorithms.table import _side_by_side

    first, second = _rim(0.32, 0.49, 0.19, 0.35)[:, :2], _rim(0.485, 0.655, 0.13, 0.30)[:, :2]
    assert _side_by_side([first, second], TabletopParams().split_max_overlap)
    bin_ = _rim(0.40, 0.62, -0.40, -0.18)[:, :2]
    near, far = bin_[bin_[:, 1] < -0.27], bin_[bin_[:, 1] >= -0.31]  # two overlapping pieces of one bin
    assert not _side_by_side([near, far], TabletopParams().split_max_overlap)
    assert not _side_by_side([first], TabletopParams().split_max_overlap)


def test_a_tray_whose_floor_what_stands_in_it_mostly_covers_keeps_its_walls():
    """irregular_traversal 2803, step 6: the white tray held a cube and a cylinder touching its walls (one cluster with
    it and with the empty black tray beside it). Its only hole was the floor they left uncovered, small and
    off-centre, and the black tray's hole was the nearer seed for most of its walls: the two came out as one
    receptacle 33 cm wide, or parts that overlap. What stands higher than the rims is taken for an occluder then, and
    each part is one tray, with the things in it."""
    from sm_perception.algorithms.table import _split_by_holes

    first, second = _rim(0.32, 0.49, 0.19, 0.35), _rim(0.485, 0.655, 0.13, 0.30)
    p = TabletopParams()
    layouts = {"one box over most of the floor": [_square(0.33, 0.47, 0.20, 0.30)],
               "a cube, a cylinder and a box": [_square(0.335, 0.395, 0.20, 0.26), _disc(0.43, 0.29, 0.03),
                                                _square(0.40, 0.48, 0.25, 0.34)]}
    for name, things in layouts.items():
        pts = np.concatenate([first, second, *things])
        n1, n2 = len(first), len(second)
        members = np.arange(len(pts))
        wide = [np.ptp(pts[q, :2], axis=0).max() for q in _split_by_holes(members, pts, p)]
        # the holes alone leave a part wider than any one receptacle, or parts that overlap
        assert max(wide) > p.max_footprint or len(wide) > 2, (name, wide)
        parts = _split_wide(members, pts, p)
        assert len(parts) == 2, (name, [len(q) for q in parts])
        assert np.array_equal(np.sort(np.concatenate(parts)), members), name  # every point in exactly one part
        second_share = [np.isin(q, np.arange(n1, n1 + n2)).mean() for q in parts]
        tray_two = parts[int(np.argmax(second_share))]
        tray_one = parts[1 - int(np.argmax(second_share))]
        assert np.isin(np.arange(n1 + n2, len(pts)), tray_one).all(), name  # the things go with the tray they stand in
        assert np.isin(tray_two, np.arange(n1, n1 + n2)).mean() > 0.85, name
        assert np.ptp(pts[tray_one, :2], axis=0).max() < 0.19 and np.ptp(pts[tray_two, :2], axis=0).max() < 0.19, name


def test_trays_of_different_colours_keep_their_own_walls_where_a_split_by_the_nearest_floor_stands():
    """irregular_traversal 3516 (held out): a box standing in the second tray covers most of its floor, so the first
    tray's hole was the nearer seed for the second's near walls. That split stands (no part wider than a receptacle,
    side by side), but the first tray's part took 6 cm of the second tray's walls. With the cloud's colours, a white
    and a black tray each keep their own walls."""
    first, second = _rim(0.32, 0.49, 0.19, 0.35), _rim(0.485, 0.655, 0.13, 0.30)
    box = _square(0.495, 0.62, 0.14, 0.29)
    pts = np.concatenate([first, second, box])
    n1, n2 = len(first), len(second)
    lab = np.zeros((len(pts), 3))
    lab[:n1], lab[n1:n1 + n2], lab[n1 + n2:] = [95, 0, 0], [12, 0, 0], [40, 20, -60]  # white, black, blue (Lab)
    members = np.arange(len(pts))
    p = TabletopParams()

    def first_tray(parts: list[np.ndarray]) -> np.ndarray:
        return parts[int(np.argmax([np.isin(q, np.arange(n1)).mean() for q in parts]))]

    plain = first_tray(_split_wide(members, pts, p))
    assert np.ptp(pts[plain, 0]) > 0.2  # by the nearest floor alone it reaches into the second tray
    parts = _split_wide(members, pts, p, colours=lab)
    assert len(parts) == 2
    tray = first_tray(parts)
    assert np.isin(tray, np.arange(n1)).mean() > 0.97
    assert np.ptp(pts[tray, 0]) < 0.175  # the white tray is 17 cm wide
    assert np.array_equal(np.sort(np.concatenate(parts)), members)  # every point in exactly one part
