"""Collision model of the gripper and of the arm's distal links, checked against the observation's point cloud.

The refinement (``refine.py``) keeps the carried object's centroid φ from the obstacles: a point, not the hand that
holds it. This module models what actually sweeps the workspace and checks it along the motion the robot will make.

Grip frame (the convention of ``GraspCandidate`` and of the robot's ``execute``): origin at the grip point between the
finger pads, z = the approach direction (into the object; top-down is base -z), y = the closing direction, x = y × z.

Parts (sizes measured on the xArm gripper's and xArm7's link meshes, robosuite 1.5.2's ``xarm7`` with its gripper,
as axis-aligned bounds in the grip frame with the fingers fully open):
- two fingers: boxes beside the opening, ``finger_half_x`` across, ``finger_thickness`` thick, from
  ``fingertip_below`` below the grip point up to ``finger_top`` above it;
- the knuckles (the linkage that carries the fingers): one box, ``knuckle_half`` (x, y) wide, from ``knuckle_z``;
- the palm (the gripper's base link): one box, ``palm_half`` (x, y), from ``palm_z``;
- the wrist (links 6 and 7): a capsule along the tool axis, from ``wrist_z`` (z values are along -approach, above the
  grip point), radius ``wrist_radius``;
- the forearm (link 5): a capsule from the wrist's top towards the arm's shoulder, ``forearm_length`` long, radius
  ``forearm_radius``. Without the arm's joint angles this is the straight line to the shoulder; the elbow lies above
  that line, so the capsule sits at or below the true forearm near the wrist, where it can meet table clutter.

A pose is clear when every obstacle point is at least ``margin`` outside every part (sideways; see
:func:`clearances`). Distances in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class GripperModel:
    """The parallel-jaw gripper as boxes in the grip frame (m). z is along the approach: positive below the grip point
    for a top-down grasp, negative above it."""

    open_width: float = 0.085  # inner pad distance fully open; a binary gripper opens fully before each grasp
    finger_half_x: float = 0.016  # half the finger's width along x
    finger_thickness: float = 0.012  # along y, outward from the pad's inner face
    fingertip_below: float = 0.02  # the fingertips reach this far past the grip point along the approach
    finger_top: float = 0.03  # the finger box ends this far back from the grip point (the knuckles take over)
    knuckle_half: tuple[float, float] = (0.016, 0.09)  # x, y half sizes of the finger linkage
    knuckle_z: tuple[float, float] = (-0.11, -0.03)  # along the approach (negative: behind the grip point)
    palm_half: tuple[float, float] = (0.045, 0.055)  # x, y half sizes of the gripper's base link
    palm_z: tuple[float, float] = (-0.16, -0.038)

    def finger_boxes(self, width: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """The two fingers' boxes (lo, hi) with the pads ``width`` apart."""
        y = max(float(width), 0.0) / 2
        z0, z1 = -self.finger_top, self.fingertip_below
        hx = self.finger_half_x
        return [(np.array([-hx, y, z0]), np.array([hx, y + self.finger_thickness, z1])),
                (np.array([-hx, -y - self.finger_thickness, z0]), np.array([hx, -y, z1]))]

    def closing_boxes(self, from_width: float, to_width: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """The volume the fingers sweep while closing from ``from_width`` to ``to_width`` (pads' inner faces)."""
        wide, narrow = max(from_width, to_width), min(from_width, to_width)
        (lo_a, hi_a), (lo_b, hi_b) = self.finger_boxes(wide)
        (lo_n, _), (_, hi_n) = self.finger_boxes(narrow)
        return [(np.array([lo_a[0], lo_n[1], lo_a[2]]), hi_a), (lo_b, np.array([hi_b[0], hi_n[1], hi_b[2]]))]

    def body_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Knuckles and palm: the parts whose size does not depend on the opening."""
        kx, ky = self.knuckle_half
        px, py = self.palm_half
        return [(np.array([-kx, -ky, self.knuckle_z[0]]), np.array([kx, ky, self.knuckle_z[1]])),
                (np.array([-px, -py, self.palm_z[0]]), np.array([px, py, self.palm_z[1]]))]


@dataclass(frozen=True)
class ArmModel:
    """The xArm7's distal links as capsules. Lengths in m; the shoulder is in the base frame."""

    wrist_z: tuple[float, float] = (-0.30, -0.16)  # along the approach, behind the grip point (links 6-7)
    wrist_radius: float = 0.055
    forearm_length: float = 0.30  # from the wrist's top towards the shoulder (link 5)
    forearm_radius: float = 0.05
    shoulder: tuple[float, float, float] = (0.0, 0.0, 0.267)  # joint 2's axis above the base, m


@dataclass(frozen=True)
class RobotBody:
    """Where the robot's own body is in its observation, so its points are not taken for obstacles (a self filter).
    Base frame, m. The mount and the first links stand inside a column around the base's axis; the rest of the arm
    lies along the line from the shoulder to the end-effector (the observation's ``ee_position``)."""

    base_radius: float = 0.26  # horizontal radius of the mount and the first links (the workspace starts beyond)
    link_radius: float = 0.10  # around the shoulder-to-end-effector line
    shoulder: tuple[float, float, float] = (0.0, 0.0, 0.267)

    def mask(self, points: np.ndarray, ee_position: np.ndarray | Sequence[float] | None) -> np.ndarray:
        """True for the points that are the robot's own."""
        pts = np.asarray(points, float).reshape(-1, 3)
        own = np.linalg.norm(pts[:, :2], axis=1) < self.base_radius
        if ee_position is not None:
            own |= _segment_distance(pts, np.asarray(self.shoulder, float), np.asarray(ee_position, float)) \
                < self.link_radius
        return own


@dataclass(frozen=True)
class CollisionModel:
    gripper: GripperModel = field(default_factory=GripperModel)
    arm: ArmModel = field(default_factory=ArmModel)
    margin: float = 0.005  # m; obstacle points closer than this to a part collide
    include_arm: bool = True
    body: RobotBody = field(default_factory=RobotBody)  # the robot's own points, left out of the obstacles


@dataclass
class Contact:
    """The worst clearance found: which part, at which pose (index into the poses checked), how close (m, negative
    inside), and the obstacle point."""

    clearance: float
    part: str
    pose: int
    point: list[float]


def _box_distance(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed distance of points ``q`` (N, 3) to the box [lo, hi]: positive outside, minus the depth inside."""
    c, h = (lo + hi) / 2, (hi - lo) / 2
    d = np.abs(q - c) - h
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(np.max(d, axis=1), 0.0)
    return outside + inside


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((q - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(q - (a + t[:, None] * ab), axis=1)


def clearances(points: np.ndarray, position: np.ndarray, rotation: np.ndarray, width: float,
               model: CollisionModel, closing_from: float | None = None,
               sweep_back: float = 0.0, only: frozenset[str] | None = None) -> list[tuple[str, float, int]]:
    """(part, clearance, index of the nearest point) per part of ``model`` at one grip pose, for obstacle ``points``
    (N, 3, base frame). Clearance is the signed distance (m; negative inside) to the part grown by the model's margin
    sideways (the boxes' faces across the approach are not grown: the support under the fingertips is touched on
    purpose), so a part collides when its clearance is below zero.

    ``closing_from``: the fingers are checked over the volume they sweep closing from that opening to ``width``.
    ``sweep_back``: the pose is reached by moving along the approach from ``sweep_back`` behind it (the descent from
    the pre-grasp), so each part covers that stroke too; the forearm is taken at the pose itself, its lowest point on
    a top-down descent. ``only``: the names of the parts to check (all when None)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if not len(pts):
        return []
    p, R = np.asarray(position, float), np.asarray(rotation, float)
    g, arm, m = model.gripper, model.arm, model.margin
    fingers = g.closing_boxes(closing_from, width) if closing_from is not None else g.finger_boxes(width)
    boxes = list(zip(("finger_left", "finger_right"), fingers, strict=True))
    boxes += list(zip(("knuckles", "palm"), g.body_boxes(), strict=True))
    q = (pts - p) @ R
    grow = np.array([m, m, 0.0])
    out: list[tuple[str, float, int]] = []
    for name, (lo, hi) in boxes:
        if only is not None and name not in only:
            continue
        lo = lo - grow - np.array([0.0, 0.0, sweep_back])
        d = _box_distance(q, lo, hi + grow)
        k = int(np.argmin(d))
        out.append((name, float(d[k]), k))
    if model.include_arm:
        for name, a, b, r in arm_capsules(p, R, arm, sweep_back):
            if only is not None and name not in only:
                continue
            d = _segment_distance(pts, a, b) - r - m
            k = int(np.argmin(d))
            out.append((name, float(d[k]), k))
    return out


def arm_capsules(position: np.ndarray, rotation: np.ndarray, arm: ArmModel,
                 sweep_back: float = 0.0) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """(name, axis start, axis end, radius) of the wrist and forearm capsules at a grip pose, base frame."""
    z = np.asarray(rotation, float)[:, 2]
    p = np.asarray(position, float)
    w0, w1 = p + z * arm.wrist_z[1], p + z * arm.wrist_z[0]
    out = [("wrist", w0, w1 - z * sweep_back, arm.wrist_radius)]
    to_shoulder = np.asarray(arm.shoulder, float) - w1
    n = float(np.linalg.norm(to_shoulder))
    if n > 1e-9:
        out.append(("forearm", w1, w1 + to_shoulder / n * min(arm.forearm_length, n), arm.forearm_radius))
    return out


class CollisionChecker:
    """The obstacle cloud (base frame, m) in a KD-tree, and the model's clearance at grip poses."""

    def __init__(self, cloud: np.ndarray, model: CollisionModel | None = None) -> None:
        self.model = model or CollisionModel()
        pts = np.asarray(cloud, dtype=float).reshape(-1, 3)
        self.points = pts[np.all(np.isfinite(pts), axis=1)]
        self.tree = cKDTree(self.points) if len(self.points) else None
        g = self.model.gripper
        # a ball around the grip point that holds every gripper part (each capsule gets a ball of its own)
        self._reach = float(np.linalg.norm([max(g.palm_half[0], g.knuckle_half[0], g.finger_half_x),
                                            max(g.palm_half[1], g.knuckle_half[1], g.open_width / 2 + g.finger_thickness),
                                            max(-g.palm_z[0], g.fingertip_below)])) + self.model.margin

    def clearance(self, position: np.ndarray, rotation: np.ndarray, width: float,
                  closing_from: float | None = None, sweep_back: float = 0.0,
                  exclude: np.ndarray | None = None) -> Contact | None:
        """The part nearest an obstacle at one grip pose (see :func:`clearances`); None when nothing is in reach.
        ``exclude`` (one flag per cloud point) marks points to ignore (the held object's, say)."""
        if self.tree is None:
            return None
        p = np.asarray(position, float)
        keep = None if exclude is None else ~np.asarray(exclude, bool)
        groups: list[tuple[np.ndarray, float, frozenset[str]]] = [
            (p, self._reach + sweep_back, frozenset({"finger_left", "finger_right", "knuckles", "palm"}))]
        if self.model.include_arm:
            for name, a, b, r in arm_capsules(p, rotation, self.model.arm, sweep_back):
                groups.append(((a + b) / 2, float(np.linalg.norm(b - a)) / 2 + r + self.model.margin,
                               frozenset({name})))
        best: Contact | None = None
        for centre, radius, names in groups:
            idx = np.asarray(self.tree.query_ball_point(centre, radius), dtype=int)
            if keep is not None and len(idx):
                idx = idx[keep[idx]]
            if not len(idx):
                continue
            for name, d, k in clearances(self.points[idx], p, rotation, width, self.model, closing_from,
                                         sweep_back, only=names):
                if best is None or d < best.clearance:
                    best = Contact(d, name, 0, self.points[idx[k]].tolist())
        return best

    def box_clearance(self, centre: np.ndarray, half: np.ndarray, part: str = "held_object") -> Contact | None:
        """The clearance of an axis-aligned box (base frame: ``centre``, ``half`` extents), grown by the model's margin
        on every side, from the obstacles; None when nothing is in reach. The object the gripper holds during the
        carry is such a box: the grip point's offset from its centre stays fixed, and a tall carton hangs well below
        the fingers."""
        if self.tree is None:
            return None
        c, h = np.asarray(centre, float), np.asarray(half, float)
        idx = np.asarray(self.tree.query_ball_point(c, float(np.linalg.norm(h)) + self.model.margin), dtype=int)
        if not len(idx):
            return None
        m = self.model.margin
        d = _box_distance(self.points[idx], c - h - m, c + h + m)
        k = int(np.argmin(d))
        return Contact(float(d[k]), part, 0, self.points[idx[k]].tolist())

    def sweep(self, positions: np.ndarray, rotation: np.ndarray, width: float,
              exclude: np.ndarray | None = None) -> Contact | None:
        """The worst clearance over a sequence of grip positions (one orientation, one opening)."""
        worst: Contact | None = None
        for i, p in enumerate(np.asarray(positions, float).reshape(-1, 3)):
            c = self.clearance(p, rotation, width, exclude=exclude)
            if c is not None and (worst is None or c.clearance < worst.clearance):
                c.pose = i
                worst = c
        return worst


def collides(contact: Contact | None) -> bool:
    return contact is not None and contact.clearance < 0.0


def segment_points(points: Sequence[np.ndarray] | np.ndarray, step: float) -> np.ndarray:
    """A polyline resampled at ``step`` (m) or finer, keeping its vertices: the poses a sweep is checked at."""
    p = np.asarray(points, float).reshape(-1, 3)
    if len(p) < 2:
        return p
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
    return np.concatenate(out)
