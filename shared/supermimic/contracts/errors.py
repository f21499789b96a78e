"""Every error code of the system, declared once: one enum per service, and what each code means to the loop.

A service answers an error as ``ErrorBody{code, message, details}``; a job ends with ``JobError{code, ...}``. The codes
are part of the contract: services raise only these, the coordinator decides retry, replan or fail from a code's
``Category`` (never from a list of strings or an exception's class name), and the test doubles import the same enums,
so renaming a code breaks every place that uses it. ``tests/shared/test_error_codes.py`` walks the source of every
service and fails on a code given as a bare string.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal

from .common import Contract


class Category(StrEnum):
    """What a failed call means to the plan–imagine–execute–verify loop."""

    CALLER = "caller"  # the request itself is wrong (bad user input, or a caller bug): fail, never retry
    ATTEMPT = "attempt"  # this attempt at a subtask cannot go on: the attempt fails, the loop replans
    STEP = "step"  # this plan step cannot be carried out in this scene: it is given up, the rest is replanned
    TRANSIENT = "transient"  # the service is busy, loading or down: retried with backoff within the budget
    OUTCOME = "outcome"  # the job's own verdict on what it did
    INTERNAL = "internal"  # a defect or an unexpected state: fail and report


class CommonCode(StrEnum):
    """Answered by the shared service plumbing, by any service."""

    INVALID_REQUEST = "invalid_request"
    BAD_PAYLOAD = "bad_payload"
    PAYLOAD_TOO_LARGE = "payload_too_large"
    UNAUTHORIZED = "unauthorized"
    NOT_FOUND = "not_found"
    METHOD_NOT_ALLOWED = "method_not_allowed"
    NOT_READY = "not_ready"
    BACKEND_MISSING = "backend_missing"
    IDEMPOTENCY_CONFLICT = "idempotency_conflict"
    INSTRUCTION_REQUIRED = "instruction_required"
    REQUEST_ABANDONED = "request_abandoned"  # its caller went away (disconnected, or past X-Timeout-S): work stopped


class CoordinatorCode(StrEnum):
    """The public job API's answers and the codes a job ends with."""

    INVALID_ABLATION = "invalid_ablation"
    INVALID_ARTIFACT_NAME = "invalid_artifact_name"
    INVALID_DURATION = "invalid_duration"
    INVALID_LAST_EVENT_ID = "invalid_last_event_id"
    INVALID_OPTIONS = "invalid_options"
    INVALID_SETTING = "invalid_setting"
    INVALID_VIDEO = "invalid_video"
    UNKNOWN_ROBOT = "unknown_robot"
    VIDEO_REQUIRED = "video_required"
    VIDEO_TOO_LONG = "video_too_long"
    JOB_NOT_FOUND = "job_not_found"
    JOB_FINISHED = "job_finished"
    ARTIFACT_NOT_FOUND = "artifact_not_found"
    CSRF_FAILED = "csrf_failed"  # the dashboard's cookie session: a state-changing request without its token
    # a job's end
    SUBTASKS_FAILED = "subtasks_failed"
    PLAN_INCOMPLETE = "plan_incomplete"
    EMPTY_PLAN = "empty_plan"
    DEADLINE_EXCEEDED = "deadline_exceeded"
    SERVICE_UNAVAILABLE = "service_unavailable"
    SERVICE_REJECTED = "service_rejected"
    TOO_MANY_DELIVERIES = "too_many_deliveries"
    ROBOT_WAIT_TIMEOUT = "robot_wait_timeout"
    ROBOT_LEASE_LOST = "robot_lease_lost"
    GEOMETRY_UNAVAILABLE = "geometry_unavailable"
    BAD_GRASP_CHOICE = "bad_grasp_choice"
    GENERATION_FAILED = "generation_failed"
    GENERATION_CANCELLED = "generation_cancelled"
    INTERNAL_ERROR = "internal_error"


