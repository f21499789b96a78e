"""SimWorld: the simulated xArm7 tabletop, as a library other modules (service, demo renderer, tests) build on.

API (base frame = robot base, metres; quaternions (x, y, z, w)):

    world = SimWorld(task_spec_or_name, seed=0, scene="robot" | "demo", width=640, height=480, gl="auto")
    rgb, depth = world.render_rgbd()        # uint8 HxWx3, float32 HxW metres along the optical axis (0 = no return)
    world.camera.K                          # CameraIntrinsics (OpenCV: u right, v down, pixel centres at +0.5)
    world.camera.T_base_cam                 # 4x4 ndarray, maps camera-frame points to the base frame
    world.object_names, world.receptacle_names
    world.object_pose(name)                 # (pos[3], quat[4]) of an object or receptacle
    world.set_object_pose(name, pos, quat)  # kinematic placement (zero velocity), e.g. for the demo renderer
    world.settle(seconds)                   # run physics with the arm holding still
    world.settle_until_still(max_seconds)   # settle until every object is at rest (the scorer, before judging)
    world.receptacle_volume(name)           # Box3D of the opening volume used by the success predicate
    world.table_z                           # table surface height in the base frame
    world.hide_robot(True)                  # robot not rendered and not colliding; scene="demo" does this
    world.segmentation()                    # {name: bool HxW mask}: TESTS AND THE SCORER ONLY, never the pipeline
    world.evaluate()                        # [SubtaskEvaluation]: per-subtask success predicate, scorer only
    world.robot_state()                     # RobotState
    world.pick_and_place(...)               # approach -> grasp -> lift -> waypoints -> release -> retreat (OSC)

Images come straight from ``mujoco.Renderer`` (top row first), so K applies without flipping. ``scene="demo"``
uses the task's demo table colour and a different seed offset, and hides the robot (the demo shows a human hand).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sm_robot.sim.gl import select_gl
from sm_robot.tasks.spec import TaskSpec, footprint_radius, load_task
from supermimic.contracts import Box3D, CameraIntrinsics, MotionEvaluation, RobotState, SubtaskEvaluation

# Camera across the table from the robot, looking down at the workspace (like an Orbbec Femto Bolt on a tripod).
CAMERA_EYE_BASE = np.array([1.10, 0.0, 0.62])  # relative to the base origin; z relative to the table surface
CAMERA_TARGET_BASE = np.array([0.40, 0.0, 0.0])
CAMERA_FOVY_DEG = 52.0
# Home posture: gripper pointing down, grip point at about (0.27, 0, table + 0.48), behind the workspace so the arm
# hides nothing. The elbow stays bent (0.85 rad): the lower, closer home used before left the elbow nearly straight,
# and OSC then stalled near that singularity on the way to far-forward, low grasps.
HOME_Q = np.array([0.0, -0.7, 0.0, 0.85, 0.0, 1.55, 0.0])
HOME_POS = np.array([0.27, 0.0, 0.48])  # nominal; SimWorld uses the exact forward kinematics of HOME_Q
TOP_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])  # grip frame z points down
HIDDEN_GROUP = 5  # geom group not drawn when the robot is hidden
DT = 0.05  # control period, s (robosuite control_freq 20 Hz)
POST_MOTION_SETTLE_S = 0.5  # the arm holds still at home this long after a motion before it reports done
OSC_STEP = 0.05  # OSC delta action of 1.0 in metres (BASIC config output_max)
OSC_ROT_STEP = 0.5  # rad
KI_POS = 3.0  # 1/s, integral gain on the grip point position error


def quat_to_mat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-9:
        raise ValueError("quaternion has zero norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=float)
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def top_down_quat(yaw: float = 0.0) -> np.ndarray:
    """Grasp orientation for a top-down grasp whose fingers close along the base-frame direction (cos yaw, sin yaw)
    rotated by 90 degrees from yaw=0 (see ``SimWorld.finger_axis``)."""
    rz = quat_to_mat(yaw_quat(yaw))
    return mat_to_quat(rz @ TOP_DOWN)


def rotation_error(r_target: np.ndarray, r_current: np.ndarray) -> np.ndarray:
    """Axis-angle vector (base frame) rotating the current orientation onto the target."""
    r = r_target @ r_current.T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # 180 degrees: take the axis from the symmetric part
        w, v = np.linalg.eigh((r + np.eye(3)) / 2)
        axis = v[:, np.argmax(w)]
        norm = 1.0
    return axis / norm * angle


@dataclass
class SimCamera:
    K: CameraIntrinsics
    T_base_cam: np.ndarray  # 4x4, camera (OpenCV axes) -> base


@dataclass
class MotionReport:
    """What one pick-and-place did; the service turns it into an ExecuteResult."""

    status: str = "completed"  # completed | grasp_failed | contact_lost | limit_hit | stopped
    reached: bool = True
    grasp_detected: bool = False
    contact_lost: bool = False
    message: str = ""
    sim_time_s: float = 0.0
    log: list[str] = field(default_factory=list)
    grip_width_closed: float | None = None  # finger opening right after closing, m
    grip_width_min_carry: float | None = None  # smallest opening while carrying, m
    release_position: list[float] | None = None  # grip point when the fingers opened, base frame, m


# Scorer's collateral-damage rules (the pipeline never sees them).
DISPLACEMENT_LIMIT_M = 0.03  # an object a motion did not hold that moved more than this was knocked about
OFF_TABLE_DROP_M = 0.02  # an object whose centre is this far below the table surface has left the table


class MotionAborted(Exception):
    def __init__(self, status: str, message: str):
        super().__init__(message)
        self.status, self.message = status, message


def sample_layout(task: TaskSpec, seed: int) -> dict[str, tuple[float, float, float]]:
    """Seeded non-overlapping layout: {name: (x, y, yaw)} in the base frame, receptacles first. Never fails.

    Tries the task's own layout rules first; when a seed leaves no room, it retries with seeds derived from ``seed``
    and then relaxes ``min_gap`` step by step (deterministically), so every seed gives the same layout every time.
    """
    lay = task.layout
    for tier, gap_scale in enumerate((1.0, 1.0, 0.75, 0.5, 0.25, 0.0)):
        rng = np.random.default_rng(seed if tier == 0 else [seed, tier])
        placed: dict[str, tuple[float, float, float]] = {}
        rects: list[tuple[float, float, float, float]] = []  # receptacle (cx, cy, half x, half y) with walls
        for rec in task.receptacles:
            j = lay.receptacle_jitter
            cx, cy = rec.anchor[0] + rng.uniform(-j, j), rec.anchor[1] + rng.uniform(-j, j)
            placed[rec.name] = (cx, cy, 0.0)
            rects.append((cx, cy, rec.size[0] / 2 + 0.01, rec.size[1] / 2 + 0.01))
        for _attempt in range(100 if tier == 0 else 40):  # restart when an early choice leaves no room for a later one
            objects = _place_objects(task, rng, rects, lay.min_gap * gap_scale)
            if objects is not None:
                return {**placed, **objects}
    return {**placed, **_grid_objects(task, rects)}


def _grid_objects(task: TaskSpec, rects) -> dict[str, tuple[float, float, float]]:
    """Last resort: objects on a deterministic grid over the region, first free cells first (may touch)."""
    lay = task.layout
    xs = np.linspace(*lay.region_x, 9)
    ys = np.linspace(*lay.region_y, 15)
    cells = [(float(x), float(y)) for x in xs for y in ys if math.hypot(x, y) <= lay.reach]
    out: dict[str, tuple[float, float, float]] = {}
    used: list[tuple[float, float, float]] = []
    for obj in task.objects:
        r = footprint_radius(obj)

        def clearance(c, r=r):
            d_obj = min((math.hypot(c[0] - x, c[1] - y) - r - ur for x, y, ur in used), default=1.0)
            d_rec = min((max(abs(c[0] - cx) - hx, abs(c[1] - cy) - hy) - r for cx, cy, hx, hy in rects), default=1.0)
            return min(d_obj, d_rec)

        best = max(cells, key=clearance)
        used.append((best[0], best[1], r))
        out[obj.name] = (best[0], best[1], 0.0)
    return out


def _place_objects(task: TaskSpec, rng: np.random.Generator, rects,
                   min_gap: float) -> dict[str, tuple[float, float, float]] | None:
    lay = task.layout
    placed: dict[str, tuple[float, float, float]] = {}
    circles: list[tuple[float, float, float]] = []
    for obj in task.objects:
        r = footprint_radius(obj)
        for _ in range(500):
            x, y = rng.uniform(*lay.region_x), rng.uniform(*lay.region_y)
            if math.hypot(x, y) > lay.reach:
                continue
            if any(math.hypot(x - cx, y - cy) < r + cr + min_gap for cx, cy, cr in circles):
                continue
            if any(abs(x - cx) < hx + r + min_gap and abs(y - cy) < hy + r + min_gap for cx, cy, hx, hy in rects):
                continue
            break
        else:
            return None
        circles.append((x, y, r))
        placed[obj.name] = (x, y, float(rng.uniform(-math.pi, math.pi)) if lay.yaw else 0.0)
    return placed


class SimWorld:
    """One task's simulated scene. Not thread-safe: one caller at a time (the service holds a lock)."""

    def __init__(self, task: TaskSpec | str | Path, seed: int = 0, scene: str = "robot", width: int = 640,
                 height: int = 480, gl: str = "auto"):
        if scene not in ("robot", "demo"):
            raise ValueError(f"scene must be 'robot' or 'demo', got {scene!r}")
        self.gl_backend = select_gl(gl)
        import mujoco
        from sm_robot.sim import env as envmod

        self._mj = mujoco
        self.task = task if isinstance(task, TaskSpec) else load_task(task)
        self.scene, self.width, self.height = scene, width, height
        table_rgba = (self.task.demo_scene if scene == "demo" else self.task.robot_scene).table_rgba
        self._base_world = np.array([-0.16 - envmod.TABLE_FULL_SIZE[0] / 2, 0.0, 0.912])  # checked after build
        table_rel = envmod.TABLE_TOP_Z - self._base_world[2]
        eye = self._base_world + CAMERA_EYE_BASE + np.array([0, 0, table_rel])
        target = self._base_world + CAMERA_TARGET_BASE + np.array([0, 0, table_rel])
        fwd = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        r_mj = np.stack([right, up, -fwd], axis=1)  # MuJoCo camera looks along -z with +y up
        q = mat_to_quat(r_mj)
        cam = dict(pos=eye, quat_wxyz=[q[3], q[0], q[1], q[2]], fovy=CAMERA_FOVY_DEG)
        self.env = envmod.TabletopEnv(self.task, table_rgba, cam)
        self.env.reset()
        self.sim = self.env.sim
        self.model, self.data = self.sim.model._model, self.sim.data._data
        self.robot = self.env.robots[0]
        m = self.model
        base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self.robot.robot_model.root_body)
        self._T_world_base = np.eye(4)
        self._T_world_base[:3, :3] = self.data.xmat[base_id].reshape(3, 3)
        self._T_world_base[:3, 3] = self.data.xpos[base_id]
        self._T_base_world = np.linalg.inv(self._T_world_base)
        self.table_z = float(envmod.TABLE_TOP_Z - self._T_world_base[2, 3])
        self._grip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper0_right_grip_site")
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, envmod.CAMERA_NAME)
        self._arm_qpos = np.array(self.robot._ref_joint_pos_indexes)
        self._arm_qvel = np.array(self.robot._ref_joint_vel_indexes)
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.robot.robot_joints]
        self.joint_limits = np.array([m.jnt_range[j] for j in jids])
        self._pad_geoms = [
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"gripper0_right_{side}_finger_pad_{i}") for i in (1, 2)]
            for side in ("left", "right")
        ]
        # Geom ownership: robot (incl. mount and gripper), each object, each receptacle.
        self._robot_geoms = self._subtree_geoms(self.robot.robot_model.root_body)
        self._object_geoms = {n: self._subtree_geoms(o.root_body) for n, o in self.env.sim_objects.items()}
        self._rec_geoms = {r.name: self._subtree_geoms(r.name) for r in self.task.receptacles}
        self._obj_body = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, o.root_body)
                          for n, o in self.env.sim_objects.items()}
        self._obj_joint = {n: o.joints[0] for n, o in self.env.sim_objects.items()}
        self._obj_bottom = {n: self._bottom_below_origin(n) for n in self.env.sim_objects}
        self._rec_body = {r.name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, r.name) for r in self.task.receptacles}
        self._robot_geom_saved = (m.geom_group[self._robot_geoms].copy(), m.geom_contype[self._robot_geoms].copy(),
                                  m.geom_conaffinity[self._robot_geoms].copy())
        self._renderer = mujoco.Renderer(m, height, width)
        # Shadow and reflection passes cost ~40% of a software-rendered 640x480 frame and change no pixel by more
        # than a few levels in these scenes (one overhead light, matte table).
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._vopt = mujoco.MjvOption()
        self._vopt.sitegroup[:] = 0  # robosuite's grip-site guide cylinder would show up in RGB and depth
        self.robot_hidden = False
        self.stop_event = threading.Event()
        self._placements: list[dict[str, str | None]] = []  # scorer's record: where each object rests after each motion
        self._motions: list[dict] = []
        self._grip_cmd = -1.0
        self._integral = np.zeros(3)
        self._substeps = int(round(self.env.control_timestep / self.env.model_timestep))
        self.camera = self._make_camera()
        # Every reset starts the arm from the same joint state (HOME_Q, held still once here), so an episode depends on its seed
        # only, never on what earlier episodes left behind (a wrist twisted by 2 pi, an arm pushed off its posture).
        self._robot_q = np.concatenate([self._arm_qpos, np.asarray(self.robot._ref_gripper_joint_pos_indexes["right"])])
        self._robot_v = np.concatenate([self._arm_qvel, np.asarray(self.robot._ref_gripper_joint_vel_indexes["right"])])
        self.data.qpos[self._arm_qpos] = HOME_Q
        self.data.qvel[self._arm_qvel] = 0.0
        self._mj.mj_forward(self.model, self.data)
        self._home_p = self.ee_pose()[0]
        self.robot.composite_controller.update_state()
        self.robot.composite_controller.reset()
        self.settle(0.3)
        self._home_state = (self.data.qpos[self._robot_q].copy(), self.data.ctrl.copy())
        self.reset(seed)
        if scene == "demo":
            self.hide_robot(True)

    # ------------------------------------------------------------ scene

    def _subtree_geoms(self, root_body: str) -> np.ndarray:
        m = self._mj
        root = m.mj_name2id(self.model, m.mjtObj.mjOBJ_BODY, root_body)
        out = []
        for g in range(self.model.ngeom):
            b = int(self.model.geom_bodyid[g])
            while b not in (0, root):
                b = int(self.model.body_parentid[b])
            if b == root:
                out.append(g)
        return np.array(out, dtype=int)

    def _bottom_below_origin(self, name: str) -> float:
        """Height of an upright object's origin above its lowest collision point, from the geoms' bounding boxes."""
        self.set_object_pose(name, [0.3, 0.0, 0.5], (0, 0, 0, 1))
        body_z = float(self.data.xpos[self._obj_body[name]][2])
        lows = []
        for g in self._object_geoms[name]:
            if not (self.model.geom_contype[g] or self.model.geom_conaffinity[g]):
                continue
            rot = self.data.geom_xmat[g].reshape(3, 3)
            centre, half = self.model.geom_aabb[g][:3], self.model.geom_aabb[g][3:]
            lows.append(float(self.data.geom_xpos[g][2] + (rot @ centre)[2] - (np.abs(rot) @ half)[2]))
        low = min(lows)
        return body_z - low

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.task.objects]

    @property
    def receptacle_names(self) -> list[str]:
        return [r.name for r in self.task.receptacles]

    def reset(self, seed: int) -> None:
        """Lay the scene out for ``seed`` (the scene's seed offset is added), put the arm back in its home joint state
        and let things settle. The same seed gives the same episode whatever ran before."""
        self.seed = seed
        self.sim_time0 = float(self.data.time)
        self._placements = []
        self._motions = []  # scorer's per-motion record: label, held object, positions before/after
        layout = sample_layout(self.task, self.task.scene_seed(seed, self.scene))
        for rec in self.task.receptacles:
            x, y, _ = layout[rec.name]
            # floor top 6 mm above the table so the two surfaces never z-fight
            self.model.body_pos[self._rec_body[rec.name]] = self._to_world([x, y, self.table_z + 0.006])
        for name in self.object_names:
            x, y, yaw = layout[name]
            self.set_object_pose(name, [x, y, self.table_z + self._obj_bottom[name] + 0.002], yaw_quat(yaw))
        self.stop_event.clear()
        self._grip_cmd = -1.0
        self._restore_home_state()
        self.home(settle_only=self.robot_hidden, joints=False)  # the joints were just restored
        self.settle(0.3)

    def _restore_home_state(self) -> None:
        """Put the arm and gripper back in the joint state recorded at construction (kinematically, at rest)."""
        qpos, ctrl = self._home_state
        self.data.qpos[self._robot_q] = qpos
        self.data.qvel[self._robot_v] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        self.data.ctrl[:] = ctrl
        self.robot.gripper["right"].current_action = np.full(self.robot.gripper["right"].dof, -1.0)
        self._integral[:] = 0
        self._mj.mj_forward(self.model, self.data)
        self.robot.composite_controller.update_state()
        self.robot.composite_controller.reset()

    def hide_robot(self, hidden: bool = True) -> None:
        """Hide the robot from renders and from collisions (demo scene), or restore it."""
        m, g = self.model, self._robot_geoms
        group, contype, conaff = self._robot_geom_saved
        m.geom_group[g] = HIDDEN_GROUP if hidden else group
        m.geom_contype[g] = 0 if hidden else contype
        m.geom_conaffinity[g] = 0 if hidden else conaff
        self._vopt.geomgroup[HIDDEN_GROUP] = 0
        self.robot_hidden = hidden

    def _to_world(self, p) -> np.ndarray:
        return self._T_world_base[:3, :3] @ np.asarray(p, dtype=float) + self._T_world_base[:3, 3]

    def _to_base(self, p) -> np.ndarray:
        return self._T_base_world[:3, :3] @ np.asarray(p, dtype=float) + self._T_base_world[:3, 3]

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position and (x, y, z, w) quaternion of an object or receptacle in the base frame."""
        if name in self._obj_body:
            b = self._obj_body[name]
        elif name in self._rec_body:
            b = self._rec_body[name]
        else:
            raise KeyError(f"no object or receptacle named {name!r}")
        r = self._T_base_world[:3, :3] @ self.data.xmat[b].reshape(3, 3)
        return self._to_base(self.data.xpos[b]), mat_to_quat(r)

    def set_object_pose(self, name: str, pos, quat=(0.0, 0.0, 0.0, 1.0)) -> None:
        """Place an object kinematically (base frame), with zero velocity."""
        if name not in self._obj_joint:
            raise KeyError(f"no object named {name!r}")
        r = self._T_world_base[:3, :3] @ quat_to_mat(quat)
        q = mat_to_quat(r)
        self.sim.data.set_joint_qpos(self._obj_joint[name], np.concatenate([self._to_world(pos), [q[3], q[0], q[1], q[2]]]))
        self.sim.data.set_joint_qvel(self._obj_joint[name], np.zeros(6))
        self._mj.mj_forward(self.model, self.data)

    def object_speed(self, name: str) -> float:
        return float(np.linalg.norm(self.sim.data.get_joint_qvel(self._obj_joint[name])[:3]))

    def receptacle_volume(self, name: str, margin_xy: float | None = None, margin_z: float | None = None) -> Box3D:
        rec = self.task.receptacle(name)
        s = self.task.success
        mxy = s.volume_margin_xy if margin_xy is None else margin_xy
        mz = s.volume_margin_z if margin_z is None else margin_z
        c, _ = self.object_pose(name)
        half = np.array([rec.size[0] / 2 + mxy, rec.size[1] / 2 + mxy])
        return Box3D(frame="base", min=[c[0] - half[0], c[1] - half[1], c[2] - 0.01],
                     max=[c[0] + half[0], c[1] + half[1], c[2] + rec.size[2] + mz])

    # ------------------------------------------------------------ camera

    def _make_camera(self) -> SimCamera:
        fovy = math.radians(float(self.model.cam_fovy[self._cam_id]))
        fy = (self.height / 2) / math.tan(fovy / 2)
        k = CameraIntrinsics(fx=fy, fy=fy, cx=self.width / 2, cy=self.height / 2, width=self.width, height=self.height)
        self._mj.mj_forward(self.model, self.data)
        r_mj = self.data.cam_xmat[self._cam_id].reshape(3, 3)
        t_world_cam = np.eye(4)
        t_world_cam[:3, :3] = r_mj @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes: x right, y down, z forward
        t_world_cam[:3, 3] = self.data.cam_xpos[self._cam_id]
        return SimCamera(K=k, T_base_cam=self._T_base_world @ t_world_cam)

    def _update_scene(self) -> None:
        self._renderer.update_scene(self.data, camera=self._cam_id, scene_option=self._vopt)

    def render_rgb(self) -> np.ndarray:
        self._update_scene()
        return self._renderer.render().copy()

    def render_depth(self) -> np.ndarray:
        self._renderer.enable_depth_rendering()
        try:
            self._update_scene()
            depth = self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()
        depth[depth >= 0.99 * float(self.model.stat.extent * self.model.vis.map.zfar)] = 0.0  # no return
        return depth

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB and depth of one scene update (the same instant)."""
        self._update_scene()
        rgb = self._renderer.render().copy()
        self._renderer.enable_depth_rendering()
        try:
            depth = self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()
        depth[depth >= 0.99 * float(self.model.stat.extent * self.model.vis.map.zfar)] = 0.0  # no return
        return rgb, depth

    def segmentation(self) -> dict[str, np.ndarray]:
        """Instance masks of objects and receptacles (and 'robot'). For tests and the scorer ONLY."""
        self._renderer.enable_segmentation_rendering()
        try:
            self._update_scene()
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        geom_ids = np.where(types == int(self._mj.mjtObj.mjOBJ_GEOM), ids, -1)
        owners = {**self._object_geoms, **self._rec_geoms}
        if not self.robot_hidden:
            owners["robot"] = self._robot_geoms
        return {n: np.isin(geom_ids, g) for n, g in owners.items()}

    # ------------------------------------------------------------ scoring

    def in_destination(self, obj: str, dest: str) -> tuple[bool, str]:
        pos, _ = self.object_pose(obj)
        box = self.receptacle_volume(dest)
        inside = box.contains(pos)
        speed = self.object_speed(obj)
        at_rest = speed <= self.task.success.rest_speed
        detail = f"{obj} at {np.round(pos, 3).tolist()}, {'inside' if inside else 'outside'} {dest}, speed {speed:.3f} m/s"
        return inside and at_rest, detail

    def placement(self, obj: str) -> str | None:
        """The receptacle ``obj`` rests inside, if any."""
        return next((r for r in self.receptacle_names if self.in_destination(obj, r)[0]), None)

    def record_placements(self) -> None:
        """Scorer's record, taken after every motion: where each object came to rest."""
        self._placements.append({o: self.placement(o) for o in self.object_names})

    def object_positions(self) -> dict[str, np.ndarray]:
        return {o: self.object_pose(o)[0] for o in self.object_names}

    def _credited(self, placements: list[dict[str, str | None]]) -> dict[int, int]:
        """Sequence index -> the motion (1-based) after which it was achieved, matched in the sequence's order: a step
        counts if its object came to rest in its destination after the object's previous credited step."""
        seq = self.task.sequence
        credited: dict[int, int] = {}
        for obj in {step.object for step in seq}:
            chain = [i for i, step in enumerate(seq) if step.object == obj]  # the last step too, for the order
            j, prev = 0, None
            for n, snap in enumerate(placements, start=1):
                rec = snap.get(obj)
                if rec == prev:  # not moved (or moved within the same receptacle): nothing new achieved
                    continue
                prev = rec
                hit = next((k for k in range(j, len(chain)) if seq[chain[k]].destination == rec), None)
                if hit is not None:
                    credited[chain[hit]] = n
                    j = hit + 1
                    if j == len(chain):
                        break
        return credited

    def _achieved(self, n: int) -> set[int]:
        """Task steps that hold right after motion ``n`` (0: before any): an object's last step must hold then, an
        earlier step of an object moved again counts once achieved at its turn."""
        if n == 0:
            return set()
        seq = self.task.sequence
        last = {step.object: i for i, step in enumerate(seq)}
        now = self._placements[n - 1]
        return {i for i in self._credited(self._placements[:n])
                if i != last[seq[i].object] or now.get(seq[i].object) == seq[i].destination}

    def motion_evaluations(self) -> list[MotionEvaluation]:
        out, before = [], set()
        for n, m in enumerate(self._motions, start=1):
            achieved = self._achieved(n)
            displaced = sorted(o for o, p in m["after"].items() if o != m["moved"] and
                               float(np.linalg.norm(p - m["before"][o])) > DISPLACEMENT_LIMIT_M)
            out.append(MotionEvaluation(command_id=m["label"], achieved=sorted(achieved),
                                        advanced=bool(achieved - before) and before <= achieved, moved=m["moved"],
                                        displaced=displaced))
            before = achieved
        return out

    def off_table(self) -> list[str]:
        return sorted(o for o in self.object_names if self.object_pose(o)[0][2] < self.table_z - OFF_TABLE_DROP_M)

    def evaluate(self) -> list[SubtaskEvaluation]:
        """Each subtask's success predicate. For the scorer ONLY.

        An object's last step in the sequence is judged on the current state: it must still be there now. An earlier
        step of an object that the sequence moves again (Irregular Traversal) cannot hold at the end, so it is judged
        on the record of where the object rested after each motion: matched in the sequence's order, a step counts if
        the object came to rest in its destination after the object's previous credited step."""
        seq = self.task.sequence
        last = {step.object: i for i, step in enumerate(seq)}
        credited = self._credited(self._placements)
        out = []
        for i, step in enumerate(seq):
            if i == last[step.object]:
                ok, detail = self.in_destination(step.object, step.destination)
            else:
                ok = i in credited
                detail = (f"{step.object} rested in {step.destination} after motion {credited[i]}" if ok
                          else f"{step.object} never rested in {step.destination} at its turn "
                               f"({len(self._placements)} motions); a later step moves it again")
            out.append(SubtaskEvaluation(index=i, object=step.object, destination=step.destination, success=ok,
                                         detail=detail))
        return out

    # ------------------------------------------------------------ robot state

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Grip point position and rotation matrix in the base frame."""
        p = self._to_base(self.data.site_xpos[self._grip_site])
        r = self._T_base_world[:3, :3] @ self.data.site_xmat[self._grip_site].reshape(3, 3)
        return p, r

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._arm_qpos].copy()

    def finger_width(self) -> float:
        """Distance between the two finger pads' inner faces, m (pad centres minus pad thickness)."""
        left = self.data.geom_xpos[self._pad_geoms[0]].mean(axis=0)
        right = self.data.geom_xpos[self._pad_geoms[1]].mean(axis=0)
        return float(max(0.0, np.linalg.norm(left - right) - self._pad_thickness()))

    def _pad_thickness(self) -> float:
        return float(self.model.geom_size[self._pad_geoms[0][0]][1] * 2 if self.model.geom_size.shape[1] > 1 else 0.0)

    def finger_axis(self) -> np.ndarray:
        left = self.data.geom_xpos[self._pad_geoms[0]].mean(axis=0)
        right = self.data.geom_xpos[self._pad_geoms[1]].mean(axis=0)
        d = self._T_base_world[:3, :3] @ (left - right)
        return d / max(np.linalg.norm(d), 1e-9)

    def pad_contacts(self) -> tuple[set[str], set[str]]:
        """Objects touched by the left and by the right finger pads (the real pad geoms, not robosuite's names)."""
        left, right = set(self._pad_geoms[0]), set(self._pad_geoms[1])
        owner = {int(g): n for n, gs in self._object_geoms.items() for g in gs}
        touch_l, touch_r = set(), set()
        for i in range(self.data.ncon):
            c = self.data.contact[i]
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
        return float(self.data.time)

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
        action[6] = self._grip_cmd
        self._env_step(action)

    def _env_step(self, action: np.ndarray) -> None:
        """``env.step`` (lite physics) without robosuite's per-substep observables, reward and observation dict, which
        SimWorld never reads: the same physics and controller calls, about a third less wall time."""
        env, sim = self.env, self.sim
        env.timestep += 1
        for i in range(self._substeps):
            sim.step1()
            self.robot.control(action, policy_step=i == 0)
            sim.step2()
        env.cur_time += env.control_timestep

    def _check(self, monitor: Callable[[SimWorld], str | None] | None) -> None:
        if self.stop_event.is_set():
            raise MotionAborted("stopped", "stop requested")
        if monitor is not None:
            reason = monitor(self)
            if reason:
                raise MotionAborted("limit_hit", reason)

    def hold(self, steps: int, target_p=None, target_r=None, monitor=None) -> None:
        p, r = self.ee_pose()
        tp = p if target_p is None else target_p
        tr = r if target_r is None else target_r
        for _ in range(steps):
            self._check(monitor)
            self._control_step(tp, tr)

    def move_to(self, goal, rot: np.ndarray, speed: float, accel: float, tol: float = 0.004, monitor=None,
                settle_steps: int = 40, rot_tol: float | None = None) -> bool:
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
            self._control_step(start + direction * s, _slerp_mat(r0, rot, frac))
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

    def set_gripper(self, close: bool, steps: int = 12, monitor=None) -> None:
        self._grip_cmd = 1.0 if close else -1.0
        self.hold(steps, monitor=monitor)

    def home(self, settle_only: bool = False, joints: bool = True) -> None:
        """Drive the grip point to the home pose (out of the camera's view of the workspace), then (``joints``) the
        joints back to ``HOME_Q``."""
        if settle_only:
            return
        self._integral[:] = 0
        goal = self._home_p
        self.move_to(goal, TOP_DOWN, speed=0.6, accel=2.5, tol=0.03, settle_steps=5)
        if joints:
            self.joint_home()

    def joint_home(self, duration: float = 1.5, kp: float = 120.0, kd: float = 15.0) -> None:
        """Joint-space PD (with gravity and Coriolis compensation) along a ramp to ``HOME_Q``.

        OSC controls only the grip point; its nullspace lets the wrist drift over a few motions until a joint rests
        on its limit, where the safety layer would refuse every later command. A real arm re-homes in joint space,
        and so does this one. The motion only moves joints towards the home posture, away from their limits.
        """
        act = np.asarray(self.robot._ref_arm_joint_actuator_indexes)
        lo, hi = self.sim.model.actuator_ctrlrange[act, 0], self.sim.model.actuator_ctrlrange[act, 1]
        q0 = self.data.qpos[self._arm_qpos].copy()
        steps = max(2, int(round(duration / DT)))
        for k in range(steps):
            self._check(None)
            target = q0 + (HOME_Q - q0) * min(1.0, (k + 1) / (0.75 * steps))
            for _ in range(self._substeps):
                self.sim.step1()
                q, qd = self.data.qpos[self._arm_qpos], self.data.qvel[self._arm_qvel]
                tau = kp * (target - q) - kd * qd + self.data.qfrc_bias[self._arm_qvel]
                self.data.ctrl[act] = np.clip(tau, lo, hi)
                self.sim.step2()
            self.env.cur_time += self.env.control_timestep
        self._integral[:] = 0

    def settle(self, seconds: float) -> None:
        steps = max(1, int(round(seconds / DT)))
        if self.robot_hidden:
            for _ in range(steps * 25):
                self.sim.step()
            return
        self.hold(steps)

    def settle_until_still(self, max_seconds: float = 1.0, speed: float | None = None) -> float:
        """Settle until every object moves slower than ``speed`` (default: the task's rest speed) or ``max_seconds``
        passed; returns the simulated seconds spent. The scorer calls this before judging."""
        limit = self.task.success.rest_speed * 0.5 if speed is None else speed
        t0 = self.sim_time
        while self.sim_time - t0 < max_seconds:
            self.settle(0.1)
            if all(self.object_speed(n) < limit for n in self.object_names):
                break
        return self.sim_time - t0

    def pick_and_place(self, grasp_pos, grasp_quat, waypoints, approach_height: float = 0.10, lift_height: float = 0.12,
                       retreat_height: float = 0.10, speed: float = 0.4, accel: float = 2.0,
                       monitor: Callable[[SimWorld], str | None] | None = None, label: str = "") -> MotionReport:
        """approach -> grasp -> lift -> follow waypoints -> release -> retreat -> home, with OSC; the fingers close on
        the object through contact. ``monitor(world)`` runs every control step and returns a limit violation or None.
        """
        rep = MotionReport()
        t0 = self.sim_time
        g = np.asarray(grasp_pos, dtype=float)
        rot = quat_to_mat(grasp_quat)
        approach_dir = rot[:, 2]  # grip frame z points from the gripper into the object
        held: str | None = None
        start = self.object_positions()  # scorer's record only
        try:
            self._grip_cmd = -1.0
            self._integral[:] = 0
            pre = g - approach_dir * approach_height
            # Settle above the object before descending: lateral error at the pre-grasp becomes a finger landing on it.
            # The fingers sit 4 cm off the axis: a wrist still turning during the descent sweeps them into the object.
            self.move_to(pre, rot, speed, accel, tol=0.006, monitor=monitor, settle_steps=40, rot_tol=0.05)
            rep.reached &= self.move_to(g, rot, min(speed, 0.15), accel, tol=0.008, monitor=monitor, settle_steps=15)
            self.set_gripper(True, steps=14, monitor=monitor)
            held = self.held_object()
            rep.grasp_detected = held is not None
            rep.grip_width_closed = rep.grip_width_min_carry = self.finger_width()
            lift = g + np.array([0, 0, lift_height])
            self.move_to(lift, rot, speed, accel, tol=0.02, monitor=monitor, settle_steps=5)
            if self.held_object() is None:
                raise MotionAborted("grasp_failed", "no object between the finger pads after closing and lifting")
            for i, w in enumerate(waypoints):
                last = i == len(waypoints) - 1
                # Intermediate waypoints are via points (passed within 3 cm); the last one is where the release is.
                ok = self.move_to(np.asarray(w, dtype=float), rot, speed, accel, tol=0.01 if last else 0.03,
                                  monitor=monitor, settle_steps=25 if last else 3)
                if last:  # the others are via points: passed near, at speed, not stopped at
                    rep.reached &= ok
                rep.grip_width_min_carry = min(rep.grip_width_min_carry or np.inf, self.finger_width())
                if self.held_object() is None:
                    rep.contact_lost = True
                    raise MotionAborted("contact_lost", f"object slipped out of the gripper before waypoint {i}")
            rep.release_position = self.ee_pose()[0].tolist()
            self.set_gripper(False, steps=10, monitor=monitor)
            p, _ = self.ee_pose()
            self.move_to(p + np.array([0, 0, retreat_height]), rot, speed, accel, tol=0.02, monitor=monitor,
                         settle_steps=5)
            self.home()
        except MotionAborted as exc:
            rep.status, rep.message = exc.status, exc.message
            if exc.status in ("grasp_failed", "contact_lost", "limit_hit"):
                self._grip_cmd = -1.0
                try:
                    p, _ = self.ee_pose()
                    self.move_to(p + np.array([0, 0, 0.05]), rot, speed, accel, tol=0.02, settle_steps=5)
                    self.home()
                except MotionAborted:
                    pass
            elif exc.status == "stopped":
                self.stop_event.clear()
                self._freeze()
        if rep.status != "stopped":
            # a real arm's controller waits a moment at home before reporting done: a ball still rolls, a box still
            # tips, and the after-image should show where they come to rest (a fixed time, not the simulator's speeds)
            self.settle(POST_MOTION_SETTLE_S)
        self.record_placements()
        moved = held
        if moved is None and start:  # nothing held: the object the grasp was aimed at
            near = min(start, key=lambda o: float(np.linalg.norm(start[o] - g)))
            moved = near if float(np.linalg.norm(start[near] - g)) < 0.10 else None
        self._motions.append({"label": label, "moved": moved, "before": start, "after": self.object_positions()})
        rep.sim_time_s = self.sim_time - t0
        return rep

    def _freeze(self) -> None:
        """Hold where the arm is now (after a stop)."""
        for _ in range(3):
            self._control_step(*self.ee_pose())


def _slerp_mat(r0: np.ndarray, r1: np.ndarray, t: float) -> np.ndarray:
    aa = rotation_error(r1, r0) * t
    angle = float(np.linalg.norm(aa))
    if angle < 1e-9:
        return r0 if t < 1 else r1
    k = aa / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx
    return rot @ r0
