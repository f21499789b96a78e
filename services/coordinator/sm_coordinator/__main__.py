"""`python -m sm_coordinator` serves the coordinator API with uvicorn on `COORDINATOR_HOST:COORDINATOR_PORT`;
`python -m sm_coordinator worker [--count N]` runs job workers only (no API), against the same Redis.
"""

from __future__ import annotations

import argparse
import asyncio

import uvicorn

from sm_coordinator.settings import Settings


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sm_coordinator")
    parser.add_argument("command", nargs="?", choices=["serve", "worker"], default="serve")
    parser.add_argument("--count", type=int, default=None, help="worker coroutines (default COORDINATOR_WORKERS)")
    args = parser.parse_args(argv)
    settings = Settings()
    if args.command == "worker":
        from sm_coordinator.worker import serve_workers

        asyncio.run(serve_workers(settings, args.count))
        return
    uvicorn.run("sm_coordinator.app:create_app", factory=True, host=settings.host, port=settings.port, log_config=None)


if __name__ == "__main__":
    main()
