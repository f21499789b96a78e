"""`python -m sm_perception` serves the perception API with uvicorn on `PERCEPTION_HOST:PERCEPTION_PORT`."""

from __future__ import annotations

import uvicorn

from sm_perception.settings import Settings


def main() -> None:
    settings = Settings()
    uvicorn.run("sm_perception.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
