"""`python -m sm_robot [serve]` serves the robot API with uvicorn on `ROBOT_HOST:ROBOT_PORT`;
`python -m sm_robot render-demo ...` renders a synthetic human demo (see `sm_robot.demo.cli`)."""

from __future__ import annotations

import sys

import uvicorn

from sm_robot.settings import Settings


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "render-demo":
        from sm_robot.demo.cli import main as render_demo

        sys.exit(render_demo(argv[1:]))
    settings = Settings()
    uvicorn.run("sm_robot.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
