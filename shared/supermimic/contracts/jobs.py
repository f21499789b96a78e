"""Coordinator job contracts: what a client sends and what it gets back."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from .common import MAX_SEED, Ablation, Contract, Setting
from .planner import PlanCoverage, Subtask, VerifyCheck

JobStatus = Literal["queued", "waiting_for_robot", "running", "succeeded", "failed", "cancelling", "cancelled"]
ROBOT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
Stage = Literal[
    "hands", "keyframes", "abstract", "observe", "plan", "imagine", "track", "depth", "trajectory", "grasp",
    "execute", "verify",
]
SubtaskStatus = Literal["pending", "running", "succeeded", "failed", "skipped"]


class JobOptions(Contract):
    max_attempts_per_subtask: int = Field(default=2, ge=1, le=10)
    max_replans: int = Field(default=8, ge=0, le=50, description="failed attempts the job may replan after, in all")
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    num_frames: int = Field(default=49, ge=2, le=241)
    deadline_s: float = Field(default=1800.0, gt=0, description="from the moment the job holds its robot, s")
    robot: str | None = Field(default=None, pattern=ROBOT_NAME_PATTERN,
                              description="the robot to run on (one of the coordinator's); None: any free one")


class JobError(Contract):
    code: str
    message: str
    stage: Stage | None = None
    retryable: bool = False
    service: str | None = None
    details: dict[str, Any] = Field(default_factory=dict, description="structured, per code (e.g. the steps not done)")


class JobProgress(Contract):
    percent: float = 0.0
    stage_percent: float = 0.0
    message: str = ""


class SubtaskRecord(Contract):
    subtask: Subtask
    status: SubtaskStatus = "pending"
    attempts: int = 0
    timings: dict[str, float] = Field(default_factory=dict, description="seconds per stage, last attempt")
    reason: str | None = None
    checks: list[VerifyCheck] = Field(default_factory=list, description="the verifier's evidence, last attempt")


class JobResult(Contract):
    subtasks_succeeded: int
    M: int = Field(description="subtasks in the plan")
    task_succeeded: bool = Field(description="every step of the plan verified done, and the plan covers the demo")
    not_done: list[int] = Field(default_factory=list, description="plan steps not verified done")
    coverage: PlanCoverage | None = Field(default=None, description="the plan checked against the demo")


class JobPublic(Contract):
    id: str
    owner: str = Field(default="", description="id of the API key that created the job; only its keys (and admin "
                                               "keys) see the job")
    status: JobStatus
    stage: Stage | None = None
    setting: Setting
    ablation: Ablation | None = None
    instruction: str | None = None
    progress: JobProgress = JobProgress()
    subtasks: list[SubtaskRecord] = Field(default_factory=list)
    attempts: int = 0
    replans: int = 0
    robot: str | None = Field(default=None, description="the robot the job holds (or held)")
    queue_position: int | None = Field(default=None, ge=1, description="while waiting_for_robot: its place in the "
                                       "robot's line, 1 = next")
    created_at: float
    started_at: float | None = Field(default=None, description="when the job got its robot and began")
    updated_at: float
    completed_at: float | None = None
    artifacts: dict[str, str] = Field(default_factory=dict, description="name -> URL")
    error: JobError | None = None
    result: JobResult | None = None
    options: dict[str, Any] = Field(default_factory=dict)


class ArtifactList(Contract):
    job_id: str
    artifacts: dict[str, str] = Field(description="name -> URL")


class JobList(Contract):
    items: list[JobPublic]
    next_cursor: str | None = None
