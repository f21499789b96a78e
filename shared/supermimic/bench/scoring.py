"""The paper's success metrics and failure-cause categories.

TSR = (1/N) Σ_i S_i, where S_i = 1 when every subtask of trial i succeeded.
SSR = (1/N) Σ_i n_i / M, where n_i is the number of subtasks of trial i that succeeded and M the task's subtask count.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

FailureCause = Literal["planning", "prediction", "execution"]

# The paper groups failures into planning (HIT), prediction (FDP) and execution (Action Executor).
STAGE_CAUSE: dict[str, FailureCause] = {
    "hands": "planning",
    "keyframes": "planning",
    "abstract": "planning",
    "observe": "execution",
    "plan": "planning",
    "imagine": "prediction",
    "track": "prediction",
    "depth": "prediction",
    "trajectory": "prediction",
    "grasp": "execution",
    "execute": "execution",
    "verify": "execution",
}


@dataclass
class Trial:
    """One benchmark trial: the scorer's per-subtask verdicts (from the simulator) and the job's outcome."""

    task: str
    setting: str
    ablation: str | None
    seed: int
    subtask_success: list[bool]
    job_status: str = "succeeded"
    failure_stage: str | None = None
    failure_code: str | None = None
    wall_s: float = 0.0
    stage_s: dict[str, float] = field(default_factory=dict)
    # The verifier against the scorer, per executed attempt: (verifier passed it, the motion advanced the task).
    verdicts: list[tuple[bool, bool]] = field(default_factory=list)
    displaced: list[str] = field(default_factory=list)  # non-target objects some motion moved by > the limit
    off_table: list[str] = field(default_factory=list)  # objects that left the table
    # per displaced object: "<step>:<attempt> (holding X): Y by phase: part, ..." (what touched it, from the scorer)
    knocks: list[str] = field(default_factory=list)

    @property
    def false_success(self) -> bool:
        """The job said ``succeeded`` and the scorer found a step not done: the worst outcome."""
        return self.job_status == "succeeded" and not self.succeeded

    @property
    def M(self) -> int:
        return len(self.subtask_success)

    @property
    def succeeded(self) -> bool:
        return self.M > 0 and all(self.subtask_success)

    @property
    def failure_cause(self) -> FailureCause | None:
        if self.succeeded:
            return None
        if self.failure_stage is not None:
            return STAGE_CAUSE.get(self.failure_stage, "execution")
        return "execution"


def knocks(motions: list[dict]) -> list[str]:
    """The scorer's motion records (``GET /v1/sim/evaluation``'s ``motions``) as one line per displaced object: the
    motion (step:attempt of its command id), what it held, and what touched the object in which phase."""
    out = []
    for m in motions:
        where = m["command_id"].split(":", 1)[-1]
        for obj in m.get("displaced", []):
            by = ", ".join(m.get("displaced_by", {}).get(obj, [])) or "nothing but the table"
            out.append(f"{where} (holding {m.get('moved') or 'nothing'}): {obj} by {by}")
    return out


def tsr(trials: list[Trial]) -> float:
    """Task success rate, percent."""
    if not trials:
        raise ValueError("TSR of no trials is undefined")
    return 100.0 * sum(t.succeeded for t in trials) / len(trials)


def ssr(trials: list[Trial]) -> float:
    """Subtask success rate, percent: the mean over trials of n_i / M."""
    if not trials:
        raise ValueError("SSR of no trials is undefined")
    if any(t.M == 0 for t in trials):
        raise ValueError("every trial needs M >= 1 subtasks")
    return 100.0 * sum(sum(t.subtask_success) / t.M for t in trials) / len(trials)


def per_subtask_rate(trials: list[Trial]) -> list[float]:
    """Success percent of subtask k over the trials, for k = 0..M-1."""
    if not trials:
        return []
    m = max(t.M for t in trials)
    return [100.0 * sum(t.subtask_success[k] for t in trials if k < t.M) / len(trials) for k in range(m)]


def failure_causes(trials: list[Trial]) -> Counter:
    return Counter(c for t in trials if (c := t.failure_cause) is not None)


@dataclass(frozen=True)
class VerifierConfusion:
    """The verifier's verdicts against the scorer's over executed attempts. A false success (passed, not done) is the
    error the loop cannot recover from; a false failure costs a retry."""

    true_success: int = 0
    false_success: int = 0
    false_failure: int = 0
    true_failure: int = 0

    @classmethod
    def of(cls, trials: list[Trial]) -> VerifierConfusion:
        c = Counter((v, truth) for t in trials for v, truth in t.verdicts)
        return cls(c[(True, True)], c[(True, False)], c[(False, True)], c[(False, False)])

    @property
    def attempts(self) -> int:
        return self.true_success + self.false_success + self.false_failure + self.true_failure

    @property
    def false_success_rate(self) -> float:
        """Percent of all executed attempts."""
        return 100.0 * self.false_success / self.attempts if self.attempts else 0.0
