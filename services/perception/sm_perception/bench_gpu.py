"""perception's items of ``make bench-gpu`` (``supermimic.bench_gpu``): the foundation backends' own track and depth
code on the published model sizes with random weights, on the GPU, in float32 (the backend's precision).

    python -m sm_perception.bench_gpu {sam2.1-hiera-large,depth-anything-v2-large} --out FILE [--time-limit-s S] [--tiny]

- ``sam2.1-hiera-large``: ``Sam2VideoTracker.track`` (streaming SAM2 with its memory bank) with
  ``bench_configs/sam2.1-hiera-large`` (transformers' conversion of facebook/sam2.1-hiera-large: 224 M parameters),
  prompted with the target's frame-0 mask, through 81 frames of 480x832.
- ``depth-anything-v2-large``: ``DepthAnythingVideo.depth`` with ``bench_configs/depth-anything-v2-large`` (335 M
  parameters) on the same 81 frames at ``PERCEPTION_DEPTH_INPUT_SIZE`` (518), each frame aligned to the sensor depth
  on its static pixels, as the service does.

The video is the perception benchmark's lift-carry-place clip (``sm_perception.synthetic.lift_carry_place_video``). The service's
warm-up runs first, then one timed call. ``--tiny``: the same on the CPU with the tests' tiny checkpoints
(``tiny_models``) on 5 frames of 64x96.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from supermimic.bench_gpu import ItemArgs, Report, child_main, parameters, random_weights, repo_path

CONFIGS = Path(__file__).parent / "bench_configs"
FULL = {"frames": 81, "height": 480, "width": 832}
TINY = {"frames": 5, "height": 64, "width": 96}


def _video(size: dict[str, int]):
    from sm_perception.synthetic import lift_carry_place_video

    radius = max(4, size["height"] // 12)
    return lift_carry_place_video(size["frames"], size["height"], size["width"], radius=radius)


def _config(args: ItemArgs, name: str, tiny_key: str):
    """The published config, or with ``--tiny`` the tests' tiny checkpoint's."""
    from transformers import AutoConfig

    if args.tiny:
        from sm_perception.tiny_models import write_tiny_perception

        return AutoConfig.from_pretrained(write_tiny_perception(Path(tempfile.mkdtemp()))[tiny_key]), "tiny_models"
    path = CONFIGS / name
    return AutoConfig.from_pretrained(path), repo_path(path)


def run_sam2(report: Report, args: ItemArgs) -> None:
    import torch
    from transformers import Sam2VideoModel

    from sm_perception.backends.foundation import Sam2VideoTracker
    from sm_perception.settings import Settings

    size = TINY if args.tiny else FULL
    config, source = _config(args, "sam2.1-hiera-large", "sam2_video")
    report.update(config=source, model="SAM2 video (tiny)" if args.tiny else "SAM 2.1 Hiera-L", dtype="fp32",
                  input=f"{size['frames']} x {size['height']}x{size['width']}, prompted with the frame-0 mask")
    # the tracker reads the folder only to load; the benchmark hands it a model of the same config instead
    tracker = Sam2VideoTracker(Settings(track_backend="foundation", sam2_video_path=str(CONFIGS), device=args.device))
    with report.phase("build", args.device):
        with random_weights(args.device, torch.float32):
            model = Sam2VideoModel(config)
        tracker.sam.install(model)
    report.update(parameters=parameters(model), image_size=tracker.sam.size)
    frames, mask0 = _video(size)
    with report.phase("warmup", args.device):
        tracker.warmup()
    report.update(timed={"phase": "track", "what": f"track {size['frames']} frames"})
    with report.phase("track", args.device):
        track = tracker.track(frames, 16.0, mask0, None, None)
    seconds = report.data["phases"]["track"]["seconds"]
    report.update(ms_per_frame=round(1000 * seconds / size["frames"], 1),
                  frames_lost=sum(f.lost for f in track.frames))


def run_depth(report: Report, args: ItemArgs) -> None:
    import torch
    from supermimic.service import ServiceError
    from transformers import DepthAnythingForDepthEstimation

    from sm_perception.backends.foundation import DepthAnythingVideo
    from sm_perception.settings import Settings

    size = TINY if args.tiny else FULL
    config, source = _config(args, "depth-anything-v2-large", "depth")
    input_size = 56 if args.tiny else Settings().depth_input_size
    report.update(config=source, model="Depth Anything V2 (tiny)" if args.tiny else "Depth Anything V2 Large",
                  dtype="fp32", input=f"{size['frames']} x {size['height']}x{size['width']}, model input "
                                      f"{input_size} px on the shorter side, aligned to a reference depth")
    depth = DepthAnythingVideo(Settings(depth_backend="foundation", depth_path=str(CONFIGS), device=args.device),
                               input_size)
    with report.phase("build", args.device):
        with random_weights(args.device, torch.float32):
            model = DepthAnythingForDepthEstimation(config)
        depth.model.install(model)
    report.update(parameters=parameters(model))
    frames, mask0 = _video(size)
    h, w = size["height"], size["width"]
    v, u = np.mgrid[0:h, 0:w]
    reference = (0.9 + 0.0005 * v + 0.0002 * u).astype(np.float32)  # a tilted table seen by the sensor, m
    K = np.array([[600.0, 0, w / 2], [0, 600.0, h / 2], [0, 0, 1]])
    with report.phase("warmup", args.device):
        depth.warmup()
    report.update(timed={"phase": "depth", "what": f"depth of {size['frames']} frames, aligned"})
    refused = None
    with report.phase("depth", args.device):
        try:
            depth.depth(frames, K, reference, None, list(range(size["frames"])))
        except ServiceError as exc:  # a random model's disparity may not fit the sensor at some frame
            refused = exc
    if refused is not None:
        # the call stopped at the frame it could not align: time the model on every frame instead
        report.note(f"the alignment refused a random prediction ({refused.code}: {refused.message}); the timed "
                    "phase is the model's prediction of every frame, without the alignment")
        report.update(timed={"phase": "predict", "what": f"prediction of {size['frames']} frames (no alignment)"})
        with report.phase("predict", args.device):
            for frame in frames:
                depth.model.predict(frame)
    seconds = report.data["phases"][report.data["timed"]["phase"]]["seconds"]
    report.update(ms_per_frame=round(1000 * seconds / size["frames"], 1))


def main(argv: list[str] | None = None) -> int:
    return child_main({"sam2.1-hiera-large": run_sam2, "depth-anything-v2-large": run_depth}, argv)


if __name__ == "__main__":
    raise SystemExit(main())
