"""The demo parse on task files it was never tuned on (issue 20): ``tests/tasks/*.yaml``, rendered, parsed with the
renderer's own wrist track (an ideal hand tracker), must give one event per demonstrated step, the last included,
with the demo identities of the task's sequence: an object moved twice keeps its identity, a look-alike set down
where the other one was is a new object, a flat destination in the middle of the table is found, and a stacking step
names the object it was set on. The renders are cached (``SUPERMIMIC_DEMO_CACHE``, default ``.cache/demos``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from supermimic.stack import DEMO_CACHE

REPO = Path(__file__).resolve().parents[2]
TASKS = REPO / "tests" / "tasks"
SEED = 6000  # outside the bench's demo seeds (5000-5019 on the tuning block)
RELEASE_TOLERANCE = 8  # frames

pytestmark = pytest.mark.slow


def canonical(names: list[str]) -> list[int]:
    seen: dict[str, int] = {}
    return [seen.setdefault(n, len(seen)) for n in names]


def parse(task: str, seed: int = SEED):
    pytest.importorskip("sm_robot.demo.render")
    from sm_planner.abstraction import DemoImage, baseline_plan, find_events, plan_coverage
    from sm_planner.keyframes import select_keyframes, wrist_array
    from sm_planner.settings import Settings
    from sm_robot.demo.render import cached_demo
    from supermimic.codec import decode_video
    from supermimic.contracts import HandFrame

    info = cached_demo(str(TASKS / f"{task}.yaml"), seed, DEMO_CACHE)
    frames, fps = decode_video(Path(info.video_path).read_bytes())
    hands = [HandFrame(index=i, detected=p is not None, wrist_px=p) for i, p in enumerate(info.wrist_px)]
    s = Settings()
    keys = select_keyframes(wrist_array(hands), fps, s.keyframe_window, s.keyframe_epsilon, s.keyframe_min_gap,
                            diagonal_px=float(np.hypot(info.width, info.height)),
                            max_interp_gap=s.keyframe_max_interp_gap).indices
    demo = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(frames, hands, strict=True))]
    events = find_events(demo, keys)
    return info, events, baseline_plan(events, coverage=plan_coverage(demo, keys, events))


def check(info, events, plan) -> None:
    truth = info.subtasks
    assert len(events) == len(truth), [(e.grasp, e.release) for e in events]
    for ev, st in zip(events, truth, strict=True):
        assert abs(ev.release - st.release) <= RELEASE_TOLERANCE, (ev.release, st)
    objects = canonical([s.object for s in truth])
    assert canonical([s.object.ref for s in plan.steps]) == objects
    places = [s.destination for s in truth]
    for i, (step, place) in enumerate(zip(plan.steps, places, strict=True)):
        stacked = place in {s.object for s in truth}
        assert (step.destination.is_receptacle is False) == stacked, i
        if stacked:  # the ref of the object it was set on
            base = next(k for k, s in enumerate(truth) if s.object == place)
            assert step.destination.ref == plan.steps[base].object.ref, i
    receptacle_steps = [i for i, p in enumerate(places) if p not in {s.object for s in truth}]
    assert canonical([plan.steps[i].destination.ref for i in receptacle_steps]) == \
        canonical([places[i] for i in receptacle_steps])
    assert plan.coverage is not None and plan.coverage.complete, plan.coverage


def test_plates_and_loaf_parses_exactly():
    check(*parse("plates_and_loaf"))


def test_stack_and_sort_parses_exactly():
    check(*parse("stack_and_sort"))


def test_tower_and_basket_parses_exactly():
    check(*parse("tower_and_basket"))


def test_a_block_set_on_a_spot_is_named_by_itself_not_by_a_sliver_nearer_the_hand():
    """tower_and_basket demo 7101 (the trial bench's robot seed 3101): the open hand lets the green block go on the
    pink spot, and a 91 px sliver of changed shading beside it lay nearer the palm than the block's 2066 px. The
    landing was the sliver, the block was named "red object" after it, and the stacking step went to the spot. The
    landing is now the nearest of the things that appeared near the release that are at least ``landing_min_share``
    of the largest of them."""
    check(*parse("tower_and_basket", 7101))


def test_the_new_task_files_validate_and_lay_out_within_reach():
    pytest.importorskip("sm_robot.sim.world")
    from sm_robot.sim.world import sample_layout
    from sm_robot.tasks import load_task

    for f in sorted(TASKS.glob("*.yaml")):
        task = load_task(f)
        for seed in range(3):
            for scene in ("robot", "demo"):
                lay = sample_layout(task, task.scene_seed(seed, scene))
                assert max(float(np.hypot(x, y)) for x, y, _ in lay.values()) <= task.layout.reach + 0.03, f
