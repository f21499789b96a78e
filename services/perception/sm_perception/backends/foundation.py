"""The foundation family: Grounded SAM 2 (GroundingDINO + SAM2 through transformers), Depth Anything V2 (transformers)
and an AnyGrasp adapter. Every model loads from a local folder named in settings; a missing one makes the factory raise
at start-up with the setting's name, never a silent fallback. MediaPipe Hands serves both families.

SAM2 note: transformers' ``Sam2Processor`` and ``Sam2VideoProcessor`` import torchvision, which this project must not
install, so images are prepared here (resize to the model's square input, ImageNet normalisation) and the tracker runs
the SAM2 image model frame by frame, prompted by the previous frame's box (box propagation) rather than the video
predictor's memory bank.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from supermimic.codec import mask_to_rle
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
from ..algorithms.depth import align_depth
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


class GroundingDino:
    """Text-prompted boxes (GroundingDINO via transformers)."""

    def __init__(self, path: str, device: str, box_threshold: float, text_threshold: float):
        self.path, self.device, self.box_threshold, self.text_threshold = path, device, box_threshold, text_threshold

    def load(self) -> None:
        from transformers import GroundingDinoForObjectDetection, GroundingDinoProcessor

        self.processor = GroundingDinoProcessor.from_pretrained(self.path)
        self.model = GroundingDinoForObjectDetection.from_pretrained(self.path).to(self.device).eval()

    def detect(self, rgb: np.ndarray, queries: list[str]) -> list[tuple[list[float], float, str]]:
        """(box (u0, v0, u1, v1) px, score, query) per detection, best first, one box per overlap."""
        from PIL import Image

        torch = _torch()
        text = " ".join(f"{q.strip().lower().rstrip('.')}." for q in queries)
        inputs = self.processor(images=Image.fromarray(rgb), text=text, return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = self.model(**inputs)
        res = self.processor.post_process_grounded_object_detection(
            out, inputs["input_ids"], threshold=self.box_threshold, text_threshold=self.text_threshold,
            target_sizes=[rgb.shape[:2]],
        )[0]
        labels = res.get("text_labels", res.get("labels"))
        dets = sorted(zip(res["boxes"].tolist(), res["scores"].tolist(), labels), key=lambda d: -d[1])
        h, w = rgb.shape[:2]
        kept: list[tuple[list[float], float, str]] = []
        for box, score, label in dets:
            box = [float(np.clip(box[0], 0, w)), float(np.clip(box[1], 0, h)), float(np.clip(box[2], 0, w)),
                   float(np.clip(box[3], 0, h))]
            if box[2] - box[0] < 2 or box[3] - box[1] < 2:
                continue
            if all(_box_iou(box, k[0]) < 0.7 for k in kept):
                kept.append((box, float(score), _query_of(str(label), queries)))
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
    """Relative depth (affine-invariant inverse depth) from Depth Anything V2 through transformers."""

    def __init__(self, path: str, device: str, input_size: int):
        self.path, self.device, self.input_size = path, device, input_size

    def load(self) -> None:
        from transformers import DepthAnythingForDepthEstimation

        self.model = DepthAnythingForDepthEstimation.from_pretrained(self.path).to(self.device).eval()
        self.patch = int(getattr(self.model.config.backbone_config, "patch_size", 14))

    def disparity(self, rgb: np.ndarray) -> np.ndarray:
        """Relative inverse depth (H, W) float32 at the frame's resolution; larger is nearer."""
        torch = _torch()
        h, w = rgb.shape[:2]
        scale = self.input_size / min(h, w)
        size = (max(self.patch, round(h * scale / self.patch) * self.patch),
                max(self.patch, round(w * scale / self.patch) * self.patch))
        pix = torch.from_numpy(normalise(rgb, size))[None].to(self.device)
        with torch.no_grad():
            pred = self.model(pixel_values=pix).predicted_depth  # (1, h', w')
        up = torch.nn.functional.interpolate(pred[:, None], size=(h, w), mode="bicubic", align_corners=False)
        return up[0, 0].float().cpu().numpy()


def _box_iou(a, b) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _query_of(label: str, queries: list[str]) -> str:
    """GroundingDINO labels are the matched query tokens; map them back to the query that contains them."""
    label = label.strip().lower()
    for q in queries:
        if label and (label in q.lower() or q.lower() in label):
            return q
    return label or queries[0]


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


