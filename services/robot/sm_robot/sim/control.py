"""The arm's control: proprioception, the operational-space controller (OSC, through robosuite) with an integral
term, straight-line moves with a trapezoidal speed profile, joint-space homing, and the pick-and-place motion
primitive built on them. Base frame, metres, seconds."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from sm_robot.robot import TRANSIT_MIN_RISE_M
from sm_robot.sim.rotations import TOP_DOWN, mat_to_quat, quat_to_mat, rotation_error, slerp_mat
from sm_robot.sim.scene import Scene
from supermimic.contracts import RobotState

# Home posture: gripper pointing down, grip point at about (0.27, 0, table + 0.48), behind the workspace so the arm
# hides nothing. The elbow stays bent (0.85 rad): the lower, closer home used before left the elbow nearly straight,
# and OSC then stalled near that singularity on the way to far-forward, low grasps.
HOME_Q = np.array([0.0, -0.7, 0.0, 0.85, 0.0, 1.55, 0.0])
HOME_POS = np.array([0.27, 0.0, 0.48])  # nominal; the controller uses the exact forward kinematics of HOME_Q
DT = 0.05  # control period, s (robosuite control_freq 20 Hz)
POST_MOTION_SETTLE_S = 0.5  # the arm holds still at home this long after a motion before it reports done
OSC_STEP = 0.05  # OSC delta action of 1.0 in metres (BASIC config output_max)
OSC_ROT_STEP = 0.5  # rad
KI_POS = 3.0  # 1/s, integral gain on the grip point position error
# The fingers open only this near the commanded release point (m). Farther, the object is not let go there: the arm
# had lost its path (held-out tidy_up 2414: the OSC drifted 35 cm off the carry towards the base, released the eraser
# there, and it fell off the table), so it sets the object back down where it picked it up ("not_reached").
RELEASE_TOL_M = 0.03

Monitor = Callable[["ArmController"], str | None]  # a limit violation seen at a control step, or None


@dataclass
class MotionReport:
    """What one pick-and-place did; the service turns it into an ExecuteResult."""

    status: str = "completed"  # completed | grasp_failed | contact_lost | limit_hit | not_reached | stopped
    reached: bool = True
    grasp_detected: bool = False
    contact_lost: bool = False
    message: str = ""
    sim_time_s: float = 0.0
    log: list[str] = field(default_factory=list)
    grip_width_closed: float | None = None  # finger opening right after closing, m
    grip_width_min_carry: float | None = None  # smallest opening while carrying, m
    release_position: list[float] | None = None  # grip point when the fingers opened, base frame, m


def _part_name(scene: Scene, geom: int) -> str:
    """The robot body a geom belongs to, without robosuite's prefixes (``link5``, ``left_inner_finger``, ...)."""
    m = scene.mj
    name = m.mj_id2name(scene.model, m.mjtObj.mjOBJ_BODY, int(scene.model.geom_bodyid[geom])) or f"geom{geom}"
    for prefix in ("robot0_", "gripper0_right_", "gripper0_", "mount0_"):
        name = name.removeprefix(prefix)
    return name


class MotionAborted(Exception):
    def __init__(self, status: str, message: str):
        super().__init__(message)
        self.status, self.message = status, message


