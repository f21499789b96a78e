"""The foundation backends' real code paths on tiny randomly initialised models saved to disk and loaded back
(shapes, dtypes and the contract; not quality). No downloads: every model is built from a config here."""

from __future__ import annotations

import numpy as np
import pytest
from supermimic.codec import mask_to_rle, rle_to_mask
from supermimic.contracts import ObjectsResponse, Track2D

from .synthetic import lift_carry_place

pytestmark = [pytest.mark.foundation, pytest.mark.slow]


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory):
    pytest.importorskip("transformers")
    import torch
    from transformers import (
        BertConfig,
        BertTokenizer,
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        Sam2Config,
        Sam2HieraDetConfig,
        Sam2MaskDecoderConfig,
        Sam2Model,
        Sam2PromptEncoderConfig,
        Sam2VisionConfig,
        SwinConfig,
    )
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import GroundingDinoImageProcessorPil

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("checkpoints")
    paths = {k: root / k for k in ("gdino", "sam2", "depth")}

    s = 128
    hiera = Sam2HieraDetConfig(hidden_size=8, num_attention_heads=1, image_size=[s, s], blocks_per_stage=[1, 1, 2, 1],
                               embed_dim_per_stage=[8, 16, 32, 64], num_attention_heads_per_stage=[1, 1, 1, 1],
                               window_size_per_stage=[4, 4, 4, 4], global_attention_blocks=[3],
                               window_positional_embedding_background_size=[4, 4])
    vision = Sam2VisionConfig(backbone_config=hiera, backbone_channel_list=[64, 32, 16, 8],
                              backbone_feature_sizes=[[s // 4, s // 4], [s // 8, s // 8], [s // 16, s // 16]],
                              fpn_hidden_size=32)
    sam = Sam2Config(vision_config=vision,
                     prompt_encoder_config=Sam2PromptEncoderConfig(hidden_size=32, image_size=s, patch_size=16),
                     mask_decoder_config=Sam2MaskDecoderConfig(hidden_size=32, mlp_dim=64, num_attention_heads=2,
                                                               iou_head_hidden_dim=32))
    Sam2Model(sam).save_pretrained(paths["sam2"])

    backbone = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                            patch_size=14, image_size=56, out_features=["stage1", "stage2", "stage3", "stage4"],
                            reshape_hidden_states=False)
    depth = DepthAnythingConfig(backbone_config=backbone, neck_hidden_sizes=[8, 16, 32, 32], fusion_hidden_size=16,
                                head_hidden_size=8, reassemble_hidden_size=32)
    DepthAnythingForDepthEstimation(depth).save_pretrained(paths["depth"])

    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "red", "cube", "bowl", "object", "lemon", "the"]
    vocab = root / "vocab.txt"
    vocab.write_text("\n".join(words) + "\n")
    tokenizer = BertTokenizer(str(vocab))
    swin = SwinConfig(embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4, image_size=64,
                      out_features=["stage2", "stage3", "stage4"])
    text = BertConfig(vocab_size=len(words), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=32, max_position_embeddings=64)
    gd = GroundingDinoConfig(backbone_config=swin, text_config=text, d_model=32, encoder_layers=1, decoder_layers=2,
                             encoder_ffn_dim=32, decoder_ffn_dim=32, encoder_attention_heads=2,
                             decoder_attention_heads=2, num_queries=10, num_feature_levels=4, encoder_n_points=2,
                             decoder_n_points=2, max_text_len=32, use_timm_backbone=False)
    GroundingDinoForObjectDetection(gd).save_pretrained(paths["gdino"])
    image_processor = GroundingDinoImageProcessorPil(size={"shortest_edge": 128, "longest_edge": 160})
    GroundingDinoProcessor(image_processor=image_processor, tokenizer=tokenizer).save_pretrained(paths["gdino"])
    return {k: str(v) for k, v in paths.items()}


@pytest.fixture(scope="session")
def settings(checkpoints):
    from sm_perception.settings import Settings

    # thresholds 0: a random GroundingDINO scores low, and the test needs its boxes to reach SAM2
    return Settings(backend="foundation", grasps_backend="reference", gdino_path=checkpoints["gdino"],
                    sam2_path=checkpoints["sam2"], depth_path=checkpoints["depth"], box_threshold=0.0,
                    text_threshold=0.0, depth_input_size=56)


