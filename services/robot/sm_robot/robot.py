"""The one robot interface, and the safety layer every backend sits behind.

``Robot`` is what the routes call. ``SafetyLayer`` wraps any backend: it checks every command against the
workspace box, the minimum height above the table, the speed limit and the joint limits, refuses (never clips) a
waypoint outside them, and fences command ids in a small persistent store so a command runs at most once, across
restarts too. The same store keeps the highest lease token seen: a motion under an older token is refused, so only
the job holding the robot's current lease can move the arm (``LeaseGrant``).
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path

import numpy as np
from supermimic.contracts import ExecuteCommand, ExecuteResult, LeaseState, Observation, RobotState, SafetyLimits
from supermimic.contracts.errors import RobotCode
from supermimic.service import ServiceError

log = logging.getLogger("robot.motion")

# Every backend's pick-and-place crosses the workspace at its home height (above every object) and goes down to the
# pre-grasp, and up from the retreat, vertically: a straight diagonal from home to the pre-grasp swept the open fingers
# through a tall object between them (tidy_up 1005: a finger clipped the milk carton on the way to the marker), a path
# no check saw; the vertical stroke above the pre-grasp is the column the grasp check clears.
TRANSIT_MIN_RISE_M = 0.03  # a vertical leg shorter than this is not split off


class Robot(ABC):
    """A robot body. Every method is safe to call at any time; ``execute`` may block for the motion's duration."""

    @abstractmethod
    def observe(self) -> Observation: ...

    @abstractmethod
    def execute(self, command: ExecuteCommand) -> ExecuteResult:
        """Run one pick-and-place (across at home's height, down to the approach, grasp, lift, waypoints, release,
        retreat, up, home) and report what happened."""

    @abstractmethod
    def stop(self) -> None:
        """Halt any motion at once; a running ``execute`` returns with status ``stopped``."""

    @abstractmethod
    def state(self) -> RobotState: ...

    def limits(self) -> SafetyLimits | None:
        """The limits enforced on every command. A backend leaves them to the ``SafetyLayer`` wrapping it (None)."""
        return None

    def reset(self, task: str, seed: int, scene: str = "robot") -> None:
        """Re-lay the scene (simulation only)."""
        raise ServiceError(409, RobotCode.RESET_UNSUPPORTED, "reset is only available in simulation")

    def joint_limits(self) -> np.ndarray | None:
        """(n, 2) joint ranges in radians, or None when unknown."""
        return None


class WaypointOutOfLimits(ServiceError):
    def __init__(self, index: int | str, limit: str, value, bound):
        super().__init__(422, RobotCode.WAYPOINT_OUT_OF_LIMITS, f"waypoint {index} violates {limit}: {value} (limit {bound})",
                         {"waypoint": index, "limit": limit, "value": value, "bound": bound})


class StaleLease(ServiceError):
    def __init__(self, token: int, current: LeaseState):
        super().__init__(409, RobotCode.STALE_LEASE, f"lease token {token} is superseded by {current.token} "
                         f"({current.holder or 'another holder'}): this caller no longer holds the robot",
                         {"token": token, "current": current.token, "holder": current.holder})


