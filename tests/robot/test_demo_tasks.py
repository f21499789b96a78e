"""Each paper task's demo renders in the simulator, and the real MediaPipe model (video mode) finds the hand."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sm_robot.demo.calibrate import mediapipe_wrists
from sm_robot.demo.render import cached_demo
from sm_robot.tasks import load_task
from supermimic.codec import decode_video

pytestmark = pytest.mark.slow

# Short demos keep the suite fast (rendering dominates) while covering every task, both receptacle kinds of each, and
# an object moved twice (irregular_traversal's red_cube). Full demos: `cached_demo(task, seed, dir)`.
DEMOS = {"meal_prep": 3, "tidy_up": 2, "irregular_traversal": 3}
SEED = 1  # a layout every task samples (the demo sampler cannot place meal_prep seed 4, irregular seed 3)


@pytest.fixture(scope="session")
def demo_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("demos")


@pytest.fixture(scope="session")
def demos(demo_cache):
    """Each task rendered once, decoded, and run through MediaPipe once."""
    out = {}
    for task, n in DEMOS.items():
        info = cached_demo(task, SEED, demo_cache, subtasks=n)
        frames, fps = decode_video(Path(info.video_path).read_bytes())
        out[task] = (info, frames, fps, mediapipe_wrists(frames))
    return out


@pytest.mark.parametrize("task", list(DEMOS))
def test_demo_renders_as_specified(demos, task):
    info, frames, fps, _ = demos[task]
    spec = load_task(task)
    n = DEMOS[task] or len(spec.sequence)
    assert info.sequence == [(s.object, s.destination) for s in spec.sequence][:n]
    assert fps == pytest.approx(30.0) and frames.shape[1:] == (480, 640, 3) and len(frames) == info.n_frames
    assert 2.0 * n <= info.n_frames / info.fps <= 4.0 * n + 2.0
    assert Path(info.video_path).read_bytes()[4:8] == b"ftyp"  # an MP4 container


@pytest.mark.parametrize("task", list(DEMOS))
def test_mediapipe_detects_the_hand(demos, task):
    info, frames, _, dets = demos[task]
    visible = [i for i, w in enumerate(info.wrist_px) if w is not None]
    assert len(visible) >= 0.9 * len(frames)
    hits = [i for i in visible if dets[i] is not None]
    rate = len(hits) / len(visible)
    print(f"{task}: MediaPipe detected the hand in {rate:.1%} of {len(visible)} visible frames")
    assert rate >= 0.90
    err = [np.hypot(dets[i][0] - info.wrist_px[i][0], dets[i][1] - info.wrist_px[i][1]) for i in hits]
    assert np.median(err) < 10.0  # the sidecar's wrist pixel is where MediaPipe puts the wrist
    assert sum(dets[i][2] == "Left" for i in hits) >= 0.9 * len(hits)


@pytest.mark.parametrize("task", list(DEMOS))
def test_detected_wrist_is_still_at_the_keyframes(demos, task):
    info, _, _, dets = demos[task]
    track = np.array([d[:2] if d is not None else (np.nan, np.nan) for d in dets])
    speed = np.linalg.norm(np.diff(track, axis=0), axis=1)
    for s in info.subtasks:
        for a, b in (s.grasp_pause, s.release_pause):
            still = np.nanmedian(speed[a + 2 : b - 1])
            moving = np.nanmedian(speed[s.carry[0] : s.carry[1]])
            # MediaPipe jitters 0.3-3 px/frame on a still hand (most on a fist over a small cube); a short carry
            # (irregular_traversal seed 1, subtask 2) moves only ~4.5 px/frame, hence the modest ratio.
            assert still < 3.5 and moving > 1.4 * max(still, 0.5)


def test_cached_demo_is_reused(demos, demo_cache):
    info = demos["tidy_up"][0]
    before = Path(info.video_path).stat().st_mtime_ns
    again = cached_demo("tidy_up", SEED, demo_cache, subtasks=DEMOS["tidy_up"])
    assert again == info and Path(info.video_path).stat().st_mtime_ns == before


def test_cli_rejects_an_unknown_task(tmp_path):
    cmd = [sys.executable, "-m", "sm_robot", "render-demo", "--task", "no_such_task", "--out", str(tmp_path / "x.mp4")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "unknown task" in res.stderr
    assert not (tmp_path / "x.mp4").exists()