class ArmController:
    """Drives the scene's xArm7. ``stop_event`` aborts a motion at its next control step."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.stop_event = threading.Event()
        self.grip_cmd = -1.0
        self._integral = np.zeros(3)
        self._substeps = int(round(scene.env.control_timestep / scene.env.model_timestep))
        robot = scene.robot
        self._robot_q = np.concatenate([scene.arm_qpos, np.asarray(robot._ref_gripper_joint_pos_indexes["right"])])
        self._robot_v = np.concatenate([scene.arm_qvel, np.asarray(robot._ref_gripper_joint_vel_indexes["right"])])
        # Scorer's record only (the pipeline never reads it): which part touched which object, in which phase.
        self.phase = "idle"
        self.touches: dict[str, set[str]] = {}
        self._touch_held: str | None = None
        self._geom_owner = {int(g): n for n, gs in scene.object_geoms.items() for g in gs}
        self._robot_part = {int(g): _part_name(scene, int(g)) for g in scene.robot_geoms}

    def record_home(self) -> None:
        """Hold the arm still once in ``HOME_Q`` and record that joint state: every reset starts from it, so an
        episode depends on its seed only, never on what earlier episodes left behind (a wrist twisted by 2 pi, an arm
        pushed off its posture)."""
        s = self.scene
        s.data.qpos[s.arm_qpos] = HOME_Q
        s.data.qvel[s.arm_qvel] = 0.0
        s.mj.mj_forward(s.model, s.data)
        self._home_p = self.ee_pose()[0]
        s.robot.composite_controller.update_state()
        s.robot.composite_controller.reset()
        self.settle(0.3)
        self._home_state = (s.data.qpos[self._robot_q].copy(), s.data.ctrl.copy())

    def restore_home_state(self) -> None:
        """Put the arm and gripper back in the joint state recorded by ``record_home`` (kinematically, at rest)."""
        s = self.scene
        qpos, ctrl = self._home_state
        s.data.qpos[self._robot_q] = qpos
        s.data.qvel[self._robot_v] = 0.0
        s.data.qacc_warmstart[:] = 0.0
        s.data.ctrl[:] = ctrl
        s.robot.gripper["right"].current_action = np.full(s.robot.gripper["right"].dof, -1.0)
        self._integral[:] = 0
        s.mj.mj_forward(s.model, s.data)
        s.robot.composite_controller.update_state()
        s.robot.composite_controller.reset()

    # ------------------------------------------------------------ proprioception

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Grip point position and rotation matrix in the base frame."""
        s = self.scene
        p = s.to_base(s.data.site_xpos[s.grip_site])
        r = s.T_base_world[:3, :3] @ s.data.site_xmat[s.grip_site].reshape(3, 3)
        return p, r

    def joint_positions(self) -> np.ndarray:
        return self.scene.data.qpos[self.scene.arm_qpos].copy()

    def finger_width(self) -> float:
        """Distance between the two finger pads' inner faces, m (pad centres minus pad thickness)."""
        s = self.scene
        left = s.data.geom_xpos[s.pad_geoms[0]].mean(axis=0)
        right = s.data.geom_xpos[s.pad_geoms[1]].mean(axis=0)
        return float(max(0.0, np.linalg.norm(left - right) - self._pad_thickness()))

    def _pad_thickness(self) -> float:
        m = self.scene.model
        return float(m.geom_size[self.scene.pad_geoms[0][0]][1] * 2 if m.geom_size.shape[1] > 1 else 0.0)

    def finger_axis(self) -> np.ndarray:
        s = self.scene
        left = s.data.geom_xpos[s.pad_geoms[0]].mean(axis=0)
        right = s.data.geom_xpos[s.pad_geoms[1]].mean(axis=0)
        d = s.T_base_world[:3, :3] @ (left - right)
        return d / max(np.linalg.norm(d), 1e-9)

    def pad_contacts(self) -> tuple[set[str], set[str]]:
        """Objects touched by the left and by the right finger pads (the real pad geoms, not robosuite's names)."""
        s = self.scene
        left, right = set(s.pad_geoms[0]), set(s.pad_geoms[1])
        owner = self._geom_owner
        touch_l, touch_r = set(), set()
        for i in range(s.data.ncon):
            c = s.data.contact[i]
            for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if a in left and b in owner:
                    touch_l.add(owner[b])
                if a in right and b in owner:
                    touch_r.add(owner[b])
        return touch_l, touch_r

    def held_object(self) -> str | None:
        touch_l, touch_r = self.pad_contacts()
        both = touch_l & touch_r
        return next(iter(both)) if both and self.finger_width() > 0.004 else None

    def robot_state(self, moving: bool = False, estopped: bool = False) -> RobotState:
        p, r = self.ee_pose()
        return RobotState(joint_positions=self.joint_positions().tolist(), ee_position=p.tolist(),
                          ee_quat=mat_to_quat(r).tolist(), gripper_width=self.finger_width(),
                          holding=self.held_object() is not None, moving=moving, estopped=estopped)

    @property
    def sim_time(self) -> float:
        return float(self.scene.data.time)

    # ------------------------------------------------------------ control

    def _control_step(self, target_p: np.ndarray, target_r: np.ndarray) -> None:
        """One 50 ms OSC step toward a target pose: PI on the grip point position, P on orientation."""
        p, r = self.ee_pose()
        err = target_p - p
        # Integral term: OSC sags 5-10 mm under gravity and a held object's weight; KI_POS pulls it out in ~0.3 s.
        self._integral = np.clip(self._integral + KI_POS * err * DT, -0.02, 0.02)
        delta = err + self._integral
        action = np.zeros(7)
        action[:3] = np.clip(delta / OSC_STEP, -1, 1)
        action[3:6] = np.clip(rotation_error(target_r, r) / OSC_ROT_STEP, -1, 1)
        action[6] = self.grip_cmd
        self._env_step(action)

    def _env_step(self, action: np.ndarray) -> None:
        """``env.step`` (lite physics) without robosuite's per-substep observables, reward and observation dict, which
        the simulator never reads: the same physics and controller calls, about a third less wall time."""
        env, sim = self.scene.env, self.scene.sim
        env.timestep += 1
        for i in range(self._substeps):
            sim.step1()
            self.scene.robot.control(action, policy_step=i == 0)
            sim.step2()
            self._log_touches()  # every physics step: a fast link's hit lasts a few milliseconds
        env.cur_time += env.control_timestep

    def _log_touches(self) -> None:
        """Scorer's record: every object a robot part, the held object or another object touches now, as
        ``phase: part`` (``part``: a robot body, ``held <object>`` or ``object <object>``)."""
        d = self.scene.data
        for i in range(d.ncon):
            c = d.contact[i]
            for a, b in ((int(c.geom1), int(c.geom2)), (int(c.geom2), int(c.geom1))):
                obj = self._geom_owner.get(a)
                if obj is None:
                    continue
                part = self._robot_part.get(b)
                other = self._geom_owner.get(b)
                if part is None and other is not None and other != obj:
                    part = f"{'held' if other == self._touch_held else 'object'} {other}"
                if part is not None:
                    self.touches.setdefault(obj, set()).add(f"{self.phase}: {part}")

    def start_touch_log(self) -> None:
        self.touches, self._touch_held, self.phase = {}, None, "idle"

    def _check(self, monitor: Monitor | None) -> None:
        if self.stop_event.is_set():
            raise MotionAborted("stopped", "stop requested")
        if monitor is not None:
            reason = monitor(self)
            if reason:
                raise MotionAborted("limit_hit", reason)

    def hold(self, steps: int, target_p=None, target_r=None, monitor: Monitor | None = None) -> None:
        p, r = self.ee_pose()
        tp = p if target_p is None else target_p
        tr = r if target_r is None else target_r
        for _ in range(steps):
            self._check(monitor)
            self._control_step(tp, tr)

    def move_to(self, goal, rot: np.ndarray, speed: float, accel: float, tol: float = 0.004,
                monitor: Monitor | None = None, settle_steps: int = 40, rot_tol: float | None = None) -> bool:
        """Move the grip point on a straight line with a trapezoidal speed profile; True when within ``tol`` (and,
        with ``rot_tol``, the orientation within ``rot_tol`` rad)."""
        goal = np.asarray(goal, dtype=float)
        start, r0 = self.ee_pose()
        dist = float(np.linalg.norm(goal - start))
        direction = (goal - start) / dist if dist > 1e-9 else np.zeros(3)
        s, v = 0.0, 0.0
        while s < dist:
            v = min(speed, v + accel * DT, math.sqrt(max(0.0, 2 * accel * (dist - s))) + accel * DT)
            s = min(dist, s + v * DT)
            frac = s / dist if dist > 0 else 1.0
            self._check(monitor)
            self._control_step(start + direction * s, slerp_mat(r0, rot, frac))
        def arrived() -> bool:
            p, r = self.ee_pose()
            if np.linalg.norm(p - goal) >= tol:
                return False
            return rot_tol is None or float(np.linalg.norm(rotation_error(rot, r))) < rot_tol

        for _ in range(settle_steps):
            if arrived():
                return True
            self._check(monitor)
            self._control_step(goal, rot)
        return arrived()

    def set_gripper(self, close: bool, steps: int = 12, monitor: Monitor | None = None) -> None:
        self.grip_cmd = 1.0 if close else -1.0
        self.hold(steps, monitor=monitor)

    def home(self, settle_only: bool = False, joints: bool = True) -> None:
        """Drive the grip point to the home pose (out of the camera's view of the workspace), then (``joints``) the
        joints back to ``HOME_Q``."""
        if settle_only:
            return
        self._integral[:] = 0
        goal = self._home_p
        here, r = self.ee_pose()
        if goal[2] - here[2] > TRANSIT_MIN_RISE_M:  # straight up first, then across above everything
            self.move_to([here[0], here[1], goal[2]], r, speed=0.6, accel=2.5, tol=0.03, settle_steps=5)
        self.move_to(goal, TOP_DOWN, speed=0.6, accel=2.5, tol=0.03, settle_steps=5)
        if joints:
            self.joint_home()

    def joint_home(self, duration: float = 1.5, kp: float = 120.0, kd: float = 15.0) -> None:
        """Joint-space PD (with gravity and Coriolis compensation) along a ramp to ``HOME_Q``.

        OSC controls only the grip point; its nullspace lets the wrist drift over a few motions until a joint rests
        on its limit, where the safety layer would refuse every later command. A real arm re-homes in joint space,
        and so does this one. The motion only moves joints towards the home posture, away from their limits.
        """
        s = self.scene
        act = np.asarray(s.robot._ref_arm_joint_actuator_indexes)
        lo, hi = s.sim.model.actuator_ctrlrange[act, 0], s.sim.model.actuator_ctrlrange[act, 1]
        q0 = s.data.qpos[s.arm_qpos].copy()
        steps = max(2, int(round(duration / DT)))
        for k in range(steps):
            self._check(None)
            target = q0 + (HOME_Q - q0) * min(1.0, (k + 1) / (0.75 * steps))
            for _ in range(self._substeps):
                s.sim.step1()
                q, qd = s.data.qpos[s.arm_qpos], s.data.qvel[s.arm_qvel]
                tau = kp * (target - q) - kd * qd + s.data.qfrc_bias[s.arm_qvel]
                s.data.ctrl[act] = np.clip(tau, lo, hi)
                s.sim.step2()
                self._log_touches()
            s.env.cur_time += s.env.control_timestep
        self._integral[:] = 0

    def settle(self, seconds: float) -> None:
        steps = max(1, int(round(seconds / DT)))
        if self.scene.robot_hidden:
            for _ in range(steps * 25):
                self.scene.sim.step()
            return
        self.hold(steps)

    def settle_until_still(self, max_seconds: float, speed: float) -> float:
        """Settle until every object moves slower than ``speed`` (m/s) or ``max_seconds`` passed; returns the
        simulated seconds spent."""
        t0 = self.sim_time
        while self.sim_time - t0 < max_seconds:
            self.settle(0.1)
            if all(self.scene.object_speed(n) < speed for n in self.scene.object_names):
                break
        return self.sim_time - t0

    def pick_and_place(self, grasp_pos, grasp_quat, waypoints, approach_height: float = 0.10,
                       lift_height: float = 0.12, retreat_height: float = 0.10, speed: float = 0.4, accel: float = 2.0,
                       monitor: Monitor | None = None) -> tuple[MotionReport, str | None]:
        """approach -> grasp -> lift -> follow waypoints -> release -> retreat -> home, with OSC; the fingers close on
        the object through contact. ``monitor(controller)`` runs every control step and returns a limit violation or
        None. Returns the report and the object the fingers held after closing, if any."""
        rep = MotionReport()
        t0 = self.sim_time
        g = np.asarray(grasp_pos, dtype=float)
        rot = quat_to_mat(grasp_quat)
        approach_dir = rot[:, 2]  # grip frame z points from the gripper into the object
        held: str | None = None
        try:
            self.grip_cmd = -1.0
            self._integral[:] = 0
            pre = g - approach_dir * approach_height
            # Settle above the object before descending: lateral error at the pre-grasp becomes a finger landing on it.
            # The fingers sit 4 cm off the axis: a wrist still turning during the descent sweeps them into the object.
            self.phase = "approach"
            here, _ = self.ee_pose()
            if here[2] - pre[2] > TRANSIT_MIN_RISE_M:  # across at this height, turning the wrist up here
                self.move_to([pre[0], pre[1], here[2]], rot, speed, accel, tol=0.02, monitor=monitor, settle_steps=5)
            self.move_to(pre, rot, speed, accel, tol=0.006, monitor=monitor, settle_steps=40, rot_tol=0.05)
            self.phase = "descend"
            rep.reached &= self.move_to(g, rot, min(speed, 0.15), accel, tol=0.008, monitor=monitor, settle_steps=15)
            self.phase = "close"
            self.set_gripper(True, steps=14, monitor=monitor)
            held = self._touch_held = self.held_object()
            rep.grasp_detected = held is not None
            rep.grip_width_closed = rep.grip_width_min_carry = self.finger_width()
            lift = g + np.array([0, 0, lift_height])
            self.phase = "lift"
            self.move_to(lift, rot, speed, accel, tol=0.02, monitor=monitor, settle_steps=5)
            if self.held_object() is None:
                raise MotionAborted("grasp_failed", "no object between the finger pads after closing and lifting")
            self.phase = "carry"
            for i, w in enumerate(waypoints):
                last = i == len(waypoints) - 1
                # Intermediate waypoints are via points (passed within 3 cm); the last one is where the release is.
                ok = self.move_to(np.asarray(w, dtype=float), rot, speed, accel, tol=0.01 if last else 0.03,
                                  monitor=monitor, settle_steps=25 if last else 3)
                rep.grip_width_min_carry = min(rep.grip_width_min_carry or np.inf, self.finger_width())
                if self.held_object() is None:
                    rep.contact_lost = True
                    raise MotionAborted("contact_lost", f"object slipped out of the gripper before waypoint {i}")
                if last:  # the others are via points: passed near, at speed, not stopped at
                    if not ok:  # once more, slowly, from where the arm is
                        ok = self.move_to(np.asarray(w, dtype=float), rot, min(speed, 0.15), accel, tol=0.01,
                                          monitor=monitor, settle_steps=60)
                    rep.reached &= ok
                    off = float(np.linalg.norm(self.ee_pose()[0] - np.asarray(w, dtype=float)))
                    if off > RELEASE_TOL_M:
                        raise MotionAborted("not_reached", f"the release point was not reached ({off * 1000:.0f} mm "
                                            f"off): the object was set back down where it was picked up")
            rep.release_position = self.ee_pose()[0].tolist()
            self.phase = "release"
            self.set_gripper(False, steps=10, monitor=monitor)
            self._touch_held = None
            p, _ = self.ee_pose()
            self.phase = "retreat"
            self.move_to(p + np.array([0, 0, retreat_height]), rot, speed, accel, tol=0.02, monitor=monitor,
                         settle_steps=5)
            self.phase = "home"
            self.home()
        except MotionAborted as exc:
            rep.status, rep.message = exc.status, exc.message
            if exc.status == "not_reached":
                rep.reached = False
                self._set_back(g, rot, lift_height, speed, accel)
            elif exc.status in ("grasp_failed", "contact_lost", "limit_hit"):
                self.grip_cmd = -1.0
                self.phase = "recover"
                self._leave(rot, speed, accel)
            elif exc.status == "stopped":
                self.stop_event.clear()
                self._freeze()
        if rep.status != "stopped":
            # a real arm's controller waits a moment at home before reporting done: a ball still rolls, a box still
            # tips, and the after-image should show where they come to rest (a fixed time, not the simulator's speeds)
            self.phase = "settle"
            self.settle(POST_MOTION_SETTLE_S)
        rep.sim_time_s = self.sim_time - t0
        return rep, held

    def _set_back(self, grasp: np.ndarray, rot: np.ndarray, lift_height: float, speed: float, accel: float) -> None:
        """After a carry that lost its path, still holding the object: up to the lift's height, back above where it
        was grasped, down to 1 cm above the grasp, open, then up and home (``_leave``). Best effort: a limit hit on
        the way ends the moves there, and the fingers open where the arm stopped."""
        self.phase = "recover"
        slow = min(speed, 0.15)  # the descent's speed: it carries the object, and may have lost its path once
        try:
            here, _ = self.ee_pose()
            above = grasp + np.array([0.0, 0.0, lift_height])
            self.move_to([here[0], here[1], max(here[2], above[2])], rot, slow, accel, tol=0.02, settle_steps=5)
            self.move_to(above, rot, slow, accel, tol=0.01, settle_steps=40)
            self.move_to(grasp + np.array([0.0, 0.0, 0.01]), rot, slow, accel, tol=0.008, settle_steps=25)
        except MotionAborted:
            pass
        self.set_gripper(False, steps=10)
        self._leave(rot, speed, accel)

    def _leave(self, rot: np.ndarray, speed: float, accel: float) -> None:
        """After a recovery's release: 5 cm up and home, best effort (a limit hit ends it where the arm is)."""
        self._touch_held = None
        try:
            p, _ = self.ee_pose()
            self.move_to(p + np.array([0, 0, 0.05]), rot, speed, accel, tol=0.02, settle_steps=5)
            self.home()
        except MotionAborted:
            pass

    def _freeze(self) -> None:
        """Hold where the arm is now (after a stop)."""
        for _ in range(3):
            self._control_step(*self.ee_pose())
