"""The videogen service app: FDP imagination as an asynchronous generation resource."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI
from supermimic.service import create_service_app

from sm_videogen.api import router
from sm_videogen.backends import make_backend
from sm_videogen.settings import Settings


async def _close_generations(app: FastAPI) -> None:
    manager = getattr(app.state, "generations", None)
    if manager is not None:
        manager.close()


def create_app(settings: Settings | None = None, backend_factory: Callable[[Settings], Any] | None = None) -> FastAPI:
    """``backend_factory`` defaults to the backend ``VIDEOGEN_BACKEND`` names."""
    settings = settings or Settings()
    return create_service_app(
        "videogen", settings, backend_factory or make_backend, [router], on_shutdown=_close_generations
    )
