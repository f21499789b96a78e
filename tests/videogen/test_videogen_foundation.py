"""The foundation backend's real code (diffusers Wan image-to-video + Lightning LoRA) on a tiny random-weight model."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sm_videogen.app import create_app
from sm_videogen.backends import GenerationCancelled, GenerationParams, ImagineHints
from sm_videogen.backends.foundation import WanImaginer
from sm_videogen.settings import Settings
from supermimic.codec import decode_png_frames, decode_video, encode_png

from .vg_helpers import ready_client, wait_until

pytestmark = [pytest.mark.foundation, pytest.mark.slow]


@pytest.fixture(scope="session")
def tiny_wan(tmp_path_factory):
    from sm_videogen.tiny_wan import write_tiny_wan

    return write_tiny_wan(tmp_path_factory.mktemp("tiny-wan"))


def wan_settings(tiny_wan, tmp_path, **kw) -> Settings:
    wan_path, lora_path = tiny_wan
    base = dict(
        backend="foundation", wan_path=wan_path, lightning_lora_path=lora_path, device="cpu", cpu_offload=False,
        dtype="fp32", warmup_size=32, warmup_frames=5, max_sequence_length=16, results_dir=tmp_path / "results",
    )
    return Settings(**{**base, **kw})


@pytest.fixture(scope="module")
def backend(tiny_wan, tmp_path_factory):
    b = WanImaginer(wan_settings(tiny_wan, tmp_path_factory.mktemp("wan-direct")))
    b.load()
    return b


def image(h: int = 48, w: int = 64) -> np.ndarray:
    return (np.random.default_rng(0).random((h, w, 3)) * 255).astype(np.uint8)


def test_loads_with_lightning_scheduler_and_lora(backend):
    pipe = backend.pipe
    assert type(pipe.scheduler).__name__ == "FlowMatchEulerDiscreteScheduler"
    assert pipe.scheduler.config.shift == 5.0
    assert "lightning" in pipe.get_active_adapters()


def test_frames_shape_progress_and_frame_zero(backend):
    steps = []
    img = image()
    frames = backend.imagine(img, "put the red cup in the bowl", GenerationParams(7, 16.0, 48, 64, seed=1),
                             ImagineHints(), lambda i, n: steps.append((i, n)))
    assert frames.shape == (7, 48, 64, 3) and frames.dtype == np.uint8
    assert steps == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]
    assert np.array_equal(frames[0], img)


def test_cancel_stops_at_the_next_step_and_pipeline_stays_usable(backend):
    steps = []

    def on_step(i, n):
        steps.append(i)
        if i == 2:
            raise GenerationCancelled()

    with pytest.raises(GenerationCancelled):
        backend.imagine(image(), "lift the cup", GenerationParams(5, 16.0, 48, 64), ImagineHints(), on_step)
    assert steps == [0, 1, 2]
    again = backend.imagine(image(), "lift the cup", GenerationParams(5, 16.0, 48, 64), ImagineHints(),
                            lambda i, n: None)
    assert again.shape == (5, 48, 64, 3)


@pytest.mark.parametrize(
    ("overrides", "setting"),
    [({"wan_path": None}, "VIDEOGEN_WAN_PATH"), ({"wan_path": "/nonexistent/wan"}, "VIDEOGEN_WAN_PATH"),
     ({"lightning_lora_path": None}, "VIDEOGEN_LIGHTNING_LORA_PATH"),
     ({"lightning_lora_path": "/nonexistent.safetensors"}, "VIDEOGEN_LIGHTNING_LORA_PATH"),
     ({"lightning_lora_2_path": "/nonexistent.safetensors"}, "VIDEOGEN_LIGHTNING_LORA_2_PATH")],
)
def test_missing_checkpoint_names_the_setting(tiny_wan, tmp_path, overrides, setting):
    with pytest.raises((ValueError, FileNotFoundError), match=setting):
        WanImaginer(wan_settings(tiny_wan, tmp_path, **overrides))


def test_missing_checkpoint_refuses_service_start(tmp_path):
    app = create_app(Settings(backend="foundation", wan_path=tmp_path / "absent", results_dir=tmp_path / "r"))
    with pytest.raises(FileNotFoundError, match="VIDEOGEN_WAN_PATH"):
        with TestClient(app):
            pass


def test_service_submit_progress_fetch(tiny_wan, tmp_path):
    app = create_app(wan_settings(tiny_wan, tmp_path))
    for client in ready_client(app):  # ready only after load + warm-up generation
        body = {
            "image": {"media_type": "image/png", "data": base64.b64encode(encode_png(image(64, 96))).decode()},
            "prompt": "put the red cup in the bowl",
            "num_frames": 9, "fps": 16.0, "height": 64, "width": 96, "seed": 3,
        }
        r = client.post("/v1/generations", json=body)
        assert r.status_code == 202, r.text
        done = wait_until(client, r.json()["id"])
        assert done["status"] == "succeeded", done
        assert done["backend"] == "foundation" and done["progress"] == {"step": 4, "total": 4}
        frames, fps = decode_video(client.get(f"/v1/generations/{done['id']}/video").content)
        assert frames.shape == (9, 64, 96, 3) and fps == pytest.approx(16.0)
        exact = decode_png_frames(client.get(f"/v1/generations/{done['id']}/video?format=frames").content)
        assert np.array_equal(exact[0], image(64, 96))
        best = client.post("/v1/generations", json={**body, "candidates": 2, "hints": {"object_box": [20, 16, 60, 48]}})
        done = wait_until(client, best.json()["id"])
        assert done["status"] == "succeeded", done
        assert len(done["scores"]) == 2 and done["progress"] == {"step": 8, "total": 8}
