"""What one running job needs: its record, checkpoints, artifacts, events and calls to the other services.

``JobContext.stage`` is the checkpoint boundary: a stage whose output is checkpointed is not run again when a
reclaimed job replays its loop, so the loop itself can stay a plain, deterministic function of those outputs.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, TypeVar

from pydantic import BaseModel
from supermimic.artifacts import ArtifactStore
from supermimic.client import ServiceClient, ServiceRejected, ServiceTimedOut, ServiceUnavailable
from supermimic.contracts import Blob, JobError, JobOptions, JobPublic, JobResult, Stage
from supermimic.contracts.errors import CoordinatorCode
from supermimic.service import LEASE_TOKEN_HEADER

from .recording import Recorder
from .settings import Settings
from .store import JobStore

if TYPE_CHECKING:
    from .robots import RobotLease

M = TypeVar("M", bound=BaseModel)
SERVICES = ("perception", "planner", "videogen", "robot")
INLINE_CHECKPOINT_BYTES = 32 * 1024  # larger stage outputs (observations, depth) go to the artifact store


class JobFailed(Exception):
    """Ends the job as ``failed`` with this structured error."""

    def __init__(self, error: JobError, result: JobResult | None = None):
        super().__init__(error.message)
        self.error, self.result = error, result

    @property
    def details(self) -> dict:
        return self.error.details


class JobCancelled(Exception):
    """A cancel was asked; the job stops at this stage boundary."""


class ServiceClients:
    """One ``ServiceClient`` per service, and one per robot, shared by every job of a worker process."""

    def __init__(self, settings: Settings):
        self.settings = settings

        def client(service: str, url: str) -> ServiceClient:
            return ServiceClient(service, url, timeout_s=settings.service_timeout_s, retries=2, backoff_s=0.1,
                                 max_backoff_s=1.0, token=settings.service_token)

        self.clients = {name: client(name, getattr(settings, f"{name}_url")) for name in SERVICES if name != "robot"}
        self.robots = {name: client("robot", url) for name, url in settings.robot_urls().items()}

    async def aclose(self) -> None:
        await asyncio.gather(*(c.aclose() for c in [*self.clients.values(), *self.robots.values()]))


class JobContext:
    def __init__(self, job: JobPublic, store: JobStore, artifacts: ArtifactStore, clients: ServiceClients,
                 settings: Settings):
        self.job, self.store, self.artifacts, self.clients, self.settings = job, store, artifacts, clients, settings
        self.options = JobOptions.model_validate(job.options)
        started = job.started_at or time.time()
        # The deadline is wall-clock so it survives a reclaim by another process.
        self.deadline_wall = started + self.options.deadline_s
        self.stage_name: Stage | None = None
        self.robot_lease: RobotLease | None = None  # the robot this job holds, and the token its commands carry
        self.recording = Recorder.off()  # the job's Rerun recording: the worker running the job opens it
        self.deadlines = settings.stage_deadlines()

    @property
    def id(self) -> str:
        return self.job.id

    def remaining_s(self) -> float:
        return self.deadline_wall - time.time()

    # ------------------------------------------------------------ records and events

    async def update(self, mutate: Callable[[JobPublic], Any], event: tuple[str, dict[str, Any]] | None = None) -> None:
        self.job = await self.store.update(self.id, mutate, event)

    async def check_cancel(self) -> None:
        if await self.store.cancel_requested(self.id):
            raise JobCancelled()

    async def progress(self, percent: float | None = None, stage_percent: float = 0.0, message: str = "") -> None:
        def mutate(j: JobPublic) -> None:
            if percent is not None:
                j.progress.percent = round(max(j.progress.percent, min(100.0, percent)), 2)
            j.progress.stage_percent = round(stage_percent, 2)
            j.progress.message = message

        await self.update(mutate, ("progress", {
            "stage": self.stage_name, "percent": round(max(self.job.progress.percent, percent or 0.0), 2),
            "stage_percent": round(stage_percent, 2), "message": message,
        }))

    # ------------------------------------------------------------ checkpointed stages

    async def stage(self, key: str, stage: Stage, model: type[M], run: Callable[[], Awaitable[M]],
                    timings: dict[str, float] | None = None) -> M:
        """Run ``run`` once per job: its output is checkpointed under ``key`` and replayed from there."""
        cached, cancel = await self.store.checkpoint_and_cancel(self.id, key)
        if cached is not None:
            return model.model_validate_json(self._load(cached))
        if cancel:
            raise JobCancelled()
        self.stage_name = stage
        await self.update(lambda j: setattr(j, "stage", stage), ("stage_started", {"stage": stage, "key": key}))
        t0 = time.perf_counter()
        result = await run()
        elapsed = time.perf_counter() - t0
        payload = result.model_dump_json()
        if len(payload) > INLINE_CHECKPOINT_BYTES:
            name = f"ckpt-{key}.json"
            await asyncio.to_thread(self.artifacts.put, self.id, name, payload.encode())
            stored = json.dumps({"artifact": name})
        else:
            stored = json.dumps({"inline": payload})
        if timings is not None:
            timings[stage] = round(timings.get(stage, 0.0) + elapsed, 4)
        await self.store.save_checkpoint_and_publish(
            self.id, key, stored, "stage_finished", {"stage": stage, "key": key, "seconds": round(elapsed, 4)})
        return result

    async def load_state(self, key: str, model: type[M]) -> M | None:
        """A state object checkpointed with ``save_state`` (the loop's), or None before the first save."""
        stored = await self.store.checkpoint(self.id, key)
        return model.model_validate_json(self._load(stored)) if stored is not None else None

    async def save_state(self, key: str, state: BaseModel) -> None:
        """Checkpoint a state object under ``key``, replacing the previous one."""
        await self.store.save_checkpoint(self.id, key, json.dumps({"inline": state.model_dump_json()}))

    def _load(self, stored: str) -> str:
        doc = json.loads(stored)
        if "inline" in doc:
            return doc["inline"]
        return self.artifacts.get(self.id, doc["artifact"]).decode()

    # ------------------------------------------------------------ artifacts

    async def put_artifact(self, name: str, payload: bytes) -> None:
        await self.put_artifacts({name: payload})

    async def blob(self, name: str, payload: bytes, media_type: str, stored: bool = False) -> Blob:
        """``payload`` as a blob for a service call: by reference to the artifact ``name`` (written here unless
        ``stored``) when it is large and the services can read the store, else inline. A 1080p demo made a 29 MB JSON
        request inline; by reference a request carries a URI of ~100 bytes and the service reads the shared volume."""
        if (not self.settings.blobs_by_reference or not self.artifacts.shared_by_uri
                or len(payload) <= self.settings.blob_inline_max_bytes):
            return Blob.from_bytes(payload, media_type)
        if not stored:
            await asyncio.to_thread(self.artifacts.put, self.id, name, payload)
        return Blob(media_type=media_type, uri=self.artifacts.uri(self.id, name))

    async def put_artifacts(self, items: dict[str, bytes]) -> None:
        """Store files, then link them from the job record in one update."""

        def write() -> None:
            for name, payload in items.items():
                self.artifacts.put(self.id, name, payload)

        await asyncio.to_thread(write)
        urls = {name: f"/v1/jobs/{self.id}/artifacts/{name}" for name in items}
        if any(self.job.artifacts.get(n) != u for n, u in urls.items()):
            await self.update(lambda j: j.artifacts.update(urls), ("artifact", {"names": sorted(urls), "urls": urls}))

    # ------------------------------------------------------------ service calls

    async def call(self, service: str, method: str, path: str, body: BaseModel | None, model: type[M],
                   key: str | None = None, timeout_s: float | None = None) -> M:
        """One service call, parsed into ``model``; ``key`` makes its Idempotency-Key stable across retries.
        ``timeout_s``: how long the work may take (a ``StageDeadlines`` entry), else ``service_timeout_s``."""
        client, headers = self._client(service)
        idem = f"{self.id}:{key}" if key else None
        return await self._within_budget(service, timeout_s, lambda deadline, per_call: client.call(
            method, path, body, model, deadline=deadline, timeout_s=per_call, idempotency_key=idem, headers=headers,
            retry_timeouts=False))

    async def raw(self, service: str, method: str, path: str, params: dict[str, Any] | None = None) -> tuple[bytes, str]:
        """A call whose answer is bytes (a video): (body, content type)."""
        client, headers = self._client(service)
        resp = await self._within_budget(service, None, lambda deadline, per_call: client.request(
            method, path, params=params, deadline=deadline, timeout_s=per_call, headers=headers, retry_timeouts=False))
        return resp.content, resp.headers.get("content-type", "")

    def _client(self, service: str) -> tuple[ServiceClient, dict[str, str]]:
        """The service's client; for the robot, the one this job holds, with its lease token on every call."""
        if service != "robot":
            return self.clients.clients[service], {}
        if self.robot_lease is None:
            raise RuntimeError("a robot call before the job holds a robot's lease")
        return self.clients.robots[self.robot_lease.robot], {LEASE_TOKEN_HEADER: str(self.robot_lease.token)}

    async def _within_budget(self, service: str, timeout_s: float | None,
                             send: Callable[[float, float], Awaitable[Any]]) -> Any:
        """One call given ``timeout_s`` for its work (capped by the job's deadline). Slower than that, the job fails
        ``deadline_exceeded`` (not retryable: the same work would time out again, and the service stops it when the
        connection closes). Down (unreachable, 5xx, 429): retried with backoff within the retry budget, then the job
        fails ``service_unavailable`` (retryable). A 4xx fails the stage with the service's message.
        """
        remaining = max(0.0, self.remaining_s())
        per_call = max(0.001, min(timeout_s or self.settings.service_timeout_s, remaining))
        job_end = time.monotonic() + remaining
        down_end = time.monotonic() + min(self.settings.service_retry_budget_s, remaining)  # how long it may be down
        delay = 0.1
        while True:
            try:
                return await send(min(time.monotonic() + per_call, job_end), per_call)
            except ServiceTimedOut as exc:
                raise JobFailed(JobError(
                    code=CoordinatorCode.DEADLINE_EXCEEDED, message=f"{service} did not answer in time: "
                    f"{exc.call}: {exc.message}", stage=self.stage_name, retryable=False, service=service,
                    details={"timeout_s": round(per_call, 3)},
                )) from exc
            except ServiceUnavailable as exc:
                if time.monotonic() + delay >= down_end:
                    raise JobFailed(JobError(
                        code=CoordinatorCode.SERVICE_UNAVAILABLE, message=f"{service} is unavailable: {exc.call}: {exc.message}",
                        stage=self.stage_name, retryable=True, service=service,
                    )) from exc
                await asyncio.sleep(delay)
                delay = min(2.0, delay * 2)
            except ServiceRejected as exc:
                raise JobFailed(JobError(
                    code=exc.code or CoordinatorCode.SERVICE_REJECTED, message=f"{service} {exc.call}: {exc.message}",
                    stage=self.stage_name, retryable=False, service=service, details=exc.details or {},
                )) from exc
