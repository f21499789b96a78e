"""Synthetic RGB-D tabletop scenes, ray-cast with open3d in the tests: a table, boxes and cylinders, and a bin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from supermimic.geometry.lift import look_at


@dataclass
class Scene:
    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray  # (H, W) int: -1 table/background, i = object i
    K: np.ndarray
    T_base_cam: np.ndarray
    names: list[str]
    receptacle: list[bool]
    table_z: float


def _box(size, centre):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(centre) - np.asarray(size) / 2)
    return m


def _cylinder(radius, height, centre):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=40)
    m.translate(np.asarray(centre))
    return m


def tabletop_scene(h: int = 240, w: int = 320, table_z: float = 0.0, seed: int = 0) -> Scene:
    """Table at ``table_z`` with a box, a cylinder, a tall bottle and a 16 cm bin, seen from a camera above and in front."""
    parts: dict[str, list] = {
        "box": [_box((0.05, 0.04, 0.06), (0.45, -0.15, table_z + 0.03))],
        "can": [_cylinder(0.033, 0.10, (0.55, 0.05, table_z + 0.05))],
        "lemon": [_box((0.04, 0.04, 0.035), (0.40, 0.12, table_z + 0.0175))],
    }
    # a bin: floor 1 cm thick and four 1 cm walls, 8 cm high
    bx, by, s, wall, hgt = 0.65, -0.18, 0.16, 0.01, 0.08
    parts["bin"] = [
        _box((s, s, wall), (bx, by, table_z + wall / 2)),
        _box((wall, s, hgt), (bx - s / 2 + wall / 2, by, table_z + hgt / 2)),
        _box((wall, s, hgt), (bx + s / 2 - wall / 2, by, table_z + hgt / 2)),
        _box((s, wall, hgt), (bx, by - s / 2 + wall / 2, table_z + hgt / 2)),
        _box((s, wall, hgt), (bx, by + s / 2 - wall / 2, table_z + hgt / 2)),
    ]
    return render_parts(parts, ["bin"], h, w, table_z, seed)


def render_parts(parts: dict[str, list], receptacles: list[str], h: int = 240, w: int = 320, table_z: float = 0.0,
                 seed: int = 0) -> Scene:
    """Ray-cast the named groups of meshes on a table at ``table_z``, seen from a camera above and in front."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    names = list(parts)
    scene = o3d.t.geometry.RaycastingScene()
    owner = {}
    for i, name in enumerate(names):
        for mesh in parts[name]:
            gid = scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            owner[gid] = i
    table = _box((2.0, 2.0, 0.02), (0.5, 0.0, table_z - 0.01))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(table))

    f = 0.9 * w
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    T = look_at(np.array([0.0, 0.0, table_z + 0.75]), np.array([0.55, 0.0, table_z]))
    v, u = np.mgrid[0:h, 0:w]
    dirs_cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u, float)], axis=-1)
    dirs = dirs_cam @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], dirs.shape), dirs], axis=-1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6)))
    t_hit = ans["t_hit"].numpy().reshape(h, w)
    gid = ans["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    depth = np.where(np.isfinite(t_hit), t_hit, 0.0).astype(np.float32)  # the ray's z component is 1 in camera frame
    seg = np.full((h, w), -1)
    for g, i in owner.items():
        seg[gid == g] = i
    colours = np.array([[200, 40, 40], [40, 160, 60], [230, 210, 30], [60, 70, 200], [200, 90, 200]], float)
    rgb = np.empty((h, w, 3), float)
    rgb[:] = [150, 120, 90]
    for i in range(len(names)):
        rgb[seg == i] = colours[i % len(colours)]
    rgb += rng.normal(0, 6, rgb.shape)
    depth = depth + rng.normal(0, 0.0008, depth.shape).astype(np.float32) * (depth > 0)
    return Scene(np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32), seg, K, T, names,
                 [n in receptacles for n in names], table_z)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))
