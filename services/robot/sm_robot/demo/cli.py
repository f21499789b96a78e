"""`python -m sm_robot render-demo --task meal_prep --seed 3 --out demo.mp4`: render a synthetic human demo."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sm_robot render-demo", description=__doc__)
    parser.add_argument("--task", required=True, help="bundled task name (meal_prep, tidy_up, ...) or a task file")
    parser.add_argument("--seed", type=int, default=0, help="layout seed of the demo scene")
    parser.add_argument("--out", required=True, help="output MP4; the ground truth goes to <out>.json")
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--subtasks", type=int, default=None, help="render only the first n subtasks")
    args = parser.parse_args(argv)

    from sm_robot.demo.render import render_demo

    try:
        info = render_demo(args.task, args.seed, args.out, fps=args.fps, subtasks=args.subtasks)
    except ValueError as exc:  # unknown task or invalid task file
        print(f"render-demo: {exc}", file=sys.stderr)
        return 2
    seconds = info.n_frames / info.fps
    print(f"wrote {info.video_path} ({info.n_frames} frames, {seconds:.1f} s, {len(info.subtasks)} subtasks)")
    print(f"wrote {info.sidecar_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
