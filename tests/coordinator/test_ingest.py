"""Demo ingest: any upload becomes a working copy at the working resolution and a constant rate; the original is kept."""

from __future__ import annotations

import io
from fractions import Fraction

import numpy as np
from sm_coordinator.ingest import IngestParams, ingest_demo, working_size
from supermimic import codec


def _moving_square(n: int, h: int, w: int) -> list[np.ndarray]:
    frames = []
    for i in range(n):
        f = np.full((h, w, 3), 90, np.uint8)
        x = int(i * (w - w // 5) / max(n - 1, 1))
        f[h // 3: h // 3 + h // 5, x: x + w // 5] = (220, 40, 30)
        frames.append(f)
    return frames


def _vfr_mp4(times_s: list[float], h: int = 120, w: int = 160) -> bytes:
    """A variable-frame-rate MP4: frame i is shown at times_s[i] (what phones record)."""
    import av

    buf = io.BytesIO()
    with av.open(buf, mode="w", format="mp4") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.codec_context.time_base = Fraction(1, 1000)
        for t, img in zip(times_s, _moving_square(len(times_s), h, w), strict=True):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = int(round(t * 1000)), Fraction(1, 1000)
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return buf.getvalue()


def test_working_size_keeps_the_aspect_in_even_pixels():
    assert working_size(1920, 1080, 640) == (640, 360)
    assert working_size(1080, 1920, 640) == (360, 640)  # portrait
    assert working_size(3840, 2160, 640) == (640, 360)
    assert working_size(640, 480, 640) == (640, 480) and working_size(320, 241, 640) == (320, 241)


def test_a_large_fast_video_is_brought_to_the_working_copy():
    upload = codec.encode_mp4(_moving_square(24, 360, 1280), fps=60.0)
    out, rep = ingest_demo(upload, IngestParams(max_side_px=320, max_fps=30.0))
    frames, fps = codec.decode_video(out)
    assert rep.resampled and (rep.source_width, rep.source_height, rep.source_fps) == (1280, 360, 60.0)
    assert frames.shape[1:3] == (90, 320) and fps == 30.0 and rep.frames == len(frames) == 12
    # the motion is kept: the square still crosses the image
    xs = [np.nonzero(f[30:40, :, 0] > 150)[1].mean() for f in frames]
    assert xs[0] < 60 and xs[-1] > 220 and all(b >= a for a, b in zip(xs, xs[1:], strict=False))


def test_a_video_within_the_limits_is_kept_byte_for_byte():
    upload = codec.encode_mp4(_moving_square(10, 120, 160), fps=30.0)
    out, rep = ingest_demo(upload)
    assert out is upload and not rep.resampled and rep.frames == 10


def test_a_variable_rate_video_is_resampled_to_a_constant_clock():
    times = [0.0, 0.02, 0.1, 0.13, 0.3, 0.31, 0.5, 0.6, 0.75, 0.8, 1.0]
    upload = _vfr_mp4(times)
    out, rep = ingest_demo(upload, IngestParams(max_side_px=640, max_fps=10.0))
    frames, fps = codec.decode_video(out)
    assert rep.variable_rate and rep.resampled and fps == 10.0
    assert len(frames) == 11  # one frame per 0.1 s over 1 s


def test_submitting_a_large_video_keeps_the_original_and_plans_on_the_working_copy(coordinator):
    upload = codec.encode_mp4(_moving_square(16, 720, 1280), fps=60.0)
    job = coordinator.submit(upload).json()
    assert {"demo.mp4", "demo-original.mp4", "demo-ingest.json"} <= set(job["artifacts"])
    working = coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/demo.mp4").content
    frames, fps = codec.decode_video(working)
    assert max(frames.shape[1:3]) == 640 and fps == 30.0
    original = coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/demo-original.mp4").content
    assert original == upload
    report = coordinator.http.get(f"/v1/jobs/{job['id']}/artifacts/demo-ingest.json").json()
    assert report["source_width"] == 1280 and report["width"] == 640 and report["resampled"] is True
