"""Segmentation benchmark on cluttered destinations: how often the reference segmenter finds each object as an object
of its own, and each receptacle as a receptacle, once things have been put into the receptacles untidily.

    .venv/bin/python -m sm_bench.segmentation [--tasks meal_prep tidy_up ... tests/tasks/x.yaml] [--seeds 6]
                                              [--first-seed 0] [--json out.json] [-v]

For each task and seed the simulated robot scene is laid out; then, step by step in the task's order, the step's
object is dropped into its destination from 12 cm above a random point of the destination's opening (the middle 70 %),
upright with a random heading or in a random orientation (half each), and let settle; the scene is observed and
segmented after every drop. A stacking step (the destination is an object) drops onto the middle of that object.

Per scene, against the simulator's instance masks (ground truth, read only here):
- an object is **found** when the segment overlapping it best (IoU) reaches ``MIN_IOU`` and is not a receptacle;
- an object is **split** when two or more segments lie mostly (over half their pixels) on it: one printed box taken
  for two things;
- a **false receptacle** is a receptacle segment whose pixels are mostly an object's;
- a receptacle is **missed** when no receptacle segment covers ``MIN_COVER`` of its pixels;
- a receptacle is **grown** when the receptacle segment covering most of it reaches more than ``GROWN_M`` beyond its
  true footprint (x/y, its size about its pose in the simulator) on some side: it took in a neighbour's wall or a
  thing beside it, and a thing set there would seem inside.
Objects or receptacles showing fewer than ``MIN_PIXELS`` pixels (hidden) are not counted.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from sm_bench import mask_iou

MIN_IOU = 0.4  # a segment this alike a thing's true mask is that thing
MIN_COVER = 0.3  # share of a receptacle's pixels a receptacle segment must cover
MIN_PIXELS = 150  # fewer visible pixels: hidden, not counted
GROWN_M = 0.025  # a receptacle segment's footprint beyond the true one on a side (edge pixels take ~8 mm per side)
DROP_HEIGHT_M = 0.12  # above the destination's opening volume
SETTLE_S = 1.0


@dataclass
class Tally:
    """One task's counts over its scenes (the module docstring defines each), and every miss in words."""

    scenes: int = 0
    objects: int = 0
    found: int = 0
    split: int = 0
    false_receptacles: int = 0
    receptacles: int = 0
    receptacles_missed: int = 0
    receptacles_grown: int = 0
    misses: list[str] = field(default_factory=list)


def _drop(world, step, rng: np.random.Generator) -> None:
    """Drop the step's object into (or onto) its destination, as the module docstring says."""
    from sm_robot.sim.rotations import yaw_quat

    if step.destination in world.receptacle_names:
        box = world.receptacle_volume(step.destination)
        lo, hi = np.asarray(box.min), np.asarray(box.max)
        xy = lo[:2] + rng.uniform(0.15, 0.85, 2) * (hi[:2] - lo[:2])
    else:
        corners = world.collision_corners(step.destination)
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        xy = (lo[:2] + hi[:2]) / 2 + rng.uniform(-0.01, 0.01, 2)
    if rng.random() < 0.5:
        quat = yaw_quat(rng.uniform(0, np.pi))
    else:
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
    world.set_object_pose(step.object, [xy[0], xy[1], hi[2] + DROP_HEIGHT_M], quat)
    world.settle(SETTLE_S)


def score_scene(world, segments, tally: Tally, label: str) -> None:
    """Add one observed scene's counts (see the module docstring) to ``tally``."""
    from sm_planner.planning import footprint  # the verifier's x/y box of a segment, walls included
    truth = world.segmentation()
    receptacles = set(world.receptacle_names)
    tally.scenes += 1
    for name, m in truth.items():
        if name == "robot" or m.sum() < MIN_PIXELS:
            continue
        if name in receptacles:
            tally.receptacles += 1
            cover = [int((s.mask & m).sum()) if s.is_receptacle else 0 for s in segments]
            if not cover or max(cover) < MIN_COVER * m.sum():
                tally.receptacles_missed += 1
                tally.misses.append(f"{label}: receptacle {name} missed")
                continue
            seg = segments[int(np.argmax(cover))]
            box = world.receptacle_volume(name, margin_xy=0.0)
            t_lo, t_hi = np.asarray(box.min, float)[:2], np.asarray(box.max, float)[:2]
            s_lo, s_hi = footprint(seg)
            beyond = float(np.max(np.concatenate([t_lo - s_lo, s_hi - t_hi])))
            if beyond > GROWN_M:
                tally.receptacles_grown += 1
                tally.misses.append(f"{label}: receptacle {name} grown {beyond * 100:.1f} cm beyond its footprint")
            continue
        tally.objects += 1
        pieces = sum(1 for s in segments if (s.mask & m).sum() > 0.5 * s.mask.sum())
        if pieces >= 2:
            tally.split += 1
            tally.misses.append(f"{label}: {name} split into {pieces} segments")
        ious = [(mask_iou(s.mask, m), s.is_receptacle) for s in segments]
        best = max(ious) if ious else (0.0, False)
        if best[0] >= MIN_IOU and not best[1]:
            tally.found += 1
        else:
            tally.misses.append(f"{label}: {name} best IoU {best[0]:.2f}{' (a receptacle)' if best[1] else ''}")
    for s in segments:
        if s.is_receptacle:
            cover = {n: int((s.mask & m).sum()) for n, m in truth.items()}
            top = max(cover, key=cover.get)
            if top not in receptacles:
                tally.false_receptacles += 1
                tally.misses.append(f"{label}: {top} segmented as a receptacle")


def run(tasks: list[str], seeds: range) -> dict[str, Tally]:
    from sm_perception.algorithms.table import TabletopParams, segment_tabletop
    from sm_robot.sim.world import SimWorld

    out: dict[str, Tally] = {}
    for task in tasks:
        tally = out.setdefault(task, Tally())
        for seed in seeds:
            world = SimWorld(task, seed, "robot", 640, 480, "auto")
            rng = np.random.default_rng(seed)
            for k, step in enumerate(world.task.sequence):
                _drop(world, step, rng)
                rgb, depth = world.render_rgbd()
                segments, _ = segment_tabletop(depth, world.camera.K.matrix(), np.asarray(world.camera.T_base_cam),
                                               TabletopParams(), rgb=rgb)
                score_scene(world, segments, tally, f"seed {seed} after drop {k}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sm_bench.segmentation")
    ap.add_argument("--tasks", nargs="+", default=["meal_prep", "tidy_up", "irregular_traversal"])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("-v", "--verbose", action="store_true", help="list every miss")
    args = ap.parse_args(argv)
    result = run(args.tasks, range(args.first_seed, args.first_seed + args.seeds))
    print("| task | scenes | objects found | objects split | false receptacles | receptacles missed | receptacles grown |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for task, t in result.items():
        print(f"| {task} | {t.scenes} | {t.found} / {t.objects} | {t.split} | {t.false_receptacles} | "
              f"{t.receptacles_missed} / {t.receptacles} | {t.receptacles_grown} / {t.receptacles} |")
        if args.verbose:
            for m in t.misses:
                print(f"  {task} {m}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({task: asdict(t) for task, t in result.items()}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
