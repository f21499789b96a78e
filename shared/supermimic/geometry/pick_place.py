"""From the object's refined path to the gripper's pick-and-place command (paper, Action Executor: "the robot
executes the path" holding the grasp the planner chose)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from supermimic.contracts import Box3D, ExecuteCommand, GraspCandidate, GraspPose, SceneObject

from .rdp import rdp

FREE_ROOM_M = 0.03  # room around a released object beyond which a spot is as good as any (then nearer wins)


def opening_box(destination: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the destination's opening volume, base frame; its bounding box when it has no opening."""
    if destination.opening is not None:
        return np.asarray(destination.opening.min, float), np.asarray(destination.opening.max, float)
    c, e = np.asarray(destination.centroid, float), np.asarray(destination.extent, float)
    return c - e / 2, c + e / 2


def is_stack_destination(destination: SceneObject) -> bool:
    """A destination that is a thing, not a receptacle: what is put there is stacked on its top."""
    return not (destination.is_receptacle or destination.opening is not None)


def _half_xy(o: SceneObject | None) -> np.ndarray:
    """Half the footprint (x, y) of an object, base frame; zero without one. A carried object keeps its orientation,
    so its axis-aligned footprint holds at release too."""
    return np.asarray(o.extent[:2], float) / 2 if o is not None else np.zeros(2)


