"""Reference grasp proposals: an antipodal sampler on the object's point cloud for the xArm parallel-jaw gripper.

Gripper frame (the convention of ``GraspCandidate`` and of the robot's ``execute``): origin at the grip point between
the finger pads; z = ``approach`` (the direction the gripper moves in to reach the grasp; top-down is base -z);
y = the closing direction, the line between the pads; x = y cross z. ``quat`` is this frame's orientation in the base
frame, (x, y, z, w). ``width`` is the object's width across the pads plus a margin on each side.

One camera sees only the near side of an object, so the far contact is rarely observed. The sampler therefore models a
tabletop object as its top-view footprint extruded vertically (the convex hull of its points in the table plane) and
as mirror-symmetric about the centre of its top cap (its upward-facing points, normals within 15 degrees of vertical,
in the top 30 % of its height, which an elevated camera sees whole: a box's lid, a can's top, a ball's apex), after
keeping only the largest part of its points linked by short steps (``cluster_radius``). The closing line through the grip point meets the hull; the
farther of the two hits, mirrored, gives both contacts (the far side is cut short by the camera's view). A contact's
normal is the mean open3d normal of the observed side-facing points within 5 mm of it when there are any, else the
hull edge's outward normal, else the mirror of the other contact's.

Each sample (approach, closing direction, grip point) is scored by
- force closure: the outward normals at the two contacts must lie inside the friction cone around the closing line,
  score = min(n+ . y, -n- . y), required above cos(atan(mu));
- fit: the width plus margins must be within the maximum opening; score 1 - (width / opening)^4; an object too
  wide for the wanted margin but not for the least one is gripped fully open, at a fraction of the score;
- approach: top-down is preferred for tabletop objects (score 1, tilted approaches less);
- centring: grip points shifted off the top cap's centre score less (they let the object twist out);
- wrist turn: with the gripper's current closing direction known, grasps needing a larger turn about the vertical
  score less (a large turn during the approach disturbs small round objects), at most ``turn_weight`` less;
- collision (``supermimic.geometry.collision``): the gripper descends along the approach from its pre-grasp with the
  fingers fully open, then closes on the object. A scene point (anything but the target) inside the volume the
  fingers, knuckles, palm or wrist sweep on that descent, or inside what the fingers sweep closing from the full
  opening onto the object, or inside the forearm at the grasp; an object point inside the open fingers; or fingertips
  below what the object stands on: the grasp collides. Another yaw about the approach often clears a neighbour;
  colliding grasps are kept last with ``collision_free=False`` (the planner never picks them). The grip point's height is measured from
  what the object stands on: the table, or the top of the thing it was stacked on (``resting_height``), whose rim the
  fingers must not reach (they would close on it first and carry both); when no candidate there is collision-free
  (a fingertip meets something low beside the object on every side: a plate's wall behind it, a cube in front), it is
  raised in steps (``GraspParams.raise_step_m``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation
from supermimic.geometry.collision import CollisionModel, GripperModel, clearances


@dataclass(frozen=True)
class GripperGeometry:
    """The xArm gripper for the sampler. Lengths in metres.

    ``collision`` is the shared model of the fingers, knuckles, palm and the arm's distal links
    (``supermimic.geometry.collision``): the trajectory checks the same model along the carry."""

    max_opening: float = GripperModel().open_width  # the gripper's full opening, m (written once, in its model)
    margin: float = 0.008  # free space each side of the object at opening, wanted
    # the least free space each side: an object too wide for ``margin`` (a 7 cm block in the 85 mm gripper) is still
    # gripped with the fingers fully open when this much is left; such grasps score ``GraspParams.tight_weight`` of
    # their fit, below any grasp that has the wanted margin
    min_margin: float = 0.005
    table_clearance: float = 0.003
    min_grip_height: float = 0.03  # grip point above what the object stands on; lower, the fingertips push it away
    approach_height: float = 0.10  # the robot descends this far along the approach to the grasp (its pre-grasp)
    collision: CollisionModel = field(default_factory=CollisionModel)

    @property
    def approach_opening(self) -> float:
        """The fingers' opening during the descent: the gripper's full opening, which a binary gripper always opens
        to and no commanded opening exceeds."""
        return max(self.max_opening, self.collision.gripper.open_width)


@dataclass(frozen=True)
class GraspParams:
    yaws: int = 12
    offsets: tuple[float, ...] = (-0.012, 0.0, 0.012)  # grip point shifts along x, m
    tilts_deg: tuple[float, ...] = (0.0, 30.0)
    tilt_azimuths: int = 4
    friction: float = 0.5
    approach_weight_tilted: float = 0.6
    normal_radius: float = 0.012
    turn_weight: float = 0.3
    offset_scale: float = 0.015  # m; quality falls as exp(-(offset / scale)^2) away from the top cap's centre
    # m; object points are linked when closer than this, and only the largest linked part is the object: a mask's
    # edge pixel that sees another object across a depth jump (a bottle behind a block) would stretch the hull
    cluster_radius: float = 0.01
    # The grip height assumes nothing low stands beside the object. A cylinder between its plate's 2 cm wall and a
    # cube (irregular_traversal 1006) put a fingertip, 2 cm below the grip point, within the margin of the wall's top
    # at every yaw. When no candidate at the nominal height is collision-free, the grip point is raised in steps of
    # ``raise_step_m``, at most ``max_raises`` times and never closer than ``min_below_top_m`` to the object's top;
    # each raise costs ``raise_penalty`` of the quality (less of the object between the pads).
    raise_step_m: float = 0.01
    max_raises: int = 2
    min_below_top_m: float = 0.012
    raise_penalty: float = 0.15
    tight_weight: float = 0.1  # a grasp with less than the wanted free space each side keeps this share of its fit


@dataclass(frozen=True)
class RestParams:
    """How the sampler finds what an object stands on (``resting_height``). Lengths in metres.

    The grip height and the fingertips' clearance are measured from what the object stands on. That is the table,
    unless the object's lowest seen points lie well above it and meet, all round the object's base, a surface at
    their own height: the top of a block it was stacked on, whose rim shows just outside the object's mask. An
    object whose lower part is hidden behind something (a bin's wall, a neighbour in front) meets that occluder
    higher than its own lowest points, or on one side only, and keeps the table."""

    min_rest_m: float = 0.015  # lowest seen points this far above the table at least; below it, a curved underside
    bottom_band_m: float = 0.005  # the object's points this close to its lowest seen height are its base's rim
    adjacent_m: float = 0.01  # border points this close (3D) to the base's rim are what it meets there
    level_tol_m: float = 0.003  # a border point at most this far above the base's height is level with it
    face_m: float = 0.01  # ... and at most this far below it: the support's top, or its face just under the rim
    arc_deg: float = 150.0  # the level points must surround the base over at least this arc (about its centre)
    min_points: int = 10  # fewer level points than this are no support


def resting_height(obj: np.ndarray, border: np.ndarray, table_z: float, p: RestParams = RestParams()) -> float:
    """The height (base z, m) of what the object with points ``obj`` stands on: ``table_z``, or the height of the
    thing it sits on (see ``RestParams``). ``border`` holds the base-frame points of the pixels just outside the
    object's mask."""
    from scipy.spatial import cKDTree

    if len(obj) < 5 or len(border) < p.min_points:
        return table_z
    low = float(np.percentile(obj[:, 2], 1))
    if low - table_z < p.min_rest_m:
        return table_z
    rim = obj[obj[:, 2] < low + p.bottom_band_m]
    dist, _ = cKDTree(rim).query(border, distance_upper_bound=p.adjacent_m)
    near = border[np.isfinite(dist)]  # what the base's rim meets
    z = near[:, 2]
    level = (z >= low - p.face_m) & (z <= low + p.level_tol_m)
    higher = z > low + p.level_tol_m
    if level.sum() < max(p.min_points, higher.sum()):
        return table_z
    centre = np.median(obj[:, :2], axis=0)
    ang = np.sort(np.arctan2(*(near[level, :2] - centre).T[::-1]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    arc = 360.0 - np.rad2deg(gaps.max())
    return low if arc >= p.arc_deg else table_z


@dataclass
class Grasp:
    position: np.ndarray
    rotation: np.ndarray  # 3x3, columns = gripper x, y, z in base
    width: float
    quality: float
    approach: np.ndarray
    collision_free: bool
    tight: bool = False  # less than the wanted free space each side (``GripperGeometry.min_margin``)

    @property
    def quat(self) -> np.ndarray:
        return Rotation.from_matrix(self.rotation).as_quat()  # (x, y, z, w)


def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, radius: float) -> np.ndarray:
    """Unit normals by open3d (PCA of neighbours), oriented towards the camera (they point out of the surface)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    pcd.orient_normals_towards_camera_location(viewpoint)
    return np.asarray(pcd.normals)


def sample_antipodal_grasps(
    obj: np.ndarray,
    scene: np.ndarray,
    rest_z: float,
    viewpoint: np.ndarray,
    g: GripperGeometry = GripperGeometry(),
    p: GraspParams = GraspParams(),
    max_candidates: int = 16,
    current_closing: np.ndarray | None = None,
) -> list[Grasp]:
    """Grasp candidates for the object points ``obj`` (N, 3, base frame), best first; see the module docstring.

    ``scene`` holds the other points (base frame) the gripper must not hit. ``rest_z`` is the height of what the
    object stands on: the table plane, or the top of its support (``resting_height``); the fingertips stay above it.
    ``current_closing`` is the gripper's closing direction now (its y axis, base frame), when known.
    """
    from scipy.spatial import ConvexHull, QhullError

    obj = largest_part(obj, p.cluster_radius)
    if len(obj) < 5:
        return []
    normals = estimate_normals(obj, viewpoint, p.normal_radius)  # oriented to the camera: out of the seen surface
    try:
        hull = ConvexHull(obj[:, :2])
    except QhullError:
        return []
    hull_xy = obj[hull.vertices, :2]  # counter-clockwise in 2D
    top = float(np.percentile(obj[:, 2], 99.5))
    # the top cap: upward-facing points high on the object (a box's lid, a can's top, a ball's apex), which an
    # elevated camera sees whole, unlike the object's sides
    height = top - rest_z
    cap = (normals[:, 2] > np.cos(np.deg2rad(15))) & (obj[:, 2] > top - 0.3 * height)
    if cap.sum() < 5:
        cap = obj[:, 2] > top - max(0.004, 0.05 * height)
    centre = np.median(obj[cap], axis=0)
    grip_z = max(top - 0.03, rest_z + 0.5 * (top - rest_z), rest_z + g.min_grip_height)
    grip_z = min(grip_z, top - 0.005)
    near = scene[np.linalg.norm(scene[:, :2] - centre[:2], axis=1) < 0.2] if len(scene) else scene
    # the robot's mount is not an obstacle (the arm's model would meet it near the base); the sampler is not told
    # where the end-effector is, so only the mount's column is left out
    near = near[~g.collision.body.mask(near, None)] if len(near) else near
    cos_cone = np.cos(np.arctan(p.friction))
    out: list[Grasp] = []
    for k in range(p.max_raises + 1):
        z = grip_z + k * p.raise_step_m
        if k and (z > top - p.min_below_top_m or any(q.collision_free and not q.tight for q in out)):
            break
        out += _grasps_at(obj, normals, hull_xy, near, rest_z, np.array([centre[0], centre[1], z]), g, p,
                          cos_cone, current_closing, (1.0 - p.raise_penalty) ** k)
    out.sort(key=lambda q: (not q.collision_free, -q.quality))
    return out[:max_candidates]


def _grasps_at(obj, normals, hull_xy, near, rest_z, centre: np.ndarray, g: GripperGeometry, p: GraspParams,
               cos_cone: float, current_closing: np.ndarray | None, weight: float) -> list[Grasp]:
    """Every approach, yaw and offset about the grip point ``centre``; qualities scaled by ``weight``."""
    out: list[Grasp] = []
    for tilt in p.tilts_deg:
        azimuths = [0.0] if tilt == 0 else np.linspace(0, 2 * np.pi, p.tilt_azimuths, endpoint=False)
        for az in azimuths:
            t = np.deg2rad(tilt)
            approach = np.array([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), -np.cos(t)])
            for yaw in np.linspace(0, np.pi, p.yaws, endpoint=False):
                R = _frame(approach, yaw)
                for off in p.offsets:
                    gp = centre + off * R[:, 0]
                    grasp = _evaluate(obj, normals, hull_xy, near, rest_z, gp, R, g, p, cos_cone)
                    if grasp is None:
                        continue
                    grasp.quality *= weight * (1.0 if tilt == 0 else p.approach_weight_tilted * np.cos(t))
                    grasp.quality *= float(np.exp(-((off / p.offset_scale) ** 2)))  # off-centre grasps twist free
                    if current_closing is not None:
                        c = np.asarray(current_closing, float)[:2]
                        turn = np.arccos(np.clip(abs(c @ R[:2, 1]) / max(np.linalg.norm(c) * np.linalg.norm(R[:2, 1]), 1e-9), 0, 1))
                        grasp.quality *= 1.0 - p.turn_weight * turn / (np.pi / 2)
                    out.append(grasp)
    return out


def largest_part(points: np.ndarray, radius: float) -> np.ndarray:
    """The largest set of ``points`` linked by steps shorter than ``radius`` (m)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(points) < 2 or radius <= 0:
        return points
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    _, label = connected_components(graph, directed=False)
    return points[label == np.argmax(np.bincount(label))]


def _frame(approach: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation whose z is ``approach`` and whose y is the horizontal direction at ``yaw`` made orthogonal to z."""
    z = approach / np.linalg.norm(approach)
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y = y - z * (y @ z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def _hull_contacts(hull_xy: np.ndarray, origin: np.ndarray, d: np.ndarray):
    """Where the line origin + t d meets the convex polygon ``hull_xy`` (counter-clockwise): (t_lo, n_lo, t_hi, n_hi)
    with the outward edge normals there, or None if it misses."""
    a, b = hull_xy, np.roll(hull_xy, -1, axis=0)
    e = b - a
    normals = np.stack([e[:, 1], -e[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    # solve origin + t d = a + u e for each edge
    den = d[0] * (-e[:, 1]) - d[1] * (-e[:, 0])
    ok = np.abs(den) > 1e-12
    rel = a - origin
    t = np.where(ok, (rel[:, 0] * (-e[:, 1]) - rel[:, 1] * (-e[:, 0])) / np.where(ok, den, 1), np.nan)
    u = np.where(ok, (d[0] * rel[:, 1] - d[1] * rel[:, 0]) / np.where(ok, den, 1), np.nan)
    hit = ok & (u >= 0) & (u <= 1)
    if hit.sum() < 2:
        return None
    ts, ns = t[hit], normals[hit]
    i_lo, i_hi = int(np.argmin(ts)), int(np.argmax(ts))
    if ts[i_hi] - ts[i_lo] < 1e-4:
        return None
    return float(ts[i_lo]), ns[i_lo], float(ts[i_hi]), ns[i_hi]


def _contact_normal(obj, normals, contact_xy, fallback, radius: float = 0.005) -> np.ndarray | None:
    near = (np.linalg.norm(obj[:, :2] - contact_xy, axis=1) < radius) & (np.abs(normals[:, 2]) < 0.5)
    if near.sum() >= 3:
        n = normals[near, :2].mean(axis=0)
        if np.linalg.norm(n) > 1e-6:
            return n / np.linalg.norm(n)
    return fallback


def _evaluate(obj, normals, hull_xy, scene, rest_z, gp, R, g: GripperGeometry, p: GraspParams,
              cos_cone) -> Grasp | None:
    y_h = R[:2, 1]
    tilt_cos = float(np.linalg.norm(y_h))  # the closing line's horizontal part; 1 for top-down grasps
    if tilt_cos < 0.5:
        return None
    d = y_h / tilt_cos
    hit = _hull_contacts(hull_xy, gp[:2], d)
    if hit is None or not hit[0] < 0 < hit[2]:
        return None
    t_lo, n_lo, t_hi, n_hi = hit
    half = max(-t_lo, t_hi)  # mirror symmetry about the top cap's centre
    width = 2 * half / tilt_cos
    opening = width + 2 * g.margin
    tight = opening > g.max_opening
    if tight:  # too wide for the wanted margin: the fingers stay fully open, if the least margin is left
        if width + 2 * g.min_margin > g.max_opening:
            return None
        opening = g.max_opening
    mirror = np.eye(2) - 2 * np.outer(d, d)
    seen_lo = _contact_normal(obj, normals, gp[:2] - half * d, None)
    seen_hi = _contact_normal(obj, normals, gp[:2] + half * d, None)
    n_lo = seen_lo if seen_lo is not None else (mirror @ seen_hi if seen_hi is not None else
                                                (n_lo if -t_lo >= t_hi else mirror @ n_hi))
    n_hi = seen_hi if seen_hi is not None else (mirror @ n_lo if seen_lo is not None else
                                                (n_hi if t_hi >= -t_lo else mirror @ n_lo))
    fc = float(min(n_hi @ d, -(n_lo @ d)))
    if fc < cos_cone:
        return None
    fit = (p.tight_weight * (1.0 - ((width + 2 * g.min_margin) / g.max_opening) ** 4) if tight
           else 1.0 - (opening / g.max_opening) ** 4)
    collision_free = _collision_free(obj, scene, opening, gp, R, rest_z, g)
    quality = float(fc * fit) * (1.0 if collision_free else 0.1)
    return Grasp(gp, R, float(opening), quality, R[:, 2].copy(), collision_free, tight)


def _collision_free(obj, scene, width, gp, R, rest_z, g: GripperGeometry) -> bool:
    """See the module docstring: the descent and the closing are clear of the scene, the open fingers of the object,
    and the fingertips stay above the table. ``width`` is the opening the fingers close to (the object's, plus
    margins)."""
    model = g.collision
    if len(scene):
        found = clearances(scene, gp, R, width, model, closing_from=g.approach_opening, sweep_back=g.approach_height)
        if any(d < 0 for _, d, _ in found):
            return False
    # the target itself only meets the fingers (the rest lies above it); the fingers arrive fully open
    fingers_only = CollisionModel(model.gripper, model.arm, model.margin, False, model.body)
    found = clearances(obj, gp, R, g.approach_opening, fingers_only, sweep_back=g.approach_height)
    if any(d < 0 for name, d, _ in found if name.startswith("finger")):
        return False
    tip = model.gripper.fingertip_below
    for lo, hi in model.gripper.finger_boxes(g.approach_opening):
        corners = np.array([[x, y, tip] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
        if np.min((corners @ R.T + gp)[:, 2]) < rest_z + g.table_clearance:
            return False
    return True
