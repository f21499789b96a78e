"""Routes: decode the request, check sizes, call the endpoint's backend, encode the answer. Nothing more."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, Request
from supermimic.codec import blob_depth, blob_image, encode_npz, rle_to_mask, video_frames
from supermimic.contracts import (
    Blob,
    DepthRequest,
    DepthVideo,
    GraspsRequest,
    GraspsResponse,
    HandsRequest,
    MaskRLE,
    ObjectsRequest,
    ObjectsResponse,
    Observation,
    Track2D,
    TrackRequest,
    WristTrack,
)
from supermimic.contracts.errors import PerceptionCode
from supermimic.service import ServiceError, get_backend, run_abandonable

from .backends import Perception

router = APIRouter(prefix="/v1", tags=["perception"])
PerceptionDep = Annotated[Perception, Depends(get_backend)]
NPZ = "application/x-npz"


def decode_observation(obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rgb, depth = blob_image(obs.rgb), blob_depth(obs.depth)
    if rgb.shape[:2] != depth.shape:
        raise ServiceError(422, PerceptionCode.SIZE_MISMATCH, f"rgb is {rgb.shape[:2]} but depth is {depth.shape}",
                           {"rgb": list(rgb.shape[:2]), "depth": list(depth.shape)})
    if (obs.K.height, obs.K.width) != depth.shape:
        raise ServiceError(422, PerceptionCode.SIZE_MISMATCH, f"K is for {obs.K.height}x{obs.K.width}, images are {depth.shape}")
    return rgb, depth, obs.K.matrix(), obs.T_base_cam.as_array()


def decode_mask(rle: MaskRLE, shape: tuple[int, int], field: str) -> np.ndarray:
    if tuple(rle.size) != tuple(shape):
        raise ServiceError(422, PerceptionCode.MASK_SIZE_MISMATCH, f"{field} is {rle.size[0]}x{rle.size[1]} but the frames are "
                           f"{shape[0]}x{shape[1]}", {"mask": list(rle.size), "frame": list(shape)})
    return rle_to_mask(rle)


@router.post("/hands", response_model=WristTrack, response_model_exclude_none=True)
async def hands(req: HandsRequest, p: PerceptionDep, request: Request) -> WristTrack:
    # decoding and landmarks run in a thread that stops between frames when the caller goes away
    return await run_abandonable(request, lambda: p.hands.hands(video_frames(req.video), req.video.fps))


@router.post("/objects", response_model=ObjectsResponse)
async def objects(req: ObjectsRequest, p: PerceptionDep, request: Request) -> ObjectsResponse:
    rgb, depth, K, T = decode_observation(req.observation)
    return await run_abandonable(request, p.objects.objects, rgb, depth, K, T, req.queries)


@router.post("/track", response_model=Track2D)
async def track(req: TrackRequest, p: PerceptionDep, request: Request) -> Track2D:
    frames = await run_abandonable(request, video_frames, req.video)
    mask = decode_mask(req.mask, frames.shape[1:3], "mask") if req.mask is not None else None
    return await run_abandonable(request, p.track.track, frames, req.video.fps, mask, req.box, req.query)


@router.post("/depth", response_model=DepthVideo)
async def depth(req: DepthRequest, p: PerceptionDep, request: Request) -> DepthVideo:
    frames = await run_abandonable(request, video_frames, req.video)
    t, h, w, _ = frames.shape
    if (req.K.height, req.K.width) != (h, w):
        raise ServiceError(422, PerceptionCode.SIZE_MISMATCH, f"K is for {req.K.height}x{req.K.width}, frames are {h}x{w}")
    reference = blob_depth(req.reference_depth) if req.reference_depth is not None else None
    if reference is not None and reference.shape != (h, w):
        raise ServiceError(422, PerceptionCode.SIZE_MISMATCH, f"reference_depth is {reference.shape}, frames are {(h, w)}")
    if req.track is not None and (req.track.height, req.track.width) != (h, w):
        raise ServiceError(422, PerceptionCode.SIZE_MISMATCH, f"track is for {req.track.height}x{req.track.width}, frames {h}x{w}")
    indices = list(range(t)) if req.frames is None else req.frames
    bad = [i for i in indices if not 0 <= i < t]
    if bad or not indices:
        raise ServiceError(422, PerceptionCode.BAD_FRAMES, f"frame indices must be in [0, {t}) and not empty", {"bad": bad[:10]})
    res = await run_abandonable(request, p.depth.depth, frames, req.K.matrix(), reference, req.track, indices)
    payload = encode_npz(depth=res.depth.astype(np.float32), indices=np.asarray(res.indices, np.int32))
    return DepthVideo(depth=Blob.from_bytes(payload, NPZ), indices=res.indices, scale=res.scale, shift=res.shift)


@router.post("/grasps", response_model=GraspsResponse)
async def grasps(req: GraspsRequest, p: PerceptionDep, request: Request) -> GraspsResponse:
    rgb, depth, K, T = decode_observation(req.observation)
    mask = decode_mask(req.mask, depth.shape, "mask")
    receptacles = None
    for i, rle in enumerate(req.receptacles):
        r = decode_mask(rle, depth.shape, f"receptacles[{i}]")
        receptacles = r if receptacles is None else receptacles | r
    if receptacles is not None:
        receptacles &= ~mask
    ee_quat = req.observation.robot_state.ee_quat
    return await run_abandonable(request, p.grasps.grasps, rgb, depth, K, T, mask, req.max_candidates, ee_quat,
                                 receptacles)


