"""Workers: take jobs from the Redis Stream queue (consumer group), hold a lease while running them, reclaim the jobs
of dead workers (XAUTOCLAIM after the lease), and send too-often-delivered jobs to the dead-letter list. A job runs
only while it holds its robot's lease (``robots.py``): until then it waits in that robot's line.

Workers run as coroutines inside the API process (``COORDINATOR_WORKERS``) or as ``python -m sm_coordinator worker``
processes; any number of them, on any number of hosts, can share one Redis.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
import uuid

from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import ResponseError
from redis.exceptions import TimeoutError as RedisTimeoutError
from supermimic.artifacts import ArtifactStore
from supermimic.contracts import JobError, JobPublic
from supermimic.contracts.errors import CoordinatorCode

from .context import JobCancelled, JobContext, JobFailed, ServiceClients
from .pipeline import run_job
from .recording import Recorder
from .robots import RobotLease, RobotLeases, hold_robot
from .settings import Settings
from .store import GROUP, TERMINAL, JobStore, connect

log = logging.getLogger("coordinator.worker")


class Worker:
    def __init__(self, settings: Settings, store: JobStore, artifacts: ArtifactStore, clients: ServiceClients,
                 name: str | None = None):
        self.settings, self.store, self.artifacts, self.clients = settings, store, artifacts, clients
        self.name = name or f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._stopping = asyncio.Event()
        self._lost: set[str] = set()  # jobs whose lease this worker lost while running them
        self.robot_leases = RobotLeases(store.r, store.p, settings.robot_lease_s)
        self._robots: dict[str, RobotLease] = {}  # job id -> the robot lease it holds
        self._robot_lost: set[str] = set()  # jobs whose robot lease lapsed to another job while they ran
        self.completed = 0

    def stop(self) -> None:
        self._stopping.set()

    async def run(self) -> None:
        """Claim and run jobs until stopped. Redis going away only pauses the loop."""
        await self.store.ensure_group()
        while not self._stopping.is_set():
            try:
                await self.run_once()
            except asyncio.CancelledError:
                raise
            except (RedisConnectionError, RedisTimeoutError, OSError) as exc:
                log.warning("redis unavailable, retrying", extra={"fields": {"error": str(exc)}})
                await asyncio.sleep(0.5)
            except ResponseError as exc:
                if "NOGROUP" in str(exc) or "UNBLOCKED" in str(exc):  # the queue was deleted (flushed)
                    await self.store.ensure_group()
                else:
                    log.exception("worker loop error")
                    await asyncio.sleep(0.5)
            except Exception:
                log.exception("worker loop error")
                await asyncio.sleep(0.5)

    async def run_once(self) -> bool:
        """Reclaim one expired delivery, else read one new one; run it. True when a job was handled."""
        r, q = self.store.r, self.store.queue
        lease_ms = int(self.settings.lease_s * 1000)
        claimed = await r.xautoclaim(q, GROUP, self.name, min_idle_time=lease_ms, start_id="0-0", count=1)
        messages = claimed[1] if claimed else []
        if not messages:
            got = await r.xreadgroup(GROUP, self.name, {q: ">"}, count=1, block=self.settings.block_ms)
            messages = got[0][1] if got else []
        handled = False
        for msg_id, fields in messages:
            if fields is None:  # deleted entry
                await r.xack(q, GROUP, msg_id)
                continue
            await self.handle(msg_id, fields["job_id"])
            handled = True
        await self.expire_old_jobs()
        return handled

    async def handle(self, msg_id: str, job_id: str) -> None:
        r, q = self.store.r, self.store.queue
        job = await self.store.get(job_id)
        if job is None or job.status in TERMINAL:
            await self._done(msg_id)
            return
        pending = await r.xpending_range(q, GROUP, min=msg_id, max=msg_id, count=1)
        deliveries = int(pending[0]["times_delivered"]) if pending else 1
        if deliveries > self.settings.max_deliveries:
            await self._finish(job_id, "failed", error=JobError(
                code=CoordinatorCode.TOO_MANY_DELIVERIES,
                message=f"job was delivered {deliveries} times (limit {self.settings.max_deliveries}); "
                        "its workers kept dying, so it was moved to the dead-letter list",
                stage=job.stage, retryable=True))
            await self.store.dead_letter(job_id)
            await self._done(msg_id)
            return
        if not await self.store.acquire_lease(job_id, self.name, self.settings.lease_s):
            return  # a live worker holds it; the delivery stays pending
        task = asyncio.create_task(self._run(job))
        renew = asyncio.create_task(self._keep_lease(job_id, msg_id, task))
        try:
            await task
        except asyncio.CancelledError:
            if job_id in self._robot_lost:
                self._robot_lost.discard(job_id)
                log.error("robot lease lost mid-job; the job stops", extra={"fields": {"job": job_id}})
                await self._finish(job_id, "failed", error=JobError(
                    code=CoordinatorCode.ROBOT_LEASE_LOST, retryable=True, message="the job's lease on its robot "
                    "lapsed and went to another job (this worker stalled past robot_lease_s); it stopped"))
            elif job_id not in self._lost:
                task.cancel()
                raise  # this worker is shutting down; the job is reclaimed after its lease
            else:
                self._lost.discard(job_id)
                log.warning("lease lost; another worker owns the job now", extra={"fields": {"job": job_id}})
                return
        finally:
            renew.cancel()
        await self._done(msg_id)
        await self.store.release_lease(job_id, self.name)
        self.completed += 1

    async def _done(self, msg_id: str) -> None:
        """Ack and drop the delivery, so the queue stream holds only jobs not yet finished."""
        async with self.store.r.pipeline(transaction=True) as pipe:
            pipe.xack(self.store.queue, GROUP, msg_id)
            pipe.xdel(self.store.queue, msg_id)
            await pipe.execute()

    async def _keep_lease(self, job_id: str, msg_id: str, task: asyncio.Task) -> None:
        """Renew the lease and reset the delivery's idle time, so XAUTOCLAIM leaves a live job alone."""
        r, q = self.store.r, self.store.queue
        while not task.done():
            await asyncio.sleep(min(self.settings.lease_s, self.settings.robot_lease_s) / 3)
            try:
                if not await self.store.renew_lease(job_id, self.name, self.settings.lease_s):
                    self._lost.add(job_id)
                    task.cancel()
                    return
                await r.xclaim(q, GROUP, self.name, min_idle_time=0, message_ids=[msg_id], justid=True)
                robot = self._robots.get(job_id)
                if robot is not None and not await self.robot_leases.renew(robot):
                    self._robot_lost.add(job_id)
                    task.cancel()
                    return
            except (RedisConnectionError, RedisTimeoutError):
                continue

    async def _run(self, job: JobPublic) -> None:
        ctx = JobContext(job, self.store, self.artifacts, self.clients, self.settings)
        if await self.store.cancel_requested(job.id):
            await self._finish(job.id, "cancelled")
            return
        resumed = job.started_at is not None
        try:
            lease = await hold_robot(ctx, self.robot_leases, self.name, self.settings.robot_poll_s,
                                     self.settings.robot_wait_s)
        except JobCancelled:
            await self._finish(job.id, "cancelled")
            return
        except JobFailed as exc:
            await self._finish(job.id, "failed", error=exc.error)
            return
        self._robots[job.id] = lease
        try:
            await self._run_holding(ctx, lease, resumed)
        finally:
            self._robots.pop(job.id, None)
            try:
                await self.robot_leases.release(lease)
            except (RedisConnectionError, RedisTimeoutError):
                pass  # it lapses by itself after robot_lease_s

    async def _run_holding(self, ctx: JobContext, lease: RobotLease, resumed: bool) -> None:
        job = ctx.job

        def start(j: JobPublic) -> None:
            if j.status in ("queued", "waiting_for_robot"):
                j.status = "running"
            j.started_at = j.started_at or time.time()
            j.robot, j.queue_position = lease.robot, None

        await ctx.update(start, ("job", {"status": "running", "resumed": resumed, "worker": self.name,
                                         "robot": lease.robot, "lease_token": lease.token}))
        ctx.deadline_wall = (ctx.job.started_at or time.time()) + ctx.options.deadline_s
        if self.settings.recording:
            ctx.recording = await Recorder.open(ctx)
        status, error, result = "succeeded", None, None
        try:
            result = await asyncio.wait_for(run_job(ctx), timeout=max(1.0, ctx.remaining_s()))
        except JobCancelled:
            status = "cancelled"
        except JobFailed as exc:
            status, error, result = "failed", exc.error, exc.result
        except TimeoutError:
            status, error = "failed", JobError(
                code=CoordinatorCode.DEADLINE_EXCEEDED, message=f"job ran past its deadline of {ctx.options.deadline_s} s",
                stage=ctx.stage_name, retryable=True)
        except (RedisConnectionError, RedisTimeoutError, asyncio.CancelledError):
            # Not the job's fault (Redis went away, this worker is stopping, or its lease was lost): the job stays
            # pending and is reclaimed, with the recording it stored after its last attempt.
            ctx.recording.discard()
            raise
        except Exception as exc:
            log.exception("job crashed", extra={"fields": {"job": job.id}})
            status, error = "failed", JobError(
                code=CoordinatorCode.INTERNAL_ERROR, message=f"{type(exc).__name__}: {exc}", stage=ctx.stage_name)
        await ctx.recording.close(status, error)
        await self._finish(job.id, status, error=error, result=result)

    async def _finish(self, job_id: str, status: str, error: JobError | None = None, result=None) -> None:
        def mutate(j: JobPublic) -> None:
            j.status = status  # type: ignore[assignment]
            j.completed_at = time.time()
            j.error, j.result = error, result if result is not None else j.result
            if status == "succeeded":
                j.progress.percent = 100.0

        job = await self.store.update(job_id, mutate)
        await self.store.publish(job_id, "job_finished", {
            "status": status, "error": error.model_dump() if error else None,
            "result": job.result.model_dump() if job.result else None,
        })

    async def expire_old_jobs(self) -> None:
        """Retention: finished jobs past it are deleted with their artifacts."""
        for job_id in await self.store.expired(self.settings.retention_s):
            await asyncio.to_thread(self.artifacts.delete_namespace, job_id)
            await self.store.delete(job_id)


