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
