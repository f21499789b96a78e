"""Synthetic human demonstrations: a hand moves the task's objects, in order, through the demo scene.

`render_demo(task, seed, out_path)` renders the task's *demo scene* (same kinds of objects, another layout, the robot
hidden) and, per subtask of the demonstrated sequence, moves a human hand that reaches the object, pauses (grasp),
carries the object along an arc (the object follows the hand kinematically and the scene is re-rendered), pauses at
the destination, releases and moves on. The video is H.264 MP4; a sidecar `<out>.json` holds the ground truth
(grasp/release keyframes, sequence, wrist pixel per frame) that only tests and benchmarks read.

3D quantities are in the robot base frame, metres; pixels are OpenCV (u right, v down).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sm_robot.demo.hand import composite_hand, sprite_height

FPS = 30
# Phase durations, seconds: a subtask is reach + grasp pause + carry + release pause (3.0 s at the defaults).
T_SETTLE = 0.7  # still, open hand at the start, so tracking locks before anything moves
T_REACH = 0.8
T_PAUSE = 0.5
T_CARRY = 1.2
T_RETREAT = 0.7
CARRY_LIFT = 0.14  # apex of the carry arc above the straight line, m
REACH_LIFT = 0.06
HOVER = 0.06  # the hand's reference point sits this far above the object's centre, m
HAND_PX_AT_REF = 150.0  # open-hand height at the workspace's median depth, px in a 480 px frame
HAND_DOWN = 0.65  # wrist below the hand point, as a fraction of the open hand height: the fist covers the object


class DemoWorld(Protocol):
    """What the renderer needs from a scene. `sm_robot.sim.world.SimWorld(task, seed, scene="demo")` provides it."""

    K: np.ndarray  # (3, 3) intrinsics of the rendered RGB image
    T_base_cam: np.ndarray  # (4, 4) camera -> base, OpenCV camera axes

    def render_rgb(self) -> np.ndarray:
        """The current scene as RGB uint8 (H, W, 3), upright, robot hidden."""
        ...

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), quaternion wxyz (4,)) of an object's body."""
        ...

    def set_object_pose(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        """Move an object kinematically (no physics step)."""
        ...

    def place_position(self, obj: str, destination: str, occupied: dict[str, np.ndarray],
                       to_come: Sequence[str] = ()) -> np.ndarray:
        """Where `obj`'s centre rests inside `destination`, clear of the objects already there (`occupied`: name ->
        centre), leaving room for the objects `to_come` to the same destination later."""
        ...


@dataclass(frozen=True)
class SubtaskKeys:
    """Ground truth of one demonstrated subtask, in frame indices of the video."""

    object: str
    destination: str
    grasp: int  # the frame the hand closes
    release: int  # the frame the hand opens
    grasp_pause: tuple[int, int]  # [first, last] frame of the still hand at the object
    release_pause: tuple[int, int]
    carry: tuple[int, int]  # [first, last] frame the object moves


@dataclass
class DemoInfo:
    """What `render_demo` wrote: the MP4, its sidecar, and the ground truth the sidecar holds."""

    video_path: str
    sidecar_path: str
    task: str
    seed: int
    fps: int
    width: int
    height: int
    n_frames: int
    subtasks: list[SubtaskKeys]
    wrist_px: list[list[float] | None]  # per frame: where MediaPipe's wrist landmark should be, None if off-frame
    hand_closed: list[bool]
    tone: int
    K: list[list[float]] = field(default_factory=list)
    T_base_cam: list[list[float]] = field(default_factory=list)

    @property
    def sequence(self) -> list[tuple[str, str]]:
        return [(s.object, s.destination) for s in self.subtasks]

    @property
    def visible(self) -> list[bool]:
        return [w is not None for w in self.wrist_px]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["sequence"] = [{"object": o, "destination": t} for o, t in self.sequence]
        d["grasp_frames"] = [s.grasp for s in self.subtasks]
        d["release_frames"] = [s.release for s in self.subtasks]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DemoInfo:
        d = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        d["subtasks"] = [
            SubtaskKeys(**{k: tuple(v) if isinstance(v, list) else v for k, v in s.items()}) for s in d["subtasks"]
        ]
        return cls(**d)

    @classmethod
    def load(cls, sidecar: str | Path) -> DemoInfo:
        return cls.from_json(json.loads(Path(sidecar).read_text()))


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time law on [0, 1]: the bell-shaped speed profile of human reaching (Flash & Hogan 1985)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def arc(p0: np.ndarray, p1: np.ndarray, n: int, lift: float) -> np.ndarray:
    """n points from p0 to p1 (excluded p0, included p1) along a vertical parabolic arc of apex `lift`, min-jerk timed."""
    s = min_jerk(np.arange(1, n + 1) / n)[:, None]
    pts = p0[None] * (1 - s) + p1[None] * s
    pts[:, 2] += lift * 4 * s[:, 0] * (1 - s[:, 0])
    return pts


def project(K: np.ndarray, T_base_cam: np.ndarray, p_base: np.ndarray) -> tuple[np.ndarray, float]:
    """Base-frame point -> (pixel (u, v), depth z along the camera axis, m)."""
    T_cam_base = np.linalg.inv(T_base_cam)
    pc = T_cam_base[:3, :3] @ p_base + T_cam_base[:3, 3]
    uv = (K @ pc)[:2] / pc[2]
    return uv, float(pc[2])


@dataclass
class _Track:
    """The hand's 3D path per frame, whether it is closed, and which object (if any) it carries."""

    hand: list[np.ndarray] = field(default_factory=list)
    closed: list[bool] = field(default_factory=list)
    carried: list[tuple[str, np.ndarray] | None] = field(default_factory=list)

    def add(self, p: np.ndarray, closed: bool, carried: tuple[str, np.ndarray] | None = None) -> None:
        self.hand.append(np.asarray(p, float))
        self.closed.append(closed)
        self.carried.append(carried)

    def hold(self, n: int, closed: bool) -> None:
        for _ in range(n):
            self.add(self.hand[-1], closed)

    def __len__(self) -> int:
        return len(self.hand)


def plan_hand(
    world: DemoWorld, sequence: list[tuple[str, str]], fps: int = FPS
) -> tuple[_Track, list[SubtaskKeys]]:
    """The hand's motion and the objects it carries, frame by frame, with the ground-truth keyframes."""
    n = lambda t: max(1, round(t * fps))  # noqa: E731
    poses = {o: world.object_pose(o) for o, _ in sequence}
    pos = {o: p.copy() for o, (p, _) in poses.items()}
    contents: dict[str, dict[str, np.ndarray]] = {}  # destination -> objects resting in it
    # Rest pose: above the middle of the objects, so the hand starts and ends in view.
    rest = np.mean(list(pos.values()), axis=0) + [0.0, 0.0, 0.12]

    track = _Track()
    track.add(rest, False)
    track.hold(n(T_SETTLE) - 1, False)
    keys: list[SubtaskKeys] = []
    for i, (obj, dest) in enumerate(sequence):
        for holder in contents.values():
            holder.pop(obj, None)
        grip = pos[obj] + [0.0, 0.0, HOVER]
        for p in arc(track.hand[-1], grip, n(T_REACH), REACH_LIFT):
            track.add(p, False)
        pause = n(T_PAUSE)
        g0 = len(track)
        track.hold(pause // 2, False)
        grasp = len(track)
        track.hold(pause - pause // 2, True)
        # what will rest there after this move, in order (a later move may take an object out again first)
        to_come = [o for o, d in sequence[i + 1:] if d == dest]
        target = world.place_position(obj, dest, dict(contents.get(dest, {})), to_come)
        c0 = len(track)
        for p in arc(grip, target + [0.0, 0.0, HOVER], n(T_CARRY), CARRY_LIFT):
            track.add(p, True, (obj, p - [0.0, 0.0, HOVER]))
        c1 = len(track) - 1
        pos[obj] = target
        contents.setdefault(dest, {})[obj] = target
        r0 = len(track)
        track.hold(pause // 2, True)
        release = len(track)
        track.hold(pause - pause // 2, False)
        keys.append(
            SubtaskKeys(obj, dest, grasp, release, (g0, grasp + pause - pause // 2 - 1), (r0, len(track) - 1), (c0, c1))
        )
    for p in arc(track.hand[-1], rest, n(T_RETREAT), REACH_LIFT):
        track.add(p, False)
    track.hold(n(T_PAUSE), False)
    return track, keys


def render_frames(
    world: DemoWorld, sequence: list[tuple[str, str]], seed: int, fps: int = FPS
) -> tuple[np.ndarray, list[SubtaskKeys], list[list[float] | None], list[bool], int]:
    """Render the demo: (frames (T, H, W, 3), keyframes, wrist pixel per frame, hand closed per frame, skin tone).

    The scene is re-rendered only on frames where an object moves; other frames reuse the last render.
    """
    rng = np.random.default_rng(seed)
    tone = int(rng.integers(1, 5))
    track, keys = plan_hand(world, sequence, fps)
    K, T = np.asarray(world.K, float), np.asarray(world.T_base_cam, float)
    depths = [project(K, T, p)[1] for p in track.hand]
    z_ref = float(np.median(depths))
    quats = {o: world.object_pose(o)[1] for o, _ in sequence}

    background = world.render_rgb()
    fh, fw = background.shape[:2]
    # The demonstrator's shoulder: below the frame, a little to one side (a right arm seen from the front).
    shoulder = (fw * 0.62, fh * 1.5)
    frames = np.empty((len(track), fh, fw, 3), np.uint8)
    wrists: list[list[float] | None] = []
    for i, (p, closed, carried) in enumerate(zip(track.hand, track.closed, track.carried, strict=True)):
        if carried is not None:
            world.set_object_pose(carried[0], carried[1], quats[carried[0]])
            background = world.render_rgb()
        elif i > 0 and track.carried[i - 1] is not None:
            background = world.render_rgb()  # the object's final resting pose
        uv, z = project(K, T, p)
        open_h = float(np.clip(HAND_PX_AT_REF * z_ref / z, 110.0, 190.0))
        wrist = (float(uv[0]), float(uv[1] + HAND_DOWN * open_h))
        frames[i] = composite_hand(background, wrist, open_h, closed, tone, shoulder_px=shoulder, rng=rng)
        top = wrist[1] - sprite_height(open_h, closed)
        inside = 0 <= wrist[0] < fw and 0 <= wrist[1] < fh and top >= 0
        wrists.append([round(wrist[0], 2), round(wrist[1], 2)] if inside else None)
    return frames, keys, wrists, list(track.closed), tone


def open_demo_world(task: Any, seed: int) -> DemoWorld:
    """The task's demo scene in the robot-sim engineer's simulator, with the robot hidden."""
    from sm_robot.demo.world import SimDemoWorld

    return SimDemoWorld(task, seed)


def render_demo(
    task_spec: Any,
    seed: int,
    out_path: str | Path,
    fps: int = FPS,
    subtasks: int | None = None,
    world: DemoWorld | None = None,
) -> DemoInfo:
    """Render the task's demonstration video to `out_path` (MP4) and its sidecar `<out_path>.json`.

    `task_spec` is a `TaskSpec` or a task name/path for `sm_robot.tasks.load_task`. `subtasks` keeps only the first
    n subtasks of the sequence (short demos for tests). `world` overrides the simulator scene (tests).
    """
    from supermimic.codec import encode_mp4

    from sm_robot.tasks import load_task

    task = load_task(task_spec) if isinstance(task_spec, (str, Path)) else task_spec
    sequence = [(s.object, s.destination) for s in task.sequence][: subtasks or None]
    if world is None:
        world = open_demo_world(task, seed)
    frames, keys, wrists, closed, tone = render_frames(world, sequence, seed, fps)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(encode_mp4(frames, fps))
    sidecar = out.with_name(out.name + ".json")
    info = DemoInfo(
        video_path=str(out),
        sidecar_path=str(sidecar),
        task=task.name,
        seed=seed,
        fps=fps,
        width=int(frames.shape[2]),
        height=int(frames.shape[1]),
        n_frames=len(frames),
        subtasks=keys,
        wrist_px=wrists,
        hand_closed=closed,
        tone=tone,
        K=np.asarray(world.K, float).tolist(),
        T_base_cam=np.asarray(world.T_base_cam, float).tolist(),
    )
    sidecar.write_text(json.dumps(info.to_json(), indent=1))
    return info


# Bumped whenever a change to the renderer changes what a demo shows, so cached demos of an older renderer are not
# reused: 2 = a receptacle's objects keep their own footprints clear and leave room for the ones still to come (the
# first renderer set a loaf on the cereal box it had no room beside, showing a stack where the task says the bin).
RENDERER_VERSION = 2


def demo_cache_name(task: str) -> str:
    """The cache's name for a task: a bundled task's own name; for a task file, its stem plus a digest of its content,
    so edited or same-named files never share a cache entry (and a path never names a place outside the cache)."""
    from sm_robot.tasks.spec import TASKS_DIR, task_names

    if task in task_names():
        return task
    path = Path(task)
    if not path.suffix and not path.exists():  # resolved as ``load_task`` resolves a name
        path = TASKS_DIR / f"{task}.yaml"
    digest = hashlib.sha1(path.read_bytes()).hexdigest()[:10]
    return f"{path.stem}-{digest}"


def cached_demo(task: str, seed: int, cache_dir: str | Path, subtasks: int | None = None) -> DemoInfo:
    """The demo of (task, seed), rendered once into `cache_dir` and reused (MP4 + sidecar) on later calls."""
    suffix = f"_n{subtasks}" if subtasks else ""
    out = Path(cache_dir) / f"{demo_cache_name(task)}_seed{seed}{suffix}_r{RENDERER_VERSION}.mp4"
    out.parent.mkdir(parents=True, exist_ok=True)
    sidecar = out.with_name(out.name + ".json")
    if out.is_file() and sidecar.is_file():
        return DemoInfo.load(sidecar)
    # A name of this renderer's own: two processes (bench lanes) rendering the same demo never share a temporary file.
    tmp = out.with_name(f".{out.stem}.{os.getpid()}-{threading.get_ident()}.tmp.mp4")
    info = render_demo(task, seed, tmp, subtasks=subtasks)
    info.video_path, info.sidecar_path = str(out), str(sidecar)
    tmp.with_name(tmp.name + ".json").write_text(json.dumps(info.to_json(), indent=1))
    # Publish the video first and the sidecar last, atomically: a reader that sees the sidecar sees the whole video.
    tmp.replace(out)
    tmp.with_name(tmp.name + ".json").replace(sidecar)
    return info
