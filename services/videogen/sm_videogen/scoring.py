"""Best-of-N scoring: how well the target object keeps its appearance and its area through an imagined video.

Video models sometimes deform or dissolve the object they move (the paper notes such hallucinations). A candidate is
scored without a tracker: the object's hue-saturation histogram on frame 0 (inside its mask) is back-projected on each
later frame, the largest connected blob of likely-object pixels stands for the object, and the frame's score is
``area_ratio * colour_similarity`` (both in [0, 1]). The video's score is the mean over the sampled frames.
"""

from __future__ import annotations

import cv2
import numpy as np

HIST_BINS = [30, 32]  # hue (OpenCV 0..180), saturation (0..256)
HIST_RANGES = [0, 180, 0, 256]


def _hs_hist(hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    hist = cv2.calcHist([hsv], [0, 1], mask.astype(np.uint8), HIST_BINS, HIST_RANGES)
    return hist / max(float(hist.sum()), 1e-9)


def appearance_consistency(frames: np.ndarray, mask: np.ndarray, max_frames: int = 16) -> float:
    """Score in [0, 1] of ``frames`` (T, H, W, 3) RGB for the object given by ``mask`` (H, W) on frame 0."""
    mask = np.asarray(mask, bool)
    area0 = int(mask.sum())
    if area0 == 0:
        raise ValueError("the object mask is empty")
    hsv0 = cv2.cvtColor(np.ascontiguousarray(frames[0]), cv2.COLOR_RGB2HSV)
    hist0 = _hs_hist(hsv0, mask)
    lut = (hist0 / max(float(hist0.max()), 1e-9) * 255.0).astype(np.float32)
    bp0 = cv2.calcBackProject([hsv0], [0, 1], lut, HIST_RANGES, 1)
    threshold = max(0.5 * float(np.median(bp0[mask])), 1.0)
    indices = np.unique(np.linspace(1, len(frames) - 1, min(max_frames, len(frames) - 1)).round().astype(int))
    scores = []
    for t in indices:
        hsv = cv2.cvtColor(np.ascontiguousarray(frames[t]), cv2.COLOR_RGB2HSV)
        likely = (cv2.calcBackProject([hsv], [0, 1], lut, HIST_RANGES, 1) >= threshold).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(likely, connectivity=8)
        if count <= 1:
            scores.append(0.0)
            continue
        blob = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = int(stats[blob, cv2.CC_STAT_AREA])
        area_ratio = min(area, area0) / max(area, area0)
        colour = 1.0 - cv2.compareHist(hist0, _hs_hist(hsv, labels == blob), cv2.HISTCMP_BHATTACHARYYA)
        scores.append(area_ratio * float(np.clip(colour, 0.0, 1.0)))
    return float(np.mean(scores)) if scores else 1.0
