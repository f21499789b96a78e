"""What ``POST /v1/demos`` calls: synthetic human demos rendered on a thread of their own and cached per request.

A render takes seconds to tens of seconds (one MuJoCo render per frame an object moves in); the same (task, seed,
subtasks) is rendered once per cache folder and then answered from the cache. Renders run one at a time on one thread,
since a MuJoCo GL context is current in the thread that made it, and never on the simulated robot's own thread, so
observations and motions go on while a demo renders.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from supermimic.contracts import DemoRequest
from supermimic.contracts.errors import RobotCode
from supermimic.service import ServiceError

from sm_robot.demo.render import DemoInfo, cached_demo
from sm_robot.tasks import load_task

log = logging.getLogger(__name__)


class DemoRenderer:
    """Renders ``DemoRequest``s into ``cache_dir`` (MP4 plus its ground-truth sidecar ``<mp4>.json``)."""

    def __init__(self, cache_dir: str | Path):
        self.cache_dir = Path(cache_dir)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="demo")

    def render(self, request: DemoRequest) -> DemoInfo:
        """The demo's MP4 and ground truth; 404 ``unknown_task`` when the task is neither bundled nor a readable,
        valid task file, 422 ``too_many_subtasks`` when ``subtasks`` exceeds the task's sequence."""
        try:
            task = load_task(request.task)
        except ValueError as exc:
            raise ServiceError(404, RobotCode.UNKNOWN_TASK, str(exc), {"task": request.task[:200]}) from exc
        if request.subtasks is not None and request.subtasks > len(task.sequence):
            raise ServiceError(422, RobotCode.TOO_MANY_SUBTASKS, f"task {task.name!r} has {len(task.sequence)} steps, "
                               f"not {request.subtasks}", {"steps": len(task.sequence)})
        t0 = time.monotonic()
        info = self._worker.submit(cached_demo, request.task, request.seed, self.cache_dir, request.subtasks).result()
        log.info("demo ready", extra={"fields": {"task": task.name, "seed": request.seed, "frames": info.n_frames,
                                                 "seconds": round(time.monotonic() - t0, 2)}})
        return info

    def close(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)
