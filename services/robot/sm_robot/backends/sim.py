"""Simulation backend: `SimWorld` behind the `Robot` interface. Motion runs in a worker thread so `stop()` can set
the flag the control loop checks every step."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from supermimic.codec import depth_blob, image_blob
from supermimic.contracts import (
    Evaluation,
    ExecuteCommand,
    ExecuteResult,
    Observation,
    RobotState,
    Transform,
)
from supermimic.contracts.errors import RobotCode
from supermimic.service import ServiceError

from sm_robot.robot import Robot
from sm_robot.sim.world import DISPLACEMENT_LIMIT_M, SimWorld


class SimRobot(Robot):
    def __init__(self, task: str, seed: int = 0, scene: str = "robot", width: int = 640, height: int = 480,
                 gl: str = "auto"):
        # Every MuJoCo call runs on this one thread: an EGL context is current in the thread that made it.
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim")
        self.world = self._worker.submit(SimWorld, task, seed, scene, width, height, gl).result()
        self.table_z = self.world.table_z
        self._lock = threading.RLock()
        self._moving = False
        self._seq = 0
        self.safety = None

    def observe(self) -> Observation:
        return self._worker.submit(self._observe).result()

    def _observe(self) -> Observation:
        with self._lock:
            rgb, depth = self.world.render_rgbd()
            state = self.world.robot_state(moving=self._moving)
            cam = self.world.camera
            self._seq += 1
            return Observation(rgb=image_blob(rgb), depth=depth_blob(depth), K=cam.K,
                               T_base_cam=Transform.from_array(cam.T_base_cam), robot_state=state,
                               timestamp=self.world.sim_time, seq=self._seq)

    def execute(self, command: ExecuteCommand) -> ExecuteResult:
        future = self._worker.submit(self._run, command)
        return future.result()

    def _monitor(self, world: SimWorld) -> str | None:
        if self.safety is None:
            return None
        return self.safety.joint_violation(world.joint_positions())

    def _run(self, cmd: ExecuteCommand) -> ExecuteResult:
        accel = self.safety.limits().max_acceleration if self.safety is not None else 2.0
        speed = cmd.max_speed or 0.4
        t0 = time.perf_counter()
        with self._lock:
            self._moving = True
            try:
                rep = self.world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints,
                                                approach_height=cmd.approach_height, lift_height=cmd.lift_height,
                                                retreat_height=cmd.retreat_height, speed=speed, accel=accel,
                                                monitor=self._monitor, label=cmd.command_id)
            finally:
                self._moving = False
            state = self.world.robot_state()
        return ExecuteResult(command_id=cmd.command_id, status=rep.status, reached=rep.reached,
                             grasp_detected=rep.grasp_detected, contact_lost=rep.contact_lost, message=rep.message,
                             duration_s=time.perf_counter() - t0, sim_time_s=rep.sim_time_s, final_state=state,
                             grip_width_closed=rep.grip_width_closed, grip_width_min_carry=rep.grip_width_min_carry,
                             release_position=rep.release_position)

    def stop(self) -> None:
        self.world.stop_event.set()
        if not self._moving:
            self.world.stop_event.clear()

    def state(self) -> RobotState:
        # No lock: reading proprioception while moving is what a real controller allows.
        return self.world.robot_state(moving=self._moving)


    def reset(self, task: str, seed: int, scene: str = "robot") -> None:
        if self._moving:
            raise ServiceError(409, RobotCode.BUSY, "cannot reset while moving")
        self._worker.submit(self._reset, task, seed, scene).result()

    def _reset(self, task: str, seed: int, scene: str) -> None:
        with self._lock:
            if task == self.world.task.name and scene == self.world.scene:
                self.world.reset(seed)
            else:
                try:
                    world = SimWorld(task, seed, scene, self.world.width, self.world.height)
                except ValueError as exc:
                    raise ServiceError(404, RobotCode.UNKNOWN_TASK, str(exc), {"task": task}) from exc
                self.world = world
                self.table_z = world.table_z

    def evaluation(self) -> Evaluation:
        return self._worker.submit(self._evaluation).result()

    def _evaluation(self) -> Evaluation:
        with self._lock:
            motions = self.world.motion_evaluations()
            return Evaluation(task=self.world.task.name, seed=self.world.seed, subtasks=self.world.evaluate(),
                              motions=motions, displaced=sorted({o for m in motions for o in m.displaced}),
                              off_table=self.world.off_table(), displacement_limit_m=DISPLACEMENT_LIMIT_M)

    def joint_limits(self) -> np.ndarray:
        return self.world.joint_limits
