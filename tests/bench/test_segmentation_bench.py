"""The segmentation bench's scoring rules, on hand-made masks: an object found, merged into a receptacle, a
receptacle missed, and one grown beyond its footprint."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def _mask(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((120, 120), bool)  # in thirds of a pixel: a thing must show MIN_PIXELS to count
    m[3 * r0:3 * r1, 3 * c0:3 * c1] = True
    return m


class _World:  # stands in for the simulator: its instance masks and receptacle names
    receptacle_names = ["bin", "plate"]

    def __init__(self, truth: dict[str, np.ndarray], footprints: dict[str, tuple] | None = None):
        self._truth, self._footprints = truth, footprints or {}

    def segmentation(self) -> dict[str, np.ndarray]:
        return self._truth

    def receptacle_volume(self, name: str, margin_xy: float) -> SimpleNamespace:
        (x0, y0), (x1, y1) = self._footprints[name]
        return SimpleNamespace(min=[x0 - margin_xy, y0 - margin_xy, 0.0], max=[x1 + margin_xy, y1 + margin_xy, 0.05])


def test_scene_counts_found_objects_false_and_missed_receptacles() -> None:
    from sm_bench.segmentation import Tally, score_scene

    can, bottle = _mask(2, 16, 2, 8), _mask(2, 16, 10, 18)  # both in the bin: its pixels are the rest of its square
    bin_, plate = _mask(0, 20, 0, 20) & ~can & ~bottle, _mask(25, 40, 25, 40)
    world = _World({"bin": bin_, "plate": plate, "can": can, "bottle": bottle, "robot": _mask(0, 1, 39, 40)})
    world._footprints = {"bin": ((0.0, 0.0), (0.2, 0.2)), "plate": ((0.3, 0.3), (0.45, 0.45))}
    seg = lambda m, rec: SimpleNamespace(mask=m, is_receptacle=rec, centroid=[0.1, 0.1, 0], extent=[0.2, 0.2, 0.05])  # noqa: E731
    # the can is found; the bottle is segmented on its own but as a receptacle;
    # the plate is not found as a receptacle
    segments = [seg(bin_, True), seg(can, False), seg(bottle, True), seg(plate, False)]
    t = Tally()
    score_scene(world, segments, t, "s")
    assert (t.scenes, t.objects, t.found) == (1, 2, 1)
    assert t.false_receptacles == 1 and (t.receptacles, t.receptacles_missed) == (2, 1)
    assert any("bottle" in m for m in t.misses) and any("plate missed" in m for m in t.misses)


def test_scene_counts_a_receptacle_grown_beyond_its_footprint() -> None:
    """A tray's segment that took in its neighbour's wall reaches 4 cm beyond the tray on one side: grown. The other
    reaches 1 cm beyond on each side (its edge pixels): not grown."""
    from sm_bench.segmentation import GROWN_M, Tally, score_scene

    bin_, plate = _mask(0, 20, 0, 20), _mask(25, 40, 25, 40)
    world = _World({"bin": bin_, "plate": plate}, {"bin": ((0.0, 0.0), (0.2, 0.2)), "plate": ((0.3, 0.3), (0.45, 0.45))})
    grown = SimpleNamespace(mask=bin_, is_receptacle=True, centroid=[0.12, 0.1, 0], extent=[0.24, 0.2, 0.05])
    edged = SimpleNamespace(mask=plate, is_receptacle=True, centroid=[0.375, 0.375, 0], extent=[0.17, 0.17, 0.02])
    t = Tally()
    score_scene(world, [grown, edged], t, "s")
    assert 0.04 > GROWN_M > 0.01
    assert (t.receptacles, t.receptacles_missed, t.receptacles_grown) == (2, 0, 1)
    assert any("bin grown 4.0 cm" in m for m in t.misses), t.misses


def test_scene_counts_an_object_split_in_two() -> None:
    """A printed box segmented as two things: two segments lie mostly on it. One segment that also takes a little of
    the box beside it is no split of that box."""
    from sm_bench.segmentation import Tally, score_scene

    box, can = _mask(0, 20, 0, 10), _mask(0, 20, 12, 18)
    world = _World({"box": box, "can": can})
    top, bottom = _mask(0, 10, 0, 10), _mask(10, 20, 0, 10)
    can_and_a_sliver = can | _mask(0, 20, 9, 10)
    segs = [SimpleNamespace(mask=m, is_receptacle=False) for m in (top, bottom, can_and_a_sliver)]
    t = Tally()
    score_scene(world, segs, t, "s")
    assert (t.objects, t.split) == (2, 1)
    assert any("box split into 2 segments" in m for m in t.misses), t.misses
