"""Perception benchmark: frames per second and memory per endpoint on the reference backends (and the foundation
ones when their checkpoints are configured through ``PERCEPTION_*`` settings). Prints a Markdown table.

    .venv/bin/python -m sm_bench.perception [--frames 81] [--hands-video demo.mp4]

Inputs: hands on a 640x480 rendered demo (the robot service's demo renderer; a synthetic hand-free video otherwise),
track and depth on an 81-frame 480x640 lift-carry-place video of an object's pixels (what the reference imaginer
makes), objects and grasps on one observation of the simulator's meal-prep scene (a synthetic scene otherwise).
Memory is the peak of Python-tracked allocations (numpy included) during the call, plus the process's peak RSS.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
import tracemalloc
from collections.abc import Callable

import numpy as np
from sm_perception.settings import Settings
from sm_perception.synthetic import lift_carry_place_video


def measure(fn: Callable[[], object], repeat: int = 1) -> tuple[float, float]:
    """(best wall seconds over ``repeat`` untraced runs, peak traced MiB of one more, traced run)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return best, peak


def demo_video() -> tuple[np.ndarray, str]:
    try:
        from sm_robot.demo.render import cached_demo
        from supermimic.codec import decode_video

        cache = os.path.join(tempfile.gettempdir(), "supermimic-bench-demos")
        info = cached_demo("meal_prep", 0, cache, subtasks=1)
        with open(info.video_path, "rb") as f:
            return decode_video(f.read())[0], "rendered demo"
    except Exception:  # the renderer is another service's; without it, time MediaPipe on a hand-free video
        frames, _ = lift_carry_place_video(90)
        return frames, "synthetic, no hand"


def scene_observation():
    """(rgb, depth, K, T_base_cam, target mask, label)."""
    try:
        from sm_robot.sim.world import SimWorld

        world = SimWorld("meal_prep", seed=0)
        rgb, depth = world.render_rgbd()
        mask = world.segmentation()[world.object_names[0]]
        return rgb, depth, world.camera.K.matrix(), np.asarray(world.camera.T_base_cam, float), mask, "sim meal_prep"
    except Exception as exc:
        raise SystemExit(f"objects/grasps need the robot simulator (sm_robot.sim.world): {exc}") from exc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=81)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sm_perception.backends import reference

    settings = Settings()
    rows: list[tuple[str, str, str, float, float, float]] = []

    frames, source = demo_video()
    for complexity in (0, 1):
        hb = reference.MediaPipeHandsBackend(settings.model_copy(update={"hands_model_complexity": complexity}))
        hb.load()
        hb.warmup()
        dt, mem = measure(lambda hb=hb: _hands(hb, frames))
        h, w = frames.shape[1:3]
        rows.append((f"hands (model_complexity={complexity})", "mediapipe", f"{len(frames)} x {w}x{h}, {source}", dt,
                     len(frames) / dt, mem))

    video, mask0 = lift_carry_place_video(args.frames)
    tracker = reference.TemplateFlowTracker(settings)
    track = None

    def run_track():
        nonlocal track
        track = tracker.track(video, 30.0, mask0, None, None)

    dt_t, mem = measure(run_track, repeat=2)
    rows.append(("track", tracker.name, f"{args.frames} x 640x480", dt_t, args.frames / dt_t, mem))
    lost = sum(f.lost for f in track.frames)
    reference_depth = np.where(mask0, 0.95, 1.0).astype(np.float32)
    depth_backend = reference.ScaleCueDepth()
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    dt_d, mem = measure(lambda: depth_backend.depth(video, K, reference_depth, track, list(range(args.frames))), 2)
    rows.append(("depth", depth_backend.name, f"{args.frames} x 640x480", dt_d, args.frames / dt_d, mem))
    rows.append(("track + depth", "reference", f"{args.frames} frames (target < 2 s)", dt_t + dt_d,
                 args.frames / (dt_t + dt_d), 0.0))

    rgb, depth, K, T, mask, label = scene_observation()
    objects = reference.TabletopObjects(settings)
    grasps = reference.AntipodalGrasps(settings)
    objects.objects(rgb, depth, K, T, None)  # first call pays open3d's import
    dt_o, mem = measure(lambda: objects.objects(rgb, depth, K, T, None), 3)
    h, w = depth.shape
    rows.append(("objects", objects.name, f"1 observation {w}x{h}, {label}", dt_o, 1 / dt_o, mem))
    dt_g, mem = measure(lambda: grasps.grasps(rgb, depth, K, T, mask, 16), 3)
    rows.append(("grasps", grasps.name, f"1 object, {label}", dt_g, 1 / dt_g, mem))
    rows.append(("objects + grasps", "reference", "target < 1 s", dt_o + dt_g, 1 / (dt_o + dt_g), 0.0))

    print(f"cores: {os.cpu_count()}, track frames lost: {lost}/{args.frames}, "
          f"process peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB\n")
    print("| endpoint | backend | input | seconds | fps (or calls/s) | peak traced MiB |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, backend, inp, dt, fps, mem in rows:
        print(f"| {name} | {backend} | {inp} | {dt:.3f} | {fps:.1f} | {mem:.1f} |")


def _hands(backend, frames):
    try:
        backend.hands(frames, 30.0)
    except Exception:  # a hand-free video answers no_hand_detected; the timing still stands
        pass


if __name__ == "__main__":
    main()