class PlannerCode(StrEnum):
    SETTING_REQUIRES_VLM = "setting_requires_vlm"
    INSTRUCTION_TOO_LONG = "instruction_too_long"
    BASELINE_REQUIRED = "baseline_required"
    BASELINE_UNUSABLE = "baseline_unusable"
    NO_ACTIONS_FOUND = "no_actions_found"
    NO_SCENE_OBJECTS = "no_scene_objects"
    UNMATCHED_OBJECTS = "unmatched_objects"
    UNKNOWN_OBJECT = "unknown_object"
    NO_FEASIBLE_GRASP = "no_feasible_grasp"
    VLM_INVALID_OUTPUT = "vlm_invalid_output"
    VLM_REJECTED = "vlm_rejected"
    VLM_UNAVAILABLE = "vlm_unavailable"
    REGION_SIZE_MISMATCH = "region_size_mismatch"  # a still-done step's region or depth image differs in size from now's


class PerceptionCode(StrEnum):
    ALIGNMENT_FAILED = "alignment_failed"
    BAD_FRAMES = "bad_frames"
    EMPTY_TARGET = "empty_target"
    INSUFFICIENT_POINTS = "insufficient_points"
    MASK_SIZE_MISMATCH = "mask_size_mismatch"
    NO_HAND_DETECTED = "no_hand_detected"
    QUERIES_REQUIRED = "queries_required"
    REFERENCE_DEPTH_REQUIRED = "reference_depth_required"
    SIZE_MISMATCH = "size_mismatch"
    TARGET_NOT_FOUND = "target_not_found"
    TARGET_REQUIRED = "target_required"
    TRACK_LENGTH_MISMATCH = "track_length_mismatch"
    TRACK_REQUIRED = "track_required"


class VideogenCode(StrEnum):
    QUEUE_FULL = "queue_full"


class RobotCode(StrEnum):
    BUSY = "busy"
    IN_PROGRESS = "in_progress"
    INVALID_GRASP = "invalid_grasp"
    LEASE_REQUIRED = "lease_required"
    STALE_LEASE = "stale_lease"
    TOO_MANY_SUBTASKS = "too_many_subtasks"  # a demo of more steps than the task has
    RESET_UNSUPPORTED = "reset_unsupported"
    ROBOT_UNAVAILABLE = "robot_unavailable"
    UNKNOWN_TASK = "unknown_task"
    WAYPOINT_OUT_OF_LIMITS = "waypoint_out_of_limits"


class TrajectoryCode(StrEnum):
    """Raised by the geometry (``supermimic.geometry``) inside the coordinator's trajectory stage."""

    TRACK_LOST = "track_lost"
    DEPTH_INVALID = "depth_invalid"
    PATH_INFEASIBLE = "path_infeasible"
    BAD_INPUT = "bad_input"


ErrorCode = CommonCode | CoordinatorCode | PlannerCode | PerceptionCode | VideogenCode | RobotCode | TrajectoryCode
ENUMS: tuple[type[StrEnum], ...] = (CommonCode, CoordinatorCode, PlannerCode, PerceptionCode, VideogenCode, RobotCode,
                                    TrajectoryCode)
Cause = Literal["planning", "prediction", "execution"]  # the paper's failure categories


@dataclass(frozen=True)
class Meaning:
    category: Category
    cause: Cause | None = None  # for ATTEMPT and STEP codes: which part of the paper's pipeline failed


_C, _A, _S, _T, _O, _I = (Category.CALLER, Category.ATTEMPT, Category.STEP, Category.TRANSIENT, Category.OUTCOME,
                          Category.INTERNAL)
