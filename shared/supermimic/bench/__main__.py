"""``make bench``: the paper's Table I (settings) and Table II (ablations) in simulation.

    python -m supermimic.bench                      # full matrix: N=20 for the main rows, 10 for ablations
    python -m supermimic.bench --quick              # CI-sized: 2 trials of Meal Prep, setting video
    python -m supermimic.bench --task-file my.yaml  # any task defined in a file
    python -m supermimic.bench --from-trials results/<timestamp>   # tables and plots again from the per-trial logs

Ctrl-C stops after the trials in flight and still writes the tables of the trials done so far.

It starts its own stacks (``--lanes`` of them, on separate ports, each with its own simulator) with scoring enabled,
unless ``--coordinator-url``/``--robot-url`` point at a running one. Writes ``results/<timestamp>/``: ``table.md``,
``table.json``, ``per_subtask.png``, ``failure_causes.png`` and per-trial logs under ``trials/``.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import threading
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path

from supermimic.bench.harness import VLM_SETTINGS, Lane, TrialSpec, failure_stage, rejudge_verdicts, run_trial
from supermimic.bench.scoring import Trial, VerifierConfusion, failure_causes, per_subtask_rate
from supermimic.bench.tables import NEEDS_VLM, Cell, markdown_table, table_json
from supermimic.stack import ROOT, Stack, ensure_secrets, stop_on_signals

TASKS = ["meal_prep", "tidy_up", "irregular_traversal"]
SETTINGS = ["video", "short_language", "video_constraints", "skill_generalization"]
ABLATIONS = ["no_fdp", "no_path_guidance", "no_hit", "no_parsing"]
TUNING_SEED_BASE = 1000  # the block every fix was debugged on; judge changes on another (--seed-base 2000)
DEMO_SEED_OFFSET = 4000  # trial i's demo is rendered from seed_base + 4000 + i: another layout than the robot's


def seed_base(args: argparse.Namespace) -> int:
    return getattr(args, "seed_base", TUNING_SEED_BASE)


def plan_matrix(args: argparse.Namespace, tasks: list[tuple[str, str]]) -> list[TrialSpec]:
    specs: list[TrialSpec] = []
    settings = ["video"] if args.quick else args.settings
    ablations = [] if args.quick else args.ablations
    for name, ref in tasks:
        for setting in settings:
            if setting in VLM_SETTINGS and not args.vlm:
                continue
            for i in args.trials or range(args.n):
                specs.append(TrialSpec(name, ref, setting, None, seed=args.seed_base + i,
                                       demo_seed=args.seed_base + DEMO_SEED_OFFSET + i))
        for ablation in ablations:
            if ablation == "no_hit" and not args.vlm:
                continue
            for i in args.trials or range(args.ablation_n):
                specs.append(TrialSpec(name, ref, "video", ablation, seed=args.seed_base + i,
                                       demo_seed=args.seed_base + DEMO_SEED_OFFSET + i))
    # main rows first, then seed by seed across tasks: a run cut short still covers every cell evenly
    order = {name: k for k, (name, _) in enumerate(tasks)}
    return sorted(specs, key=lambda s: (s.ablation is not None, s.seed, order[s.task]))


def write_plots(out: Path, groups: dict[tuple[str, str, str | None], list[Trial]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for (task, setting, ablation), trials in sorted(groups.items(), key=lambda kv: str(kv[0])):
        rates = per_subtask_rate(trials)
        ax.plot(range(1, len(rates) + 1), rates, marker="o", label=f"{task} / {ablation or setting}")
    ax.set_xlabel("subtask k")
    ax.set_ylabel("success %")
    ax.set_ylim(-5, 105)
    ax.set_title("Per-subtask success")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "per_subtask.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    labels = [f"{t}\n{a or s}" for (t, s, a) in groups]
    causes = ["planning", "prediction", "execution"]
    bottom = [0] * len(groups)
    for cause in causes:
        counts = [failure_causes(tr)[cause] for tr in groups.values()]
        ax.bar(labels, counts, bottom=bottom, label=f"{cause} failure")
        bottom = [b + c for b, c in zip(bottom, counts)]
    ax.set_ylabel("failed trials")
    ax.set_title("Failure causes (paper's categories)")
    ax.legend(fontsize=8)
    ax.tick_params(axis="x", labelsize=7, labelrotation=60)
    fig.tight_layout()
    fig.savefig(out / "failure_causes.png", dpi=120)
    plt.close(fig)


def _block(rows: dict[str, dict[str, Cell]], fallback: str) -> str:
    """The N and robot seeds of a table's trials, read from its cells (a run cut short, a rerun of some trial indices,
    or tables rebuilt from logs with ``--from-trials`` have other seeds than the arguments say); ``fallback`` (the
    arguments' block) where no cell holds a trial."""
    cells = [c.trials for row in rows.values() for c in row.values() if c.trials]
    if not cells:
        return fallback
    seeds = sorted({t.seed for ts in cells for t in ts})
    n = max(len(ts) for ts in cells)
    span = f"robot seeds {seeds[0]}–{seeds[-1]}" if len(seeds) == seeds[-1] - seeds[0] + 1 else \
        f"{len(seeds)} robot seeds in {seeds[0]}–{seeds[-1]}"
    return f"N={n}" + ("" if all(len(ts) == n for ts in cells) else " at most") + f", {span}"


def build_tables(trials: list[Trial], tasks: list[str], args: argparse.Namespace) -> tuple[str, dict]:
    groups: dict[tuple[str, str, str | None], list[Trial]] = defaultdict(list)
    for t in trials:
        groups[(t.task, t.setting, t.ablation)].append(t)
    settings = ["video"] if args.quick else args.settings
    main_rows: dict[str, dict[str, Cell]] = {}
    for setting in settings:
        label = f"Super-Mimic ({setting})"
        main_rows[label] = {}
        for task in tasks:
            if setting in VLM_SETTINGS and not args.vlm:
                main_rows[label][task] = Cell([], unavailable=NEEDS_VLM)
            else:
                main_rows[label][task] = Cell(groups.get((task, setting, None), []))
    # Table II compares like with like: its full row is the main row on the seeds the ablations ran (all of them
    # when no ablation ran)
    abl_seeds = {t: {x.seed for (task, _, ab), xs in groups.items() if task == t and ab is not None for x in xs}
                 for t in tasks}
    ablation_rows: dict[str, dict[str, Cell]] = {"full": {
        t: Cell([x for x in groups.get((t, "video", None), []) if not abl_seeds[t] or x.seed in abl_seeds[t]])
        for t in tasks}}
    for ablation in ([] if args.quick else args.ablations):
        ablation_rows[ablation] = {
            t: Cell([], unavailable=NEEDS_VLM) if ablation == "no_hit" and not args.vlm
            else Cell(groups.get((t, "video", ablation), []))
            for t in tasks
        }
    block_i = _block(main_rows, f"N={args.n}, robot seeds {seed_base(args)}–{seed_base(args) + args.n - 1}")
    block_ii = _block(ablation_rows, f"N={args.ablation_n}")
    md = [
        markdown_table(f"Table I: settings (simulation, reference backends, {block_i})", "method", main_rows, tasks),
        "",
        markdown_table(f"Table II: ablations (setting video, {block_ii})", "variant", ablation_rows, tasks),
    ]
    js = {"settings": table_json(main_rows, tasks), "ablations": table_json(ablation_rows, tasks)}
    return "\n".join(md), js


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m supermimic.bench")
    p.add_argument("--n", type=int, default=20, help="trials per main cell (the paper uses 20)")
    p.add_argument("--ablation-n", type=int, default=10, help="trials per ablation cell")
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--task-file", action="append", default=[], help="a task defined in a YAML/JSON file")
    p.add_argument("--settings", default=",".join(SETTINGS))
    p.add_argument("--ablations", default=",".join(ABLATIONS))
    p.add_argument("--trials", type=lambda v: [int(x) for x in v.split(",")], default=None, metavar="I,J,...",
                   help="only these trial indices (robot seed base+i, demo seed base+4000+i), e.g. to rerun failures")
    p.add_argument("--seed-base", type=int, default=TUNING_SEED_BASE,
                   help=f"robot seed of trial 0 ({TUNING_SEED_BASE}: the tuning block; 2000+: held out)")
    p.add_argument("--quick", action="store_true", help="2 trials of Meal Prep, setting video")
    p.add_argument("--vlm", action="store_true", help="a VLM is configured: run the language settings too")
    p.add_argument("--lanes", type=int, default=1, help="parallel stacks, each with its own simulator")
    p.add_argument("--first-lane", type=int, default=0,
                   help="number of the first lane (its ports and run folder), so two benches can run side by side")
    p.add_argument("--coordinator-url", default=None)
    p.add_argument("--robot-url", default=None)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--planner-params", type=Path, default=None, metavar="FILE",
                   help="YAML/JSON overrides of the planner's named parameters (sections abstraction, matching, "
                        "verify), given to every lane's planner as PLANNER_PARAMS_FILE; a bad key stops its start-up")
    p.add_argument("--from-trials", type=Path, default=None, metavar="DIR",
                   help="rebuild DIR's tables and plots from its per-trial logs (DIR/trials/*.json); runs nothing")
    args = p.parse_args(argv)
    args.settings = [s for s in args.settings.split(",") if s]
    args.ablations = [a for a in args.ablations.split(",") if a]
    if args.quick:
        args.n, args.tasks = min(args.n, 2), "meal_prep"
    if args.planner_params is not None and not args.planner_params.is_file():
        p.error(f"--planner-params {args.planner_params}: no such file")
    tasks = [(t, t) for t in args.tasks.split(",") if t] + [(Path(f).stem, str(Path(f).resolve())) for f in args.task_file]

    if args.from_trials is not None:
        logs = sorted((args.from_trials / "trials").glob("*.json"))
        if not logs:
            p.error(f"no per-trial logs under {args.from_trials / 'trials'}")
        logged = []
        for f in logs:
            rec = json.loads(f.read_text())
            trial = Trial(**rec["trial"])
            if "job" in rec:  # the cause and the verifier's truth again, with the harness's current rules
                trial.failure_stage = failure_stage(rec["job"], trial.subtask_success)
                trial.verdicts = rejudge_verdicts(rec["job"]["id"], trial.verdicts,
                                                  (rec.get("evaluation") or {}).get("motions", []))
            logged.append(trial)
        present = {t.task for t in logged}
        names = [t for t, _ in tasks if t in present] + sorted(present - {t for t, _ in tasks})
        previous = args.from_trials / "table.json"
        run = json.loads(previous.read_text()) if previous.is_file() else {}
        write_results(args.from_trials, logged, names, args, run.get("wall_s"), run.get("lanes"))
        return 0

    out = args.out or ROOT / "results" / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    specs = plan_matrix(args, tasks)
    print(f"{len(specs)} trials on {args.lanes} lane(s); results in {out}", flush=True)

    stacks: list[Stack] = []
    lanes: list[Lane] = []
    trials: list[Trial] = []
    local = ensure_secrets(ROOT / ".env")
    api_key = local["SUPERMIMIC_API_KEY"]
    t_start = time.monotonic()
    try:
        if args.coordinator_url and args.robot_url:
            lanes.append(Lane(args.coordinator_url, args.robot_url, os.environ.get("SUPERMIMIC_API_KEY", api_key),
                              os.environ.get("SM_SERVICE_TOKEN", local["SM_SERVICE_TOKEN"])))
        else:
            for i in range(args.first_lane, args.first_lane + args.lanes):
                run_dir = ROOT / ".run" / f"bench-{i}"
                # A bench stack starts empty: Redis's AOF would otherwise hand an interrupted run's unfinished job to
                # the new coordinator, which would resume it and move things in the next trial's scene.
                for stale in ("redis", "artifacts", "videogen", "robot-fence.json"):
                    path = run_dir / stale
                    shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
                env = {"ROBOT_SCORING": "true"}
                if args.planner_params is not None:
                    env["PLANNER_PARAMS_FILE"] = str(args.planner_params.resolve())
                stack = Stack(run_dir, 6400 + i, tasks[0][1], env, port_offset=100 * (i + 1))
                stack.start(api_key)
                stacks.append(stack)
            for stack in stacks:
                stack.wait_ready(300)
                lanes.append(Lane(stack.url("coordinator"), stack.url("robot"), api_key, stack.service_token))
        work: queue.Queue[TrialSpec] = queue.Queue()
        for s in specs:
            work.put(s)
        lock = threading.Lock()
        stop = threading.Event()

        def worker(lane: Lane) -> None:
            while not stop.is_set():
                try:
                    spec = work.get_nowait()
                except queue.Empty:
                    return
                try:
                    trial = run_trial(lane, spec, out / "trials")
                except Exception as exc:  # a broken trial is recorded, never silently dropped
                    trial = Trial(spec.task, spec.setting, spec.ablation, spec.seed, [False], "error", None, repr(exc)[:200])
                with lock:
                    trials.append(trial)
                    n_ok = sum(trial.subtask_success)
                    print(f"[{len(trials)}/{len(specs)}] {spec.task} {spec.ablation or spec.setting} seed={spec.seed}: "
                          f"{n_ok}/{trial.M} subtasks, {trial.job_status}, {trial.wall_s:.1f} s", flush=True)

        threads = [threading.Thread(target=worker, args=(lane,), daemon=True) for lane in lanes]
        for th in threads:
            th.start()
        try:
            while any(th.is_alive() for th in threads):
                for th in threads:
                    th.join(timeout=0.5)
        except KeyboardInterrupt:
            stop.set()
            print(f"interrupted: finishing the {len(lanes)} trial(s) in flight (Ctrl-C again to abandon them)", flush=True)
            try:
                for th in threads:
                    th.join()
            except KeyboardInterrupt:
                pass
    finally:
        for stack in stacks:
            stack.stop()

    write_results(out, list(trials), [t for t, _ in tasks], args, time.monotonic() - t_start, len(lanes))
    return 0


