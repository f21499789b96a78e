"""Settings of the videogen service, read from `VIDEOGEN_*` environment variables."""

from __future__ import annotations

from supermimic.settings import ServiceSettings, service_config


class Settings(ServiceSettings):
    model_config = service_config("VIDEOGEN_")

    port: int = 8002
