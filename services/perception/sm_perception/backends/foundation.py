"""The foundation family: Grounded SAM 2 (GroundingDINO + SAM2 through transformers), Depth Anything V2 (transformers)
and an AnyGrasp adapter. Every model loads from a local folder named in settings; a missing one makes the factory raise
at start-up with the setting's name, never a silent fallback. MediaPipe Hands serves both families.

Processor note: transformers 5.27's ``Sam2ImageProcessor`` and ``Sam2VideoVideoProcessor`` (so ``Sam2Processor`` and
``Sam2VideoProcessor``) require torchvision, which this project does not install. So SAM2 and Depth Anything images
are prepared here (resize to the model's input, ImageNet normalisation), and the SAM2 video prompts go into the
inference session as ``Sam2VideoProcessor.add_inputs_to_inference_session`` puts them there (box corners scaled to the
model's square input, with point labels 2 and 3; masks resized with antialiasing and binarised at 0.5).
GroundingDINO's processor needs no torchvision and is used as is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple, Protocol

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from supermimic.appearance import similarity
from supermimic.codec import mask_to_rle, rle_to_mask
from supermimic.contracts import (
    Box3D,
    GraspCandidate,
    GraspsResponse,
    ObjectsResponse,
    SceneObject,
    Track2D,
    TrackFrame,
)
from supermimic.contracts.errors import PerceptionCode
from supermimic.service import ServiceError

from ..algorithms.appearance import describe_appearance, mask_box
from ..algorithms.cloud import backproject, to_frame, valid_depth
from ..algorithms.depth import AlignParams, apply_alignment, disparity_to_depth, robust_align, static_pixels
from ..algorithms.grounding import assign_phrases, phrase_spans
from ..algorithms.table import fit_table_plane
from ..settings import Settings
from . import DepthResult
from .reference import MediaPipeHandsBackend, box_mask, frame0_target

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
RECEPTACLE_WORDS = ("bin", "basket", "bowl", "plate", "tray", "box", "container", "pot", "cup", "mug")


def require_path(settings: Settings, field: str) -> str:
    """The folder a setting names; raises naming ``PERCEPTION_<FIELD>`` when unset or missing."""
    value = getattr(settings, field)
    env = f"PERCEPTION_{field.upper()}"
    if not value:
        raise ValueError(f"{env} is not set: the foundation backend needs a local checkpoint folder")
    if not Path(value).exists():
        raise ValueError(f"{env}={value} does not exist")
    return value


def _torch():
    import torch

    return torch


def normalise(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """RGB uint8 -> (3, h, w) float32 resized to ``size`` (h, w), ImageNet-normalised."""
    img = cv2.resize(rgb, (size[1], size[0]), interpolation=cv2.INTER_AREA if size[0] < rgb.shape[0] else cv2.INTER_CUBIC)
    return ((img.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)


# ---------------------------------------------------------------- models


class Detection(NamedTuple):
    box: list[float]  # (u0, v0, u1, v1) px
    score: float  # the box's score: its highest token probability, as GroundingDINO ranks boxes
    query: str  # the query whose phrase the box matches best (``algorithms.grounding``)


def caption(queries: list[str]) -> str:
    """GroundingDINO's caption "q_1. q_2. ... q_n.": lower case, each query one phrase. A "." or "?" inside a query
    would split it into two phrases, so those become spaces."""
    clean = [" ".join(q.strip().lower().replace(".", " ").replace("?", " ").split()) for q in queries]
    return " ".join(f"{q}." for q in clean)


class GroundingDino:
    """Text-prompted boxes (GroundingDINO via transformers), each labelled with the query it answers."""

    def __init__(self, path: str, device: str, box_threshold: float, text_threshold: float):
        self.path, self.device, self.box_threshold, self.text_threshold = path, device, box_threshold, text_threshold

    def load(self) -> None:
        from transformers import GroundingDinoForObjectDetection, GroundingDinoProcessor

        self.processor = GroundingDinoProcessor.from_pretrained(self.path)
        self.model = GroundingDinoForObjectDetection.from_pretrained(self.path).to(self.device).eval()
        # the ids the model splits its caption at; a buffer rebuilt on load, not read from the checkpoint
        self.delimiters = self.model.model.special_tokens.cpu().numpy()
        self.max_text_len = int(self.model.config.max_text_len)

    def detect(self, rgb: np.ndarray, queries: list[str]) -> list[Detection]:
        """Detections best first, one box per overlap. A box is kept when its score passes ``box_threshold`` and its
        phrase score (``algorithms.grounding.assign_phrases``) passes ``text_threshold``."""
        from PIL import Image

        torch = _torch()
        inputs = self.processor(images=Image.fromarray(rgb), text=caption(queries), return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = self.model(**inputs)
        spans = phrase_spans(inputs["input_ids"][0].cpu().numpy(), self.delimiters, self.max_text_len,
                             inputs["attention_mask"][0].cpu().numpy() if "attention_mask" in inputs else None)
        if len(spans) != len(queries):
            raise ServiceError(422, PerceptionCode.QUERIES_REQUIRED, f"GroundingDINO reads {self.max_text_len} tokens: "
                               f"only {len(spans)} of the {len(queries)} queries fit; send fewer or shorter queries")
        probs = torch.sigmoid(out.logits[0].float()).cpu().numpy()  # (boxes, max_text_len)
        scores = probs.max(axis=1)
        keep = np.nonzero(scores > self.box_threshold)[0]
        if keep.size == 0:
            return []
        phrase, phrase_score = assign_phrases(probs[keep], spans)
        h, w = rgb.shape[:2]
        cx, cy, bw, bh = out.pred_boxes[0].float().cpu().numpy()[keep].T  # normalised centre-size
        boxes = np.stack([np.clip((cx - bw / 2) * w, 0, w), np.clip((cy - bh / 2) * h, 0, h),
                          np.clip((cx + bw / 2) * w, 0, w), np.clip((cy + bh / 2) * h, 0, h)], axis=1)
        kept: list[Detection] = []
        for i in np.argsort(-scores[keep], kind="stable"):
            box = [float(x) for x in boxes[i]]
            if phrase_score[i] <= self.text_threshold or box[2] - box[0] < 2 or box[3] - box[1] < 2:
                continue
            if all(_box_iou(box, k.box) < 0.7 for k in kept):
                kept.append(Detection(box, float(scores[keep][i]), queries[int(phrase[i])]))
        return kept


class Sam2Segmenter:
    """Box-prompted masks from the SAM2 image model (transformers ``Sam2Model``)."""

    def __init__(self, path: str, device: str):
        self.path, self.device = path, device

    def load(self) -> None:
        from transformers import Sam2Model

        self.model = Sam2Model.from_pretrained(self.path).to(self.device).eval()
        self.size = int(self.model.config.prompt_encoder_config.image_size)

    def segment(self, rgb: np.ndarray, boxes: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
        """Masks (N, H, W) bool and predicted IoU (N,) for pixel boxes in ``rgb``."""
        torch = _torch()
        h, w = rgb.shape[:2]
        if not boxes:
            return np.zeros((0, h, w), bool), np.zeros(0)
        sx, sy = self.size / w, self.size / h
        pix = torch.from_numpy(normalise(rgb, (self.size, self.size)))[None].to(self.device)
        b = torch.tensor([[[x0 * sx, y0 * sy, x1 * sx, y1 * sy] for x0, y0, x1, y1 in boxes]], dtype=torch.float32)
        with torch.no_grad():
            out = self.model(pixel_values=pix, input_boxes=b.to(self.device), multimask_output=False)
        logits = out.pred_masks[0, :, 0]  # (N, h', w') low-resolution logits
        up = torch.nn.functional.interpolate(logits[:, None], size=(h, w), mode="bilinear", align_corners=False)[:, 0]
        return (up > 0).cpu().numpy(), out.iou_scores[0, :, 0].float().cpu().numpy()


class DepthAnything:
    """Depth Anything (V2) through transformers. ``kind`` is the checkpoint's ``depth_estimation_type``: "relative"
    checkpoints predict relative inverse depth (disparity, ReLU head), "metric" ones depth in metres (sigmoid head times
    ``max_depth``)."""

    def __init__(self, path: str, device: str, input_size: int):
        self.path, self.device, self.input_size = path, device, input_size

    def load(self) -> None:
        from transformers import DepthAnythingForDepthEstimation

        self.install(DepthAnythingForDepthEstimation.from_pretrained(self.path))

    def install(self, model) -> None:
        """Use ``model``: ``load`` gives the checkpoint's; the GPU benchmark (``sm_perception.bench_gpu``) one of the
        same config with random weights."""
        self.model = model.to(self.device).eval()
        self.kind = str(self.model.config.depth_estimation_type)
        if self.kind not in ("relative", "metric"):
            raise ValueError(f"PERCEPTION_DEPTH_PATH={self.path}: unknown depth_estimation_type {self.kind!r}")
        self.patch = int(getattr(self.model.config.backbone_config, "patch_size", 14))

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """The model's output (H, W) float32 at the frame's resolution: disparity (larger is nearer) for a relative
        checkpoint, metres for a metric one."""
        torch = _torch()
        h, w = rgb.shape[:2]
        scale = self.input_size / min(h, w)
        size = (max(self.patch, round(h * scale / self.patch) * self.patch),
                max(self.patch, round(w * scale / self.patch) * self.patch))
        pix = torch.from_numpy(normalise(rgb, size))[None].to(self.device)
        with torch.no_grad():
            pred = self.model(pixel_values=pix).predicted_depth  # (1, h', w')
        # bicubic, as transformers' post_process_depth_estimation; its overshoot below 0 is no depth
        up = torch.nn.functional.interpolate(pred[:, None].float(), size=(h, w), mode="bicubic", align_corners=False)
        return np.maximum(up[0, 0].cpu().numpy(), 0.0).astype(np.float32)


def _box_iou(a, b) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


# ---------------------------------------------------------------- endpoints


class GroundedSam2Objects:
    """Grounded SAM 2: GroundingDINO boxes for the text queries, SAM2 masks, 3D from the sensor depth."""

    name = "grounded-sam2"

    def __init__(self, settings: Settings):
        self.gdino = GroundingDino(require_path(settings, "gdino_path"), settings.device, settings.box_threshold,
                                   settings.text_threshold)
        self.sam = Sam2Segmenter(require_path(settings, "sam2_path"), settings.device)
        self.table_distance = settings.table_distance_m

    def load(self) -> None:
        self.gdino.load()
        self.sam.load()

    def warmup(self) -> None:
        rgb = np.zeros((128, 128, 3), np.uint8)
        self.gdino.detect(rgb, ["object"])
        self.sam.segment(rgb, [[8, 8, 40, 40]])

    def objects(self, rgb, depth, K, T_base_cam, queries) -> ObjectsResponse:
        if not queries:
            raise ServiceError(422, PerceptionCode.QUERIES_REQUIRED, "the foundation objects backend needs text queries")
        dets = self.gdino.detect(rgb, queries)
        masks, _ = self.sam.segment(rgb, [d[0] for d in dets])
        all_pts, _ = backproject(depth, K, stride=2)
        table_z = None
        if len(all_pts) >= 100:
            plane, _ = fit_table_plane(to_frame(all_pts, T_base_cam), self.table_distance)
            table_z = float(-plane[3] / plane[2])
        objects = []
        for (_box, _score, query), mask in zip(dets, masks):
            pts, _ = backproject(depth, K, mask)
            if len(pts) < 10 or not mask.any():
                continue  # no depth on it: it cannot be placed in 3D
            p = to_frame(pts, T_base_cam)
            lo, hi = p.min(axis=0), p.max(axis=0)
            if table_z is not None:
                lo[2] = min(lo[2], table_z)
            receptacle = any(word in query.lower().split() for word in RECEPTACLE_WORDS)
            extent = (hi - lo).tolist()
            wall = 0.1 * (hi - lo)
            objects.append(SceneObject(
                id=f"object_{len(objects)}",
                mask=mask_to_rle(mask),
                box=mask_box(mask),
                centroid=((lo + hi) / 2).tolist(),
                extent=extent,
                appearance=describe_appearance(rgb, mask, extent),
                label=query,
                is_receptacle=receptacle,
                opening=Box3D(frame="base", min=[lo[0] + wall[0], lo[1] + wall[1], lo[2]],
                              max=[hi[0] - wall[0], hi[1] - wall[1], hi[2] + 0.10]) if receptacle else None,
                top_z=float(hi[2]),
            ))
        return ObjectsResponse(objects=objects, table_z=table_z)


class Detector(Protocol):
    def detect(self, rgb: np.ndarray, queries: list[str]) -> list[Detection]: ...


@dataclass(frozen=True)
class VideoTrackParams:
    lost_below: float = 0.5  # presence probability; SAM2 itself calls the object absent below logit 0 (p = 0.5)
    occluded_below: float = 0.6  # presence probability under which a tracked frame is flagged occluded
    reacquire_min_similarity: float = 0.5  # appearance similarity to frame 0 a detection needs to re-prompt SAM2
    reacquire_core: float = 0.5  # central fraction of a detected box whose colours are compared (the rest is table)


class Sam2Video:
    """SAM2's video predictor (transformers ``Sam2VideoModel``) in streaming mode: frames enter one at a time into one
    ``Sam2VideoInferenceSession``, whose memory bank (every prompted frame, the last ``num_maskmem - 1`` tracked frames
    and their object pointers) conditions each new prediction."""

    obj_id = 1  # one target per session

    def __init__(self, path: str, setting: str, device: str):
        self.path, self.setting, self.device = path, setting, device

    def load(self) -> None:
        from transformers import Sam2VideoModel

        self.model, info = Sam2VideoModel.from_pretrained(self.path, output_loading_info=True)
        # an image-only SAM2 checkpoint loads with the memory modules left random: refuse it rather than track blind
        missing = sorted(info["missing_keys"])
        if missing:
            raise ValueError(f"{self.setting}={self.path} lacks {len(missing)} SAM2 video weights ({', '.join(missing[:3])}"
                             f", ...): an image-only checkpoint has no memory; name a SAM2 video checkpoint")
        self.install(self.model)

    def install(self, model) -> None:
        """Use ``model``: ``load`` gives the checkpoint's; the GPU benchmark (``sm_perception.bench_gpu``) one of the
        same config with random weights."""
        self.model = model.to(self.device).eval()
        self.size = int(self.model.config.image_size)

    def open(self, h: int, w: int):
        """A new streaming session for an h x w video; its frames stay on the CPU until used."""
        from transformers import Sam2VideoInferenceSession

        torch = _torch()
        session = Sam2VideoInferenceSession(video_height=h, video_width=w, inference_device=self.device,
                                            inference_state_device=self.device, video_storage_device="cpu",
                                            dtype=torch.float32)
        session.obj_id_to_idx(self.obj_id)
        return session

    def prompt_mask(self, session, t: int, mask: np.ndarray) -> None:
        torch = _torch()
        m = torch.from_numpy(mask.astype(np.float32))[None, None]
        m = torch.nn.functional.interpolate(m, size=(self.size, self.size), mode="bilinear", align_corners=False,
                                            antialias=True)
        idx = session.obj_id_to_idx(self.obj_id)
        session.add_mask_inputs(idx, t, (m >= 0.5).float())
        session.remove_point_inputs(idx, t)
        session.obj_with_new_inputs = [self.obj_id]

    def prompt_box(self, session, t: int, box: list[float]) -> None:
        torch = _torch()
        sx, sy = self.size / session.video_width, self.size / session.video_height
        u0, v0, u1, v1 = box
        corners = torch.tensor([[[[u0 * sx, v0 * sy], [u1 * sx, v1 * sy]]]], dtype=torch.float32)
        idx = session.obj_id_to_idx(self.obj_id)
        session.add_point_inputs(idx, t, {"point_coords": corners,
                                          "point_labels": torch.tensor([[[2, 3]]], dtype=torch.int32)})
        session.remove_mask_inputs(idx, t)
        session.obj_with_new_inputs = [self.obj_id]

    def step(self, session, t: int, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        """Frame t into the session: the target's mask (H, W) bool and its presence probability."""
        torch = _torch()
        h, w = rgb.shape[:2]
        pix = torch.from_numpy(normalise(rgb, (self.size, self.size)))
        out = self.model(inference_session=session, frame=pix, frame_idx=t)
        # a streamed frame is read only while it is the current one: its memory is kept, its pixels (12 MB at 1024^2)
        # need not be
        session.processed_frames.pop(t, None)
        # as Sam2VideoVideoProcessor.post_process_masks: to the model's input size, then to the frame's
        logits = torch.nn.functional.interpolate(out.pred_masks[:1].float(), size=(self.size, self.size),
                                                 mode="bilinear", align_corners=False)
        logits = torch.nn.functional.interpolate(logits, size=(h, w), mode="bilinear", align_corners=False)
        presence = float(torch.sigmoid(out.object_score_logits.float().reshape(-1)[0]))
        return (logits[0, 0] > 0).cpu().numpy(), presence


