"""A ray-cast tabletop for the geometry tests: a camera over a table with axis-aligned boxes, rendered to exact depth,
masks and a dense track of one box moving along a known path. Test double only (no simulator)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from supermimic.codec import depth_blob, image_blob, mask_to_rle
from supermimic.contracts import (
    AppearanceDescriptor,
    Box3D,
    CameraIntrinsics,
    GraspCandidate,
    Observation,
    RobotState,
    SafetyLimits,
    SceneObject,
    Subtask,
    Track2D,
    TrackFrame,
    Transform,
)
from supermimic.geometry.lift import look_at

W, H = 160, 120
TABLE_Z = 0.0




def intrinsics(w: int = W, h: int = H, fov_deg: float = 60.0) -> CameraIntrinsics:
    f = 0.5 * h / np.tan(np.radians(fov_deg) / 2)
    return CameraIntrinsics(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)


@dataclass
class Box:
    name: str
    lo: np.ndarray
    hi: np.ndarray
    color: tuple[int, int, int] = (200, 60, 60)

    def moved(self, centre: np.ndarray) -> Box:
        half = (self.hi - self.lo) / 2
        return Box(self.name, centre - half, centre + half, self.color)

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2


def render(boxes: list[Box], K: CameraIntrinsics, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact depth (camera z, m), id image (-1 table, -2 nothing, else box index) and RGB at pixel centres."""
    u, v = np.meshgrid(np.arange(K.width) + 0.5, np.arange(K.height) + 0.5)
    rays_c = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    R, o = T[:3, :3], T[:3, 3]
    rays = rays_c @ R.T  # base-frame direction whose camera z component is 1, so t is the depth
    best = np.full(len(rays), np.inf)
    ids = np.full(len(rays), -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = (TABLE_Z - o[2]) / rays[:, 2]
        hit = t_table > 0
        best[hit], ids[hit] = t_table[hit], -1
        for i, b in enumerate(boxes):
            t1 = (b.lo - o) / rays
            t2 = (b.hi - o) / rays
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            h = (tf >= tn) & (tn > 0) & (tn < best)
            best[h], ids[h] = tn[h], i
    depth = np.where(np.isfinite(best), best, 0.0).reshape(K.height, K.width).astype(np.float32)
    ids = ids.reshape(K.height, K.width)
    rgb = np.full((K.height, K.width, 3), 120, np.uint8)
    rgb[ids == -1] = (180, 170, 150)
    for i, b in enumerate(boxes):
        rgb[ids == i] = b.color
    return depth, ids, rgb


def _appearance() -> AppearanceDescriptor:
    return AppearanceDescriptor(hist=[1.0] + [0.0] * 47, mean_rgb=[200, 60, 60], area_px=100.0, aspect=1.0)


def scene_object(b: Box, ids: np.ndarray, index: int, receptacle: bool = False) -> SceneObject:
    mask = ids == index
    vv, uu = np.nonzero(mask)
    box = [float(uu.min()), float(vv.min()), float(uu.max() + 1), float(vv.max() + 1)] if len(uu) else [0, 0, 1, 1]
    return SceneObject(
        id=b.name, mask=mask_to_rle(mask), box=box, centroid=b.centre.tolist(), extent=(b.hi - b.lo).tolist(),
        appearance=_appearance(), is_receptacle=receptacle, top_z=float(b.hi[2]),
        opening=Box3D(min=[b.lo[0], b.lo[1], b.hi[2] - 0.01], max=[b.hi[0], b.hi[1], b.hi[2]]) if receptacle else None,
    )


@dataclass
class Scene:
    """Target box, destination tray and optional obstacles, seen by one camera."""

    target: Box = field(default_factory=lambda: Box("cube", np.array([0.38, -0.22, 0.0]), np.array([0.42, -0.18, 0.04])))
    destination: Box = field(default_factory=lambda: Box("tray", np.array([0.33, 0.15, 0.0]),
                                                         np.array([0.47, 0.29, 0.02]), (60, 60, 200)))
    obstacles: list[Box] = field(default_factory=list)
    K: CameraIntrinsics = field(default_factory=intrinsics)
    T: np.ndarray = field(default_factory=lambda: look_at(np.array([0.95, 0.0, 0.65]), np.array([0.4, 0.0, 0.0])))
    ee: tuple[float, float, float] = (0.2, 0.0, 0.5)

    def boxes(self, target: Box | None = None) -> list[Box]:
        return [target or self.target, self.destination, *self.obstacles]

    def observation(self) -> tuple[Observation, list[SceneObject]]:
        depth, ids, rgb = render(self.boxes(), self.K, self.T)
        state = RobotState(joint_positions=[0.0] * 7, ee_position=list(self.ee), ee_quat=[1.0, 0.0, 0.0, 0.0],
                           gripper_width=0.08)
        obs = Observation(rgb=image_blob(rgb), depth=depth_blob(depth), K=self.K,
                          T_base_cam=Transform.from_array(self.T), robot_state=state, timestamp=0.0)
        objects = [scene_object(self.target, ids, 0), scene_object(self.destination, ids, 1, receptacle=True)]
        objects += [scene_object(b, ids, 2 + i) for i, b in enumerate(self.obstacles)]
        return obs, objects

    def imagine(self, path: np.ndarray) -> tuple[Track2D, np.ndarray, np.ndarray]:
        """The target's centre moved along ``path`` (T, 3): its track (mask centroids), depth video and RGB frames."""
        frames, depths, rgbs = [], [], []
        for i, c in enumerate(path):
            depth, ids, rgb = render(self.boxes(self.target.moved(c)), self.K, self.T)
            mask = ids == 0
            vv, uu = np.nonzero(mask)
            ok = len(uu) > 0
            frames.append(TrackFrame(
                index=i, box=[float(uu.min()), float(vv.min()), float(uu.max() + 1), float(vv.max() + 1)] if ok else None,
                centroid_px=[float(uu.mean() + 0.5), float(vv.mean() + 0.5)] if ok else None, scale=1.0,
                confidence=1.0 if ok else 0.0, lost=not ok, mask=mask_to_rle(mask) if ok else None,
            ))
            depths.append(depth)
            rgbs.append(rgb)
        return Track2D(fps=16.0, width=self.K.width, height=self.K.height, frames=frames), np.stack(depths), np.stack(rgbs)

    def carry_path(self, n: int = 33, height: float = 0.15) -> np.ndarray:
        """Lift–arc–place of the target's centre onto the tray (what an imagined video shows)."""
        a = self.target.centre
        b = np.array([*self.destination.centre[:2], self.destination.hi[2] + (self.target.hi - self.target.lo)[2] / 2])
        t = np.linspace(0.0, 1.0, n)[:, None]
        p = a + t * (b - a)
        p[:, 2] += height * np.sin(np.pi * t[:, 0])
        return p


def subtask() -> Subtask:
    return Subtask(index=0, desc="put the cube on the tray", obj="cube", loc="tray", guide="a cube moves to the tray")


def grasp_for(b: Box) -> GraspCandidate:
    """Top-down grasp 1 cm below the top of the box."""
    return GraspCandidate(position=[*b.centre[:2].tolist(), float(b.hi[2] - 0.01)], quat=[1.0, 0.0, 0.0, 0.0],
                          width=float(b.hi[1] - b.lo[1]), quality=1.0, approach=[0.0, 0.0, -1.0])


def limits(top: float = 0.45) -> SafetyLimits:
    return SafetyLimits(workspace=Box3D(min=[0.1, -0.5, 0.0], max=[0.8, 0.5, top]), min_height=0.005, table_z=TABLE_Z,
                        max_speed=0.3, max_acceleration=1.0, max_gripper_width=0.085)
