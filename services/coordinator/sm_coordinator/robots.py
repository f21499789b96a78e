"""Robot leases: a job holds the robot it drives exclusively, from its first observation to its end.

One arm is one device, so two jobs must never interleave their motions on it, and a job must never plan on a scene
another job is changing. Each robot has, in Redis (``<p>`` is the key prefix, ``<r>`` the robot's name):

- ``<p>:robot:<r>:lease``   the holder ``{job, worker, token}``, with a TTL its worker renews while the job runs;
- ``<p>:robot:<r>:fence``   the fencing-token counter: every grant draws a new, larger token;
- ``<p>:robot:<r>:waiting`` the line, a sorted set of job ids by submission time;
- ``<p>:robot:<r>:waiter:<job>`` a waiter's heartbeat, so a waiter whose worker died leaves the line by itself.

The lease goes to the job at the head of the line when the robot is free. The token is registered with the robot
(``POST /v1/lease``) before the job's first command and sent with every command (``X-Lease-Token``); the robot
refuses motion under a token older than the newest it has seen. So a job whose lease lapsed and was granted to
another (its worker stalled, or was presumed dead) cannot move the arm any more, even while it still believes it
holds it. A job reclaimed by another worker draws a new token for the same reason.

A job names its robot (``JobOptions.robot``) or takes whichever of the coordinator's robots is free first.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass

import redis.asyncio as aioredis
from supermimic.contracts import JobError, JobPublic, LeaseGrant, LeaseState
from supermimic.contracts.errors import CoordinatorCode, RobotCode

from .context import JobCancelled, JobContext, JobFailed

# Grant the lease to ``job`` if it holds it already (a new token when another worker now runs the job), or if the
# robot is free and no live waiter is ahead; else join the line and answer the place in it (1: next).
_ACQUIRE = """
local job, worker, ttl, waiter = ARGV[1], ARGV[2], ARGV[4], ARGV[5]
local cur = redis.call('GET', KEYS[1])
if cur then
  local h = cjson.decode(cur)
  if h.job == job then
    if h.worker ~= worker then
      h.worker = worker
      h.token = redis.call('INCR', KEYS[2])
    end
    redis.call('SET', KEYS[1], cjson.encode(h), 'PX', ttl)
    redis.call('ZREM', KEYS[3], job)
    redis.call('DEL', waiter .. job)
    return {1, h.token}
  end
end
redis.call('ZADD', KEYS[3], 'NX', ARGV[3], job)
redis.call('SET', waiter .. job, worker, 'PX', ttl)
local ahead = 0
for _, m in ipairs(redis.call('ZRANGE', KEYS[3], 0, -1)) do
  if m == job then break end
  if redis.call('EXISTS', waiter .. m) == 1 then ahead = ahead + 1 else redis.call('ZREM', KEYS[3], m) end
end
if cur or ahead > 0 then return {0, ahead + 1} end
local token = redis.call('INCR', KEYS[2])
redis.call('SET', KEYS[1], cjson.encode({job = job, worker = worker, token = token}), 'PX', ttl)
redis.call('ZREM', KEYS[3], job)
redis.call('DEL', waiter .. job)
return {1, token}
"""
# Renew a held lease; take a lapsed one back only if no token was drawn since (nobody else was granted it).
_RENEW = """
local cur = redis.call('GET', KEYS[1])
if cur then
  local h = cjson.decode(cur)
  if h.job == ARGV[1] and h.worker == ARGV[2] and tonumber(h.token) == tonumber(ARGV[3]) then
    return redis.call('PEXPIRE', KEYS[1], ARGV[4])
  end
  return 0
end
if tonumber(redis.call('GET', KEYS[2]) or '0') == tonumber(ARGV[3]) then
  redis.call('SET', KEYS[1], cjson.encode({job = ARGV[1], worker = ARGV[2], token = tonumber(ARGV[3])}), 'PX', ARGV[4])
  return 1