def _room(cand: np.ndarray, boxes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """For footprints centred at each of ``cand`` (N, 2): the gap (m) to the nearest of the axis-aligned ``boxes``
    (lo, hi, half: the half size of the footprint that must keep off that box); negative by the overlap's depth when
    it overlaps one; inf with no boxes."""
    room = np.full(len(cand), np.inf)
    for blo, bhi, half in boxes:
        lo, hi = blo - half, bhi + half  # grown by the footprint: the footprint overlaps iff its centre is inside
        gap = np.max(np.maximum(lo - cand, cand - hi), axis=1)  # apart when apart along one axis
        room = np.minimum(room, gap)
    return room


def _grid(centre: np.ndarray, half: np.ndarray, n: int = 9) -> np.ndarray:
    gu, gv = np.meshgrid(*(np.linspace(centre[k] - half[k], centre[k] + half[k], n) for k in (0, 1)))
    return np.stack([gu.ravel(), gv.ravel()], axis=1)


HandPart = tuple[np.ndarray, float]
"""One part of the closed hand around a carried object: the half size (x, y, base frame, m) of its footprint about
the object's centroid, and how far (m) its lowest point lies below that centroid (negative: above it), each grown by
the margin the hand keeps."""


def hand_parts(grasp: GraspCandidate | GraspPose, object_point: np.ndarray,
               parts: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]], margin: float = 0.0) -> list[HandPart]:
    """The footprint and height of each of ``parts`` (each a list of boxes (lo, hi) in the grip frame: the closed
    fingers, the knuckles, the palm) held at ``grasp`` around ``object_point`` (the carried object's centroid),
    grown by ``margin``. The fingers reach past the object along the closing line, and the knuckles and palm above it
    are wider still: a spot a released object fits may still put the palm on a tall thing beside it."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(np.asarray(grasp.quat, float)).as_matrix()
    out: list[HandPart] = []
    for boxes in parts:
        corners = np.array([[x, y, z] for lo, hi in boxes for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        rel = corners @ R.T + np.asarray(grasp.position, float) - np.asarray(object_point, float)
        out.append((np.max(np.abs(rel[:, :2]), axis=0) + margin, float(-np.min(rel[:, 2])) + margin))
    return out


def release_point(destination: SceneObject, obj: SceneObject | None, clearance: float,
                  aim: np.ndarray | None = None, margin: float = 0.02,
                  occupants: Sequence[SceneObject] = (), room_for: Sequence[SceneObject] = (),
                  hand: Sequence[HandPart] = ()) -> np.ndarray:
    """Where the carried object's centroid is released (base frame, m): above the destination's opening.

    xy: ``aim`` (the imagined final point) clamped into the opening shrunk by ``margin`` plus the object's half
    footprint (its centre without ``aim``), so the imagination chooses where in the receptacle and the geometry
    guarantees it is inside (where occupants leave no room so, the margin gives way before a spot on top of an
    occupant is taken). With ``occupants`` (things already lying in the destination) or ``room_for`` (things the
    plan brings to it later) the spot is moved, within the same bounds, to where the carried object's footprint keeps
    the most room from the occupants' (up to ``FREE_ROOM_M``; with ``hand``, the footprint of each part of the hand
    that comes down below an occupant's top at the release counts against that occupant too, so the fingers do not
    close on it and the palm does not come down on it: ``hand_parts``) and, after it, leaves the most room for the largest
    thing still to come; among spots as good, the one nearer the preferred point. A box set in the middle of a small
    bin leaves no room for the loaf that follows it; one pushed to a wall does. z: the destination's rim (``top_z``;
    the opening box's top, or the box's, when it is unknown), or the top of an occupant still under the object's
    footprint, plus the object's half height (its centroid is that far above its bottom) plus ``clearance``.
    """
    lo, hi = opening_box(destination)
    if destination.top_z is not None:
        hi[2] = destination.top_z
    centre = (lo + hi) / 2
    # Keep the whole object inside, not just its centroid: a release at the edge leaves it on the wall.
    own = _half_xy(obj)
    half = np.maximum((hi[:2] - lo[:2]) / 2 - margin - own, 0.0)
    xy = centre[:2] if aim is None or not np.all(np.isfinite(aim)) else np.clip(aim[:2], centre[:2] - half,
                                                                              centre[:2] + half)
    floor_z = hi[2]
    half_height = float(obj.extent[2]) / 2 if obj is not None else 0.0
    boxes = [(np.asarray(o.centroid[:2], float) - _half_xy(o), np.asarray(o.centroid[:2], float) + _half_xy(o),
              o.top_z if o.top_z is not None else o.centroid[2] + o.extent[2] / 2) for o in occupants]
    if boxes or room_for:
        at = floor_z + half_height + clearance  # the object's centroid at a release beside the occupants

        def need(top: float) -> np.ndarray:
            """The footprint that keeps off an occupant whose top is ``top``: the object's, and each hand part's
            that comes down below that top."""
            return np.max([own, *(half for half, below in hand if at - below < top)], axis=0)

        rects = [(blo, bhi, need(top)) for blo, bhi, top in boxes]
        # Spots keep ``margin`` from the walls; where every such spot overlaps an occupant, the margin gives way
        # before the occupant does: an object against the wall beats one set on top of another (irregular_traversal
        # 1006: an orange cube stacked on the red one in a small plate). The footprint stays inside the opening: a
        # centre let out to the plate's edge left the cube on its rim (1005, in a check run), a false success. Then
        # the hand's footprint gives way to the object's own: opening fingers that brush an occupant beat an object
        # dropped onto the occupant's edge (irregular_traversal 3503, held out: no spot in a 13 cm opening kept the
        # open fingers off the cylinder in it, the cube was released over the cylinder's top, fell onto its edge and
        # ended on the wall; a spot 6 cm from the cylinder had room for the cube itself).
        full = np.maximum((hi[:2] - lo[:2]) / 2 - own, 0.0)
        tries = [(half, rects), (full, rects)]
        if hand:
            own_rects = [(blo, bhi, own) for blo, bhi, _ in boxes]
            tries += [(half, own_rects), (full, own_rects)]
        for bound, rs in tries:
            cand = _grid(centre[:2], bound)
            room = _room(cand, rs)
            if np.max(room) >= -1e-9:  # touching is room enough
                break
        score = np.minimum(room, FREE_ROOM_M)
        if room_for:
            # room left for the largest thing still to come, wherever it then goes in the opening
            big = max(room_for, key=lambda o: float(np.prod(o.extent[:2])))
            bhalf = _half_xy(big)
            later = _grid(centre[:2], np.maximum((hi[:2] - lo[:2]) / 2 - margin - bhalf, 0.0))
            taken = [(blo, bhi, bhalf) for blo, bhi, _ in rects]
            left = np.array([np.max(_room(later, taken + [(c - own, c + own, bhalf)])) for c in cand])
            score = score + np.minimum(left, FREE_ROOM_M)
        score = score - 0.1 * np.linalg.norm(cand - xy, axis=1)
        xy = cand[int(np.argmax(score))]
        for blo, bhi, top in boxes:
            if np.all(xy + own > blo + 1e-9) and np.all(xy - own < bhi - 1e-9):
                floor_z = max(floor_z, float(top))
    return np.array([xy[0], xy[1], floor_z + half_height + clearance])


def occupants_of(destination: SceneObject, objects: Sequence[SceneObject], exclude: Sequence[str] = ()) -> list[SceneObject]:
    """The things (not receptacles) whose centroid lies inside ``destination``'s footprint: what already fills it."""
    lo, hi = (b[:2] for b in opening_box(destination))
    return [o for o in objects if o.id not in exclude and o.id != destination.id and not o.is_receptacle
            and o.opening is None and np.all(np.asarray(o.centroid[:2]) >= lo) and np.all(np.asarray(o.centroid[:2]) <= hi)]


