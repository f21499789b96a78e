"""Demo ingest: bring any user video to the pipeline's working resolution and a constant frame rate.

Users record demos on phones: 1080p or 4K, 30 or 60 fps, sometimes at a variable frame rate. Every stage downstream
(MediaPipe on every frame, the demo parse's per-pixel composites) costs in proportion to pixels × frames, and nothing
in it gains from more than a working resolution, so the demo is resampled once, at submission: the original is kept as
an artifact, the pipeline reads the working copy. A video already within the limits, at a constant rate, is kept
byte for byte (a re-encode would change its pixels for nothing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel
from supermimic import codec


@dataclass(frozen=True)
class IngestParams:
    max_side_px: int = 640  # longest image side of the working copy (a hand is still ~40 px at 1 m)
    max_fps: float = 30.0  # keyframe windows are defined per frame at 30 fps; more frames only cost
    vfr_tolerance: float = 0.15  # frame intervals varying more than this (relative) make the rate variable


class IngestReport(BaseModel):
    """What ingest did to the demo, stored beside it as ``demo-ingest.json``."""

    source_width: int
    source_height: int
    source_fps: float
    source_frames: int
    variable_rate: bool
    width: int
    height: int
    fps: float
    frames: int
    resampled: bool


def working_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(width, height) scaled so the longer side is at most ``max_side``, in even numbers (yuv420p); unchanged when it
    already fits."""
    if max(width, height) <= max_side:
        return width, height
    scale = max_side / max(width, height)
    return max(2, int(round(width * scale / 2)) * 2), max(2, int(round(height * scale / 2)) * 2)


def ingest_demo(payload: bytes, params: IngestParams = IngestParams(),
                probe: codec.VideoProbe | None = None) -> tuple[bytes, IngestReport]:
    """(the working copy as MP4, what was done). One pass over the packets decides; a second decodes, resizes and
    encodes frame by frame, so a long 4K video never sits in memory. Raises ``codec.CodecError`` when it does not
    decode."""
    import cv2

    probe = probe or codec.probe_video(payload)  # the caller's, when it already read the packets
    n, times = len(probe.times), probe.times
    steps = np.diff(times)
    variable = bool(len(steps) > 1 and steps.mean() > 0 and steps.std() / steps.mean() > params.vfr_tolerance)
    # a variable-rate file's nominal rate is a guess: its frames over their span is what it recorded
    rate = (n - 1) / times[-1] if variable and times[-1] > 0 else probe.fps
    out_fps = min(params.max_fps, rate)
    w, h = probe.width, probe.height
    out_w, out_h = working_size(w, h, params.max_side_px)
    report = dict(source_width=w, source_height=h, source_fps=round(probe.fps, 3), source_frames=n,
                  variable_rate=variable)
    if (out_w, out_h) == (w, h) and not variable and probe.fps <= params.max_fps + 1e-6:
        decodable = sum(1 for _ in codec.VideoStream(payload))  # packets may be there and still not decode
        if decodable < 2:
            raise codec.CodecError(f"only {decodable} of {n} frames decode")
        return payload, IngestReport(**report, width=w, height=h, fps=probe.fps, frames=decodable, resampled=False)
    written = 0
    with codec.Mp4Writer(out_fps) as writer:
        prev: tuple[np.ndarray, float] | None = None
        tick = 0.0  # the constant-rate clock: each tick takes the source frame nearest to it
        for frame, t in codec.VideoStream(payload):
            while tick <= t + 1e-9:
                pick = frame if prev is None or (t - tick) <= (tick - prev[1]) else prev[0]
                if (out_w, out_h) != (w, h):
                    pick = cv2.resize(pick, (out_w, out_h), interpolation=cv2.INTER_AREA)
                writer.write(pick)
                written += 1
                tick = written / out_fps
            prev = (frame, t)
    return writer.payload, IngestReport(**report, width=out_w, height=out_h, fps=round(out_fps, 3), frames=written,
                                        resampled=True)