class Sam2VideoTracker:
    """The target through the video with SAM2's memory (``Sam2Video``), re-acquired from a detection after it was
    lost (its mask vanished or its presence fell below ``lost_below``, as when the gripper covers it).

    Re-acquisition needs the target's text ``query`` (with or without a frame-0 mask) and GroundingDINO: on each frame
    after a lost one, the query's detections are compared with the target's frame-0 appearance and the best one above
    ``reacquire_min_similarity`` prompts SAM2 as a new conditioning frame. Without a query, SAM2's memory alone (frame
    0 stays a conditioning frame) has to find the target again when it reappears."""

    name = "sam2-video"

    def __init__(self, settings: Settings, params: VideoTrackParams = VideoTrackParams(),
                 detector: Detector | None = None):
        setting = "sam2_video_path" if settings.sam2_video_path else "sam2_path"
        self.sam = Sam2Video(require_path(settings, setting), f"PERCEPTION_{setting.upper()}", settings.device)
        self.gdino = detector
        if detector is None and settings.gdino_path:
            self.gdino = GroundingDino(settings.gdino_path, settings.device, settings.box_threshold,
                                       settings.text_threshold)
        self.params = params

    def load(self) -> None:
        self.sam.load()
        if isinstance(self.gdino, GroundingDino):
            self.gdino.load()

    def warmup(self) -> None:
        self.track(np.zeros((2, 64, 64, 3), np.uint8), 1.0, None, [8.0, 8.0, 40.0, 40.0], None)

    def track(self, frames, fps, mask, box, query) -> Track2D:
        p = self.params
        t_count, h, w, _ = frames.shape
        # 1. check inputs: the target in frame 0 is its mask, else its box, else the query's best detection
        if mask is None and box is None:
            if query is None:
                raise ServiceError(422, PerceptionCode.TARGET_REQUIRED, "give the target's frame-0 mask, box or a text query")
            if self.gdino is None:
                raise ServiceError(422, PerceptionCode.TARGET_REQUIRED, "text queries need PERCEPTION_GDINO_PATH")
            dets = self.gdino.detect(frames[0], [query])
            if not dets:
                raise ServiceError(422, PerceptionCode.TARGET_NOT_FOUND, f"no {query!r} found in frame 0")
            box = dets[0].box
        # 2. one streaming session for the whole video; frame 0 is its first conditioning frame
        session = self.sam.open(h, w)
        if mask is not None:
            self.sam.prompt_mask(session, 0, mask)
        else:
            self.sam.prompt_box(session, 0, box)
        m0, _ = self.sam.step(session, 0, frames[0])
        mask0 = mask if mask is not None else (m0 if m0.any() else box_mask(box, h, w))
        area0 = float(mask0.sum())
        look0 = describe_appearance(frames[0], mask0)
        out = [_track_frame(0, mask0, 1.0, 1.0, p.occluded_below)]
        # 3. every later frame from memory; after a lost frame, first try to re-acquire it from a detection
        lost = False
        for t in range(1, t_count):
            if lost and query is not None and self.gdino is not None:
                self._reacquire(session, t, frames[t], query, look0)
            m, presence = self.sam.step(session, t, frames[t])
            lost = presence < p.lost_below or not m.any()
            if lost:
                out.append(TrackFrame(index=t, box=None, centroid_px=None, scale=None, confidence=presence,
                                      occluded=True, lost=True))
            else:
                out.append(_track_frame(t, m, float(np.sqrt(m.sum() / area0)), presence, p.occluded_below))
        return Track2D(fps=fps, width=w, height=h, frames=out)

    def _reacquire(self, session, t: int, rgb: np.ndarray, query: str, look0) -> bool:
        """Prompt SAM2 at frame t with the detection of ``query`` that looks most like the frame-0 target, if any
        looks enough like it; True when it did."""
        h, w = rgb.shape[:2]
        best, best_sim = None, self.params.reacquire_min_similarity
        for det in self.gdino.detect(rgb, [query]):
            core = box_mask(_shrink(det.box, self.params.reacquire_core), h, w)
            if not core.any():
                continue
            sim = similarity(look0, describe_appearance(rgb, core))
            if sim >= best_sim:
                best, best_sim = det, sim
        if best is None:
            return False
        self.sam.prompt_box(session, t, best.box)
        return True


