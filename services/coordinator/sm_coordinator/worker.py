"""Workers: take jobs from the Redis Stream queue (consumer group), hold a lease while running them, reclaim the jobs
of dead workers (XAUTOCLAIM after the lease), and send too-often-delivered jobs to the dead-letter list. A job runs
only while it holds its robot's lease (``robots.py``): until then it waits in that robot's line.

Workers run as coroutines inside the API process (``COORDINATOR_WORKERS``) or as ``python -m sm_coordinator worker``
processes; any number of them, on any number of hosts, can share one Redis.

Memory between jobs (``ProcessMemory``): a job's arrays (demo frames, imagined video, depth, clouds) take a worker
process from ~130 MB to over 1.5 GB. When the process's last job ends, the worker collects garbage, hands the
allocator's free pages back to the system (glibc ``malloc_trim(0)``, ``COORDINATOR_MALLOC_TRIM``), and records the
process's idle RSS in Redis at ``<p>:proc-memory:<host>:<pid>`` (JSON; see ``ProcessMemory.record``), which is what
`make soak` compares over a run: a worker's RSS with a job in hand says how big that job is, not whether it leaks.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import gc
import json
import logging
import os
import re
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Any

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

MEMORY_RECORD_TTL_S = 24 * 3600  # a dead process's idle-memory record goes away after a day


def rss_bytes(pid: int | str = "self") -> int | None:
    """Resident set size of a process (Linux ``/proc``), None where it cannot be read."""
    try:
        match = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    except OSError:
        return None
    return int(match.group(1)) * 1024 if match else None


def _libc_malloc_trim() -> Any:
    """glibc's ``malloc_trim``, or None on another C library (musl, macOS), where there is nothing to call."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


class ProcessMemory:
    """The memory of this process between jobs, shared by every worker it runs (RSS is per process).

    ``job_started``/``job_finished`` count the jobs in hand; when the last one ends, ``release`` collects garbage
    and, with ``trim``, returns the allocator's free pages to the system, then measures the process idle. The
    measurement is kept (``last``) and written to Redis by the worker (``record``)."""

    def __init__(self, trim: bool = True):
        self.trim, self.busy, self.jobs = trim, 0, 0
        self._malloc_trim = _libc_malloc_trim() if trim else None
        self.last: dict[str, Any] | None = None

    def job_started(self) -> None:
        self.busy += 1

    def job_finished(self) -> bool:
        """Count one job as done; True when the process now holds none (time to ``release``)."""
        self.busy, self.jobs = max(0, self.busy - 1), self.jobs + 1
        return self.busy == 0

    def release(self) -> dict[str, Any]:
        """Collect garbage, trim the heap (when enabled and glibc), and measure: blocking, run it off the loop."""
        gc.collect()
        before = rss_bytes()
        trimmed = bool(self._malloc_trim(0)) if self._malloc_trim is not None else None
        self.last = {
            "host": socket.gethostname(), "pid": os.getpid(), "t": time.time(), "jobs": self.jobs,
            "idle_rss_bytes": rss_bytes(), "rss_before_trim_bytes": before, "malloc_trim": trimmed,
            "gc_objects": len(gc.get_objects()), "allocated_blocks": sys.getallocatedblocks(),
            "modules": len(sys.modules),  # code loaded so far: a job's first lazy imports are not growth
        }
        return self.last

    def key(self, prefix: str) -> str:
        return f"{prefix}:proc-memory:{socket.gethostname()}:{os.getpid()}"

    async def record(self, r: Any, prefix: str) -> None:
        """Write the last idle measurement to Redis (``key``), for `make soak` and anyone watching the workers."""
        if self.last is not None:
            await r.set(self.key(prefix), json.dumps(self.last), ex=MEMORY_RECORD_TTL_S)


_PROCESS_MEMORY: ProcessMemory | None = None


def process_memory(settings: Settings) -> ProcessMemory:
    """The one ``ProcessMemory`` of this process (made on first use with ``settings.malloc_trim``)."""
    global _PROCESS_MEMORY
    if _PROCESS_MEMORY is None:
        _PROCESS_MEMORY = ProcessMemory(trim=settings.malloc_trim)
    return _PROCESS_MEMORY


class Worker:
    def __init__(self, settings: Settings, store: JobStore, artifacts: ArtifactStore, clients: ServiceClients,
                 name: str | None = None, memory: ProcessMemory | None = None):
        self.settings, self.store, self.artifacts, self.clients = settings, store, artifacts, clients
        self.memory = memory or process_memory(settings)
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
        if self.memory.last is None and self.memory.busy == 0:  # the idle baseline, before any job
            await self._release_memory()
        else:  # another worker of this process measured it: this one's store gets the record too
            await self._record_memory()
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
        self.memory.job_started()
        try:
            await self._handle_leased(msg_id, job)
        finally:
            idle = self.memory.job_finished()
        if idle:  # not on the way out of a cancelled (shutting down) worker
            await self._release_memory()

    async def _handle_leased(self, msg_id: str, job: JobPublic) -> None:
        job_id = job.id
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

    async def _release_memory(self) -> None:
        """This process holds no job now: give its free memory back and record its idle RSS (``ProcessMemory``)."""
        idle = await asyncio.to_thread(self.memory.release)
        log.info("idle memory", extra={"fields": {k: v for k, v in idle.items() if k not in ("host", "t")}})
        await self._record_memory()

    async def _record_memory(self) -> None:
        try:
            await self.memory.record(self.store.r, self.store.p)
        except (RedisConnectionError, RedisTimeoutError, OSError):
            pass  # a record is written again after the next job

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
