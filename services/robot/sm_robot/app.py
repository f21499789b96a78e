"""`create_app()`: the robot service (observations, fenced safe execution, stop, state, limits, reset, scoring,
and in simulation synthetic human demos)."""

from __future__ import annotations

from fastapi import FastAPI
from supermimic.service import create_service_app

from sm_robot.api import router
from sm_robot.backends import RobotService
from sm_robot.settings import Settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    return create_service_app("robot", settings, RobotService, [router])
