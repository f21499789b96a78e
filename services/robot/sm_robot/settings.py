"""Settings of the robot service, read from `ROBOT_*` environment variables."""

from __future__ import annotations

from supermimic.settings import ServiceSettings, service_config


class Settings(ServiceSettings):
    model_config = service_config("ROBOT_")

    port: int = 8004