def stage_table(trials: list[Trial], tasks: list[str]) -> str:
    """Mean seconds per trial of each pipeline stage, per task (setting video, full method): the slowest stage shows."""
    rows = []
    stages: list[str] = []
    for task in tasks:
        group = [t for t in trials if t.task == task and t.setting == "video" and t.ablation is None]
        if not group:
            continue
        sums: dict[str, float] = defaultdict(float)
        for t in group:
            for k, v in t.stage_s.items():
                sums[k] += v
                if k not in stages:
                    stages.append(k)
        rows.append((task, len(group), sum(t.wall_s for t in group) / len(group), {k: v / len(group) for k, v in sums.items()}))
    if not rows:
        return ""
    head = "| task | trials | wall s | " + " | ".join(stages) + " |"
    lines = ["**Time per trial by stage (setting video, full method; mean seconds; the rest of the wall time is queueing and transfers)**", "",
             head, "|" + " --- |" * (3 + len(stages))]
    for task, n, wall, mean in rows:
        lines.append(f"| {task} | {n} | {wall:.1f} | " + " | ".join(f"{mean.get(k, 0.0):.1f}" for k in stages) + " |")
    return "\n".join(lines)


def honesty_table(trials: list[Trial], tasks: list[str]) -> str:
    """Does the job know when it failed? The verifier against the scorer per executed attempt, jobs that ended
    ``succeeded`` with a step not done, and collateral damage, per task (every setting and ablation pooled)."""
    lines = ["**Honesty and collateral damage (every trial; the verifier per executed attempt against the scorer)**", "",
             "| task | trials | attempts | verified, done | verified, not done (false success) | failed, done | "
             "failed, not done | false-success rate | jobs `succeeded` with a step not done | trials displacing a "
             "non-target | objects off the table |",
             "|" + " --- |" * 11]
    for task in tasks:
        group = [t for t in trials if t.task == task]
        if not group:
            continue
        c = VerifierConfusion.of(group)
        lines.append(f"| {task} | {len(group)} | {c.attempts} | {c.true_success} | {c.false_success} | "
                     f"{c.false_failure} | {c.true_failure} | {c.false_success_rate:.1f} % | "
                     f"{sum(t.false_success for t in group)} | {sum(bool(t.displaced) for t in group)} | "
                     f"{sum(len(t.off_table) for t in group)} |")
    knocked = [(t, k) for t in trials for k in t.knocks]
    if knocked:
        lines += ["", "Non-targets displaced by more than 3 cm, and what touched them (the scorer's contact record; "
                  "motion = step:attempt):", ""]
        lines += [f"- {t.task} seed {t.seed}: {k}" for t, k in knocked]
    return "\n".join(lines)


