"""The one call of the coordinator's loop: imagined track + per-frame depth -> safe pick-and-place command.

Steps (paper, FDP and Action Executor): dense 2D track -> RDP waypoints -> metric depth per waypoint -> back-projection
with K -> base frame (T_base_cam) -> refinement (w_s·C_smooth + w_c·C_coll against the observation's obstacle cloud)
-> gripper command keeping the grasp's offset from the object -> the gripper (closed on the object) and the arm's wrist
and forearm checked at every pose of the carry (``collision.py``), the carry raised where they would touch.

The refinement keeps the carried object's centroid φ clear; the hand that holds it is wider (its knuckles reach 9 cm
from the grip point) and the wrist rises above it, so they are checked on their own. The approach and the closing are
checked by the grasp sampler with the same model, on the raw cloud, before a grasp is chosen.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from supermimic.codec import blob_depth, encode_png, rle_to_mask
from supermimic.contracts import (
    ExecuteCommand,
    GraspCandidate,
    Observation,
    SafetyLimits,
    SceneObject,
    Subtask,
    Track2D,
)
from supermimic.contracts.errors import TrajectoryCode

from .ablations import static_waypoints, straight_carry
from .collision import CollisionChecker, CollisionModel, Contact, collides, segment_points
from .errors import TrajectoryError
from .lift import depth_to_points, lift_to_3d, scale_intrinsics
from .pick_place import hand_parts, is_stack_destination, occupants_of, plan_pick_and_place, release_point
from .rdp import rdp
from .refine import RefineWeights, refine_path

ABLATIONS = (None, "no_path_guidance", "no_fdp")
PLANNER_ABLATIONS = ("no_hit", "no_parsing")  # they change the plan, not the geometry


@dataclass(frozen=True)
class TrajectoryParams:
    """Tuning of the track -> command pipeline. Lengths in metres unless the name says px."""

    rdp_epsilon_px: float = 4.0
    min_valid_frames: int = 5
    min_valid_fraction: float = 0.3  # of the track's frames
    depth_window_px: int = 2  # half window of the depth read when the frame has no mask
    phi: float = 0.04  # φ of C_coll, also the clearance the refinement enforces
    weights: RefineWeights = field(default_factory=RefineWeights)
    step: float = 0.01  # densification step of the refined path
    cutoff: float = 0.15  # obstacles farther than this do not act on the path
    collision_margin: float = 0.015  # m; a refined path closer than this to an obstacle is infeasible
    table_margin: float = 0.01  # points up to this above the table are the table, not obstacles
    cloud_stride: int = 2  # pixel stride of the obstacle cloud (1 below 320 px wide)
    voxel: float = 0.01  # obstacle voxel size; each occupied column is filled down to the table
    mask_dilate_px: int = 5  # grow object masks before removing their points (edge pixels)
    ee_exclusion_radius: float = 0.10  # around the end-effector; and the column above it (the arm)
    endpoint_exclusion: float = 0.02  # beyond the object's half size, around the start and the release point
    approach_height: float = 0.10
    lift_height: float = 0.12
    retreat_height: float = 0.10
    release_width: float = 0.08
    release_clearance: float = 0.04  # object bottom above the destination's opening at release
    # the same onto a thing (stacking: a destination that is no receptacle), whose top is small and has no wall to
    # keep what drops on it: lower, so it lands where it is let go (tower_and_basket 3103: a cube let go 4 cm above a
    # 5.6 cm block came to rest beside it)
    stack_release_clearance: float = 0.015
    carry_clearance: float = 0.015  # object bottom above the table while carried
    grid_cells: int = 8  # no_fdp: candidate grid per side
    carry_height: float = 0.15  # no_fdp / no_path_guidance: carry height above the surface
    simplify_m: float = 0.004  # 3D RDP of the gripper waypoints sent to the robot
    refine_max_iter: int = 100  # L-BFGS-B iterations
    # the hand and the arm along the carry (``collision.py``): the gripper, closed on the object, and the wrist and
    # forearm are checked from the lift's top to the release; carry waypoints near a contact are raised
    collision: CollisionModel = field(default_factory=CollisionModel)
    hand_check_step: float = 0.01  # m between the grip poses checked along the carry
    hand_lift_step: float = 0.01  # m a carry point near a contact is raised per round
    hand_lift_radius: float = 0.06  # m; carry points this close (horizontally) to a contact's pose are raised
    hand_lift_rounds: int = 25  # raising rounds before the carry is declared infeasible
    # m the release may then rise, by ``hand_lift_step``, when the hand still meets something at the release itself
    # (the palm on a box standing beside the spot in a small bin): the object drops that much further
    release_rise_max: float = 0.06
    # the carried object's box (its perceived extent, with the model's margin) is checked at every pose of the carry
    # and raises it as the hand does (tidy_up 1011 and 1012 at 2f423ab: the held milk carton, which hangs below the
    # fingers, touched the can and the can the bottle; the refinement keeps only the object's centre phi clear)
    check_held_object: bool = True


@dataclass
class TrajectoryPlan:
    """What the geometry produced: the command for the robot and every intermediate (JSON-serialisable)."""

    command: ExecuteCommand
    artifacts: dict[str, Any] = field(default_factory=dict)


def _json_points(a: np.ndarray) -> list[list[float] | None]:
    return [None if not np.all(np.isfinite(p)) else [float(x) for x in p] for p in np.asarray(a, dtype=float)]


def _find(objects: list[SceneObject], oid: str) -> SceneObject | None:
    return next((o for o in objects if o.id == oid), None)


def estimate_table_z(points: np.ndarray, bin_m: float = 0.005) -> float:
    """Height of the dominant horizontal plane: the most populated z bin of the base-frame cloud."""
    z = points[:, 2]
    if not len(z):
        return 0.0
    lo, hi = np.percentile(z, [1, 99])
    bins = max(int((hi - lo) / bin_m), 1)
    hist, edges = np.histogram(z, bins=bins, range=(lo, hi + 1e-9))
    k = int(np.argmax(hist))
    sel = z[(z >= edges[k]) & (z < edges[k + 1])]
    return float(np.median(sel)) if len(sel) else float(lo)


def fill_below(points: np.ndarray, table_z: float, voxel: float) -> np.ndarray:
    """Solid obstacles from a single view: voxelise the visible points at ``voxel`` and fill each occupied column down
    to the table (tabletop objects rest on it, and one camera sees only their front and top surfaces, so a path could
    otherwise pass behind a visible face). Returns voxel centres (M, 3)."""
    if not len(points):
        return points.reshape(0, 3)
    keys = np.unique(np.floor(points / voxel).astype(np.int64), axis=0)
    floor_k = int(np.floor(table_z / voxel))
    heights = np.maximum(keys[:, 2] - floor_k, 0) + 1
    rep = np.repeat(np.arange(len(keys)), heights)
    step = np.arange(rep.size) - np.repeat(np.cumsum(heights) - heights, heights)
    cols = keys[rep].copy()
    cols[:, 2] -= step
    cols = np.unique(cols, axis=0)
    centres = (cols + 0.5) * voxel
    return centres[centres[:, 2] > table_z]


def obstacle_cloud(
    observation: Observation,
    objects: list[SceneObject],
    target: SceneObject,
    destination: SceneObject | None,
    release: np.ndarray | None,
    table_z: float | None,
    p: TrajectoryParams,
    depth: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Obstacles for C_coll: the observation's depth back-projected to the base frame, minus the table plane (z <= table
    + margin), the target's own pixels (it is carried), the destination's interior under the release point and the
    robot itself (points near the end-effector and the column above it, and its body: ``CollisionModel.body``); what is left is made solid with
    :func:`fill_below`. Returns (points (M, 3), table z)."""
    d = blob_depth(observation.depth) if depth is None else depth
    K = observation.K.matrix()
    if d.shape != (observation.K.height, observation.K.width):
        K = scale_intrinsics(K, d.shape[1] / observation.K.width, d.shape[0] / observation.K.height)
    T = observation.T_base_cam.as_array()
    pts, pix = depth_to_points(d, K, T, stride=p.cloud_stride if d.shape[1] >= 320 else 1)
    tz = estimate_table_z(pts) if table_z is None else table_z
    drop = pts[:, 2] <= tz + p.table_margin
    mask = rle_to_mask(target.mask)
    if mask.shape == d.shape:
        if p.mask_dilate_px > 0:
            k = 2 * p.mask_dilate_px + 1
            mask = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        drop |= mask.reshape(-1)[pix]
    if destination is not None and release is not None:
        box = destination.opening
        if box is not None:
            lo, hi = np.asarray(box.min), np.asarray(box.max)
        else:
            c, e = np.asarray(destination.centroid), np.asarray(destination.extent)
            lo, hi = c - e / 2, c + e / 2
        inside_xy = np.all((pts[:, :2] >= lo[:2] - 0.01) & (pts[:, :2] <= hi[:2] + 0.01), axis=1)
        drop |= inside_xy & (pts[:, 2] <= release[2])
    ee = np.asarray(observation.robot_state.ee_position)
    horiz = np.linalg.norm(pts[:, :2] - ee[:2], axis=1)
    drop |= (horiz < p.ee_exclusion_radius) & (pts[:, 2] > ee[2] - p.ee_exclusion_radius)
    # the rest of the robot (its mount and links as the camera saw them), which the arm's model would otherwise meet
    drop |= p.collision.body.mask(pts, ee)
    return fill_below(pts[~drop], tz + p.table_margin, p.voxel), tz


