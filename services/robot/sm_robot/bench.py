"""Robot-service benchmark: `python -m sm_robot.bench [--seeds N] [--seed0 S]` prints a Markdown table.

Measures one observation (render + PNG/NPZ encode), simulated seconds per wall second while executing, the wall
time of one pick-and-place with an observation before and after, how often the grasp/final descent reached its
tolerance, and the scripted pick-and-place success rate from true poses over seeds per task. Seeds start at 1000,
like the system benchmark's robot seeds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from supermimic.codec import encode_depth, encode_png

from sm_robot.sim.scripted import scripted_command
from sm_robot.sim.world import SimWorld
from sm_robot.tasks import task_names


def run_task(task: str, seed0: int, seeds: int) -> dict:
    """Every subtask of ``seeds`` episodes of one task, scripted from true poses, with an observation before and
    after each pick-and-place (as the service serves them)."""
    obs_t, pp_t, ratios, reached, failures = [], [], [], [], []
    ok = total = 0
    world = SimWorld(task, seed=seed0)
    for seed in range(seed0, seed0 + seeds):
        world.reset(seed)
        for i, step in enumerate(world.task.sequence):
            t0 = time.perf_counter()
            rgb, depth = world.render_rgbd()
            encode_png(rgb), encode_depth(depth)
            obs_t.append(time.perf_counter() - t0)
            cmd = scripted_command(world, step.object, step.destination)
            t1 = time.perf_counter()
            rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints)
            ratios.append(rep.sim_time_s / (time.perf_counter() - t1))
            rgb, depth = world.render_rgbd()
            encode_png(rgb), encode_depth(depth)
            pp_t.append(time.perf_counter() - t0)
            reached.append(rep.reached)
            world.settle_until_still(1.0)
            good, detail = world.in_destination(step.object, step.destination)
            ok += good
            total += 1
            if not good:
                failures.append(f"{task} seed {seed} step {i}: {rep.status} {rep.message} {detail}")
    return dict(task=task, ok=ok, total=total, obs_t=obs_t, pp_t=pp_t, ratios=ratios, reached=reached,
                failures=failures)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--tasks", nargs="*", default=task_names())
    ap.add_argument("--jobs", type=int, default=1, help="tasks run in parallel processes (timings then contend)")
    args = ap.parse_args()
    if args.jobs > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(run_task, args.tasks, [args.seed0] * len(args.tasks),
                                    [args.seeds] * len(args.tasks)))
    else:
        results = [run_task(t, args.seed0, args.seeds) for t in args.tasks]
    cat = {k: [v for r in results for v in r[k]] for k in ("obs_t", "pp_t", "ratios", "reached", "failures")}
    print(f"| metric ({args.jobs} parallel job(s)) | value |\n| --- | --- |")
    print(f"| observation (render RGB-D + encode), median | {np.median(cat['obs_t']) * 1000:.0f} ms |")
    print(f"| simulated s per wall s while executing, median | {np.median(cat['ratios']):.2f} |")
    print(f"| pick-and-place incl. 2 observations, median / p90 | {np.median(cat['pp_t']):.2f} s / "
          f"{np.percentile(cat['pp_t'], 90):.2f} s |")
    print(f"| reached (all tolerances met) | {100 * np.mean(cat['reached']):.0f}% |")
    seeds = f"seeds {args.seed0}..{args.seed0 + args.seeds - 1}"
    for r in results:
        print(f"| scripted success {r['task']} ({seeds}) | {r['ok']}/{r['total']} "
              f"({100 * r['ok'] / max(r['total'], 1):.0f}%) |")
    for line in cat["failures"]:
        print(f"\nfailed: {line}")


if __name__ == "__main__":
    main()
