"""The one settings pattern: a pydantic-settings class per process, read from env vars with a per-service prefix.

A service subclasses ``ServiceSettings`` and sets ``model_config = service_config("PLANNER_")``; then
``PLANNER_PORT=8001`` and ``PLANNER_BACKEND=foundation`` configure it. Values are validated at start-up.

Two settings are deployment-wide, one variable for every service: ``SM_PROFILE`` (``local``, the default, for a
developer's machine; ``deployed`` anywhere else) and ``SM_SERVICE_TOKEN`` (the internal token, unless a service's
own ``<PREFIX>SERVICE_TOKEN`` is set). In the ``deployed`` profile a service without a token refuses to start.
"""

from __future__ import annotations

import os
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

PROFILE_ENV = "SM_PROFILE"
SERVICE_TOKEN_ENV = "SM_SERVICE_TOKEN"


def service_config(prefix: str) -> SettingsConfigDict:
    return SettingsConfigDict(env_prefix=prefix, env_file=None, extra="ignore", protected_namespaces=(),
                              populate_by_name=True)


class ServiceSettings(BaseSettings):
    model_config = service_config("SUPERMIMIC_")

    host: str = "127.0.0.1"
    port: int = 8000
    backend: str = Field(default="reference", description="'reference' (CPU, no weights) or 'foundation'")
    log_level: str = "INFO"
    max_upload_mb: float = Field(default=200.0, gt=0, description="request bodies above this get 413")
    service_token: str | None = Field(default=None, description="when set, internal calls must carry it (default: "
                                      f"${SERVICE_TOKEN_ENV})")
    profile: Literal["local", "deployed"] = Field(default="local", validation_alias=PROFILE_ENV,
                                                  description="'deployed' refuses to start without a service token")

    @model_validator(mode="after")
    def _internal_auth(self) -> ServiceSettings:
        if not self.service_token:
            self.service_token = os.environ.get(SERVICE_TOKEN_ENV) or None
        if self.profile != "local" and not self.service_token:
            raise ValueError(f"{PROFILE_ENV}={self.profile} needs the internal service token: set {SERVICE_TOKEN_ENV} "
                             "(compose: `make secrets`; Kubernetes: the supermimic-internal Secret)")
        return self
