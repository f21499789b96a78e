"""The verifier's confusion matrix: the truth for an attempt is whether its step is done after its motion, so a retry
that puts back an object a falsely failed attempt had already placed is not a false success; a retry that undoes
something, or a first attempt that achieved nothing, is judged as before."""

from __future__ import annotations

from supermimic.bench.harness import attempt_done, rejudge_verdicts, verifier_verdicts


def _m(step: int, attempt: int, achieved: list[int], advanced: bool, job: str = "j") -> dict:
    return {"command_id": f"{job}:{step}:{attempt}", "achieved": achieved, "advanced": advanced}


def _closed(step: int, attempt: int, ok: bool) -> dict:
    return {"event": "subtask", "data": {"step": step, "attempts": attempt, "status": "succeeded" if ok else "pending"}}


def test_a_retry_after_a_false_failure_that_puts_the_object_back_is_done():
    # irregular_traversal 2102 (held-out block 2100): step 7's first attempt placed the cube (the scorer's achieved set
    # grew to all 8 steps), the verifier failed it, the retry took the cube up and set it down in the plate again
    motions = [_m(6, 1, [0, 1, 2, 3, 4, 5, 6], True), _m(7, 1, [0, 1, 2, 3, 4, 5, 6, 7], True),
               _m(7, 2, [0, 1, 2, 3, 4, 5, 6, 7], False)]
    events = [_closed(6, 1, True), _closed(7, 1, False), _closed(7, 2, True)]
    assert verifier_verdicts("j", events, motions) == [(True, True), (False, True), (True, True)]


def test_a_retry_that_undid_something_or_lost_the_step_is_not_done():
    lost = [_m(0, 1, [0], True), _m(0, 2, [], False)]  # the retry dropped it outside
    assert attempt_done("j", lost) == [((0, 1), True), ((0, 2), False)]
    undid = [_m(0, 1, [0], True), _m(1, 1, [0, 1], True), _m(1, 2, [1], False)]  # the retry knocked step 0's object
    assert attempt_done("j", undid)[-1] == ((1, 2), False)
    never = [_m(0, 1, [], False), _m(0, 2, [], False)]  # no attempt ever achieved the step
    assert [d for _, d in attempt_done("j", never)] == [False, False]
    other_job = [_m(0, 1, [0], True, job="other"), _m(0, 2, [0], False)]  # another job's motion is not this step's
    assert attempt_done("j", other_job) == [((0, 2), False)]


def test_a_stored_trial_is_judged_again_only_when_its_pairs_align_with_the_motions():
    motions = [_m(0, 1, [0], True), _m(0, 2, [0], False)]
    assert rejudge_verdicts("j", [(False, True), (True, False)], motions) == [(False, True), (True, True)]
    assert rejudge_verdicts("j", [(True, False)], motions) == [(True, False)]  # counts differ: the log's own pairs


def test_a_step_reopened_by_a_later_motion_keeps_its_attempts_verdict():
    # step 1's motion carried off step 0's block: the step goes back to pending with its attempt count unchanged,
    # which is no verdict on attempt (0, 1); its redo (0, 2) has its own
    motions = [_m(0, 1, [0], True), _m(1, 1, [1], True), _m(0, 2, [0, 1], True)]
    reopened = {"event": "subtask", "data": {"step": 0, "attempts": 1, "status": "pending", "closes_attempt": False}}
    events = [_closed(0, 1, True), _closed(1, 1, True), reopened, _closed(0, 2, True)]
    assert verifier_verdicts("j", events, motions) == [(True, True), (True, True), (True, True)]
    # reopened, then given up when nothing in view matches it: no verdict on (0, 1) either
    given_up = {"event": "subtask", "data": {"step": 0, "attempts": 1, "status": "failed", "closes_attempt": False}}
    events = [_closed(0, 1, True), _closed(1, 1, True), reopened, given_up]
    assert verifier_verdicts("j", events, motions[:2]) == [(True, True), (True, True)]
