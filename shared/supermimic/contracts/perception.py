"""Perception contracts: hands, scene objects, 2D tracks, depth video and grasp candidates."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from .common import (
    MAX_FRAME_INDEX,
    MAX_SIDE_PX,
    Blob,
    Box3D,
    BoxPx,
    CameraIntrinsics,
    Contract,
    MaskRLE,
    Quat,
    Vec2,
    Vec3,
)
from .robot import Observation


class Video(Contract):
    """A video. ``blob`` is MP4 (H.264) or ``application/x-png-frames`` when exact pixels matter."""

    blob: Blob
    fps: float = Field(ge=0.1, le=1000, description="frames per second")


class HandFrame(Contract):
    """MediaPipe hand landmarks for one frame, in pixels. ``detected`` is False when no hand was found."""

    index: int = Field(ge=0, le=MAX_FRAME_INDEX)
    detected: bool
    landmarks_px: Annotated[list[Vec2], Field(min_length=21, max_length=21)] | None = None
    wrist_px: Vec2 | None = None
    handedness: str | None = Field(default=None, description="MediaPipe's label; it assumes a mirrored image")
    score: float | None = None


class WristTrack(Contract):
    """The demonstrator's hand over a video: one ``HandFrame`` per frame, in order."""

    fps: float = Field(ge=0.1, le=1000, description="frames per second")
    width: int = Field(gt=0, le=MAX_SIDE_PX)
    height: int = Field(gt=0, le=MAX_SIDE_PX)
    frames: list[HandFrame]


class HandsRequest(Contract):
    video: Video


class AppearanceDescriptor(Contract):
    """What an object looks like, comparable across scenes.

    ``hist`` is an L1-normalised hue-saturation histogram (``hist_bins`` = [hue, sat]) over the object's pixels;
    ``mean_rgb`` its mean colour (0-255); ``extent_m`` its size in metres when depth is known.
    """

    hist: list[float]
    hist_bins: Annotated[list[int], Field(min_length=2, max_length=2)] = [12, 4]
    mean_rgb: Vec3
    area_px: float
    aspect: float = Field(description="box width / height in pixels")
    extent_m: Vec3 | None = None


class SceneObject(Contract):
    """One segmented thing on the robot's table (an object or a receptacle)."""

    id: str
    mask: MaskRLE
    box: BoxPx
    centroid: Vec3 = Field(description="3D centroid, base frame, m")
    extent: Vec3 = Field(description="axis-aligned size in the base frame, m")
    appearance: AppearanceDescriptor
    label: str | None = None
    is_receptacle: bool = False
    opening: Box3D | None = Field(default=None, description="the volume an object placed inside occupies")
    top_z: float | None = Field(default=None, description="highest point, base frame, m")


class ObjectsRequest(Contract):
    observation: Observation
    queries: list[str] | None = Field(default=None, description="text queries (foundation backend)")


class ObjectsResponse(Contract):
    objects: list[SceneObject]
    table_z: float | None = Field(default=None, description="table plane height, base frame, m")


class TrackRequest(Contract):
    video: Video
    mask: MaskRLE | None = Field(default=None, description="the target in frame 0")
    box: BoxPx | None = None
    query: str | None = Field(default=None, description="text query (foundation backend)")


class TrackFrame(Contract):
    index: int = Field(ge=0, le=MAX_FRAME_INDEX)
    box: BoxPx | None
    centroid_px: Vec2 | None
    scale: float | None = Field(description="apparent size relative to frame 0")
    confidence: float
    occluded: bool = False
    lost: bool = False
    mask: MaskRLE | None = None


class Track2D(Contract):
    """A dense 2D track of one object through a video, in pixels."""

    fps: float = Field(ge=0.1, le=1000, description="frames per second")
    width: int = Field(gt=0, le=MAX_SIDE_PX)
    height: int = Field(gt=0, le=MAX_SIDE_PX)
    frames: list[TrackFrame]


class DepthRequest(Contract):
    video: Video
    K: CameraIntrinsics
    reference_depth: Blob | None = Field(default=None, description="NPZ metric depth of frame 0 (sensor)")
    track: Track2D | None = Field(default=None, description="the target's track, used by the reference backend")
    frames: list[int] | None = Field(default=None, description="only these frame indices; all when omitted")


class DepthVideo(Contract):
    """Metric depth per frame: NPZ with ``depth`` (T x H x W, float32 metres, 0 = invalid) and ``indices``."""

    depth: Blob
    indices: list[int]
    scale: float | None = Field(default=None, description="relative-to-metric alignment scale, when aligned")
    shift: float | None = None


class GraspsRequest(Contract):
    observation: Observation
    mask: MaskRLE
    max_candidates: int = Field(default=16, ge=1, le=256)
    receptacles: list[MaskRLE] = Field(
        default_factory=list, max_length=64,
        description="masks of the scene's receptacles, when the caller knows them (the target's own mask left out): "
                    "the target stands on a receptacle's floor, never on its walls' tops, so what it meets on them is "
                    "no support to grip above (a cube in a tray's corner meets two walls' tops level with its lowest "
                    "seen points). Each must have the observation's size (422 mask_size_mismatch)")


class GraspCandidate(Contract):
    """A grasp in the base frame. ``approach`` is the unit direction the gripper moves along to reach it."""

    position: Vec3
    quat: Quat
    width: float
    quality: float
    approach: Vec3
    collision_free: bool = True


class GraspsResponse(Contract):
    candidates: list[GraspCandidate]
    frame: str = "base"