def write_results(out: Path, trials: list[Trial], tasks: list[str], args: argparse.Namespace, wall: float | None,
                  n_lanes: int | None) -> None:
    """table.md, table.json and the plots under ``out``; ``wall`` None when rebuilt from logs."""
    md, js = build_tables(trials, tasks, args)
    md += "\n\n" + honesty_table(trials, tasks) + "\n\n" + stage_table(trials, tasks)
    per_trial = [t.wall_s for t in trials] or [0.0]
    mean = sum(per_trial) / len(per_trial)
    if wall is not None:
        lanes = f", {n_lanes} lane(s)" if n_lanes else ""
        md += f"\n\nWall time: {wall / 60:.1f} min for {len(trials)} trials ({mean:.1f} s per trial{lanes}).\n"
    else:
        md += f"\n\n{len(trials)} trials rebuilt from their logs ({mean:.1f} s per trial).\n"
    js["wall_s"], js["lanes"], js["trials"] = wall, n_lanes, [asdict(t) for t in trials]
    js["seed_base"] = seed_base(args)
    js["honesty"] = {task: {**asdict(VerifierConfusion.of(g)), "false_success_rate": VerifierConfusion.of(g).false_success_rate,
                            "jobs_false_success": sum(t.false_success for t in g),
                            "trials_displacing": sum(bool(t.displaced) for t in g),
                            "objects_off_table": sum(len(t.off_table) for t in g)}
                     for task in tasks if (g := [t for t in trials if t.task == task])}
    (out / "table.md").write_text(md)
    (out / "table.json").write_text(json.dumps(js, indent=1))
    groups: dict[tuple[str, str, str | None], list[Trial]] = defaultdict(list)
    for t in trials:
        groups[(t.task, t.setting, t.ablation)].append(t)
    if groups:
        write_plots(out, groups)
    print(md, flush=True)


if __name__ == "__main__":
    stop_on_signals()
    raise SystemExit(main())
