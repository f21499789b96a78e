"""Robot backends: `sim` (robosuite/MuJoCo, `backends.sim`) and `xarm` (hardware, `backends.xarm`), each a `Robot`
wrapped by `SafetyLayer`."""

from __future__ import annotations

import fcntl
from pathlib import Path
from typing import IO

from supermimic.contracts import Box3D, SafetyLimits

from sm_robot.demo.serve import DemoRenderer
from sm_robot.robot import CommandFence, Robot, SafetyLayer
from sm_robot.settings import Settings


def safety_limits(settings: Settings, table_z: float) -> SafetyLimits:
    return SafetyLimits(workspace=Box3D(frame="base", min=settings.workspace_min, max=settings.workspace_max),
                        min_height=settings.min_height, table_z=table_z, max_speed=settings.max_speed,
                        max_acceleration=settings.max_acceleration, max_gripper_width=settings.max_gripper_width)


class RobotService:
    """What the app holds: the safety-wrapped robot, built in ``load()`` (the sim build takes seconds), and in
    simulation the demo renderer (``POST /v1/demos``; ``None`` on hardware).

    One arm is one device: the service holds an exclusive lock beside its fence store for as long as it runs, so a
    second robot service on the same store (a second replica, a stray process) refuses to start instead of driving
    the same arm with a fence of its own.
    """

    def __init__(self, settings: Settings):
        if settings.backend not in ("sim", "xarm"):
            raise ValueError(f"ROBOT_BACKEND must be 'sim' or 'xarm', got {settings.backend!r}")
        self.settings = settings
        self.name = settings.backend
        self.robot: SafetyLayer | None = None
        self.demos: DemoRenderer | None = None
        self._device_lock = hold_device_lock(Path(settings.fence_path))

    def load(self) -> None:
        s = self.settings
        inner: Robot
        relay = None
        if s.backend == "sim":
            from sm_robot.backends.sim import SimRobot

            inner = SimRobot(s.task, s.seed, s.scene, s.width, s.height, s.gl)
            self.demos = DemoRenderer(s.demo_cache)
            if s.sim_reset_per_job:
                def relay() -> None:
                    inner.reset(s.task, s.seed, s.scene)
        else:
            from sm_robot.backends.xarm import XArm7Robot

            inner = XArm7Robot.from_settings(s)
        self.robot = SafetyLayer(inner, safety_limits(s, inner.table_z), CommandFence(Path(s.fence_path)),
                                 require_lease=s.require_lease, on_new_job=relay)

    def warmup(self) -> None:
        assert self.robot is not None
        self.robot.observe()

    def close(self) -> None:
        if self.demos is not None:
            self.demos.close()
        if self.robot is not None:
            self.robot.stop()
            self.robot.fence.close()
        self._device_lock.close()  # the lock goes with the file descriptor (and with the process, if it dies)


def hold_device_lock(fence_path: Path) -> IO[bytes]:
    """An exclusive, non-blocking lock on ``<fence>.lock``; RuntimeError when another process holds it."""
    lock_path = fence_path.with_name(fence_path.name + ".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    handle = lock_path.open("a+b")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise RuntimeError(f"another robot service holds {lock_path}: one arm is driven by one robot service, "
                           "so this one does not start") from None
    return handle