def _valid_track(track: Track2D, p: TrajectoryParams) -> tuple[np.ndarray, np.ndarray, list[Any]]:
    ok = [f for f in track.frames if f.centroid_px is not None and not f.lost]
    need = max(p.min_valid_frames, math.ceil(p.min_valid_fraction * len(track.frames)))
    if len(ok) < need:
        raise TrajectoryError(TrajectoryCode.TRACK_LOST, f"{len(ok)} of {len(track.frames)} track frames are valid; {need} needed",
                              {"valid": len(ok), "frames": len(track.frames), "needed": need})
    px = np.array([f.centroid_px for f in ok], dtype=float)
    idx = np.array([f.index for f in ok], dtype=int)
    return px, idx, ok


def _warp_to_end(path: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Move the path's end onto ``end``, spreading the correction along the arc length (start unchanged)."""
    if len(path) < 2:
        return np.vstack([path, end])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    frac = s / s[-1] if s[-1] > 1e-9 else np.linspace(0.0, 1.0, len(path))
    return path + frac[:, None] * (end - path[-1])


def trajectory_from_imagination(
    track: Track2D | None,
    depth: np.ndarray | None,
    depth_indices: list[int] | None,
    observation: Observation,
    objects: list[SceneObject],
    subtask: Subtask,
    grasp: GraspCandidate,
    *,
    command_id: str,
    limits: SafetyLimits | None = None,
    ablation: str | None = None,
    params: TrajectoryParams | None = None,
    room_for: list[str] | None = None,
) -> TrajectoryPlan:
    """Imagined video's track and depth -> the execute command for the robot (paper, FDP + Action Executor).

    ``depth`` is (T, H, W) metres, ``depth[i]`` being video frame ``depth_indices[i]`` (frame i when None).
    ``ablation`` is None, ``no_path_guidance`` or ``no_fdp`` (which needs neither track nor depth); the planner's
    ablations ``no_hit`` and ``no_parsing`` do not change the geometry and run the full method. ``limits`` are the
    robot's: the grip point's workspace, minimum height and table height (estimated from the depth when omitted).
    ``room_for``: ids of the scene objects that later subtasks bring to the same destination; the release leaves
    room for them. Raises :class:`TrajectoryError` with ``track_lost``, ``depth_invalid``, ``path_infeasible`` or
    ``bad_input``.
    """
    p = params or TrajectoryParams()
    if ablation in PLANNER_ABLATIONS:
        ablation = None
    if ablation not in ABLATIONS:
        raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"unknown ablation {ablation!r}; expected one of "
                              f"{ABLATIONS[1:] + PLANNER_ABLATIONS} or None")
    obj = _find(objects, subtask.obj)
    if obj is None:
        raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"subtask object {subtask.obj!r} is not among the scene objects")
    dest = _find(objects, subtask.loc)
    try:
        obs_depth = blob_depth(observation.depth)
    except ValueError as exc:  # CodecError, or a blob stored by reference
        raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"observation depth: {exc}") from exc
    K = observation.K.matrix()
    T = observation.T_base_cam.as_array()
    centroid = np.asarray(obj.centroid, dtype=float)
    half_h = float(obj.extent[2]) / 2
    art: dict[str, Any] = {"ablation": ablation, "command_id": command_id, "subtask": subtask.index}

    # 1-5: the object's path (centroid, base frame) from the imagination, or the ablation's
    if ablation == "no_fdp":
        aim = None
    else:
        if track is None:
            raise TrajectoryError(TrajectoryCode.TRACK_LOST, "no track of the object in the imagined video")
        px, idx, ok = _valid_track(track, p)
        art["dense_track"] = {"frame_indices": idx.tolist(), "px": px.tolist(), "width": track.width,
                              "height": track.height}
        if depth is None or len(depth) == 0:
            raise TrajectoryError(TrajectoryCode.DEPTH_INVALID, "no depth for the imagined video")
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim != 3:
            raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"depth must be (T, H, W), got shape {depth.shape}")
        d_idx = list(range(len(depth))) if depth_indices is None else list(depth_indices)
        if len(d_idx) != len(depth):
            raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"{len(depth)} depth frames but {len(d_idx)} depth indices")
        if ablation == "no_path_guidance":
            keep = np.array([0, len(px) - 1])
        else:
            _, keep = rdp(px, p.rdp_epsilon_px)
        art["rdp"] = {"epsilon_px": p.rdp_epsilon_px, "track_indices": keep.tolist(),
                      "frame_indices": idx[keep].tolist(), "px": px[keep].tolist()}
        # work at the depth's resolution: K was calibrated for the observation, the track is at the video's
        hd, wd = depth.shape[1:]
        su, sv = wd / track.width, hd / track.height
        Kd = scale_intrinsics(K, wd / observation.K.width, hd / observation.K.height)
        masks = []
        for f in (ok[i] for i in keep):
            m = rle_to_mask(f.mask) if f.mask is not None else None
            if m is not None and m.shape != (hd, wd):
                m = cv2.resize(m.astype(np.uint8), (wd, hd), interpolation=cv2.INTER_NEAREST) > 0
            masks.append(m)
        uv = px[keep] * [su, sv]
        lifted = lift_to_3d(uv, idx[keep], depth, Kd, T, masks, depth_indices=d_idx, window=p.depth_window_px,
                            reference_point=centroid)
        art["lifted"] = {"frame": "base", "frame_indices": idx[keep].tolist(), "points": _json_points(lifted)}
        valid = np.all(np.isfinite(lifted), axis=1)
        if not valid.any():
            raise TrajectoryError(TrajectoryCode.DEPTH_INVALID, f"depth is invalid at all {len(keep)} waypoints")
        path = lifted[valid]
        if not np.allclose(path[0], centroid):
            path = np.vstack([centroid, path])
        aim = path[-1]

    occupants = occupants_of(dest, objects, exclude=[obj.id]) if dest is not None else []
    to_come = [o for o in objects if o.id in set(room_for or ()) and o.id != obj.id]
    gripper = p.collision.gripper
    knuckles, palm = gripper.body_boxes()
    hand = hand_parts(grasp, centroid, [gripper.finger_boxes(float(grasp.width)), [knuckles], [palm]],
                      p.collision.margin)
    clearance = p.stack_release_clearance if dest is not None and is_stack_destination(dest) else p.release_clearance
    release = (release_point(dest, obj, clearance, aim, occupants=occupants, room_for=to_come, hand=hand)
               if dest is not None else
               np.array([aim[0], aim[1], max(aim[2], centroid[2]) + p.release_clearance]) if aim is not None else None)
    if release is None:
        raise TrajectoryError(TrajectoryCode.BAD_INPUT, f"destination {subtask.loc!r} is not among the scene objects")
    art["release_object_point"] = release.tolist()
    art["release_occupants"] = [o.id for o in occupants]
    art["release_room_for"] = [o.id for o in to_come]

    if ablation == "no_fdp":
        path, info = static_waypoints(centroid, release, obs_depth, K, T, cells=p.grid_cells,
                                      carry_height=p.carry_height, lift_height=p.lift_height)
        art["static_waypoints"] = info
    elif ablation == "no_path_guidance":
        path = straight_carry(centroid, release, max(centroid[2] + p.lift_height, release[2]))
    else:
        path = _warp_to_end(path, release)
    art["object_path"] = {"frame": "base", "points": _json_points(path)}

    # 6: refinement of the object's path inside the workspace the grip point is allowed (shifted to the object)
    offset = np.asarray(grasp.position, dtype=float) - centroid
    cloud, table_z = obstacle_cloud(observation, objects, obj, dest, release,
                                    None if limits is None else limits.table_z, p, obs_depth)
    lo, hi = np.full(3, -10.0), np.full(3, 10.0)
    if limits is not None:
        # 1 mm inside the box: the robot checks its limits exactly, and a bound-hugging solution must not round out
        lo = np.asarray(limits.workspace.min) - offset + 0.001
        hi = np.asarray(limits.workspace.max) - offset - 0.001
        lo[2] = max(lo[2], limits.table_z + limits.min_height - offset[2] + 0.001)
    lo[2] = max(lo[2], table_z + half_h + p.carry_clearance)
    # the fixed endpoints may sit below the carry floor (the object rests on the table); bounds bind the rest
    hi = np.maximum(hi, lo)
    radius = float(np.max(np.asarray(obj.extent[:2]))) / 2 + p.endpoint_exclusion
    result = refine_path(path, cloud, p.weights, p.phi, (lo, hi), True, step=p.step, cutoff=p.cutoff,
                         exclude_points=np.stack([centroid, release]), exclude_radius=radius,
                         max_iter=p.refine_max_iter)
    art["refined_path"] = {"frame": "base", "points": _json_points(result.path)}
    art["refine"] = {"cost_initial": result.cost_initial, "cost_final": result.cost_final,
                     "min_clearance": result.min_clearance, "iterations": result.iterations,
                     "in_workspace": result.in_workspace, "obstacle_points": int(len(cloud)), "table_z": table_z,
                     "phi": p.phi, "weights": asdict(p.weights)}
    def refused(message: str, details: dict[str, Any]) -> TrajectoryError:
        """A refusal that keeps what was computed before it (``art``), to be looked at like a plan."""
        art["refusal"] = message
        return TrajectoryError(TrajectoryCode.PATH_INFEASIBLE, message, details, artifacts=art)

    interior = result.path[1:-1]
    if not (np.all(interior >= lo - 1e-6) and np.all(interior <= hi + 1e-6)):
        raise refused("refined path leaves the workspace", art["refine"])
    if result.min_clearance < p.collision_margin:
        raise refused(f"refined path passes {result.min_clearance:.3f} m from an obstacle (< {p.collision_margin} m)",
                      art["refine"])

    # 7: the gripper's command, its carry raised until the hand and the arm's links clear the obstacles
    def command_for(path: np.ndarray) -> ExecuteCommand:
        return plan_pick_and_place(  # the path ends at the release (raised by clear_the_hand when it must be)
            grasp, path, path[-1] + offset, p.approach_height, p.lift_height, command_id=command_id,
            object_point=centroid, retreat_height=p.retreat_height, release_width=p.release_width,
            max_gripper_width=None if limits is None else limits.max_gripper_width, simplify_m=p.simplify_m,
        )

    held = np.asarray(obj.extent, dtype=float) / 2 if p.check_held_object else None
    command, carried, contact = clear_the_hand(command_for, result.path, cloud, grasp, hi[2], p, held)
    art["hand_collision"] = contact
    art["command"] = command.model_dump()  # refused or not: a refusal's contact pose indexes this command's carry
    if carried is not result.path:
        art["refined_path"] = {"frame": "base", "points": _json_points(carried)}
        art["release_object_point"] = carried[-1].tolist()
    refusal = carry_refusal(contact)
    if refusal is not None:
        raise refused(refusal, contact)
    if limits is not None:
        wl, wh = np.asarray(limits.workspace.min), np.asarray(limits.workspace.max)
        wps = np.asarray(command.waypoints)
        if not (np.all(wps >= wl) and np.all(wps <= wh)):
            raise refused("a gripper waypoint is outside the robot's workspace",
                          {"workspace": limits.workspace.model_dump()})
    return TrajectoryPlan(command=command, artifacts=art)