def _shrink(box, keep):
    u0, v0, u1, v1 = box
    du, dv = (1 - keep) / 2 * (u1 - u0), (1 - keep) / 2 * (v1 - v0)
    return [u0 + du, v0 + dv, u1 - du, v1 - dv]


def _track_frame(t: int, m: np.ndarray, scale: float, conf: float, occluded_below: float) -> TrackFrame:
    vs, us = np.nonzero(m)
    return TrackFrame(index=t, box=mask_box(m), centroid_px=[float(us.mean()), float(vs.mean())], scale=scale,
                      confidence=float(np.clip(conf, 0.0, 1.0)), occluded=conf < occluded_below, lost=False,
                      mask=mask_to_rle(m))


class DepthAnythingVideo:
    """Depth Anything V2 frame by frame, each frame aligned on its own static pixels to frame 0's sensor depth
    (``algorithms.depth``): relative checkpoints in disparity, D_t = 1 / (a_t r_t + b_t); metric checkpoints in depth,
    D_t = a_t d_t + b_t, or as predicted when no reference depth is given. No smoothing across frames: a pixel the
    object moves over would blend the object's depth with the table's. ``scale``/``shift`` of the result are the
    first returned frame's fit."""

    name = "depth-anything-v2"

    def __init__(self, settings: Settings, input_size: int = 518, params: AlignParams = AlignParams()):
        self.model = DepthAnything(require_path(settings, "depth_path"), settings.device, input_size)
        self.params = params

    def load(self) -> None:
        self.model.load()

    def warmup(self) -> None:
        self.model.predict(np.zeros((56, 56, 3), np.uint8))

    def depth(self, frames, K, reference, track, indices) -> DepthResult:
        metric = self.model.kind == "metric"
        h, w = frames.shape[1:3]
        # 1. check inputs
        if reference is None and not metric:
            raise ServiceError(422, PerceptionCode.REFERENCE_DEPTH_REQUIRED, "a relative depth checkpoint needs "
                               "reference_depth (frame 0's sensor depth) to align its output to")
        if track is not None and len(track.frames) != len(frames):
            raise ServiceError(422, PerceptionCode.TRACK_LENGTH_MISMATCH, f"track has {len(track.frames)} frames, video "
                               f"has {len(frames)}")
        out = np.empty((len(indices), h, w), np.float32)
        if reference is None:  # a metric checkpoint on its own
            for i, t in enumerate(indices):
                out[i] = self.model.predict(frames[t])
            return DepthResult(out, list(indices))
        # 2. the sensor's depth in the space the model predicts in
        target0 = frame0_target(track, reference) if track is not None else None
        fit_to = reference if metric else np.where(valid_depth(reference), 1.0 / np.where(reference > 0, reference, 1.0),
                                                   0.0).astype(np.float32)
        # 3. per frame: static pixels, prediction, robust fit, metric depth
        fits = []
        for i, t in enumerate(indices):
            targets = [m for m in (target0, _target_at(track, t, h, w)) if m is not None]
            static = static_pixels(frames[0], frames[t], reference, targets, self.params)
            pred = self.model.predict(frames[t])
            try:
                a, b = robust_align(pred, fit_to, static, self.params)
            except ValueError as exc:
                raise ServiceError(422, PerceptionCode.ALIGNMENT_FAILED, f"frame {t}: {exc}") from exc
            out[i] = apply_alignment(pred, a, b) if metric else disparity_to_depth(pred, a, b)
            fits.append((a, b))
        return DepthResult(out, list(indices), scale=fits[0][0], shift=fits[0][1])