class CommandFence:
    """Seen command ids and their results, and the highest lease token accepted, in sqlite so a restarted service
    still refuses to repeat a motion or to obey a superseded lease."""

    def __init__(self, path: str | Path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("CREATE TABLE IF NOT EXISTS fence (id TEXT PRIMARY KEY, result TEXT)")
        self._db.execute("CREATE TABLE IF NOT EXISTS lease (one INTEGER PRIMARY KEY CHECK (one = 1), token INTEGER, "
                         "holder TEXT)")
        self._lock = threading.Lock()

    def lease(self) -> LeaseState:
        with self._lock:
            row = self._db.execute("SELECT token, holder FROM lease WHERE one = 1").fetchone()
        return LeaseState(token=row[0], holder=row[1] or "") if row else LeaseState(token=0)

    def admit(self, token: int, holder: str | None = None) -> LeaseState:
        """Accept ``token`` if no higher one was accepted before, raising the mark to it; the mark as it was when
        refused. ``holder`` names a newly registered lease (None keeps the name)."""
        with self._lock:
            row = self._db.execute("SELECT token, holder FROM lease WHERE one = 1").fetchone()
            current = LeaseState(token=row[0], holder=row[1] or "") if row else LeaseState(token=0)
            if token < current.token:
                raise StaleLease(token, current)
            if token == current.token and holder is None:
                return current  # the current lease's own command: nothing to write
            name = holder or ""
            self._db.execute("INSERT INTO lease (one, token, holder) VALUES (1, ?, ?) ON CONFLICT(one) DO UPDATE SET "
                             "token = excluded.token, holder = excluded.holder", (token, name))
            return LeaseState(token=token, holder=name)

    def get(self, command_id: str) -> ExecuteResult | None:
        with self._lock:
            row = self._db.execute("SELECT result FROM fence WHERE id = ?", (command_id,)).fetchone()
        if row is None:
            return None
        return ExecuteResult.model_validate(json.loads(row[0])) if row[0] else None

    def claim(self, command_id: str) -> bool:
        """Record the id before moving; False when it was already claimed (by this or an earlier process)."""
        with self._lock:
            try:
                self._db.execute("INSERT INTO fence (id, result) VALUES (?, '')", (command_id,))
                return True
            except sqlite3.IntegrityError:
                return False

    def record(self, result: ExecuteResult) -> None:
        with self._lock:
            self._db.execute("UPDATE fence SET result = ? WHERE id = ?", (result.model_dump_json(), result.command_id))

    def close(self) -> None:
        self._db.close()


class SafetyLayer(Robot):
    """Wraps a backend; no caller reaches the backend's motion except through these checks."""

    def __init__(self, inner: Robot, limits: SafetyLimits, fence: CommandFence, joint_margin: float = 0.02,
                 require_lease: bool = False, on_new_job: Callable[[], None] | None = None):
        self.inner, self._limits, self.fence, self.joint_margin = inner, limits, fence, joint_margin
        self.require_lease = require_lease  # refuse motion without a lease token (a deployment's setting)
        self.on_new_job = on_new_job  # called when a lease of another job than the last one's is registered
        self._exec_lock = threading.Lock()
        self._executing: str | None = None  # the command id the lock is held for
        inner.safety = self  # backends read joint checks and the acceleration limit from here

    # -- checks

    def check_point(self, index: int | str, p) -> None:
        lim = self._limits
        p = [float(v) for v in p]
        lo, hi = lim.workspace.min, lim.workspace.max
        for axis, name in enumerate("xyz"):
            if p[axis] < lo[axis]:
                raise WaypointOutOfLimits(index, f"workspace.min.{name}", p, lo[axis])
            if p[axis] > hi[axis]:
                raise WaypointOutOfLimits(index, f"workspace.max.{name}", p, hi[axis])
        if p[2] < lim.table_z + lim.min_height:
            raise WaypointOutOfLimits(index, "min_height", p, lim.table_z + lim.min_height)

    def check_command(self, cmd: ExecuteCommand) -> None:
        g = cmd.grasp
        self.check_point("grasp", g.position)
        if np.linalg.norm(g.quat) < 1e-6:
            raise ServiceError(422, RobotCode.INVALID_GRASP, "grasp quaternion has zero norm", {"field": "grasp.quat"})
        if g.width > self._limits.max_gripper_width + 1e-9:
            raise WaypointOutOfLimits("grasp", "max_gripper_width", g.width, self._limits.max_gripper_width)
        pre = list(np.asarray(g.position) + [0, 0, cmd.approach_height])
        self.check_point("approach", pre)
        self.check_point("lift", list(np.asarray(g.position) + [0, 0, cmd.lift_height]))
        for i, w in enumerate(cmd.waypoints):
            self.check_point(i, w)
        if cmd.max_speed is not None and cmd.max_speed > self._limits.max_speed:
            raise WaypointOutOfLimits("command", "max_speed", cmd.max_speed, self._limits.max_speed)

    def joint_violation(self, q) -> str | None:
        rng = self.inner.joint_limits()
        if rng is None:
            return None
        q = np.asarray(q)
        for j, (lo, hi) in enumerate(rng[: len(q)]):
            if lo < hi and not (lo + self.joint_margin <= q[j] <= hi - self.joint_margin):
                return f"joint {j} at {q[j]:.3f} rad outside [{lo:.3f}, {hi:.3f}] minus margin {self.joint_margin}"
        return None

    def check_lease(self, token: int | None) -> None:
        """A motion needs the current lease: a token at least the highest accepted (which it then becomes)."""
        if token is None:
            if self.require_lease:
                raise ServiceError(428, RobotCode.LEASE_REQUIRED, "motion needs the robot's lease: send X-Lease-Token "
                                   "with the token registered by POST /v1/lease")
            return
        self.fence.admit(token)

    def register_lease(self, token: int, holder: str) -> LeaseState:
        """``holder`` is ``<job>/<worker>``: a job taken over by another worker registers again as the same job."""
        before = self.fence.lease()
        state = self.fence.admit(token, holder)
        if self.on_new_job is not None and holder.split("/")[0] != before.holder.split("/")[0]:
            with self._exec_lock:
                self.on_new_job()
        return state

    # -- Robot

    def execute(self, command: ExecuteCommand, lease: int | None = None) -> ExecuteResult:
        self.check_lease(lease)
        seen = self.fence.get(command.command_id)
        if seen is not None:
            return seen.model_copy(update={"duplicate": True})
        self.check_command(command)
        if not self._exec_lock.acquire(blocking=False):
            if command.command_id != self._executing:
                raise ServiceError(409, RobotCode.BUSY, "another command is executing",
                                   {"command_id": command.command_id, "executing": self._executing})
            # the same command sent again while it runs (a client's retry): wait for it and answer with its result
            with self._exec_lock:
                seen = self.fence.get(command.command_id)
            if seen is None:
                raise ServiceError(409, RobotCode.IN_PROGRESS, "this command id was interrupted", {"command_id": command.command_id})
            return seen.model_copy(update={"duplicate": True})
        self._executing = command.command_id
        try:
            self.check_lease(lease)  # again under the lock: a lease registered meanwhile supersedes this one
            if not self.fence.claim(command.command_id):
                seen = self.fence.get(command.command_id)
                if seen is None:
                    raise ServiceError(409, RobotCode.IN_PROGRESS, "this command id is executing or was interrupted",
                                       {"command_id": command.command_id})
                return seen.model_copy(update={"duplicate": True})
            speed = min(command.max_speed or self._limits.max_speed, self._limits.max_speed)
            log.info("motion started", extra={"fields": {"command_id": command.command_id, "lease": lease}})
            result = self.inner.execute(command.model_copy(update={"max_speed": speed}))
            self.fence.record(result)
            log.info("motion ended", extra={"fields": {"command_id": command.command_id, "status": result.status}})
            return result
        finally:
            self._executing = None
            self._exec_lock.release()

    def observe(self) -> Observation:
        return self.inner.observe()

    def stop(self) -> None:
        self.inner.stop()

    def state(self) -> RobotState:
        return self.inner.state()

    def limits(self) -> SafetyLimits:
        return self._limits

    def reset(self, task: str, seed: int, scene: str = "robot") -> None:
        self.inner.reset(task, seed, scene)

    def joint_limits(self) -> np.ndarray | None:
        return self.inner.joint_limits()
