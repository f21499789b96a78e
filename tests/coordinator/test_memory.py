"""The coordinator's memory across replans: where each baseline identity was first matched, and where a verified step
put its object; later matches never overwrite a first sighting."""

from __future__ import annotations

from sm_coordinator.pipeline import remember
from supermimic.contracts import AppearanceDescriptor, BaselinePlan, MaskRLE, SceneObject, Subtask
from supermimic.contracts.planner import ObjectDescriptor, PlanStep


def _obj(oid: str, x: float) -> SceneObject:
    look = AppearanceDescriptor(hist=[1.0], hist_bins=[1, 1], mean_rgb=[1, 2, 3], area_px=1.0, aspect=1.0)
    return SceneObject(id=oid, mask=MaskRLE(size=[2, 2], counts=[4]), box=[0, 0, 1, 1],
                       centroid=[x, 0.0, 0.0], extent=[0.1, 0.1, 0.1], appearance=look)


def _step(o: str, d: str) -> PlanStep:
    return PlanStep(action="pick_and_place", object=ObjectDescriptor(text=o, ref=o),
                    destination=ObjectDescriptor(text=d, ref=d, is_receptacle=True))


def test_remember_keeps_first_sightings():
    baseline = BaselinePlan(steps=[_step("o1", "d1"), _step("o2", "d1")], source="test")
    memory: dict[str, list[float]] = {}
    first = [_obj("a", 0.1), _obj("b", 0.2), _obj("p", 0.5)]
    subs = [Subtask(index=0, step=0, desc="x", obj="a", loc="p", guide="g"),
            Subtask(index=1, step=1, desc="x", obj="b", loc="p", guide="g")]
    remember(memory, baseline, subs, first)
    assert memory == {"o1": [0.1, 0.0, 0.0], "d1": [0.5, 0.0, 0.0], "o2": [0.2, 0.0, 0.0]}
    later = [_obj("x", 0.9), _obj("y", 0.8)]  # a later (perhaps wrong) match does not move a first sighting
    remember(memory, baseline, [Subtask(index=0, step=1, desc="x", obj="x", loc="y", guide="g")], later)
    assert memory["o2"] == [0.2, 0.0, 0.0] and memory["d1"] == [0.5, 0.0, 0.0]
    remember(memory, None, subs, first)  # no baseline (language settings): nothing to remember
    remember(memory, baseline, [Subtask(index=0, step=7, desc="x", obj="a", loc="p", guide="g")], first)
    assert set(memory) == {"o1", "o2", "d1"}