def _target_at(track, t: int, h: int, w: int) -> np.ndarray | None:
    """The tracked object's pixels in frame t: its mask, else its box; None without a track or where it was lost."""
    if track is None or t == 0:
        return None
    f = track.frames[t]
    if f.lost:
        return None
    if f.mask is not None:
        m = rle_to_mask(f.mask)
        if m.shape != (h, w):
            raise ServiceError(422, PerceptionCode.MASK_SIZE_MISMATCH, f"track mask {t} is {m.shape}, frames are {(h, w)}")
        return m
    return box_mask(f.box, h, w) if f.box is not None else None


class AnyGraspAdapter:
    """AnyGrasp (licensed, ``gsnet`` SDK) behind an optional import, written against its documented API:
    ``AnyGrasp(cfgs).load_net()``; ``gg, cloud = get_grasp(points, colors, lims)``; ``gg.nms().sort_by_score()``; each
    grasp has ``translation``, ``rotation_matrix`` (columns: approach, closing, third; graspnet convention), ``width``
    and ``score``, in the camera frame. Grasps whose centre projects outside the target mask are dropped."""

    name = "anygrasp"

    def __init__(self, settings: Settings):
        self.checkpoint = require_path(settings, "anygrasp_checkpoint")
        try:
            from gsnet import AnyGrasp  # noqa: F401
        except ImportError as exc:
            raise ValueError("AnyGrasp's SDK (gsnet) is not installed; it is licensed and must be installed by hand, "
                             "or set PERCEPTION_GRASPS_BACKEND=reference") from exc
        self.max_width = settings.gripper_max_opening_m

    def load(self) -> None:
        from gsnet import AnyGrasp

        cfgs = SimpleNamespace(checkpoint_path=self.checkpoint, max_gripper_width=self.max_width, gripper_height=0.03,
                               top_down_grasp=True, debug=False)
        self.model = AnyGrasp(cfgs)
        self.model.load_net()

    def warmup(self) -> None:
        pass

    def grasps(self, rgb, depth, K, T_base_cam, mask, max_candidates, ee_quat=None, receptacles=None) -> GraspsResponse:
        # ``receptacles`` is unused: the network scores collisions on the whole cloud and has no support rule
        pts, pix = backproject(depth, K)
        if mask[pix[:, 0], pix[:, 1]].sum() < 50:
            raise ServiceError(422, PerceptionCode.INSUFFICIENT_POINTS, "the mask has too few pixels with valid depth")
        colors = rgb[pix[:, 0], pix[:, 1]].astype(np.float32) / 255.0
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        gg, _ = self.model.get_grasp(pts.astype(np.float32), colors, lims=[lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]],
                                     apply_object_mask=True, dense_grasp=False, collision_detection=True)
        out = []
        for g in (gg.nms().sort_by_score() if gg is not None and len(gg) else []):
            c = np.asarray(g.translation, float)
            u = int(K[0, 0] * c[0] / c[2] + K[0, 2] - 0.5)
            v = int(K[1, 1] * c[1] / c[2] + K[1, 2] - 0.5)
            if not (0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and mask[v, u]):
                continue
            Rg = np.asarray(g.rotation_matrix, float)
            z, y = Rg[:, 0], Rg[:, 1]  # graspnet: x approach, y closing
            R_cam = np.stack([np.cross(y, z), y, z], axis=1)
            R = T_base_cam[:3, :3] @ R_cam
            out.append(GraspCandidate(position=to_frame(c[None], T_base_cam)[0].tolist(),
                                      quat=Rotation.from_matrix(R).as_quat().tolist(),
                                      width=float(min(g.width, self.max_width)), quality=float(g.score),
                                      approach=R[:, 2].tolist(), collision_free=True))
            if len(out) >= max_candidates:
                break
        return GraspsResponse(candidates=out)


def make_hands(settings: Settings) -> MediaPipeHandsBackend:
    return MediaPipeHandsBackend(settings)


def make_objects(settings: Settings) -> GroundedSam2Objects:
    return GroundedSam2Objects(settings)


def make_track(settings: Settings) -> Sam2VideoTracker:
    return Sam2VideoTracker(settings)


def make_depth(settings: Settings) -> DepthAnythingVideo:
    return DepthAnythingVideo(settings, settings.depth_input_size)


def make_grasps(settings: Settings) -> AnyGraspAdapter:
    return AnyGraspAdapter(settings)
