"""A synthetic human demo of a task, asked of the simulated robot over HTTP (``POST /v1/demos``).

The robot service renders the demo in the task's demo scene and caches it per (task, seed, subtasks) in its
``ROBOT_DEMO_CACHE`` folder, so the bench, the stack's ``demo`` command and the soak get the same video for the same
seed without importing the simulator. A first render takes seconds to tens of seconds; a cached one milliseconds.
"""

from __future__ import annotations

import asyncio

from supermimic.client import ServiceClient
from supermimic.contracts import DemoRequest

RENDER_TIMEOUT_S = 600.0  # one render of a long task on a busy CPU; a cached demo answers at once


def fetch_demo(robot_url: str, task: str, seed: int, subtasks: int | None = None, token: str | None = None,
               timeout_s: float = RENDER_TIMEOUT_S) -> bytes:
    """The MP4 of the demo of ``task`` (a bundled name, or a task file the robot service can read) in the demo scene
    laid out by ``seed``. Raises ``supermimic.client.ServiceCallError`` when the robot refuses (404 ``unknown_task``,
    404 ``not_found`` on hardware) or cannot be reached."""
    request = DemoRequest(task=task, seed=seed, subtasks=subtasks)

    async def call() -> bytes:
        # A retry after a timeout finds the render the first call started, finished or still running, in the cache.
        client = ServiceClient("robot", robot_url, timeout_s=timeout_s, retries=1, token=token)
        try:
            resp = await client.request("POST", "/v1/demos", json=request.model_dump(mode="json"))
        finally:
            await client.aclose()
        return resp.content

    return asyncio.run(call())
