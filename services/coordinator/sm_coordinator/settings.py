"""Settings of the coordinator service, read from `COORDINATOR_*` environment variables."""

from __future__ import annotations

from supermimic.settings import ServiceSettings, service_config


class Settings(ServiceSettings):
    model_config = service_config("COORDINATOR_")

    port: int = 8000