def carry_refusal(hand: dict[str, Any]) -> str | None:
    """Why the carry ``clear_the_hand`` made is refused, or None. Its margin is the clearance the carry is raised to
    keep, not a wall: a carry that still comes inside the margin after the raising, with every part of the model
    clear of every obstacle point, runs (the record keeps how far inside it came, ``within_margin``). Only a part
    that would itself reach an obstacle (clearance below minus the margin) refuses the attempt. Held-out meal_prep
    2002 and 2007 were refused for knuckles 1 mm inside the margin, 5 mm clear of the cereal box in the bin."""
    contact = hand.get("contact")
    if contact is None or contact["clearance"] >= 0:
        hand["within_margin"] = False
        return None
    if contact["clearance"] >= -hand["margin"]:
        hand["within_margin"] = True
        return None
    return (f"the {contact['part']} would reach an obstacle {(-contact['clearance'] - hand['margin']) * 1000:.0f} mm "
            f"deep on the carry, after raising it {hand['rounds']} times"
            + (f" and the release {hand['release_raised_m'] * 1000:.0f} mm" if hand.get("release_raised_m") else ""))


def carry_poses(command: ExecuteCommand, step: float) -> np.ndarray:
    """The grip positions the robot passes on the carry: from the lift's top through the waypoints to the release."""
    g = np.asarray(command.grasp.position, float)
    return segment_points(np.vstack([g + [0.0, 0.0, command.lift_height], np.asarray(command.waypoints, float)]), step)