MEANING: dict[str, Meaning] = {
    **{c.value: Meaning(_C) for e in ENUMS for c in e},  # by default a code says the request was wrong
    CommonCode.NOT_READY: Meaning(_T),
    CommonCode.BACKEND_MISSING: Meaning(_I),
    CommonCode.REQUEST_ABANDONED: Meaning(_T),
    CoordinatorCode.SUBTASKS_FAILED: Meaning(_O),
    CoordinatorCode.PLAN_INCOMPLETE: Meaning(_O, "planning"),
    CoordinatorCode.EMPTY_PLAN: Meaning(_O, "planning"),
    CoordinatorCode.DEADLINE_EXCEEDED: Meaning(_T),
    CoordinatorCode.SERVICE_UNAVAILABLE: Meaning(_T),
    CoordinatorCode.TOO_MANY_DELIVERIES: Meaning(_I),
    CoordinatorCode.ROBOT_WAIT_TIMEOUT: Meaning(_T),
    CoordinatorCode.ROBOT_LEASE_LOST: Meaning(_I),
    CoordinatorCode.GEOMETRY_UNAVAILABLE: Meaning(_I),
    CoordinatorCode.BAD_GRASP_CHOICE: Meaning(_I),
    CoordinatorCode.GENERATION_FAILED: Meaning(_I),
    CoordinatorCode.GENERATION_CANCELLED: Meaning(_I),
    CoordinatorCode.INTERNAL_ERROR: Meaning(_I),
    PlannerCode.UNMATCHED_OBJECTS: Meaning(_S, "planning"),
    PlannerCode.NO_FEASIBLE_GRASP: Meaning(_A, "execution"),
    PlannerCode.VLM_UNAVAILABLE: Meaning(_T),
    PlannerCode.VLM_INVALID_OUTPUT: Meaning(_I),
    PerceptionCode.INSUFFICIENT_POINTS: Meaning(_A, "execution"),
    VideogenCode.QUEUE_FULL: Meaning(_T),
    RobotCode.BUSY: Meaning(_T),
    RobotCode.IN_PROGRESS: Meaning(_T),
    RobotCode.ROBOT_UNAVAILABLE: Meaning(_T),
    RobotCode.STALE_LEASE: Meaning(_I),  # another job holds the robot now: this one must stop, not retry
    RobotCode.WAYPOINT_OUT_OF_LIMITS: Meaning(_A, "execution"),
    TrajectoryCode.TRACK_LOST: Meaning(_A, "prediction"),
    TrajectoryCode.DEPTH_INVALID: Meaning(_A, "prediction"),
    TrajectoryCode.PATH_INFEASIBLE: Meaning(_A, "prediction"),
    TrajectoryCode.BAD_INPUT: Meaning(_I),
}
DECLARED: frozenset[str] = frozenset(c.value for e in ENUMS for c in e)


def meaning(code: str) -> Meaning:
    """What ``code`` means to the loop; an undeclared code (from a foreign server, say) is an internal error."""
    return MEANING.get(code, Meaning(Category.INTERNAL))


class TrajectoryError(Exception):
    """The imagined video could not be turned into a safe path (raised by ``supermimic.geometry``).

    ``code``: ``track_lost`` (too few valid frames of the track: imagine again), ``depth_invalid`` (invalid depth at
    every waypoint), ``path_infeasible`` (the refined path still collides or leaves the workspace; never sent to the
    robot), ``bad_input`` (inconsistent arguments: a caller bug, not a property of the scene).
    ``artifacts``: the intermediates computed before the refusal (the same keys as a plan's), where there are any,
    so a refused path can be looked at like a planned one.
    """

    def __init__(self, code: TrajectoryCode, message: str, details: dict[str, Any] | None = None, *,
                 artifacts: dict[str, Any] | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code = TrajectoryCode(code)
        self.message = message
        self.details: dict[str, Any] = details or {}
        self.artifacts = artifacts


class UnmatchedDetails(Contract):
    """``details`` of ``unmatched_objects``: the baseline step nothing in view matches."""

    step: int
    missing: list[str] = []  # demo identities (refs) nothing in view was assigned to
    weak: list[str] = []  # demo identities whose best match looks too little like them


def _check_unique() -> None:
    values = [c.value for e in ENUMS for c in e]
    dupes = {v for v in values if values.count(v) > 1}
    if dupes:
        raise RuntimeError(f"error codes declared twice: {sorted(dupes)}")


_check_unique()
