"""Robot-service benchmark: `python -m sm_robot.bench [--seeds N]` prints a Markdown table.

Measures one observation (render + PNG/NPZ encode), simulated seconds per wall second while executing, the wall
time of one pick-and-place with an observation before and after, and the scripted pick-and-place success rate from
true poses over seeds per task.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from supermimic.codec import encode_depth, encode_png

from sm_robot.sim.scripted import scripted_command
from sm_robot.sim.world import SimWorld
from sm_robot.tasks import task_names


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--tasks", nargs="*", default=task_names())
    args = ap.parse_args()
    obs_t, pp_t, ratios, rows = [], [], [], []
    for task in args.tasks:
        ok = total = 0
        for seed in range(args.seeds):
            world = SimWorld(task, seed=seed)
            for step in world.task.sequence:
                t0 = time.perf_counter()
                rgb, depth = world.render_rgbd()
                encode_png(rgb), encode_depth(depth)
                obs_t.append(time.perf_counter() - t0)
                cmd = scripted_command(world, step.object, step.destination)
                t1 = time.perf_counter()
                rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints)
                motion = time.perf_counter() - t1
                ratios.append(rep.sim_time_s / motion)
                rgb, depth = world.render_rgbd()
                encode_png(rgb), encode_depth(depth)
                pp_t.append(time.perf_counter() - t0)
                world.settle(0.3)
                ok += world.in_destination(step.object, step.destination)[0]
                total += 1
        rows.append((task, ok, total))
    print("| metric | value |\n| --- | --- |")
    print(f"| observation (render RGB-D + encode), median | {np.median(obs_t) * 1000:.0f} ms |")
    print(f"| simulated s per wall s while executing, median | {np.median(ratios):.2f} |")
    print(f"| pick-and-place incl. 2 observations, median / max | {np.median(pp_t):.2f} s / {np.max(pp_t):.2f} s |")
    for task, ok, total in rows:
        print(f"| scripted success {task} ({args.seeds} seeds) | {ok}/{total} ({100 * ok / max(total, 1):.0f}%) |")


if __name__ == "__main__":
    main()