def _worst(contacts: list[Contact | None]) -> Contact | None:
    """The contact of least clearance among one per pose (None where nothing was in reach), its ``pose`` set."""
    worst = min((c for c in contacts if c is not None), key=lambda c: c.clearance, default=None)
    if worst is not None:
        worst.pose = contacts.index(worst)
    return worst


def clear_the_hand(command_for: Any, path: np.ndarray, cloud: np.ndarray, grasp: GraspCandidate, top: float,
                   p: TrajectoryParams, held: np.ndarray | None = None) -> tuple[ExecuteCommand, np.ndarray, dict[str, Any]]:
    """Check the gripper (closed on the object at the grasp's width) and the wrist and forearm at every pose of the
    carry against ``cloud`` (the observation's obstacles: neither the target, carried with the hand, nor the
    destination's interior under the release), and raise the object path's interior points within
    ``hand_lift_radius`` of a contact by ``hand_lift_step`` (up to ``top``) until the carry is clear, at most
    ``hand_lift_rounds`` times. Where the carry's interior can rise no more and the hand still meets something near
    the release (the path's last point), the release itself rises by the same step, up to ``release_rise_max``: the
    object drops further, and the palm is not driven into a box standing beside the spot. The obstacles are voxel
    centres, so half a voxel is added to the model's margin.

    ``held``: the half extents of the object the gripper carries (base frame), a box around the object's path point
    at each pose (the grip keeps its offset from it). Its contacts raise the carry as the hand's do, but never
    refuse it: the perceived extent is a bound, not the object's shape, and a tall thing touching the object's rest
    would otherwise refuse every grasp of it. Returns the command, the object path it was made from and a record
    (the worst contact of the hand, the worst of the held object, the rounds, how far the release rose)."""
    from scipy.spatial.transform import Rotation

    model = p.collision
    model = CollisionModel(model.gripper, model.arm, model.margin + p.voxel / 2, model.include_arm, model.body)
    checker = CollisionChecker(cloud, model)
    R = Rotation.from_quat(np.asarray(grasp.quat, float)).as_matrix()
    width = float(grasp.width)
    path = np.asarray(path, float)
    offset = np.asarray(grasp.position, float) - path[0]
    rounds = rises = 0
    max_rises = int(round(p.release_rise_max / p.hand_lift_step))
    while True:
        command = command_for(path)
        poses = carry_poses(command, p.hand_check_step)
        contacts = [checker.clearance(q, R, width) for q in poses]
        bad = [i for i, c in enumerate(contacts) if collides(c)]
        worst = _worst(contacts)
        held_worst: Contact | None = None
        if held is not None:
            boxes = [checker.box_clearance(q - offset, held) for q in poses]
            bad = sorted(set(bad) | {i for i, c in enumerate(boxes) if collides(c)})
            held_worst = _worst(boxes)
        if not bad:
            break
        grip = path + offset
        near = np.zeros(len(path), dtype=bool)
        for i in bad:
            near |= np.linalg.norm(grip[:, :2] - poses[i, :2], axis=1) < p.hand_lift_radius
        at_release = bool(near[-1])
        near[0] = near[-1] = False  # the object's rest and its release stay where they are, at first
        near &= path[:, 2] < top - 1e-9
        if near.any() and rounds < p.hand_lift_rounds:
            path = path.copy()  # the command just made holds the old one
            path[near, 2] = np.minimum(path[near, 2] + p.hand_lift_step, top)
            rounds += 1
        elif at_release and rises < max_rises and path[-1, 2] + p.hand_lift_step <= top + 1e-9:
            path = path.copy()
            path[-1, 2] += p.hand_lift_step
            rises += 1
        else:
            break
    record = {"rounds": rounds, "release_raised_m": round(rises * p.hand_lift_step, 6), "poses": int(len(poses)),
              "colliding_poses": len(bad), "margin": model.margin, "contact": None if worst is None else asdict(worst),
              "held_contact": None if held_worst is None else asdict(held_worst)}
    return command, path, record


