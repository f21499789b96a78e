"""`create_app()`: the perception service (hands, objects, track, depth, grasps) on the shared plumbing."""

from __future__ import annotations

from fastapi import FastAPI
from supermimic.service import create_service_app

from .api import router
from .backends import build_backends
from .settings import Settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    return create_service_app("perception", settings, build_backends, [router])
