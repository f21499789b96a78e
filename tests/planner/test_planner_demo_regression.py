"""Regression (issue 6): a rendered 2-step Meal Preparation demo parsed the way the coordinator asks for it.

Lemon -> fruit_bowl, then red_ball -> fruit_bowl. The parser once reported the lemon (o1, yellow) for both steps: a
pause keyframe after the first release paired with the second grasp, and the lemon, hidden under the lingering hand
in the "before" state, seemed to appear in the bowl again. Each step's object must be the thing that moved in it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from supermimic.stack import DEMO_CACHE

REPO = Path(__file__).resolve().parents[2]
SEED = 7
DEMO_CONTEXT = 1  # the coordinator's default ``demo_context``

pytestmark = pytest.mark.slow


@pytest.fixture(scope="session")
def meal_prep_two(tmp_path_factory):
    pytest.importorskip("sm_robot.demo.render")
    pytest.importorskip("sm_perception.backends.reference")
    from sm_robot.demo.render import cached_demo

    spec = yaml.safe_load((REPO / "services/robot/sm_robot/tasks/meal_prep.yaml").read_text())
    spec["name"], spec["sequence"] = "meal_prep_two", spec["sequence"][:2]
    task = tmp_path_factory.mktemp("tasks") / "meal_prep_two.yaml"
    task.write_text(yaml.safe_dump(spec))  # the same content as the file, so the cached render is reused
    return cached_demo(str(task), SEED, DEMO_CACHE)


@pytest.fixture(scope="session")
def parsed(meal_prep_two):
    """hands (perception's reference MediaPipe backend) -> keyframes -> abstract, as ``pipeline.watch_demo`` does."""
    from sm_perception.backends.reference import MediaPipeHandsBackend
    from sm_perception.settings import Settings as PerceptionSettings
    from sm_planner.backends.reference import ReferencePlanner
    from sm_planner.keyframes import select_keyframes, wrist_array
    from sm_planner.settings import Settings
    from supermimic.codec import decode_video, image_blob
    from supermimic.contracts import AbstractRequest, Blob, DemoFrame, Video, WristTrack

    payload = Path(meal_prep_two.video_path).read_bytes()
    frames, fps = decode_video(payload)
    cached = Path(meal_prep_two.video_path).with_suffix(".hands.json")  # MediaPipe is the slow part: once per render
    if cached.is_file():
        track = WristTrack.model_validate_json(cached.read_text())
    else:
        track = MediaPipeHandsBackend(PerceptionSettings()).hands(frames, fps)
        cached.write_text(track.model_dump_json())
    s = Settings()
    keys = select_keyframes(wrist_array(track.frames), fps, s.keyframe_window, s.keyframe_epsilon, s.keyframe_min_gap,
                            diagonal_px=float(np.hypot(track.width, track.height)),
                            max_interp_gap=s.keyframe_max_interp_gap).indices
    around = sorted({i + d for i in keys for d in range(-DEMO_CONTEXT, DEMO_CONTEXT + 1) if 0 <= i + d < len(frames)})
    by_index = {h.index: h for h in track.frames}
    request = AbstractRequest(
        frames=[DemoFrame(index=i, image=image_blob(frames[i]), hand=by_index.get(i)) for i in around],
        keyframe_indices=keys, fps=fps, mode="keyframes",
        video=Video(blob=Blob.from_bytes(payload, "video/mp4"), fps=fps), track=track,
    )
    return ReferencePlanner(s).abstract(request), meal_prep_two


def test_each_step_moves_its_own_object(parsed):
    from supermimic.appearance import colour_name

    plan, info = parsed
    assert [tuple(x) for x in info.sequence] == [("lemon", "fruit_bowl"), ("red_ball", "fruit_bowl")]
    assert len(plan.steps) == 2
    first, second = plan.steps
    assert first.object.ref != second.object.ref  # two objects, not the lemon moved twice
    assert colour_name(first.object.appearance.mean_rgb) == "yellow"
    assert colour_name(second.object.appearance.mean_rgb) == "red"
    assert first.destination.ref == second.destination.ref  # both into the fruit bowl


def test_steps_are_bracketed_by_the_true_grasps_and_releases(parsed):
    plan, info = parsed
    for step, sub in zip(plan.steps, info.subtasks, strict=True):
        grasp, release = step.keyframe_refs
        # the step's interval holds the true grasp-release pair (keyframes may land a few frames early)
        assert grasp <= sub.grasp + 5 and release >= sub.release - 8 and release < sub.release + 30
        assert grasp > sub.grasp - 30