def plan_pick_and_place(
    grasp: GraspCandidate | GraspPose,
    refined_path: np.ndarray,
    release_pose: np.ndarray,
    approach: float,
    lift_height: float,
    *,
    command_id: str,
    object_point: np.ndarray | None = None,
    retreat_height: float = 0.10,
    release_width: float = 0.08,
    max_gripper_width: float | None = None,
    max_speed: float | None = None,
    simplify_m: float = 0.004,
) -> ExecuteCommand:
    """Turn the OBJECT's path into the GRIPPER's pick-and-place command.

    The object is carried rigidly and its orientation is kept (a 2D track gives no rotation), so the grip point keeps
    its grasp-time offset from the object: g_t = p_t + (grasp.position - p_0), with p_0 = ``object_point`` (the
    object's centroid at rest; ``refined_path[0]`` when omitted), and the gripper keeps ``grasp.quat`` throughout.
    ``release_pose`` is the grip point at release (base frame, m), placed above the destination's opening; the last
    waypoint is exactly there. The robot lifts straight up by ``lift_height`` after closing (less when the path never
    rises that high), so the leading points below the lift's top are dropped: the vertical lift and a straight move
    to the first point above it replace them. The rest is simplified with 3D RDP at ``simplify_m``. ``approach`` is the pre-grasp height above the grasp (and the approach
    and retreat happen straight above the object and the release point).
    """
    path = np.asarray(refined_path, dtype=float).reshape(-1, 3)
    g = np.asarray(grasp.position, dtype=float)
    p0 = path[0] if object_point is None else np.asarray(object_point, dtype=float)
    grip = path + (g - p0)
    grip[-1] = np.asarray(release_pose, dtype=float)
    # the robot lifts straight up first; the leading points below the lift's top are replaced by that lift and a
    # straight move from its top to the first point at or above it (which is higher than what it replaces)
    lift = float(np.clip(grip[1:, 2].max() - g[2], 0.0, lift_height)) if len(grip) > 1 else 0.0
    above = np.flatnonzero(grip[1:, 2] >= g[2] + lift - 1e-9) + 1 if len(grip) > 1 else np.array([0])
    grip = grip[int(above[0]):]
    if len(grip) > 2:
        grip, _ = rdp(grip, simplify_m)
    width = float(grasp.width)
    if isinstance(grasp, GraspCandidate):
        width += 0.02  # open a little wider than the measured object width before closing
    if max_gripper_width is not None:
        width = min(width, max_gripper_width)
    return ExecuteCommand(
        command_id=command_id,
        grasp=GraspPose(position=g.tolist(), quat=list(grasp.quat), width=max(width, 0.0)),
        waypoints=grip.tolist(),
        approach_height=approach,
        lift_height=lift,
        release_width=release_width,
        retreat_height=retreat_height,
        max_speed=max_speed,
    )


def shifted_box(box: Box3D, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds for the object's point when the grip point (offset from it by ``offset``) must stay inside ``box``."""
    return np.asarray(box.min) - offset, np.asarray(box.max) - offset
