"""A tiny, randomly initialised Wan2.2 TI2V-style checkpoint (and a Lightning-style LoRA for it), built from configs.

It exercises the foundation backend's real loading and generation code on a CPU in seconds, with no download: the
transformer, VAE and UMT5 text encoder are a few thousand parameters each, and the tokenizer is built in memory. Used
by the tests and the benchmark's smoke figure; it says nothing about quality.
"""

from __future__ import annotations

from pathlib import Path


def _tiny_tokenizer():
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = ["<pad>", "</s>", "<unk>"] + "a the put pick place move lift into on in bowl plate bin cup red green".split()
    tok = Tokenizer(models.WordLevel(vocab={w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>")


def build_tiny_wan(seed: int = 0):
    """A ``WanImageToVideoPipeline`` shaped like Wan2.2 TI2V-5B (48-channel VAE, expand_timesteps), tiny."""
    import torch
    from diffusers import (
        AutoencoderKLWan,
        FlowMatchEulerDiscreteScheduler,
        WanImageToVideoPipeline,
        WanTransformer3DModel,
    )
    from transformers import UMT5Config, UMT5EncoderModel

    torch.manual_seed(seed)
    vae = AutoencoderKLWan(
        base_dim=3, z_dim=48, in_channels=12, out_channels=12, is_residual=True, patch_size=2,
        latents_mean=[0.0] * 48, latents_std=[1.0] * 48, dim_mult=[1, 1, 1, 1], num_res_blocks=1,
        scale_factor_spatial=16, scale_factor_temporal=4, temperal_downsample=[False, True, True],
    )
    tokenizer = _tiny_tokenizer()
    text_encoder = UMT5EncoderModel(
        UMT5Config(vocab_size=len(tokenizer), d_model=32, d_kv=8, d_ff=37, num_layers=2, num_heads=4,
                   relative_attention_num_buckets=8, pad_token_id=0, eos_token_id=1, decoder_start_token_id=0)
    )
    transformer = WanTransformer3DModel(
        patch_size=(1, 2, 2), num_attention_heads=2, attention_head_dim=12, in_channels=48, out_channels=48,
        text_dim=32, freq_dim=256, ffn_dim=32, num_layers=2, cross_attn_norm=True, qk_norm="rms_norm_across_heads",
        rope_max_seq_len=32,
    )
    return WanImageToVideoPipeline(
        tokenizer=tokenizer, text_encoder=text_encoder, vae=vae, scheduler=FlowMatchEulerDiscreteScheduler(shift=5.0),
        transformer=transformer, transformer_2=None, image_encoder=None, image_processor=None,
        boundary_ratio=None, expand_timesteps=True,
    )


def write_tiny_wan(folder: Path, seed: int = 0) -> tuple[Path, Path]:
    """Save the tiny pipeline to ``folder/wan`` and a rank-2 LoRA on its attention to ``folder/lightning.safetensors``.

    Returns (wan_path, lora_path), the values of VIDEOGEN_WAN_PATH and VIDEOGEN_LIGHTNING_LORA_PATH.
    """
    import torch
    from diffusers import WanImageToVideoPipeline
    from peft import LoraConfig
    from peft.utils import get_peft_model_state_dict

    folder = Path(folder)
    pipe = build_tiny_wan(seed)
    wan_path = folder / "wan"
    pipe.save_pretrained(wan_path)
    transformer = pipe.transformer
    transformer.add_adapter(LoraConfig(r=2, lora_alpha=2, target_modules=["to_q", "to_k", "to_v", "to_out.0"],
                                       init_lora_weights=False))
    with torch.no_grad():
        layers = get_peft_model_state_dict(transformer)
    WanImageToVideoPipeline.save_lora_weights(folder, transformer_lora_layers=layers, weight_name="lightning.safetensors")
    return wan_path, folder / "lightning.safetensors"
