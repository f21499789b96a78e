"""Routes of the planner: HTTP in, one backend call, HTTP out."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    KeptRequest,
    KeptResult,
    Keyframes,
    KeyframesRequest,
    PlanRequest,
    PlanResponse,
    SelectGraspRequest,
    SelectGraspResponse,
    VerifyRequest,
    VerifyResult,
)
from supermimic.contracts.errors import PlannerCode
from supermimic.service import ServiceError, errors, get_backend, run_abandonable

from sm_planner.keyframes import track_keyframes

router = APIRouter(prefix="/v1", tags=["planner"])
BackendDep = Annotated[Any, Depends(get_backend)]


def _settings(request: Request):
    return request.app.state.settings


@router.post("/keyframes", response_model=Keyframes)
def keyframes(req: KeyframesRequest, request: Request) -> Keyframes:
    s = _settings(request)
    track = req.track
    params = s.keyframe_params(window=req.window, epsilon=req.epsilon, min_gap=req.min_gap)
    res = track_keyframes(track.frames, track.fps, track.width, track.height, params)
    return Keyframes(indices=res.indices, speed=[round(float(v), 4) for v in res.speed], epsilon_px=res.epsilon_px,
                     grip_changes=res.grip_changes)


@router.post("/abstract", response_model=BaselinePlan, responses=errors(502))
async def abstract(req: AbstractRequest, backend: BackendDep, request: Request) -> BaselinePlan:
    # the reference parse reads every demo frame: it stops when its caller goes away (supermimic.service)
    return await run_abandonable(request, backend.abstract, req)


@router.post("/plan", response_model=PlanResponse, responses=errors(502))
def plan(req: PlanRequest, request: Request, backend: BackendDep) -> PlanResponse:
    limit = _settings(request).max_instruction_chars
    if req.instruction is not None and len(req.instruction) > limit:
        raise ServiceError(422, PlannerCode.INSTRUCTION_TOO_LONG, f"instruction has {len(req.instruction)} characters, the "
                           f"limit is {limit}", {"limit": limit, "length": len(req.instruction)})
    return backend.plan(req)


@router.post("/verify", response_model=VerifyResult, responses=errors(502))
def verify(req: VerifyRequest, backend: BackendDep) -> VerifyResult:
    return backend.verify(req)


@router.post("/still-done", response_model=KeptResult)
def still_done(req: KeptRequest, backend: BackendDep) -> KeptResult:
    """Whether steps verified earlier are still done now (what each left is not gone from where it was verified)."""
    return backend.still_done(req)


@router.post("/select-grasp", response_model=SelectGraspResponse, responses=errors(502))
def select_grasp(req: SelectGraspRequest, backend: BackendDep) -> SelectGraspResponse:
    return backend.select_grasp(req)
