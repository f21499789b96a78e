"""The one codec module: images, video, depth and masks to and from bytes, and to and from contract blobs.

Conventions:
- images and frames are ``uint8`` arrays of shape (H, W, 3) in RGB order;
- depth is ``float32`` metres, 0 where invalid;
- masks are ``bool`` arrays of shape (H, W).
Nothing here pickles: NPZ files are written and read with ``allow_pickle=False``.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from supermimic.abandon import check_abandoned
from supermimic.contracts import Blob, MaskRLE, Video

PNG = "image/png"
MP4 = "video/mp4"
PNG_FRAMES = "application/x-png-frames"
NPZ = "application/x-npz"


class CodecError(ValueError):
    """A payload could not be decoded; the message says what was wrong. Services answer it with 400."""


# ---------------------------------------------------------------- images


def encode_png(image: np.ndarray, compression: int = 1) -> bytes:
    """Lossless PNG. Compression level 1 of 9: frames of an imagined video are encoded on the hot path, and level 1
    is several times faster than OpenCV's default 3 for a few percent more bytes."""
    import cv2

    arr = np.ascontiguousarray(image)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr[:, :, ::-1]  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise CodecError("PNG encoding failed")
    return buf.tobytes()


def decode_png(payload: bytes) -> np.ndarray:
    """PNG bytes -> RGB uint8 (H, W, 3), or (H, W) for a single-channel PNG."""
    import cv2

    if not payload.startswith(b"\x89PNG\r\n\x1a\n"):
        raise CodecError("not a PNG: missing PNG signature")
    img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CodecError("PNG is corrupt or truncated")
    if img.ndim == 3:
        img = img[:, :, 2::-1] if img.shape[2] >= 3 else img[:, :, 0]
    return np.ascontiguousarray(img)


def decode_image(payload: bytes) -> np.ndarray:
    """Any still image OpenCV reads (PNG, JPEG, ...) -> RGB uint8 (H, W, 3)."""
    import cv2

    if not payload:
        raise CodecError("image is empty")
    img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CodecError("image could not be decoded (corrupt, truncated or not an image)")
    return np.ascontiguousarray(img[:, :, ::-1])


# ---------------------------------------------------------------- video


