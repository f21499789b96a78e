"""Round trips through the one codec module, including exact pixels on the lossless path."""

from __future__ import annotations

import numpy as np
import pytest
from supermimic import codec
from supermimic.contracts import Blob


@pytest.fixture
def frames() -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, size=(1, 48, 64, 3), dtype=np.uint8)
    # a moving square on a smooth background, so lossy H.264 has something realistic to keep
    out = np.repeat(np.full_like(base, 90), 12, axis=0)
    for t in range(12):
        out[t, 10:30, 5 + 3 * t : 25 + 3 * t] = (220, 40, 40)
    return out


def test_png_round_trip_is_exact() -> None:
    img = np.random.default_rng(1).integers(0, 255, size=(37, 53, 3), dtype=np.uint8)
    assert np.array_equal(codec.decode_png(codec.encode_png(img)), img)


def test_png_frames_round_trip_is_exact(frames: np.ndarray) -> None:
    assert np.array_equal(codec.decode_png_frames(codec.encode_png_frames(frames)), frames)


def test_mp4_round_trip_keeps_frames_and_rate(frames: np.ndarray) -> None:
    payload = codec.encode_mp4(frames, fps=30)
    assert payload[4:8] == b"ftyp"
    decoded, fps = codec.decode_video(payload)
    assert decoded.shape == frames.shape
    assert fps == pytest.approx(30.0)
    assert np.abs(decoded.astype(int) - frames.astype(int)).mean() < 6.0


def test_mp4_is_h264(frames: np.ndarray) -> None:
    import io

    import av

    with av.open(io.BytesIO(codec.encode_mp4(frames, fps=16))) as c:
        assert c.streams.video[0].codec_context.name == "h264"


@pytest.mark.parametrize(
    "payload, needle",
    [(b"", "empty"), (b"this is not a video at all", "decoded"), (b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 64, "video")],
)
def test_bad_video_raises_codec_error(payload: bytes, needle: str) -> None:
    with pytest.raises(codec.CodecError, match=needle):
        codec.decode_video(payload)


def test_truncated_mp4_is_rejected_or_shorter(frames: np.ndarray) -> None:
    payload = codec.encode_mp4(frames, fps=30)
    try:
        decoded, _ = codec.decode_video(payload[: len(payload) // 3])
    except codec.CodecError:
        return
    assert len(decoded) < len(frames)


def test_png_that_is_not_one() -> None:
    with pytest.raises(codec.CodecError, match="signature"):
        codec.decode_png(b"GIF89a....")
    good = codec.encode_png(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(codec.CodecError, match="corrupt"):
        codec.decode_png(good[:20])


def test_depth_npz_round_trip_and_invalid_values() -> None:
    depth = np.random.default_rng(2).uniform(0.3, 2.0, size=(24, 32)).astype(np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = np.nan, np.inf, -1.0
    out = codec.decode_depth(codec.encode_depth(depth))
    assert out.dtype == np.float32
    assert out[0, 0] == 0 and out[1, 1] == 0 and out[2, 2] == 0
    valid = np.isfinite(depth) & (depth > 0)
    assert np.array_equal(out[valid], depth[valid])


def test_depth_uint16_millimetres() -> None:
    mm = np.array([[1000, 0], [2500, 65535]], dtype=np.uint16)
    out = codec.decode_depth(codec.encode_npz(depth_mm=mm))
    assert out[0, 0] == pytest.approx(1.0) and out[0, 1] == 0 and out[1, 0] == pytest.approx(2.5)


def test_npz_never_unpickles() -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, depth=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(codec.CodecError):
        codec.decode_depth(buf.getvalue())


@pytest.mark.parametrize("seed", range(5))
def test_rle_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = rng.random((23, 31)) > rng.random()
    rle = codec.mask_to_rle(mask)
    assert sum(rle.counts) == mask.size
    assert np.array_equal(codec.rle_to_mask(rle), mask)


def test_rle_edge_cases_and_bad_counts() -> None:
    for mask in (np.zeros((4, 5), bool), np.ones((4, 5), bool)):
        assert np.array_equal(codec.rle_to_mask(codec.mask_to_rle(mask)), mask)
    rle = codec.mask_to_rle(np.ones((4, 5), bool))
    assert rle.counts[0] == 0
    rle.counts[-1] += 1
    with pytest.raises(codec.CodecError, match="sum"):
        codec.rle_to_mask(rle)


def test_mask_png_round_trip() -> None:
    mask = np.random.default_rng(3).random((16, 16)) > 0.5
    assert np.array_equal(codec.decode_mask_png(codec.encode_mask_png(mask)), mask)


def test_blob_helpers(frames: np.ndarray, tmp_path, monkeypatch) -> None:
    img = frames[0]
    assert np.array_equal(codec.blob_image(codec.image_blob(img)), img)
    video = codec.video_message(frames, fps=10, lossless=True)
    assert np.array_equal(codec.video_frames(video), frames)
    from supermimic.artifacts import ArtifactStore

    uri = ArtifactStore(str(tmp_path)).put("job1", "frame.png", codec.encode_png(img))
    with pytest.raises(codec.CodecError, match="SM_BLOB_ROOTS"):  # a 400, never a 500
        codec.blob_image(Blob(media_type=codec.PNG, uri=uri))
    monkeypatch.setenv("SM_BLOB_ROOTS", str(tmp_path))
    assert np.array_equal(codec.blob_image(Blob(media_type=codec.PNG, uri=uri)), img)
    with pytest.raises(ValueError, match="pattern"):  # the contract refuses it (422) before any decoding
        Blob(media_type=codec.PNG, data="@@not base64@@")
    with pytest.raises(codec.CodecError, match="base64"):  # and the codec too, for a blob built without checks
        codec.blob_bytes(Blob.model_construct(media_type=codec.PNG, data="@@not base64@@", uri=None))
