"""The demo renderer on a drawn stand-in scene (no MuJoCo): hand motion, keyframes, sidecar, render economy."""

from __future__ import annotations

import json
import types
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pytest
from sm_robot.demo.render import DemoInfo, arc, min_jerk, project, render_demo
from supermimic.codec import decode_video
from supermimic.geometry.lift import look_at


class DrawnWorld:
    def __init__(self, objects: dict[str, tuple[float, float]], receptacles: dict[str, tuple[float, float]]):
        self.K = np.array([[520.0, 0, 320], [0, 520.0, 240], [0, 0, 1]])
        self.T_base_cam = look_at(np.array([1.35, 0.0, 0.75]), np.array([0.45, 0.0, 0.0]))
        self.radius = 0.03
        self.pos = {n: np.array([x, y, self.radius]) for n, (x, y) in objects.items()}
        self.receptacles = {n: np.array([x, y, 0.0]) for n, (x, y) in receptacles.items()}
        colours = [(200, 30, 30), (30, 160, 40), (30, 60, 210), (230, 130, 20), (120, 60, 160)]
        self.colour = {n: colours[i % len(colours)] for i, n in enumerate(objects)}
        self.renders = 0
        self.set_calls = 0

    def _px(self, p: np.ndarray) -> tuple[int, int]:
        uv, _ = project(self.K, self.T_base_cam, p)
        return round(float(uv[0])), round(float(uv[1]))

    def render_rgb(self) -> np.ndarray:
        self.renders += 1
        img = np.full((480, 640, 3), (140, 150, 160), np.uint8)
        for c in self.receptacles.values():
            corners = [self._px(c + [dx, dy, 0]) for dx, dy in ((-0.08, -0.08), (0.08, -0.08), (0.08, 0.08), (-0.08, 0.08))]
            cv2.fillConvexPoly(img, np.array(corners, np.int32), (240, 240, 240))
        for n, p in sorted(self.pos.items(), key=lambda kv: -kv[1][0]):
            uv, z = project(self.K, self.T_base_cam, p)
            cv2.circle(img, self._px(p), max(2, round(self.K[0, 0] * self.radius / z)), self.colour[n], -1, cv2.LINE_AA)
        return img

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.pos[name].copy(), np.array([1.0, 0, 0, 0])

    def set_object_pose(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        self.set_calls += 1
        self.pos[name] = np.asarray(pos, float).copy()

    def place_position(self, obj: str, destination: str, occupied: dict[str, np.ndarray],
                       to_come: Sequence[str] = ()) -> np.ndarray:
        c = self.receptacles[destination] + [0.0, 0.0, self.radius]
        slots = [c + [dx, dy, 0] for dx, dy in ((0, 0), (0.04, 0.04), (-0.04, -0.04), (0.04, -0.04), (-0.04, 0.04))]
        return next(s for s in slots if all(np.linalg.norm(s - o) > 0.03 for o in occupied.values()))


SEQUENCE = [("a", "bowl"), ("b", "bin"), ("c", "bowl"), ("a", "bin")]


def fake_task() -> types.SimpleNamespace:
    steps = [types.SimpleNamespace(object=o, destination=d) for o, d in SEQUENCE]
    return types.SimpleNamespace(name="fake", sequence=steps)


def fake_world() -> DrawnWorld:
    return DrawnWorld({"a": (0.4, 0.2), "b": (0.55, -0.1), "c": (0.3, -0.25)}, {"bowl": (0.5, 0.3), "bin": (0.45, -0.3)})


@pytest.fixture(scope="module")
def fake_demo(tmp_path_factory):
    world = fake_world()
    out = tmp_path_factory.mktemp("fake_demo") / "demo.mp4"
    info = render_demo(fake_task(), 7, out, world=world)
    return info, world


def test_sidecar_keyframes_follow_the_sequence(fake_demo):
    info, _ = fake_demo
    assert info.sequence == SEQUENCE
    prev = -1
    for s in info.subtasks:
        g0, g1 = s.grasp_pause
        r0, r1 = s.release_pause
        c0, c1 = s.carry
        assert prev < g0 < s.grasp <= g1 < c0 < c1 < r0 < s.release <= r1
        prev = r1
    assert prev < info.n_frames
    side = json.loads(Path(info.sidecar_path).read_text())
    assert side["fps"] == 30
    assert side["grasp_frames"] == [s.grasp for s in info.subtasks]
    assert side["release_frames"] == [s.release for s in info.subtasks]
    assert side["sequence"][1] == {"object": "b", "destination": "bin"}
    assert len(side["wrist_px"]) == info.n_frames
    assert DemoInfo.load(info.sidecar_path) == info


def test_subtask_duration_and_video(fake_demo):
    info, _ = fake_demo
    for s in info.subtasks:
        seconds = (s.release_pause[1] - s.grasp_pause[0]) / info.fps
        assert 1.5 <= seconds <= 4.0
    frames, fps = decode_video(Path(info.video_path).read_bytes())
    assert fps == pytest.approx(30.0)
    assert frames.shape == (info.n_frames, 480, 640, 3)


def test_hand_holds_still_at_grasp_and_release_and_moves_while_carrying(fake_demo):
    info, _ = fake_demo
    w = np.array([p if p is not None else [np.nan, np.nan] for p in info.wrist_px])
    for s in info.subtasks:
        for a, b in (s.grasp_pause, s.release_pause):
            assert np.nanmax(np.ptp(w[a : b + 1], axis=0)) < 1.0
        c0, c1 = s.carry
        assert np.nanmax(np.linalg.norm(np.diff(w[c0 : c1 + 1], axis=0), axis=1)) > 2.0
        assert not info.hand_closed[s.grasp - 1] and info.hand_closed[s.grasp]
        assert info.hand_closed[s.release - 1] and not info.hand_closed[s.release]


def test_carried_object_ends_in_its_destination(fake_demo):
    _, world = fake_demo
    final = {}
    for obj, dest in SEQUENCE:
        final[obj] = dest
    for obj, dest in final.items():
        assert np.linalg.norm(world.pos[obj][:2] - world.receptacles[dest][:2]) < 0.07


def test_renders_only_when_the_scene_changes(fake_demo):
    info, world = fake_demo
    carried = sum(s.carry[1] - s.carry[0] + 1 for s in info.subtasks)
    assert world.renders <= carried + len(info.subtasks) + 1
    assert world.renders < info.n_frames / 2


def test_same_seed_same_video(tmp_path):
    a = render_demo(fake_task(), 3, tmp_path / "a.mp4", subtasks=1, world=fake_world())
    b = render_demo(fake_task(), 3, tmp_path / "b.mp4", subtasks=1, world=fake_world())
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()
    assert a.wrist_px == b.wrist_px and len(a.subtasks) == 1


def test_min_jerk_and_arc():
    s = min_jerk(np.linspace(0, 1, 11))
    assert s[0] == 0 and s[-1] == pytest.approx(1) and np.all(np.diff(s) >= 0)
    pts = arc(np.zeros(3), np.array([1.0, 0, 0]), 20, 0.1)
    assert np.allclose(pts[-1], [1, 0, 0]) and pts[:, 2].max() == pytest.approx(0.1, abs=0.01)
