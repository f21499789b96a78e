"""`python -m sm_robot` serves the robot API with uvicorn on `ROBOT_HOST:ROBOT_PORT`."""

from __future__ import annotations

import uvicorn

from sm_robot.settings import Settings


def main() -> None:
    settings = Settings()
    uvicorn.run("sm_robot.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
