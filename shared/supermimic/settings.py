"""The one settings pattern: a pydantic-settings class per process, read from env vars with a per-service prefix.

A service subclasses ``ServiceSettings`` and sets ``model_config = service_config("PLANNER_")``; then
``PLANNER_PORT=8001`` and ``PLANNER_BACKEND=foundation`` configure it. Values are validated at start-up.
"""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def service_config(prefix: str) -> SettingsConfigDict:
    return SettingsConfigDict(env_prefix=prefix, env_file=None, extra="ignore", protected_namespaces=())


class ServiceSettings(BaseSettings):
    model_config = service_config("SUPERMIMIC_")

    host: str = "127.0.0.1"
    port: int = 8000
    backend: str = Field(default="reference", description="'reference' (CPU, no weights) or 'foundation'")
    log_level: str = "INFO"
    max_upload_mb: float = Field(default=200.0, gt=0, description="request bodies above this get 413")
    service_token: str | None = Field(default=None, description="when set, internal calls must carry it")