class Sam2Tracker:
    """SAM2 per frame, each frame prompted by the previous frame's box grown by ``grow`` (see the module note)."""

    name = "sam2"

    def __init__(self, settings: Settings, grow: float = 0.15, lost_below: float = 0.3):
        self.sam = Sam2Segmenter(require_path(settings, "sam2_video_path") if settings.sam2_video_path
                                 else require_path(settings, "sam2_path"), settings.device)
        self.gdino = (GroundingDino(settings.gdino_path, settings.device, settings.box_threshold,
                                    settings.text_threshold) if settings.gdino_path else None)
        self.grow, self.lost_below = grow, lost_below

    def load(self) -> None:
        self.sam.load()
        if self.gdino is not None:
            self.gdino.load()

    def warmup(self) -> None:
        self.sam.segment(np.zeros((64, 64, 3), np.uint8), [[8, 8, 40, 40]])

    def track(self, frames, fps, mask, box, query) -> Track2D:
        t_count, h, w, _ = frames.shape
        if mask is None and box is None:
            if query is None:
                raise ServiceError(422, PerceptionCode.TARGET_REQUIRED, "give the target's frame-0 mask, box or a text query")
            if self.gdino is None:
                raise ServiceError(422, PerceptionCode.TARGET_REQUIRED, "text queries need PERCEPTION_GDINO_PATH")
            dets = self.gdino.detect(frames[0], [query])
            if not dets:
                raise ServiceError(422, PerceptionCode.TARGET_NOT_FOUND, f"no {query!r} found in frame 0")
            box = dets[0][0]
        mask0 = mask if mask is not None else self.sam.segment(frames[0], [box])[0][0]
        if not mask0.any():
            mask0 = box_mask(box, h, w)
        area0 = float(mask0.sum())
        out = [_track_frame(0, mask0, 1.0, 1.0)]
        prev = mask_box(mask0)
        for t in range(1, t_count):
            masks, iou = self.sam.segment(frames[t], [_grow(prev, self.grow, w, h)])
            m, conf = masks[0], float(np.clip(iou[0], 0.0, 1.0))
            if not m.any() or conf < self.lost_below:
                out.append(TrackFrame(index=t, box=None, centroid_px=None, scale=None, confidence=conf, occluded=True,
                                      lost=True))
                continue
            out.append(_track_frame(t, m, float(np.sqrt(m.sum() / area0)), conf))
            prev = mask_box(m)
        return Track2D(fps=fps, width=w, height=h, frames=out)


def _grow(box, k, w, h):
    u0, v0, u1, v1 = box
    du, dv = k * (u1 - u0), k * (v1 - v0)
    return [max(0.0, u0 - du), max(0.0, v0 - dv), min(float(w), u1 + du), min(float(h), v1 + dv)]


def _track_frame(t: int, m: np.ndarray, scale: float, conf: float) -> TrackFrame:
    vs, us = np.nonzero(m)
    return TrackFrame(index=t, box=mask_box(m), centroid_px=[float(us.mean()), float(vs.mean())], scale=scale,
                      confidence=conf, occluded=conf < 0.6, lost=False, mask=mask_to_rle(m))


class DepthAnythingVideo:
    """Depth Anything V2 frame by frame, exponential temporal smoothing of its inverse depth, then one least-squares
    alignment (``align_depth``) of frame 0's inverse depth to the sensor's on the static pixels (valid depth, outside
    the tracked target), applied to every frame: D = 1 / (a r + b)."""

    name = "depth-anything-v2"

    def __init__(self, settings: Settings, input_size: int = 518):
        self.model = DepthAnything(require_path(settings, "depth_path"), settings.device, input_size)
        self.alpha = settings.depth_smoothing

    def load(self) -> None:
        self.model.load()

    def warmup(self) -> None:
        self.model.disparity(np.zeros((56, 56, 3), np.uint8))

    def depth(self, frames, K, reference, track, indices) -> DepthResult:
        if reference is None:
            raise ServiceError(422, PerceptionCode.REFERENCE_DEPTH_REQUIRED, "metric depth needs reference_depth (frame 0's sensor "
                               "depth) to align the relative depth to")
        wanted = set(indices)
        smoothed: dict[int, np.ndarray] = {}
        state = None
        for t in range(max(indices) + 1):  # smoothing needs every frame up to the last one asked for
            r = self.model.disparity(frames[t])
            state = r if state is None else self.alpha * state + (1 - self.alpha) * r
            if t in wanted or t == 0:
                smoothed[t] = state
        static = valid_depth(reference)
        if track is not None:
            target = frame0_target(track, reference)
            static &= ~cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        inv_ref = np.where(valid_depth(reference), 1.0 / np.where(reference > 0, reference, 1.0), 0.0)
        try:
            a, b = align_depth(smoothed[0], inv_ref.astype(np.float32), static)
        except ValueError as exc:
            raise ServiceError(422, PerceptionCode.ALIGNMENT_FAILED, str(exc)) from exc
        out = np.empty((len(indices),) + reference.shape, np.float32)
        for i, t in enumerate(indices):
            inv = a * smoothed[t] + b
            out[i] = np.where(inv > 1e-6, 1.0 / np.maximum(inv, 1e-6), 0.0)
        return DepthResult(out, list(indices), scale=a, shift=b)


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

    def grasps(self, rgb, depth, K, T_base_cam, mask, max_candidates, ee_quat=None) -> GraspsResponse:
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


def make_track(settings: Settings) -> Sam2Tracker:
    return Sam2Tracker(settings)


def make_depth(settings: Settings) -> DepthAnythingVideo:
    return DepthAnythingVideo(settings, settings.depth_input_size)


def make_grasps(settings: Settings) -> AnyGraspAdapter:
    return AnyGraspAdapter(settings)