class Mp4Writer:
    """RGB frames -> H.264 MP4 (yuv420p), one frame at a time (``with Mp4Writer(fps) as w: w.write(frame)``; the MP4
    is ``w.payload`` after the block). Odd sizes are padded by one pixel, as yuv420p requires even sizes."""

    def __init__(self, fps: float, crf: int = 18):
        self.fps, self.crf = fps, crf
        self._buf = io.BytesIO()
        self._container: Any = None  # av's output container, opened on entering the block
        self._stream: Any = None  # its H.264 stream, added with the first frame (whose size it takes)
        self.payload = b""

    def __enter__(self) -> Mp4Writer:
        import av

        self._container = av.open(self._buf, mode="w", format="mp4")
        return self

    def write(self, frame: np.ndarray) -> None:
        import av

        frame = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8))
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise CodecError(f"expected an RGB frame (H, W, 3), got {frame.shape}")
        h, w = frame.shape[:2]
        if self._stream is None:
            self._stream = self._container.add_stream("libx264", rate=Fraction(self.fps).limit_denominator(1001))
            self._stream.width, self._stream.height, self._stream.pix_fmt = w + (w % 2), h + (h % 2), "yuv420p"
            self._stream.options = {"crf": str(self.crf), "preset": "veryfast", "tune": "zerolatency"}
        ph, pw = self._stream.height, self._stream.width
        if (ph, pw) != (h, w):
            frame = np.pad(frame, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
        for packet in self._stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self._container.mux(packet)

    def __exit__(self, *exc: object) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
        self._container.close()
        self.payload = self._buf.getvalue()


def encode_mp4(frames: np.ndarray | list[np.ndarray], fps: float, crf: int = 18) -> bytes:
    """RGB frames -> H.264 MP4 (yuv420p). Odd sizes are padded by one pixel, as yuv420p requires even sizes."""
    frames = _as_frames(frames)
    with Mp4Writer(fps, crf) as writer:
        for frame in frames:
            writer.write(frame)
    return writer.payload


@dataclass(frozen=True)
class VideoProbe:
    """What a video holds, read from its packets without decoding a frame."""

    width: int
    height: int
    fps: float  # the container's nominal rate
    times: np.ndarray  # presentation time of each frame, s from the first, in display order


def probe_video(payload: bytes) -> VideoProbe:
    import av

    if not payload:
        raise CodecError("video is empty (0 bytes)")
    try:
        with av.open(io.BytesIO(payload), mode="r") as container:
            if not container.streams.video:
                raise CodecError("no video stream in the file")
            stream = container.streams.video[0]
            fps = float(stream.average_rate or stream.guessed_rate or 30.0)
            base = float(stream.time_base) if stream.time_base else 1.0 / fps
            pts = [p.pts for p in container.demux(stream) if p.pts is not None and p.size > 0]
            width, height = stream.codec_context.width, stream.codec_context.height
    except CodecError:
        raise
    except Exception as exc:
        raise CodecError(f"video could not be read: {exc}") from exc
    if not pts:
        raise CodecError("video has no frames")
    t = np.sort(np.asarray(pts, dtype=float)) * base
    return VideoProbe(int(width), int(height), fps, t - t[0])


def decode_video(payload: bytes, max_frames: int | None = None) -> tuple[np.ndarray, float]:
    """Any container PyAV decodes (MP4, WebM, AVI, ...) -> (RGB frames (T, H, W, 3), fps). A truncated tail still
    yields the frames before it."""
    frames, _, fps = decode_video_timed(payload, max_frames)
    return frames, fps


class VideoStream:
    """A video decoded frame by frame, so a long 4K demo never sits in memory whole: iterate for (RGB frame, time in s
    from the first frame); ``fps`` is the container's nominal rate. A truncated tail ends the iteration."""

    def __init__(self, payload: bytes):
        import av

        if not payload:
            raise CodecError("video is empty (0 bytes)")
        try:
            self._container = av.open(io.BytesIO(payload), mode="r")
        except Exception as exc:
            raise CodecError(f"video could not be decoded: {exc}") from exc
        if not self._container.streams.video:
            self._container.close()
            raise CodecError("no video stream in the file")
        self._stream = self._container.streams.video[0]
        self.fps = float(self._stream.average_rate or self._stream.guessed_rate or 30.0)

    def __iter__(self):
        t0, n = None, 0
        try:
            for frame in self._container.decode(self._stream):
                check_abandoned()  # a request whose caller left stops decoding here
                t = float(frame.time) if frame.time is not None else n / self.fps
                t0 = t if t0 is None else t0
                n += 1
                yield frame.to_ndarray(format="rgb24"), t - t0
        except Exception as exc:  # PyAV raises a family of FFmpeg errors; all mean "cannot decode"
            if n == 0:
                raise CodecError(f"video could not be decoded: {exc}") from exc
            # A truncated tail still yields the frames before it; keep them rather than failing.
        finally:
            self._container.close()
        if n == 0:
            raise CodecError("video has no decodable frames")


def decode_video_timed(payload: bytes, max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Like ``decode_video``, with each frame's presentation time: (frames, times in s from the first, nominal fps).
    Phones record at a variable frame rate; the times say when each frame was taken."""
    stream = VideoStream(payload)
    frames: list[np.ndarray] = []
    times: list[float] = []
    for frame, t in stream:
        frames.append(frame)
        times.append(t)
        if max_frames is not None and len(frames) >= max_frames:
            break
    return np.stack(frames), np.asarray(times, dtype=float), stream.fps


def encode_png_frames(frames: np.ndarray | list[np.ndarray]) -> bytes:
    """Lossless frames: a ZIP (stored, not deflated: PNG is already compressed) of 000000.png, 000001.png, ..."""
    frames = _as_frames(frames)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for i, frame in enumerate(frames):
            zf.writestr(f"{i:06d}.png", encode_png(frame))
    return buf.getvalue()


def decode_png_frames(payload: bytes) -> np.ndarray:
    try:
        zf = zipfile.ZipFile(io.BytesIO(payload))
    except zipfile.BadZipFile as exc:
        raise CodecError(f"PNG frame archive is not a valid ZIP: {exc}") from exc
    names = sorted(n for n in zf.namelist() if n.endswith(".png"))
    if not names:
        raise CodecError("PNG frame archive holds no frames")
    frames = []
    for n in names:
        check_abandoned()
        frames.append(decode_png(zf.read(n)))
    if len({f.shape for f in frames}) != 1:
        raise CodecError("PNG frames differ in size")
    return np.stack(frames)


def _as_frames(frames: np.ndarray | list[np.ndarray]) -> np.ndarray:
    arr = np.asarray(frames)
    if arr.ndim != 4 or arr.shape[3] != 3 or arr.shape[0] < 1:
        raise CodecError(f"expected frames of shape (T, H, W, 3), got {arr.shape}")
    return np.ascontiguousarray(arr.astype(np.uint8, copy=False))


# ---------------------------------------------------------------- arrays (depth)


def encode_npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def decode_npz(payload: bytes) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except Exception as exc:
        raise CodecError(f"NPZ could not be decoded: {exc}") from exc


def encode_depth(depth: np.ndarray) -> bytes:
    """Depth in metres -> NPZ with key ``depth`` (float32). Non-finite values become 0 (invalid)."""
    d = np.asarray(depth, dtype=np.float32)
    return encode_npz(depth=np.where(np.isfinite(d), d, 0.0).astype(np.float32))


def decode_depth(payload: bytes) -> np.ndarray:
    """NPZ -> float32 metres. Accepts ``depth`` (float metres) or ``depth_mm`` (uint16 millimetres)."""
    arrays = decode_npz(payload)
    if "depth" in arrays:
        d = arrays["depth"].astype(np.float32)
    elif "depth_mm" in arrays:
        d = arrays["depth_mm"].astype(np.float32) / 1000.0
    else:
        raise CodecError(f"depth NPZ needs a 'depth' or 'depth_mm' array, has {sorted(arrays)}")
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


# ---------------------------------------------------------------- masks


def mask_to_rle(mask: np.ndarray) -> MaskRLE:
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise CodecError(f"mask must be 2D, got shape {m.shape}")
    flat = m.ravel()
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        runs = [0, *runs]
    return MaskRLE(size=[int(m.shape[0]), int(m.shape[1])], counts=[int(r) for r in runs])


def rle_to_mask(rle: MaskRLE) -> np.ndarray:
    h, w = rle.size
    if sum(rle.counts) != h * w:
        raise CodecError(f"RLE run lengths sum to {sum(rle.counts)}, expected {h}x{w}={h * w}")
    values = np.arange(len(rle.counts)) % 2 == 1
    return np.repeat(values, rle.counts).reshape(h, w)


def encode_mask_png(mask: np.ndarray) -> bytes:
    return encode_png(np.asarray(mask, dtype=bool))


def decode_mask_png(payload: bytes) -> np.ndarray:
    img = decode_png(payload)
    return (img if img.ndim == 2 else img[..., 0]) > 127


# ---------------------------------------------------------------- contract blobs


def image_blob(image: np.ndarray) -> Blob:
    return Blob.from_bytes(encode_png(image), PNG)


def depth_blob(depth: np.ndarray) -> Blob:
    return Blob.from_bytes(encode_depth(depth), NPZ)


def video_message(frames: np.ndarray | list[np.ndarray], fps: float, lossless: bool = False) -> Video:
    if lossless:
        return Video(blob=Blob.from_bytes(encode_png_frames(frames), PNG_FRAMES), fps=fps)
    return Video(blob=Blob.from_bytes(encode_mp4(frames, fps), MP4), fps=fps)


def blob_bytes(blob: Blob) -> bytes:
    """Inline bytes, or the artifact store's bytes for a ``uri`` blob."""
    if blob.uri is not None:
        from supermimic.artifacts import read_uri

        try:
            return read_uri(blob.uri)
        except ValueError as exc:
            raise CodecError(str(exc)) from exc
    try:
        return blob.to_bytes()
    except ValueError as exc:
        raise CodecError(str(exc)) from exc


def blob_image(blob: Blob) -> np.ndarray:
    payload = blob_bytes(blob)
    img = decode_png(payload) if blob.media_type == PNG else decode_image(payload)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return img


def blob_depth(blob: Blob) -> np.ndarray:
    return decode_depth(blob_bytes(blob))


def video_frames(video: Video, max_frames: int | None = None) -> np.ndarray:
    """A ``Video`` message -> RGB frames (T, H, W, 3)."""
    payload = blob_bytes(video.blob)
    if video.blob.media_type == PNG_FRAMES:
        frames = decode_png_frames(payload)
        return frames[:max_frames] if max_frames else frames
    frames, _ = decode_video(payload, max_frames=max_frames)
    return frames
