"""Foundation backend: Wan2.2 image-to-video through diffusers, with the Lightning 4-step distillation.

V_future = G(O_rgb, guide) with G = ``WanImageToVideoPipeline`` loaded from a local diffusers folder
(``VIDEOGEN_WAN_PATH``: Wan2.2 TI2V-5B or I2V-A14B) and the Lightning LoRA (``VIDEOGEN_LIGHTNING_LORA_PATH``; for A14B,
``VIDEOGEN_LIGHTNING_LORA_2_PATH`` is the low-noise expert's). Lightning is sampled with a flow-matching Euler scheduler
(shift 5), 4 steps and no classifier-free guidance (guidance_scale 1.0). Progress and cancellation go through the
pipeline's own ``callback_on_step_end`` hook; the denoising loop is diffusers'.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from sm_videogen.backends import GenerationParams, ImagineHints, OnStep
from sm_videogen.settings import Settings

log = logging.getLogger("videogen.foundation")
DTYPES = {"bf16": "bfloat16", "fp16": "float16", "fp32": "float32"}


def _require(path: Path | None, setting: str, what: str) -> Path:
    if path is None:
        raise ValueError(f"{setting} is not set: point it at {what}")
    if not Path(path).exists():
        raise FileNotFoundError(f"{setting}={path} does not exist: point it at {what}")
    return Path(path)


class WanImaginer:
    name = "foundation"
    needs_hints = False

    def __init__(self, settings: Settings):
        """Fails fast on a missing checkpoint, naming the setting, so the service refuses to start."""
        self.settings = settings
        self.wan_path = _require(settings.wan_path, "VIDEOGEN_WAN_PATH", "a local diffusers Wan2.2 image-to-video folder")
        if not (self.wan_path / "model_index.json").exists():
            raise FileNotFoundError(
                f"VIDEOGEN_WAN_PATH={self.wan_path} has no model_index.json: it must be a diffusers-format Wan2.2 folder"
            )
        self.lora_path = _require(
            settings.lightning_lora_path, "VIDEOGEN_LIGHTNING_LORA_PATH", "the Lightning 4-step LoRA .safetensors"
        )
        self.lora_2_path = (
            _require(settings.lightning_lora_2_path, "VIDEOGEN_LIGHTNING_LORA_2_PATH", "the low-noise Lightning LoRA")
            if settings.lightning_lora_2_path is not None
            else None
        )
        self.pipe = None

    # ------------------------------------------------------------ loading

    def load(self) -> None:
        import torch
        from diffusers import AutoencoderKLWan, FlowMatchEulerDiscreteScheduler, WanImageToVideoPipeline

        s = self.settings
        dtype = getattr(torch, DTYPES[s.dtype])
        vae = AutoencoderKLWan.from_pretrained(
            self.wan_path, subfolder="vae", dtype=torch.float32 if s.vae_fp32 else dtype
        )
        pipe = WanImageToVideoPipeline.from_pretrained(self.wan_path, vae=vae, dtype=dtype)
        pipe.scheduler = FlowMatchEulerDiscreteScheduler(num_train_timesteps=1000, shift=s.scheduler_shift)
        pipe.load_lora_weights(str(self.lora_path), adapter_name="lightning")
        if self.lora_2_path is not None:
            if pipe.transformer_2 is None:
                raise ValueError("VIDEOGEN_LIGHTNING_LORA_2_PATH is set but the checkpoint has no transformer_2 (A14B)")
            pipe.load_lora_weights(str(self.lora_2_path), adapter_name="lightning_2", load_into_transformer_2=True)
        if s.vae_tiling:
            pipe.vae.enable_tiling()
        if s.cpu_offload:
            pipe.enable_model_cpu_offload(device=s.device)
        else:
            pipe.to(s.device)
        pipe.set_progress_bar_config(disable=True)
        self.pipe = pipe
        log.info("Wan pipeline loaded", extra={"fields": {"path": str(self.wan_path), "dtype": s.dtype}})

    def warmup(self) -> None:
        """One short generation (a few frames, a small square), so the first request does not pay for compilation."""
        side = max(self._multiple(), self.settings.warmup_size // self._multiple() * self._multiple())
        image = np.full((side, side, 3), 127, np.uint8)
        params = GenerationParams(num_frames=self.settings.warmup_frames, fps=16.0, height=side, width=side)
        self.imagine(image, "a still tabletop", params, ImagineHints(), lambda step, total: None)

    # ------------------------------------------------------------ generation

    def _multiple(self) -> int:
        """Height and width must be multiples of the VAE's spatial factor times the transformer's patch size."""
        pipe = self.pipe
        transformer = pipe.transformer if pipe.transformer is not None else pipe.transformer_2
        return int(pipe.vae_scale_factor_spatial * transformer.config.patch_size[1])

    def imagine(
        self, image: np.ndarray, prompt: str, params: GenerationParams, hints: ImagineHints, on_step: OnStep
    ) -> np.ndarray:
        """Hints are not used: coordinates in a prompt do not steer Wan, and the image already shows the scene.

        Wan generates 4k + 1 frames at multiples of ``_multiple()``; the request's count is the first ``num_frames`` of
        the next such length, resized to the requested size. Frame 0 is set to the input image exactly (the tracker is
        initialised on it with the object's mask; Wan's own frame 0 is the VAE's reconstruction of it).
        """
        import torch
        from PIL import Image

        if self.pipe is None:
            raise RuntimeError("the Wan pipeline is not loaded")
        pipe, s = self.pipe, self.settings
        m = self._multiple()
        gen_h, gen_w = max(m, round(params.height / m) * m), max(m, round(params.width / m) * m)
        t = pipe.vae_scale_factor_temporal
        gen_frames = (params.num_frames - 1 + t - 1) // t * t + 1
        steps = s.num_inference_steps
        pil = Image.fromarray(image).resize((gen_w, gen_h), Image.BICUBIC)

        def callback(_pipe, i: int, _t, _kwargs: dict) -> dict:
            on_step(i + 1, steps)  # raises GenerationCancelled: the loop stops after this step
            return {}

        on_step(0, steps)
        generator = torch.Generator(device="cpu").manual_seed(params.seed)
        try:
            out = pipe(
                image=pil,
                prompt=prompt,
                height=gen_h,
                width=gen_w,
                num_frames=gen_frames,
                num_inference_steps=steps,
                guidance_scale=s.guidance_scale,
                generator=generator,
                output_type="np",
                max_sequence_length=s.max_sequence_length,
                callback_on_step_end=callback,
            )
        finally:
            pipe.maybe_free_model_hooks()  # also after a cancel, so offload hooks are reset for the next call
        video = np.asarray(out.frames[0])[: params.num_frames]
        if len(video) < params.num_frames:
            raise RuntimeError(f"Wan returned {len(video)} frames, {params.num_frames} were asked for")
        frames = (np.clip(video, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        if frames.shape[1:3] != (params.height, params.width):
            import cv2

            frames = np.stack(
                [cv2.resize(f, (params.width, params.height), interpolation=cv2.INTER_LINEAR) for f in frames]
            )
        frames[0] = image
        return frames
