"""SimWorld: the simulated xArm7 tabletop, as a library other modules (service, demo renderer, tests) build on.

API (base frame = robot base, metres; quaternions (x, y, z, w)):

    world = SimWorld(task_spec_or_name, seed=0, scene="robot" | "demo", width=640, height=480, gl="auto")
    rgb, depth = world.render_rgbd()        # uint8 HxWx3, float32 HxW metres along the optical axis (0 = no return)
    world.camera.K                          # CameraIntrinsics (OpenCV: u right, v down, pixel centres at +0.5)
    world.camera.T_base_cam                 # 4x4 ndarray, maps camera-frame points to the base frame
    world.object_names, world.receptacle_names
    world.object_pose(name)                 # (pos[3], quat[4]) of an object or receptacle
    world.set_object_pose(name, pos, quat)  # kinematic placement (zero velocity), e.g. for the demo renderer
    world.object_bottom(name)               # height of an upright object's origin above its lowest point
    world.collision_corners(name)           # corners of the object's collision boxes, base frame
    world.settle(seconds)                   # run physics with the arm holding still
    world.settle_until_still(max_seconds)   # settle until every object is at rest (the scorer, before judging)
    world.receptacle_volume(name)           # Box3D of the opening volume used by the success predicate
    world.table_z                           # table surface height in the base frame
    world.hide_robot(True)                  # robot not rendered and not colliding; scene="demo" does this
    world.segmentation()                    # {name: bool HxW mask}: TESTS AND THE SCORER ONLY, never the pipeline
    world.evaluate()                        # [SubtaskEvaluation]: per-subtask success predicate, scorer only
    world.robot_state()                     # RobotState
    world.pick_and_place(...)               # approach -> grasp -> lift -> waypoints -> release -> retreat (OSC)

SimWorld is a thin façade over its parts, each a module of ``sm_robot.sim``:
- ``scene.Scene``: the built MuJoCo model, the base frame, who owns each body and geom, object poses;
- ``layout``: where a seed puts the receptacles and objects (``sample_layout``), and laying the scene out so;
- ``render``: the camera's mount and calibration, RGB, depth and segmentation renders;
- ``control.ArmController``: proprioception, the OSC controller, homing and the pick-and-place primitive;
- ``scoring.Scorer``: the success predicates and the per-motion record the benchmark's scorer reads.

``scene="demo"`` uses the task's demo table colour and a different seed offset, and hides the robot (the demo shows a
human hand).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from sm_robot.sim.control import (
    DT,
    HOME_POS,
    HOME_Q,
    KI_POS,
    OSC_ROT_STEP,
    OSC_STEP,
    POST_MOTION_SETTLE_S,
    ArmController,
    MotionAborted,
    MotionReport,
)
from sm_robot.sim.gl import select_gl
from sm_robot.sim.layout import lay_out, sample_layout
from sm_robot.sim.render import (
    CAMERA_EYE_BASE,
    CAMERA_FOVY_DEG,
    CAMERA_TARGET_BASE,
    SceneRenderer,
    SimCamera,
    camera_mount,
)
from sm_robot.sim.rotations import TOP_DOWN, mat_to_quat, quat_to_mat, rotation_error, top_down_quat, yaw_quat
from sm_robot.sim.scene import HIDDEN_GROUP, Scene
from sm_robot.sim.scoring import DISPLACEMENT_LIMIT_M, OFF_TABLE_DROP_M, Scorer
from sm_robot.tasks.spec import TaskSpec, load_task
from supermimic.contracts import Box3D, MotionEvaluation, RobotState, SubtaskEvaluation

__all__ = [
    "CAMERA_EYE_BASE", "CAMERA_FOVY_DEG", "CAMERA_TARGET_BASE", "DISPLACEMENT_LIMIT_M", "DT", "HIDDEN_GROUP",
    "HOME_POS", "HOME_Q", "KI_POS", "OFF_TABLE_DROP_M", "OSC_ROT_STEP", "OSC_STEP", "POST_MOTION_SETTLE_S", "TOP_DOWN",
    "MotionAborted", "MotionReport", "SimCamera", "SimWorld", "mat_to_quat", "quat_to_mat", "rotation_error",
    "sample_layout", "top_down_quat", "yaw_quat",
]

WorldMonitor = Callable[["SimWorld"], str | None]


class SimWorld:
    """One task's simulated scene. Not thread-safe: one caller at a time (the service holds a lock)."""

    def __init__(self, task: TaskSpec | str | Path, seed: int = 0, scene: str = "robot", width: int = 640,
                 height: int = 480, gl: str = "auto"):
        if scene not in ("robot", "demo"):
            raise ValueError(f"scene must be 'robot' or 'demo', got {scene!r}")
        self.gl_backend = select_gl(gl)  # before MuJoCo is first imported
        self.task = task if isinstance(task, TaskSpec) else load_task(task)
        self.scene, self.width, self.height = scene, width, height
        table_rgba = (self.task.demo_scene if scene == "demo" else self.task.robot_scene).table_rgba
        self.physics = Scene(self.task, table_rgba, camera_mount())
        self.renderer = SceneRenderer(self.physics, width, height)
        self.control = ArmController(self.physics)
        self.scorer = Scorer(self.physics)
        p = self.physics
        self.env, self.sim, self.model, self.data, self.robot = p.env, p.sim, p.model, p.data, p.robot
        self.table_z, self.joint_limits = p.table_z, p.joint_limits
        self.stop_event = self.control.stop_event
        self.camera = self.renderer.make_camera()
        self.control.record_home()
        self.reset(seed)
        if scene == "demo":
            self.hide_robot(True)

    # ------------------------------------------------------------ scene

    @property
    def object_names(self) -> list[str]:
        return self.physics.object_names

    @property
    def receptacle_names(self) -> list[str]:
        return self.physics.receptacle_names

    @property
    def robot_hidden(self) -> bool:
        return self.physics.robot_hidden

    def reset(self, seed: int) -> None:
        """Lay the scene out for ``seed`` (the scene's seed offset is added), put the arm back in its home joint state
        and let things settle. The same seed gives the same episode whatever ran before."""
        self.seed = seed
        self.sim_time0 = float(self.data.time)
        self.scorer.clear()
        lay_out(self.physics, sample_layout(self.task, self.task.scene_seed(seed, self.scene)))
        self.stop_event.clear()
        self.control.grip_cmd = -1.0
        self.control.restore_home_state()
        self.control.home(settle_only=self.robot_hidden, joints=False)  # the joints were just restored
        self.control.settle(0.3)

    def hide_robot(self, hidden: bool = True) -> None:
        """Hide the robot from renders and from collisions (demo scene), or restore it."""
        self.physics.hide_robot_geoms(hidden)
        self.renderer.hide_group()

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position and (x, y, z, w) quaternion of an object or receptacle in the base frame."""
        return self.physics.object_pose(name)

    def set_object_pose(self, name: str, pos, quat=(0.0, 0.0, 0.0, 1.0)) -> None:
        """Place an object kinematically (base frame), with zero velocity."""
        self.physics.set_object_pose(name, pos, quat)

    def object_speed(self, name: str) -> float:
        return self.physics.object_speed(name)

    def object_positions(self) -> dict[str, np.ndarray]:
        return self.physics.object_positions()

    def object_bottom(self, name: str) -> float:
        """Height of the upright object's origin above its lowest collision point, m."""
        return self.physics.object_bottom(name)

    def collision_corners(self, name: str) -> np.ndarray:
        """(8 n, 3) corners of the bounding boxes of the object's n collision geoms, base frame, m."""
        return self.physics.collision_corners(name)

    def receptacle_volume(self, name: str, margin_xy: float | None = None, margin_z: float | None = None) -> Box3D:
        return self.scorer.receptacle_volume(name, margin_xy, margin_z)

    # ------------------------------------------------------------ camera

    def render_rgb(self) -> np.ndarray:
        return self.renderer.render_rgb()

    def render_depth(self) -> np.ndarray:
        return self.renderer.render_depth()

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB and depth of one scene update (the same instant)."""
        return self.renderer.render_rgbd()

    def segmentation(self) -> dict[str, np.ndarray]:
        """Instance masks of objects and receptacles (and 'robot'). For tests and the scorer ONLY."""
        return self.renderer.segmentation()

    # ------------------------------------------------------------ scoring

    def in_destination(self, obj: str, dest: str) -> tuple[bool, str]:
        return self.scorer.in_destination(obj, dest)

    def placement(self, obj: str) -> str | None:
        """The receptacle ``obj`` rests inside, if any."""
        return self.scorer.placement(obj)

    def record_placements(self) -> None:
        """Scorer's record, taken after every motion: where each object came to rest."""
        self.scorer.record_placements()

    def motion_evaluations(self) -> list[MotionEvaluation]:
        return self.scorer.motion_evaluations()

    def off_table(self) -> list[str]:
        return self.scorer.off_table()

    def evaluate(self) -> list[SubtaskEvaluation]:
        """Each subtask's success predicate. For the scorer ONLY (see ``Scorer.evaluate``)."""
        return self.scorer.evaluate()

    # ------------------------------------------------------------ robot state

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Grip point position and rotation matrix in the base frame."""
        return self.control.ee_pose()

    def joint_positions(self) -> np.ndarray:
        return self.control.joint_positions()

    def finger_width(self) -> float:
        """Distance between the two finger pads' inner faces, m (pad centres minus pad thickness)."""
        return self.control.finger_width()

    def finger_axis(self) -> np.ndarray:
        return self.control.finger_axis()

    def pad_contacts(self) -> tuple[set[str], set[str]]:
        """Objects touched by the left and by the right finger pads."""
        return self.control.pad_contacts()

    def held_object(self) -> str | None:
        return self.control.held_object()

    def robot_state(self, moving: bool = False, estopped: bool = False) -> RobotState:
        return self.control.robot_state(moving, estopped)

    @property
    def sim_time(self) -> float:
        return self.control.sim_time

    # ------------------------------------------------------------ control

    def _monitor(self, monitor: WorldMonitor | None):
        """A world monitor (``monitor(world)``, as callers write them) as the controller's."""
        return None if monitor is None else (lambda _controller: monitor(self))

    def hold(self, steps: int, target_p=None, target_r=None, monitor: WorldMonitor | None = None) -> None:
        self.control.hold(steps, target_p, target_r, self._monitor(monitor))

    def move_to(self, goal, rot: np.ndarray, speed: float, accel: float, tol: float = 0.004,
                monitor: WorldMonitor | None = None, settle_steps: int = 40, rot_tol: float | None = None) -> bool:
        """Move the grip point on a straight line with a trapezoidal speed profile (``ArmController.move_to``)."""
        return self.control.move_to(goal, rot, speed, accel, tol, self._monitor(monitor), settle_steps, rot_tol)

    def set_gripper(self, close: bool, steps: int = 12, monitor: WorldMonitor | None = None) -> None:
        self.control.set_gripper(close, steps, self._monitor(monitor))

    def home(self, settle_only: bool = False, joints: bool = True) -> None:
        """Drive the grip point to the home pose, then (``joints``) the joints back to ``HOME_Q``."""
        self.control.home(settle_only, joints)

    def joint_home(self, duration: float = 1.5, kp: float = 120.0, kd: float = 15.0) -> None:
        self.control.joint_home(duration, kp, kd)

    def settle(self, seconds: float) -> None:
        self.control.settle(seconds)

    def settle_until_still(self, max_seconds: float = 1.0, speed: float | None = None) -> float:
        """Settle until every object moves slower than ``speed`` (default: half the task's rest speed) or
        ``max_seconds`` passed; returns the simulated seconds spent. The scorer calls this before judging."""
        limit = self.task.success.rest_speed * 0.5 if speed is None else speed
        return self.control.settle_until_still(max_seconds, limit)

    def pick_and_place(self, grasp_pos, grasp_quat, waypoints, approach_height: float = 0.10, lift_height: float = 0.12,
                       retreat_height: float = 0.10, speed: float = 0.4, accel: float = 2.0,
                       monitor: WorldMonitor | None = None, label: str = "") -> MotionReport:
        """approach -> grasp -> lift -> follow waypoints -> release -> retreat -> home (``ArmController``), recorded
        for the scorer under ``label``. ``monitor(world)`` runs every control step and returns a limit violation or
        None."""
        start = self.object_positions()  # scorer's record only
        self.control.start_touch_log()
        rep, held = self.control.pick_and_place(grasp_pos, grasp_quat, waypoints, approach_height, lift_height,
                                                retreat_height, speed, accel, self._monitor(monitor))
        self.scorer.record_placements()
        moved = held
        g = np.asarray(grasp_pos, dtype=float)
        if moved is None and start:  # nothing held: the object the grasp was aimed at
            near = min(start, key=lambda o: float(np.linalg.norm(start[o] - g)))
            moved = near if float(np.linalg.norm(start[near] - g)) < 0.10 else None
        self.scorer.record_motion(label, moved, start, self.object_positions(), self.control.touches)
        return rep