def preload(settings: Settings) -> None:
    """Import the trajectory module before taking jobs (it is slow to import)."""
    import importlib

    try:
        importlib.import_module(settings.trajectory_fn.partition(":")[0])
    except ImportError:
        log.warning("trajectory module not importable", extra={"fields": {"module": settings.trajectory_fn}})


def make_artifact_store(settings: Settings) -> ArtifactStore:
    # read_back: the coordinator decodes the observations and videos it passes to the services by reference
    return ArtifactStore(settings.artifact_root, s3_endpoint=settings.s3_endpoint, read_back=True)


async def serve_workers(settings: Settings, count: int | None = None) -> None:
    """`python -m sm_coordinator worker`: run workers in this process until interrupted."""
    from supermimic.service import configure_logging

    configure_logging("coordinator-worker", settings.log_level)
    r = connect(settings.redis_url)
    store = JobStore(r, settings.key_prefix, settings.events_maxlen)
    clients = ServiceClients(settings)
    artifacts = make_artifact_store(settings)
    workers = [Worker(settings, store, artifacts, clients) for _ in range(count or max(1, settings.workers))]
    await asyncio.to_thread(preload, settings)
    try:
        await asyncio.gather(*(w.run() for w in workers))
    finally:
        await clients.aclose()
        await r.aclose()
