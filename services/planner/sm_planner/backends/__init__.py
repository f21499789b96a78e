"""The planner's backend Protocol and the factory that picks one from settings (``PLANNER_BACKEND``)."""

from __future__ import annotations

from typing import Protocol

from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    KeptRequest,
    KeptResult,
    PlanRequest,
    PlanResponse,
    SelectGraspRequest,
    SelectGraspResponse,
    VerifyRequest,
    VerifyResult,
)
from supermimic.contracts.errors import PlannerCode
from supermimic.service import ServiceError

from sm_planner.planning import PlanningError
from sm_planner.settings import Settings

VLM_SETTINGS = ("short_language", "video_constraints", "skill_generalization")


class PlannerBackend(Protocol):
    """Human Intent Translator: demo -> baseline plan -> subtasks over the robot's scene; checks and grasp choice."""

    name: str

    def load(self) -> None: ...

    def warmup(self) -> None: ...

    def abstract(self, req: AbstractRequest) -> BaselinePlan: ...

    def plan(self, req: PlanRequest) -> PlanResponse: ...

    def verify(self, req: VerifyRequest) -> VerifyResult: ...

    def still_done(self, req: KeptRequest) -> KeptResult: ...

    def select_grasp(self, req: SelectGraspRequest) -> SelectGraspResponse: ...


def make_backend(settings: Settings) -> PlannerBackend:
    if settings.backend == "reference":
        from sm_planner.backends.reference import ReferencePlanner

        return ReferencePlanner(settings)
    if settings.backend == "foundation":
        from sm_planner.backends.foundation import VLMPlanner

        return VLMPlanner(settings)
    raise ValueError(f"PLANNER_BACKEND must be 'reference' or 'foundation', got {settings.backend!r}")


def setting_requires_vlm(setting: str) -> ServiceError:
    return ServiceError(
        422,
        PlannerCode.SETTING_REQUIRES_VLM,
        f"setting {setting!r} needs the VLM planner (PLANNER_BACKEND=foundation); the reference planner serves "
        f"'video' and the 'no_parsing' ablation",
        {"setting": setting, "vlm_settings": list(VLM_SETTINGS), "backend": "reference"},
    )


def planning_error(exc: PlanningError) -> ServiceError:
    """A planning algorithm's refusal as the service's 422 answer, with its declared code."""
    return ServiceError(422, exc.code, exc.message, exc.details)
