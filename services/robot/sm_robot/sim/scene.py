"""The built MuJoCo scene that every part of the simulator works on: its handles, the robot base frame, and which
body and geoms each object, receptacle and the robot own. Poses here are in the base frame, metres, quaternions
(x, y, z, w)."""

from __future__ import annotations

from typing import Any

import numpy as np
from sm_robot.sim.rotations import mat_to_quat, quat_to_mat
from sm_robot.tasks.spec import TaskSpec

HIDDEN_GROUP = 5  # geom group not drawn when the robot is hidden


class Scene:
    """The robosuite environment of one task, built with the given table colour and camera mount."""

    def __init__(self, task: TaskSpec, table_rgba: Any, camera: dict[str, Any]):
        import mujoco
        from sm_robot.sim import env as envmod

        self.mj = mujoco
        self.task = task
        self.env = envmod.TabletopEnv(task, table_rgba, camera)
        self.env.reset()
        self.sim = self.env.sim
        self.model, self.data = self.sim.model._model, self.sim.data._data
        self.robot = self.env.robots[0]
        m = self.model
        base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self.robot.robot_model.root_body)
        self.T_world_base = np.eye(4)
        self.T_world_base[:3, :3] = self.data.xmat[base_id].reshape(3, 3)
        self.T_world_base[:3, 3] = self.data.xpos[base_id]
        self.T_base_world = np.linalg.inv(self.T_world_base)
        self.table_z = float(envmod.TABLE_TOP_Z - self.T_world_base[2, 3])
        self.grip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper0_right_grip_site")
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, envmod.CAMERA_NAME)
        self.arm_qpos = np.array(self.robot._ref_joint_pos_indexes)
        self.arm_qvel = np.array(self.robot._ref_joint_vel_indexes)
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.robot.robot_joints]
        self.joint_limits = np.array([m.jnt_range[j] for j in jids])
        self.pad_geoms = [
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"gripper0_right_{side}_finger_pad_{i}") for i in (1, 2)]
            for side in ("left", "right")
        ]
        # Geom ownership: robot (incl. mount and gripper), each object, each receptacle.
        self.robot_geoms = self._subtree_geoms(self.robot.robot_model.root_body)
        self.object_geoms = {n: self._subtree_geoms(o.root_body) for n, o in self.env.sim_objects.items()}
        self.receptacle_geoms = {r.name: self._subtree_geoms(r.name) for r in self.task.receptacles}
        self._obj_body = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, o.root_body)
                          for n, o in self.env.sim_objects.items()}
        self._obj_joint = {n: o.joints[0] for n, o in self.env.sim_objects.items()}
        self._obj_bottom = {n: self._bottom_below_origin(n) for n in self.env.sim_objects}
        self._rec_body = {r.name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, r.name) for r in self.task.receptacles}
        self._robot_geom_saved = (m.geom_group[self.robot_geoms].copy(), m.geom_contype[self.robot_geoms].copy(),
                                  m.geom_conaffinity[self.robot_geoms].copy())
        self.robot_hidden = False

    def _subtree_geoms(self, root_body: str) -> np.ndarray:
        m = self.mj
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
        for g in self.object_geoms[name]:
            if not (self.model.geom_contype[g] or self.model.geom_conaffinity[g]):
                continue
            rot = self.data.geom_xmat[g].reshape(3, 3)
            centre, half = self.model.geom_aabb[g][:3], self.model.geom_aabb[g][3:]
            lows.append(float(self.data.geom_xpos[g][2] + (rot @ centre)[2] - (np.abs(rot) @ half)[2]))
        low = min(lows)
        return body_z - low

    # ------------------------------------------------------------ names and frames

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.task.objects]

    @property
    def receptacle_names(self) -> list[str]:
        return [r.name for r in self.task.receptacles]

    def to_world(self, p) -> np.ndarray:
        return self.T_world_base[:3, :3] @ np.asarray(p, dtype=float) + self.T_world_base[:3, 3]

    def to_base(self, p) -> np.ndarray:
        return self.T_base_world[:3, :3] @ np.asarray(p, dtype=float) + self.T_base_world[:3, 3]

    # ------------------------------------------------------------ bodies

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Position and (x, y, z, w) quaternion of an object or receptacle in the base frame."""
        if name in self._obj_body:
            b = self._obj_body[name]
        elif name in self._rec_body:
            b = self._rec_body[name]
        else:
            raise KeyError(f"no object or receptacle named {name!r}")
        r = self.T_base_world[:3, :3] @ self.data.xmat[b].reshape(3, 3)
        return self.to_base(self.data.xpos[b]), mat_to_quat(r)

    def set_object_pose(self, name: str, pos, quat=(0.0, 0.0, 0.0, 1.0)) -> None:
        """Place an object kinematically (base frame), with zero velocity."""
        if name not in self._obj_joint:
            raise KeyError(f"no object named {name!r}")
        r = self.T_world_base[:3, :3] @ quat_to_mat(quat)
        q = mat_to_quat(r)
        self.sim.data.set_joint_qpos(self._obj_joint[name], np.concatenate([self.to_world(pos), [q[3], q[0], q[1], q[2]]]))
        self.sim.data.set_joint_qvel(self._obj_joint[name], np.zeros(6))
        self.mj.mj_forward(self.model, self.data)

    def move_receptacle(self, name: str, floor_centre) -> None:
        """Put a (fixed) receptacle's body origin, the top centre of its floor, at ``floor_centre`` (base frame)."""
        self.model.body_pos[self._rec_body[name]] = self.to_world(floor_centre)

    def object_speed(self, name: str) -> float:
        return float(np.linalg.norm(self.sim.data.get_joint_qvel(self._obj_joint[name])[:3]))

    def object_positions(self) -> dict[str, np.ndarray]:
        return {o: self.object_pose(o)[0] for o in self.object_names}

    def object_bottom(self, name: str) -> float:
        """Height of the upright object's origin above its lowest collision point, m."""
        return self._obj_bottom[name]

    def collision_corners(self, name: str) -> np.ndarray:
        """(8 n, 3) corners of the bounding boxes of the object's n collision geoms, base frame, m."""
        m, d = self.model, self.data
        pts = []
        for g in self.object_geoms[name]:
            if not (m.geom_contype[g] or m.geom_conaffinity[g]):
                continue
            r = self.T_base_world[:3, :3] @ d.geom_xmat[g].reshape(3, 3)
            c = self.to_base(d.geom_xpos[g]) + r @ m.geom_aabb[g][:3]
            h = m.geom_aabb[g][3:]
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for sz in (-1, 1):
                        pts.append(c + r @ (h * [sx, sy, sz]))
        return np.array(pts)

    def hide_robot_geoms(self, hidden: bool) -> None:
        """Take the robot's geoms out of the drawn group and out of collisions (demo scene), or put them back."""
        m, g = self.model, self.robot_geoms
        group, contype, conaff = self._robot_geom_saved
        m.geom_group[g] = HIDDEN_GROUP if hidden else group
        m.geom_contype[g] = 0 if hidden else contype
        m.geom_conaffinity[g] = 0 if hidden else conaff
        self.robot_hidden = hidden
