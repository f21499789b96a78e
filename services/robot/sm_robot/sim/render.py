"""The simulator's RGB-D camera: where it is mounted, its calibration (K, T_base_cam), and rendering.

Images come straight from ``mujoco.Renderer`` (top row first), so K applies without flipping. Depth is metres along
the optical axis, 0 where the far plane was hit (no return).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sm_robot.sim.rotations import mat_to_quat
from sm_robot.sim.scene import HIDDEN_GROUP, Scene
from supermimic.contracts import CameraIntrinsics

# Camera across the table from the robot, looking down at the workspace (like an Orbbec Femto Bolt on a tripod).
CAMERA_EYE_BASE = np.array([1.10, 0.0, 0.62])  # relative to the base origin; z relative to the table surface
CAMERA_TARGET_BASE = np.array([0.40, 0.0, 0.0])
CAMERA_FOVY_DEG = 52.0


@dataclass
class SimCamera:
    K: CameraIntrinsics
    T_base_cam: np.ndarray  # 4x4, camera (OpenCV axes) -> base


def camera_mount() -> dict[str, Any]:
    """The camera body of the MuJoCo model (world frame): position, orientation (w, x, y, z) and vertical FOV."""
    from sm_robot.sim import env as envmod

    base_world = np.array([-0.16 - envmod.TABLE_FULL_SIZE[0] / 2, 0.0, 0.912])  # the xArm mount's base origin
    table_rel = envmod.TABLE_TOP_Z - base_world[2]
    eye = base_world + CAMERA_EYE_BASE + np.array([0, 0, table_rel])
    target = base_world + CAMERA_TARGET_BASE + np.array([0, 0, table_rel])
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    r_mj = np.stack([right, up, -fwd], axis=1)  # MuJoCo camera looks along -z with +y up
    q = mat_to_quat(r_mj)
    return dict(pos=eye, quat_wxyz=[q[3], q[0], q[1], q[2]], fovy=CAMERA_FOVY_DEG)


class SceneRenderer:
    """Renders the scene from its camera at ``width`` x ``height`` pixels."""

    def __init__(self, scene: Scene, width: int, height: int):
        mujoco = scene.mj
        self.scene, self.width, self.height = scene, width, height
        self._renderer = mujoco.Renderer(scene.model, height, width)
        # Shadow and reflection passes cost ~40% of a software-rendered 640x480 frame and change no pixel by more
        # than a few levels in these scenes (one overhead light, matte table).
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._vopt = mujoco.MjvOption()
        self._vopt.sitegroup[:] = 0  # robosuite's grip-site guide cylinder would show up in RGB and depth

    def make_camera(self) -> SimCamera:
        s = self.scene
        fovy = math.radians(float(s.model.cam_fovy[s.cam_id]))
        fy = (self.height / 2) / math.tan(fovy / 2)
        k = CameraIntrinsics(fx=fy, fy=fy, cx=self.width / 2, cy=self.height / 2, width=self.width, height=self.height)
        s.mj.mj_forward(s.model, s.data)
        r_mj = s.data.cam_xmat[s.cam_id].reshape(3, 3)
        t_world_cam = np.eye(4)
        t_world_cam[:3, :3] = r_mj @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes: x right, y down, z forward
        t_world_cam[:3, 3] = s.data.cam_xpos[s.cam_id]
        return SimCamera(K=k, T_base_cam=s.T_base_world @ t_world_cam)

    def hide_group(self) -> None:
        """Stop drawing the group the robot's geoms go to when hidden (``Scene.hide_robot_geoms``)."""
        self._vopt.geomgroup[HIDDEN_GROUP] = 0

    def _update_scene(self) -> None:
        self._renderer.update_scene(self.scene.data, camera=self.scene.cam_id, scene_option=self._vopt)

    def _no_return(self, depth: np.ndarray) -> np.ndarray:
        m = self.scene.model
        depth[depth >= 0.99 * float(m.stat.extent * m.vis.map.zfar)] = 0.0  # no return
        return depth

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
        return self._no_return(depth)

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB and depth of one scene update (the same instant)."""
        self._update_scene()
        rgb = self._renderer.render().copy()
        self._renderer.enable_depth_rendering()
        try:
            depth = self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()
        return rgb, self._no_return(depth)

    def segmentation(self) -> dict[str, np.ndarray]:
        """Instance masks of objects and receptacles (and 'robot'). For tests and the scorer ONLY."""
        s = self.scene
        self._renderer.enable_segmentation_rendering()
        try:
            self._update_scene()
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        geom_ids = np.where(types == int(s.mj.mjtObj.mjOBJ_GEOM), ids, -1)
        owners = {**s.object_geoms, **s.receptacle_geoms}
        if not s.robot_hidden:
            owners["robot"] = s.robot_geoms
        return {n: np.isin(geom_ids, g) for n, g in owners.items()}