def overlay_png(first_frame_rgb: np.ndarray, plan: TrajectoryPlan) -> bytes:
    """PNG of the dense track (line) and the RDP waypoints (circles) drawn on the first imagined frame."""
    img = np.ascontiguousarray(np.asarray(first_frame_rgb, dtype=np.uint8)[..., :3]).copy()
    a = plan.artifacts
    track = a.get("dense_track")
    if track:
        sx, sy = img.shape[1] / track["width"], img.shape[0] / track["height"]
        px = np.asarray(track["px"], dtype=float) * [sx, sy]
        # cv2 draws at integer pixel indices; continuous centres are index + 0.5
        pts = np.round(px - 0.5).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (255, 220, 0), 2, cv2.LINE_AA)
        for q in np.asarray(a.get("rdp", {}).get("px", []), dtype=float).reshape(-1, 2) * [sx, sy]:
            cv2.circle(img, (int(round(q[0] - 0.5)), int(round(q[1] - 0.5))), 5, (255, 0, 0), -1, cv2.LINE_AA)
    info = a.get("static_waypoints")
    if info:
        for key, color in (("object_px", (0, 255, 0)), ("waypoint_px", (255, 0, 0)), ("destination_px", (0, 0, 255))):
            q = info[key]
            cv2.circle(img, (int(round(q[0] - 0.5)), int(round(q[1] - 0.5))), 6, color, 2, cv2.LINE_AA)
    return encode_png(img)
