"""The reference family: CPU only, no weights, real classical algorithms (see ``sm_perception.algorithms``).

MediaPipe Hands serves both families (it runs on the CPU with its bundled models), so its backend lives here.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from supermimic.codec import mask_to_rle
from supermimic.contracts import (
    Box3D,
    GraspCandidate,
    GraspsResponse,
    HandFrame,
    ObjectsResponse,
    SceneObject,
    Track2D,
    TrackFrame,
    WristTrack,
)
from supermimic.contracts.errors import PerceptionCode
from supermimic.service import ServiceError

from ..algorithms.appearance import describe_appearance, mask_box
from ..algorithms.cloud import backproject, to_frame, valid_depth
from ..algorithms.depth import scale_cue_depth
from ..algorithms.grasps import GripperGeometry, resting_height, sample_antipodal_grasps
from ..algorithms.hands import MediaPipeHands, pick_demonstrating_hand
from ..algorithms.table import Segment, TabletopParams, fit_table_plane, segment_tabletop
from ..algorithms.track import TrackParams, TrackPose, track_object
from ..settings import Settings
from . import DepthResult


class _NoLoad:
    def load(self) -> None:
        pass

    def warmup(self) -> None:
        pass


# ---------------------------------------------------------------- hands


class MediaPipeHandsBackend:
    name = "mediapipe"

    def __init__(self, settings: Settings):
        self.detector = MediaPipeHands(
            settings.hands_model_complexity, settings.hands_min_detection_confidence, settings.hands_min_tracking_confidence
        )

    def load(self) -> None:
        import mediapipe as mp  # noqa: F401  (import cost paid at start-up, not on the first request)

    def warmup(self) -> None:
        self.detector.detect(np.zeros((2, 96, 128, 3), np.uint8))

    def hands(self, frames: np.ndarray, fps: float) -> WristTrack:
        chosen = pick_demonstrating_hand(self.detector.detect(frames))
        if all(d is None for d in chosen):
            raise ServiceError(422, PerceptionCode.NO_HAND_DETECTED, f"no hand was found in any of the {len(frames)} frames",
                               {"frames": len(frames)})
        out = []
        for t, det in enumerate(chosen):
            if det is None:
                out.append(HandFrame(index=t, detected=False))
                continue
            lms = [[float(u), float(v)] for u, v in det.landmarks]
            out.append(HandFrame(index=t, detected=True, landmarks_px=lms, wrist_px=lms[0], handedness=det.handedness,
                                 score=det.score))
        return WristTrack(fps=fps, width=int(frames.shape[2]), height=int(frames.shape[1]), frames=out)


def make_hands(settings: Settings) -> MediaPipeHandsBackend:
    return MediaPipeHandsBackend(settings)


# ---------------------------------------------------------------- objects


def scene_object(i: int, rgb: np.ndarray, seg: Segment, label: str | None = None) -> SceneObject:
    extent = [float(x) for x in seg.extent]
    return SceneObject(
        id=f"object_{i}",
        mask=mask_to_rle(seg.mask),
        box=mask_box(seg.mask),
        centroid=[float(x) for x in seg.centroid],
        extent=extent,
        appearance=describe_appearance(rgb, seg.mask, extent),
        label=label,
        is_receptacle=seg.is_receptacle,
        opening=Box3D(frame="base", min=seg.opening[0].tolist(), max=seg.opening[1].tolist()) if seg.opening else None,
        top_z=seg.top_z,
    )


class TabletopObjects(_NoLoad):
    """RANSAC table plane, DBSCAN clusters above it, masks by projection (``algorithms.table``). Cannot name objects."""

    name = "tabletop"

    def __init__(self, settings: Settings):
        self.params = TabletopParams(
            table_distance=settings.table_distance_m,
            min_height=settings.min_height_m,
            eps=settings.cluster_eps_m,
            min_points=settings.min_cluster_points,
            max_height=settings.max_object_height_m,
            robot_base_radius=settings.robot_base_radius_m,
            stride=settings.cloud_stride,
        )

    def objects(self, rgb, depth, K, T_base_cam, queries) -> ObjectsResponse:
        segments, table_z = segment_tabletop(depth, K, T_base_cam, self.params, rgb=rgb)
        segments.sort(key=lambda s: mask_box(s.mask)[0])  # stable ids: left to right in the image
        return ObjectsResponse(objects=[scene_object(i, rgb, s) for i, s in enumerate(segments)], table_z=table_z)


def make_objects(settings: Settings) -> TabletopObjects:
    return TabletopObjects(settings)


# ---------------------------------------------------------------- track


def track_message(poses: list[TrackPose], fps: float, h: int, w: int) -> Track2D:
    frames = [
        TrackFrame(
            index=p.index,
            box=p.box,
            centroid_px=None if p.centroid is None else [float(p.centroid[0]), float(p.centroid[1])],
            scale=p.scale,
            confidence=float(p.confidence),
            occluded=p.occluded,
            lost=p.lost,
            mask=None if p.mask is None else mask_to_rle(p.mask),
        )
        for p in poses
    ]
    return Track2D(fps=fps, width=w, height=h, frames=frames)


def box_mask(box: list[float], h: int, w: int) -> np.ndarray:
    u0, v0, u1, v1 = (int(round(x)) for x in box)
    m = np.zeros((h, w), bool)
    m[max(0, v0) : min(h, v1), max(0, u0) : min(w, u1)] = True
    return m


class TemplateFlowTracker(_NoLoad):
    """Masked template matching plus inverse-compositional Lucas-Kanade (``algorithms.track``)."""

    name = "template-flow"

    def __init__(self, settings: Settings):
        self.params = TrackParams()

    def track(self, frames, fps, mask, box, query) -> Track2D:
        t, h, w, _ = frames.shape
        if mask is None and box is None:
            raise ServiceError(422, PerceptionCode.TARGET_REQUIRED, "the reference tracker needs the target's frame-0 mask or box"
                               + (" (text queries need the foundation backend)" if query else ""))
        target = mask if mask is not None else box_mask(box, h, w)
        if not target.any():
            raise ServiceError(422, PerceptionCode.EMPTY_TARGET, "the target's frame-0 mask or box covers no pixel")
        return track_message(track_object(frames, target, self.params), fps, h, w)


def make_track(settings: Settings) -> TemplateFlowTracker:
    return TemplateFlowTracker(settings)


# ---------------------------------------------------------------- depth


def frame0_target(track: Track2D, reference: np.ndarray) -> np.ndarray:
    """The object's frame-0 mask from the track: its mask, else its box cut to what stands in front of the box's
    border depth (the surface the object rests on)."""
    from supermimic.codec import rle_to_mask

    h, w = reference.shape
    f0 = track.frames[0]
    if f0.mask is not None:
        m = rle_to_mask(f0.mask)
        if m.shape != (h, w):
            raise ServiceError(422, PerceptionCode.MASK_SIZE_MISMATCH, f"track mask is {m.shape}, depth is {(h, w)}")
        return m
    if f0.box is None:
        raise ServiceError(422, PerceptionCode.TRACK_REQUIRED, "the track's frame 0 has neither a mask nor a box")
    m = box_mask(f0.box, h, w)
    border = m & ~cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & valid_depth(reference)
    if border.any():
        m &= valid_depth(reference) & (reference < np.median(reference[border]) - 0.005)
    return m


class ScaleCueDepth(_NoLoad):
    """Sensor depth for the static background, z_t = z_0 / s_t for the tracked object (``algorithms.depth``).

    Needs the robot's frame-0 sensor depth and the target's track. The reference depth is already metric, so the
    alignment is the identity (scale 1, shift 0)."""

    name = "scale-cue"

    def depth(self, frames, K, reference, track, indices) -> DepthResult:
        t, h, w, _ = frames.shape
        if reference is None:
            raise ServiceError(422, PerceptionCode.REFERENCE_DEPTH_REQUIRED, "the reference depth backend needs reference_depth "
                               "(the sensor depth of frame 0)")
        if track is None:
            raise ServiceError(422, PerceptionCode.TRACK_REQUIRED, "the reference depth backend needs the target's track")
        if len(track.frames) != t:
            raise ServiceError(422, PerceptionCode.TRACK_LENGTH_MISMATCH, f"track has {len(track.frames)} frames, video has {t}")
        mask0 = frame0_target(track, reference)
        if not mask0.any():
            raise ServiceError(422, PerceptionCode.EMPTY_TARGET, "the track's frame-0 target covers no pixel")
        vs, us = np.nonzero(mask0)
        c0 = np.array([us.mean(), vs.mean()])
        if track.frames[0].centroid_px is not None:
            c0 = np.asarray(track.frames[0].centroid_px, float)
        poses = []
        for i in indices:
            f = track.frames[i]
            ok = not f.lost and f.centroid_px is not None and f.scale is not None and f.scale > 0
            poses.append((np.asarray(f.centroid_px, float), float(f.scale), 0.0) if ok else None)
        return DepthResult(scale_cue_depth(reference, mask0, poses, c0), list(indices), scale=1.0, shift=0.0)


def make_depth(settings: Settings) -> ScaleCueDepth:
    return ScaleCueDepth()


# ---------------------------------------------------------------- grasps


def object_and_scene_clouds(depth, K, T_base_cam, mask, stride: int = 2):
    """Base-frame points of the object (full resolution) and of the rest of the scene (stride-subsampled)."""
    obj_cam, _ = backproject(depth, K, mask)
    away = ~cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    scene_cam, _ = backproject(depth, K, away, stride=stride)
    return to_frame(obj_cam, T_base_cam), to_frame(scene_cam, T_base_cam)


def border_cloud(depth, K, T_base_cam, mask, band_px: int = 5, exclude=None):
    """Base-frame points of the pixels within ``band_px`` of the mask, outside it: what the object meets in the
    image (``algorithms.grasps.resting_height`` reads what it stands on from them). Pixels of ``exclude`` (H, W bool:
    the scene's receptacles, whose walls' tops are no support) are left out."""
    size = 2 * band_px + 1
    band = cv2.dilate(mask.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool) & ~mask
    if exclude is not None:
        band &= ~exclude
    points, _ = backproject(depth, K, band)
    return to_frame(points, T_base_cam)


def table_height(scene: np.ndarray, distance: float = 0.006) -> float:
    plane, _ = fit_table_plane(scene[:: max(1, len(scene) // 20000)], distance)
    return float(-plane[3] / plane[2])


def grasp_message(grasps, max_candidates: int) -> GraspsResponse:
    return GraspsResponse(
        candidates=[
            GraspCandidate(
                position=[float(x) for x in g.position],
                quat=[float(x) for x in g.quat],
                width=float(g.width),
                quality=float(g.quality),
                approach=[float(x) for x in g.approach],
                collision_free=bool(g.collision_free),
            )
            for g in grasps[:max_candidates]
        ]
    )


class AntipodalGrasps(_NoLoad):
    """Antipodal sampler with force-closure, opening-fit, approach and collision scores (``algorithms.grasps``)."""

    name = "antipodal"

    def __init__(self, settings: Settings):
        self.gripper = GripperGeometry(max_opening=settings.gripper_max_opening_m)
        self.min_points = settings.min_grasp_points

    def grasps(self, rgb, depth, K, T_base_cam, mask, max_candidates, ee_quat=None, receptacles=None) -> GraspsResponse:
        obj, scene = object_and_scene_clouds(depth, K, T_base_cam, mask)
        if len(obj) < self.min_points:
            raise ServiceError(422, PerceptionCode.INSUFFICIENT_POINTS,
                               f"the mask has {len(obj)} pixels with valid depth; at least {self.min_points} are needed",
                               {"valid_points": len(obj), "required": self.min_points})
        if len(scene) < 100:
            raise ServiceError(422, PerceptionCode.INSUFFICIENT_POINTS, "too few scene points outside the mask to find the table")
        table_z = table_height(scene)
        scene = scene[scene[:, 2] > table_z + 0.005]  # the table itself is the plane constraint, not points
        # mask pixels on the object's silhouette that see the table behind it would widen the footprint
        obj = obj[obj[:, 2] > table_z + 0.004]
        if len(obj) < self.min_points:
            raise ServiceError(422, PerceptionCode.INSUFFICIENT_POINTS, f"only {len(obj)} of the mask's points are above the table",
                               {"valid_points": len(obj), "required": self.min_points})
        viewpoint = np.asarray(T_base_cam)[:3, 3]
        closing = None if ee_quat is None else Rotation.from_quat(ee_quat).as_matrix()[:, 1]
        # a thing stacked on another stands on that one's top, not on the table: the grip height and the
        # fingertips' clearance are measured from there, or the fingers close on the support too. A receptacle's
        # walls are never that support: a cube in a tray's corner meets two walls' tops level with its lowest seen
        # points, all round its seen side (held-out irregular_traversal 2800: no grasp was left collision-free)
        rest_z = resting_height(obj, border_cloud(depth, K, T_base_cam, mask, exclude=receptacles), table_z)
        grasps = sample_antipodal_grasps(obj, scene, rest_z, viewpoint, self.gripper, max_candidates=max_candidates,
                                         current_closing=closing)
        return grasp_message(grasps, max_candidates)


def make_grasps(settings: Settings) -> AntipodalGrasps:
    return AntipodalGrasps(settings)
