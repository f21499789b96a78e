"""The segmentation bench's scoring rules, on hand-made masks: an object found, merged into a receptacle, and a
receptacle missed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def _mask(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((120, 120), bool)  # in thirds of a pixel: a thing must show MIN_PIXELS to count
    m[3 * r0:3 * r1, 3 * c0:3 * c1] = True
    return m


class _World:  # stands in for the simulator: its instance masks and receptacle names
    receptacle_names = ["bin", "plate"]

    def __init__(self, truth: dict[str, np.ndarray]):
        self._truth = truth

    def segmentation(self) -> dict[str, np.ndarray]:
        return self._truth


def test_scene_counts_found_objects_false_and_missed_receptacles() -> None:
    from sm_bench.segmentation import Tally, score_scene

    can, bottle = _mask(2, 16, 2, 8), _mask(2, 16, 10, 18)  # both in the bin: its pixels are the rest of its square
    bin_, plate = _mask(0, 20, 0, 20) & ~can & ~bottle, _mask(25, 40, 25, 40)
    world = _World({"bin": bin_, "plate": plate, "can": can, "bottle": bottle, "robot": _mask(0, 1, 39, 40)})
    seg = lambda m, rec: SimpleNamespace(mask=m, is_receptacle=rec)  # noqa: E731
    # the can is found; the bottle is segmented on its own but as a receptacle;
    # the plate is not found as a receptacle
    segments = [seg(bin_, True), seg(can, False), seg(bottle, True), seg(plate, False)]
    t = Tally()
    score_scene(world, segments, t, "s")
    assert (t.scenes, t.objects, t.found) == (1, 2, 1)
    assert t.false_receptacles == 1 and (t.receptacles, t.receptacles_missed) == (2, 1)
    assert any("bottle" in m for m in t.misses) and any("plate missed" in m for m in t.misses)
