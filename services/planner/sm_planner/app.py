"""The planner's FastAPI app (``uvicorn --factory sm_planner.app:create_app``)."""

from __future__ import annotations

from fastapi import FastAPI
from supermimic.service import create_service_app

from sm_planner.api import router
from sm_planner.backends import make_backend
from sm_planner.settings import Settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    return create_service_app("planner", settings, make_backend, [router])