def test_missing_checkpoint_names_the_setting():
    from sm_perception.backends import build_backends
    from sm_perception.settings import Settings

    with pytest.raises(ValueError, match="PERCEPTION_GDINO_PATH"):
        build_backends(Settings(backend="foundation"))
    with pytest.raises(ValueError, match="PERCEPTION_DEPTH_PATH"):
        build_backends(Settings(depth_backend="foundation"))
    with pytest.raises(ValueError, match="does not exist"):
        build_backends(Settings(track_backend="foundation", sam2_path="/nonexistent/sam2"))


def test_anygrasp_adapter_is_optional(tmp_path):
    from sm_perception.backends.foundation import AnyGraspAdapter
    from sm_perception.settings import Settings

    with pytest.raises(ValueError, match="PERCEPTION_ANYGRASP_CHECKPOINT"):
        AnyGraspAdapter(Settings())
    try:
        import gsnet  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match="gsnet"):
            AnyGraspAdapter(Settings(anygrasp_checkpoint=str(tmp_path)))
        pytest.skip("AnyGrasp's SDK (gsnet) is licensed and not installed: the adapter cannot run here")


def test_foundation_objects(settings, scene):
    from sm_perception.backends.foundation import GroundedSam2Objects

    backend = GroundedSam2Objects(settings)
    backend.load()
    backend.warmup()
    res = backend.objects(scene.rgb, scene.depth, scene.K, scene.T_base_cam, ["red cube", "bowl"])
    ObjectsResponse.model_validate(res.model_dump())
    assert res.table_z is not None
    for o in res.objects:
        assert o.label in ("red cube", "bowl") and rle_to_mask(o.mask).shape == scene.depth.shape
        assert o.is_receptacle == (o.label == "bowl") and (o.opening is not None) == o.is_receptacle
    with pytest.raises(Exception, match="queries"):
        backend.objects(scene.rgb, scene.depth, scene.K, scene.T_base_cam, None)


def test_foundation_track_and_depth(settings):
    from sm_perception.backends.foundation import DepthAnythingVideo, Sam2Tracker

    m = lift_carry_place(t_count=6, h=72, w=96, radius=8)
    tracker = Sam2Tracker(settings)
    tracker.load()
    tracker.warmup()
    track = tracker.track(m.frames, 10.0, m.mask0, None, None)
    Track2D.model_validate(track.model_dump())
    assert len(track.frames) == 6 and track.frames[0].scale == 1.0
    for f in track.frames:
        assert f.lost == (f.centroid_px is None) and 0.0 <= f.confidence <= 1.0
        if f.mask is not None:
            assert rle_to_mask(f.mask).shape == (72, 96)

    depth = DepthAnythingVideo(settings, settings.depth_input_size)
    depth.load()
    depth.warmup()
    v, u = np.mgrid[0:72, 0:96]
    reference = (1.0 + 0.002 * v + 0.001 * u).astype(np.float32)
    track0 = Track2D(fps=10, width=96, height=72, frames=[f.model_copy(update={"mask": mask_to_rle(m.mask0)}) if i == 0
                                                          else f for i, f in enumerate(track.frames)])
    res = depth.depth(m.frames, None, reference, track0, [0, 3, 5])
    assert res.depth.shape == (3, 72, 96) and res.depth.dtype == np.float32
    assert res.indices == [0, 3, 5] and np.isfinite(res.scale) and np.isfinite(res.shift)
    assert np.all(res.depth >= 0) and np.all(np.isfinite(res.depth))


def test_foundation_service_becomes_ready(settings):
    import time

    from fastapi.testclient import TestClient
    from sm_perception.app import create_app

    with TestClient(create_app(settings)) as c:
        deadline = time.monotonic() + 120
        while (r := c.get("/readyz")).status_code != 200:
            assert time.monotonic() < deadline and "error" not in r.json(), r.json()
            time.sleep(0.1)
        assert "objects=grounded-sam2" in r.json()["backend"] and "depth=depth-anything-v2" in r.json()["backend"]
        r = c.post("/v1/track", json={"video": {"blob": {"media_type": "video/mp4", "data": ""}, "fps": 5}, "query": "x"})
        assert r.status_code == 400
