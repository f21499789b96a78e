"""`python -m sm_planner` serves the planner API with uvicorn on `PLANNER_HOST:PLANNER_PORT`."""

from __future__ import annotations

import uvicorn

from sm_planner.settings import Settings


def main() -> None:
    settings = Settings()
    uvicorn.run("sm_planner.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
