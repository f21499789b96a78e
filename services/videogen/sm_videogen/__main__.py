"""`python -m sm_videogen` serves the videogen API with uvicorn on `VIDEOGEN_HOST:VIDEOGEN_PORT`."""

from __future__ import annotations

import uvicorn

from sm_videogen.settings import Settings


def main() -> None:
    settings = Settings()
    uvicorn.run("sm_videogen.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
