"""Thin routes: HTTP in, calls on the safety-wrapped `Robot` out."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request
from fastapi.responses import Response
from supermimic.contracts import (
    DemoRequest,
    Evaluation,
    ExecuteCommand,
    ExecuteResult,
    LeaseGrant,
    LeaseState,
    Observation,
    ResetRequest,
    RobotState,
    SafetyLimits,
)
from supermimic.contracts.errors import CommonCode
from supermimic.contracts.robot import MAX_LEASE_TOKEN
from supermimic.service import LEASE_TOKEN_HEADER, ServiceError, errors, get_backend

from sm_robot.backends import RobotService
from sm_robot.robot import SafetyLayer

router = APIRouter(prefix="/v1", tags=["robot"])


def get_robot(service: Annotated[RobotService, Depends(get_backend)]) -> SafetyLayer:
    assert service.robot is not None
    return service.robot


RobotDep = Annotated[SafetyLayer, Depends(get_robot)]
ServiceDep = Annotated[RobotService, Depends(get_backend)]
LeaseToken = Annotated[int | None, Header(alias=LEASE_TOKEN_HEADER, ge=1, le=MAX_LEASE_TOKEN,
                                          description="the fencing token of the caller's lease on this robot")]


@router.get("/observation", response_model=Observation)
async def observation(robot: RobotDep) -> Observation:
    return await asyncio.to_thread(robot.observe)


@router.post("/execute", response_model=ExecuteResult, responses=errors(409, 428))
async def execute(command: ExecuteCommand, robot: RobotDep, lease: LeaseToken = None) -> ExecuteResult:
    """One pick-and-place, under the caller's lease (409 ``stale_lease`` when a newer lease superseded it; 428
    ``lease_required`` without one where leases are required)."""
    return await asyncio.to_thread(robot.execute, command, lease)


@router.post("/lease", response_model=LeaseState, responses=errors(409))
async def register_lease(grant: LeaseGrant, robot: RobotDep) -> LeaseState:
    """Register a newly drawn lease before its first command: from now on older tokens cannot move the arm."""
    return await asyncio.to_thread(robot.register_lease, grant.token, grant.holder)


@router.get("/lease", response_model=LeaseState)
async def lease(robot: RobotDep) -> LeaseState:
    return robot.fence.lease()


@router.post("/stop", response_model=RobotState)
async def stop(robot: RobotDep) -> RobotState:
    robot.stop()
    return robot.state()


@router.get("/state", response_model=RobotState)
async def state(robot: RobotDep) -> RobotState:
    return robot.state()


@router.get("/limits", response_model=SafetyLimits)
async def limits(robot: RobotDep) -> SafetyLimits:
    return robot.limits()


@router.post("/reset", response_model=RobotState, responses=errors(404, 409))
async def reset(body: ResetRequest, robot: RobotDep) -> RobotState:
    await asyncio.to_thread(robot.reset, body.task, body.seed, body.scene)
    return robot.state()


@router.get("/sim/evaluation", response_model=Evaluation, responses=errors(404))
async def evaluation(request: Request, robot: RobotDep) -> Evaluation:
    if not request.app.state.settings.scoring:
        raise ServiceError(404, CommonCode.NOT_FOUND, "scoring is disabled (start the service with ROBOT_SCORING=true)")
    evaluate = getattr(robot.inner, "evaluation", None)
    if evaluate is None:
        raise ServiceError(404, CommonCode.NOT_FOUND, "evaluation exists only in simulation")
    return await asyncio.to_thread(evaluate)


MP4 = {"video/mp4": {"schema": {"type": "string", "format": "binary"}}}


@router.post("/demos", response_class=Response, responses={
    200: {"content": MP4, "description": "the demo video, H.264 MP4"}, **errors(404, 422)})
async def demo(body: DemoRequest, service: ServiceDep) -> Response:
    """Render a synthetic human demonstration of a task in its demo scene (simulation only: 404 ``not_found`` on
    hardware; 404 ``unknown_task``; 422 ``too_many_subtasks``). Rendered once per (task, seed, subtasks) and then
    answered from the cache (``ROBOT_DEMO_CACHE``); a first render takes seconds to tens of seconds."""
    if service.demos is None:
        raise ServiceError(404, CommonCode.NOT_FOUND, "demos are rendered only in simulation (ROBOT_BACKEND=sim)")
    info = await asyncio.to_thread(service.demos.render, body)
    video = Path(info.video_path)
    filename = re.sub(r"[^A-Za-z0-9._-]", "_", video.name)
    return Response(video.read_bytes(), media_type="video/mp4",
                    headers={"Content-Disposition": f'inline; filename="{filename}"'})
