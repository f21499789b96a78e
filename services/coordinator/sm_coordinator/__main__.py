"""`python -m sm_coordinator` serves the coordinator API with uvicorn on `COORDINATOR_HOST:COORDINATOR_PORT`."""

from __future__ import annotations

import uvicorn

from sm_coordinator.settings import Settings


def main() -> None:
    settings = Settings()
    uvicorn.run("sm_coordinator.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
