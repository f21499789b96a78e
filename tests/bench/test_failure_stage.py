"""The harness blames the stage the job record shows for a trial the scorer failed."""

from __future__ import annotations


def test_failure_stage_blames_what_the_job_record_shows() -> None:
    from supermimic.bench.harness import failure_stage

    def job(records, M=3, error=None):
        return {"subtasks": [{"status": s, "reason": r} for s, r in records], "result": {"M": M}, "error": error}

    ok3 = [("succeeded", "rests inside")] * 3
    assert failure_stage(job(ok3), [True, True, True]) is None
    # the job failed as a whole at a stage
    assert failure_stage(job([], error={"stage": "abstract", "code": "no_actions_found"}), [False] * 3) == "abstract"
    # the demo's parse has a step fewer than the task: that step was never planned
    assert failure_stage(job(ok3[:2], M=2), [True, True, False]) == "abstract"
    # a failed subtask's reason names its category
    for reason, stage in (("planning failure: unmatched_objects: x", "plan"),
                          ("prediction failure: track_lost: x", "trajectory"),
                          ("execution failure: grasp_failed: x", "execute")):
        assert failure_stage(job([ok3[0], ("failed", reason), ok3[0]]), [True, False, True]) == stage
    # the job believed every subtask succeeded: its verifier passed what the scorer did not
    assert failure_stage(job(ok3), [True, False, True]) == "verify"


def test_table_two_full_row_uses_the_ablation_seeds() -> None:
    """Table II's full row is the main row on the seeds the ablations ran, so each row compares like with like."""
    import argparse

    from supermimic.bench.__main__ import build_tables
    from supermimic.bench.scoring import Trial

    def trial(seed: int, ok: bool, ablation: str | None = None) -> Trial:
        return Trial("meal_prep", "video", ablation, seed, [True, ok])

    trials = [trial(1000, True), trial(1001, True), trial(1002, False), trial(1003, False),
              trial(1000, False, "no_fdp"), trial(1001, True, "no_fdp")]
    args = argparse.Namespace(quick=False, settings=["video"], ablations=["no_fdp"], vlm=False, n=4, ablation_n=2)
    _, js = build_tables(trials, ["meal_prep"], args)
    main = js["settings"]["Super-Mimic (video)"]["meal_prep"]
    full, no_fdp = js["ablations"]["full"]["meal_prep"], js["ablations"]["no_fdp"]["meal_prep"]
    assert (main["TSR"], main["N"]) == (50.0, 4)
    assert (full["TSR"], full["N"]) == (100.0, 2) and (no_fdp["TSR"], no_fdp["N"]) == (50.0, 2)


def test_the_tables_name_the_seeds_and_n_their_trials_ran() -> None:
    """Tables rebuilt with ``--from-trials`` from a run cut short (held-out seeds 3600+, 19 of 60 trials) were headed
    "N=20, robot seeds 1000-1019", the defaults' block: the header is read from the trials themselves."""
    import argparse

    from supermimic.bench.__main__ import build_tables
    from supermimic.bench.scoring import Trial

    args = argparse.Namespace(quick=False, settings=["video"], ablations=[], vlm=False, n=20, ablation_n=10)
    cut = [Trial("meal_prep", "video", None, s, [True]) for s in (3600, 3601, 3602)] + \
        [Trial("tidy_up", "video", None, s, [True]) for s in (3600, 3601)]
    md, _ = build_tables(cut, ["meal_prep", "tidy_up"], args)
    assert "N=3 at most, robot seeds 3600–3602" in md.splitlines()[0]
    assert "Table II: ablations (setting video, N=3 at most, robot seeds 3600–3602)" in md  # its full row's
    gaps = [Trial("meal_prep", "video", None, s, [True]) for s in (3503, 3509)]
    md, _ = build_tables(gaps, ["meal_prep"], args)
    assert "N=2, 2 robot seeds in 3503–3509" in md.splitlines()[0]
    md, _ = build_tables([], ["meal_prep"], argparse.Namespace(**{**vars(args), "seed_base": 2000}))
    assert "N=20, robot seeds 2000–2019" in md.splitlines()[0] and "(setting video, N=10)" in md


def test_a_bench_started_with_sigint_ignored_still_stops_on_ctrl_c_and_on_sigterm() -> None:
    """A shell without job control starts ``nohup ... &`` with SIGINT ignored; the bench must still stop cleanly (its
    ``KeyboardInterrupt`` path finishes the trials in flight, writes the tables and stops the stacks) on either."""
    import subprocess
    import sys

    for sig in ("SIGINT", "SIGTERM"):
        code = ("import os, signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                "from supermimic.stack import stop_on_signals; stop_on_signals(); "
                f"os.kill(os.getpid(), signal.{sig}); time.sleep(10); print('not stopped')")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and "KeyboardInterrupt" in r.stderr and "not stopped" not in r.stdout, (sig, r.stderr)