end
return 0
"""
_RELEASE = """
local cur = redis.call('GET', KEYS[1])
if cur and tonumber(cjson.decode(cur).token) == tonumber(ARGV[1]) then return redis.call('DEL', KEYS[1]) end
return 0
"""
# The counter must stay above every token the robot has seen (Redis may have lost it, e.g. restarted without AOF).
_FLOOR = """
if tonumber(redis.call('GET', KEYS[1]) or '0') < tonumber(ARGV[1]) then redis.call('SET', KEYS[1], ARGV[1]) end
return 1
"""


@dataclass(frozen=True)
class RobotLease:
    robot: str
    token: int
    job_id: str
    worker: str

    @property
    def holder(self) -> str:
        return f"{self.job_id}/{self.worker}"


class RobotLeases:
    """The Redis side of the leases of every robot this coordinator drives."""

    def __init__(self, r: aioredis.Redis, prefix: str, ttl_s: float):
        self.r, self.p, self.ttl_ms = r, prefix, int(ttl_s * 1000)
        self._acquire = r.register_script(_ACQUIRE)
        self._renew = r.register_script(_RENEW)
        self._release = r.register_script(_RELEASE)
        self._floor = r.register_script(_FLOOR)

    def _k(self, robot: str, kind: str) -> str:
        return f"{self.p}:robot:{robot}:{kind}"

    async def try_acquire(self, robot: str, job: JobPublic, worker: str) -> RobotLease | int:
        """The lease, or this job's place in the robot's line (1: next)."""
        granted, value = await self._acquire(
            keys=[self._k(robot, "lease"), self._k(robot, "fence"), self._k(robot, "waiting")],
            args=[job.id, worker, job.created_at, self.ttl_ms, self._k(robot, "waiter:")])
        return RobotLease(robot, int(value), job.id, worker) if int(granted) else int(value)

    async def renew(self, lease: RobotLease) -> bool:
        return bool(await self._renew(keys=[self._k(lease.robot, "lease"), self._k(lease.robot, "fence")],
                                      args=[lease.job_id, lease.worker, lease.token, self.ttl_ms]))

    async def release(self, lease: RobotLease) -> None:
        await self._release(keys=[self._k(lease.robot, "lease")], args=[lease.token])

    async def leave_line(self, robot: str, job_id: str) -> None:
        async with self.r.pipeline(transaction=True) as pipe:
            pipe.zrem(self._k(robot, "waiting"), job_id)
            pipe.delete(self._k(robot, "waiter:") + job_id)
            await pipe.execute()

    async def raise_floor(self, robot: str, token: int) -> None:
        await self._floor(keys=[self._k(robot, "fence")], args=[token])


async def hold_robot(ctx: JobContext, leases: RobotLeases, worker: str, poll_s: float, max_wait_s: float) -> RobotLease:
    """Wait in line for the job's robot (or any free one), then register the lease with the robot.

    While it waits the job is ``waiting_for_robot`` with its place in the line; a cancel ends the wait.
    """
    names = [ctx.options.robot] if ctx.options.robot else list(ctx.clients.robots)
    start, shown = time.monotonic(), None
    while True:
        if await ctx.store.cancel_requested(ctx.id):
            await asyncio.gather(*(leases.leave_line(n, ctx.id) for n in names))
            raise JobCancelled()
        lease, place = None, None
        for name in names:
            got = await leases.try_acquire(name, ctx.job, worker)
            if isinstance(got, RobotLease):
                lease = got
                break
            place = got if place is None else min(place, got)
        if lease is not None:
            await asyncio.gather(*(leases.leave_line(n, ctx.id) for n in names if n != lease.robot))
            if await _register(ctx, leases, lease):
                return lease
            continue  # the robot knew a newer token than Redis: the counter was raised, draw again
        if place != shown:
            shown = place
            await ctx.update(_waiting(place), ("job", {"status": "waiting_for_robot", "place": place, "robots": names}))
        if time.monotonic() - start > max_wait_s:
            await asyncio.gather(*(leases.leave_line(n, ctx.id) for n in names))
            raise JobFailed(JobError(code=CoordinatorCode.ROBOT_WAIT_TIMEOUT, retryable=True,
                                     message=f"no robot of {names} was free within {max_wait_s:.0f} s",
                                     details={"robots": names, "place": place}))
        await asyncio.sleep(poll_s)


def _waiting(place: int | None) -> Callable[[JobPublic], None]:
    def mutate(job: JobPublic) -> None:
        if job.status in ("queued", "running", "waiting_for_robot"):
            job.status = "waiting_for_robot"
        job.queue_position = place

    return mutate


async def _register(ctx: JobContext, leases: RobotLeases, lease: RobotLease) -> bool:
    """Tell the robot the new token; False (and the counter raised) when the robot has seen a newer one."""
    ctx.robot_lease, ctx.stage_name = lease, "observe"  # the first contact with the robot
    try:
        await ctx.call("robot", "POST", "/v1/lease", LeaseGrant(token=lease.token, holder=lease.holder), LeaseState)
    except JobFailed as exc:
        ctx.robot_lease = None
        current = exc.details.get("current")
        if exc.error.code != RobotCode.STALE_LEASE or not isinstance(current, int):
            await leases.release(lease)
            raise
        await leases.raise_floor(lease.robot, current)
        await leases.release(lease)
        return False
    return True

