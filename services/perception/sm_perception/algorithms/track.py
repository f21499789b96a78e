"""Reference 2D tracker: masked template matching for the coarse pose, pyramidal Lucas-Kanade for the fine one.

The target's motion from frame 0 to frame t is a similarity p_t = c_t + s_t R_t (p_0 - c_0) of its frame-0 pixels,
where c is the mask centroid and s the apparent scale (it grows as the object nears the camera, so z_t = z_0 / s_t).
Per frame:
1. predict c and s with constant velocity;
2. coarse: colour template matching (masked squared difference) at half resolution, over a few scales around the
   prediction, inside a search window (the whole image after the target was lost);
3. fine: Lucas-Kanade from frame 0's corners straight to frame t (no drift accumulates), seeded by the coarse pose,
   and a RANSAC similarity fit; its scale is the tracked scale. With too few inliers (a texture-less object) the
   object's colour blob measures it instead: masked template matching cannot see the scale of a uniformly coloured
   object (any smaller copy fits its interior as well), so the blob of pixels of the object's colour around the coarse
   centroid gives s_t = sqrt(area_t / area_0) and its centroid.
Confidence is the masked colour agreement of the final pose; below ``lost_below`` the frame is lost, below
``occluded_below`` it is flagged occluded (still tracked).

A thing that turns out of the image plane changes its look: a cube lifted and yawed shows other faces, and frame 0's
template stops fitting it (irregular_traversal 2300: lost from frame 6 of 49 on, with the cube in plain view). So the
last frame tracked at ``reanchor_above`` or more (against frame 0 or the anchor before it) is kept as an anchor, and
a frame that frame 0 explains less well is matched against the anchor's look too (its centroid and scale; the angle
stays the anchor's); the better of the two poses stands. The anchor moves only on frames tracked that well, so a
partly hidden object does not become the template.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from supermimic.abandon import check_abandoned


@dataclass(frozen=True)
class TrackParams:
    scales: tuple[float, ...] = (0.96, 1.0, 1.04)  # coarse scale steps around the prediction (LK refines)
    search: float = 0.5  # search margin, in object sizes
    max_corners: int = 150
    min_inliers: int = 8
    lost_below: float = 0.35
    occluded_below: float = 0.6
    rmse_scale: float = 60.0  # colour RMSE (0-255) at which confidence reaches 0
    reanchor_above: float = 0.75  # a frame tracked this confidently is the anchor for frames frame 0 explains less well


@dataclass
class TrackPose:
    index: int
    centroid: np.ndarray | None  # (u, v) pixels
    scale: float | None
    angle: float | None  # radians
    confidence: float
    lost: bool
    occluded: bool
    mask: np.ndarray | None
    box: list[float] | None


def similarity(c0: np.ndarray, ct: np.ndarray, s: float, angle: float) -> np.ndarray:
    """2x3 affine matrix of p -> ct + s R(angle) (p - c0)."""
    ca, sa = s * np.cos(angle), s * np.sin(angle)
    A = np.array([[ca, -sa], [sa, ca]])
    return np.hstack([A, (ct - A @ c0)[:, None]])


def track_object(frames: np.ndarray, mask0: np.ndarray, p: TrackParams = TrackParams()) -> list[TrackPose]:
    """Track the object under ``mask0`` (frame 0) through ``frames`` (T, H, W, 3) RGB uint8. See the module docstring."""
    t_count, h, w, _ = frames.shape
    vs, us = np.nonzero(mask0)
    if len(vs) == 0:
        raise ValueError("the target mask is empty")
    c0 = np.array([us.mean(), vs.mean()])
    size = float(max(us.max() - us.min() + 1, vs.max() - vs.min() + 1))
    gray0 = cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY)
    inner = cv2.erode(mask0.astype(np.uint8), np.ones((5, 5), np.uint8))
    corners = cv2.goodFeaturesToTrack(gray0, p.max_corners, 0.01, 3, mask=inner if inner.any() else mask0.astype(np.uint8))
    corners = corners.reshape(-1, 2) if corners is not None else np.zeros((0, 2), np.float32)
    templ = _Template(frames[0], mask0)
    # Lucas-Kanade runs on a crop of frame 0 around the target (its pyramids over the whole frame cost the most)
    pad = 40
    ox, oy = max(0, int(us.min()) - pad), max(0, int(vs.min()) - pad)
    crop0 = (gray0[oy : min(h, int(vs.max()) + pad + 1), ox : min(w, int(us.max()) + pad + 1)], np.array([ox, oy], float))

    blob = _ColourBlob(frames[0], mask0)
    poses = [_pose(0, c0, 1.0, 0.0, 1.0, p, mask0, c0)]
    anchor: _Anchor | None = None  # the last frame tracked at ``reanchor_above`` (None: frame 0 itself)
    lost = False
    c_prev, s_prev, a_prev = c0.copy(), 1.0, 0.0
    v_c = np.zeros(2)
    for t in range(1, t_count):
        check_abandoned()  # the request's caller left: stop between frames
        # constant velocity for the centroid only: extrapolating the scale lets a narrow scale search run away
        c_pred, s_pred = c_prev + v_c, s_prev
        margin = max(h, w) if lost else p.search * size * s_pred + 8
        c_co, s_co, score = templ.match(frames[t], c_pred, s_pred, margin, p.scales)
        c_t, s_t, a_t = c_co, s_co, a_prev
        fine = None
        if len(corners) >= p.min_inliers and score is not None:
            fine = _refine_lk(crop0, cv2.cvtColor(frames[t], cv2.COLOR_RGB2GRAY), corners, c0, c_co, s_co, a_prev, p)
            if fine is not None:
                c_t, s_t, a_t = fine
        if fine is None and score is not None:
            measured = blob.measure(frames[t], c_co, s_co, size)
            if measured is not None:
                c_t, s_t = measured
        conf = 0.0 if score is None else templ.confidence(frames[t], c0, c_t, s_t, a_t, p.rmse_scale)
        if conf < p.reanchor_above and anchor is not None:
            alt = anchor.match(frames[t], c_pred, s_pred, margin, p)
            if alt is not None and alt[3] > conf:
                c_t, s_t, a_t, conf = alt
        if conf < p.lost_below:
            poses.append(TrackPose(t, None, None, None, conf, True, True, None, None))
            lost = True
            continue
        lost = False
        M = similarity(c0, c_t, s_t, a_t)
        mask_t = cv2.warpAffine(mask0.astype(np.uint8), M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
        poses.append(_pose(t, c_t, s_t, a_t, conf, p, mask_t, c0))
        if conf >= p.reanchor_above and not poses[-1].lost:
            anchor = _Anchor(frames[t], mask_t, s_t, a_t)
        v_c = c_t - c_prev
        c_prev, s_prev, a_prev = c_t, s_t, a_t
    return poses


def _pose(t: int, c: np.ndarray, s: float, a: float, conf: float, p: TrackParams, mask: np.ndarray, c0) -> TrackPose:
    vs, us = np.nonzero(mask)
    if len(vs) == 0:  # left the image
        return TrackPose(t, None, None, None, conf, True, True, None, None)
    box = [float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)]
    return TrackPose(t, np.asarray(c, float), float(s), float(a), float(conf), False, conf < p.occluded_below, mask, box)


def _refine_lk(crop0, gray_t, corners, c0, c, s, a, p: TrackParams, iterations: int = 2):
    """Inverse-compositional refinement: warp frame t back onto frame 0's crop with the current pose, so Lucas-Kanade
    only sees the small residual motion (LK is biased under large scale change), fit a similarity to it and compose.
    ``crop0`` is (frame 0's grey crop, its top-left offset (x, y)); poses map frame-0 pixels to frame-t pixels."""
    gray0c, off = crop0
    To = np.array([[1, 0, off[0]], [0, 1, off[1]], [0, 0, 1.0]])
    To_inv = np.array([[1, 0, -off[0]], [0, 1, -off[1]], [0, 0, 1.0]])
    W = np.vstack([similarity(c0, c, s, a), [0, 0, 1]])
    pts0 = (corners - off).astype(np.float32).reshape(-1, 1, 2)
    ch, cw = gray0c.shape
    for _ in range(iterations):
        back = cv2.warpAffine(gray_t, (W @ To)[:2], (cw, ch), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        found, status, _ = cv2.calcOpticalFlowPyrLK(
            gray0c, back, pts0, None, winSize=(21, 21), maxLevel=2,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        )
        ok = status.ravel() == 1
        if ok.sum() < p.min_inliers:
            return None
        A, inl = cv2.estimateAffinePartial2D(pts0[ok], found[ok], method=cv2.RANSAC, ransacReprojThreshold=1.0)
        if A is None or inl is None or int(inl.sum()) < p.min_inliers:
            return None
        W = W @ To @ np.vstack([A, [0, 0, 1]]) @ To_inv
    s_t = float(np.hypot(W[0, 0], W[1, 0]))
    a_t = float(np.arctan2(W[1, 0], W[0, 0]))
    if not 0.5 * s < s_t < 2.0 * s:
        return None
    return W[:2, :2] @ c0 + W[:2, 2], s_t, a_t


class _Template:
    """The target's frame-0 colour crop and mask, matched at half resolution."""

    def __init__(self, frame0: np.ndarray, mask0: np.ndarray):
        vs, us = np.nonzero(mask0)
        self.u0, self.v0 = int(us.min()), int(vs.min())
        self.crop = frame0[self.v0 : vs.max() + 1, self.u0 : us.max() + 1].astype(np.float32)
        self.mask = mask0[self.v0 : vs.max() + 1, self.u0 : us.max() + 1].astype(np.float32)
        self.frame0, self.mask0 = frame0, mask0
        cm = np.array([us.mean() - self.u0, vs.mean() - self.v0])
        self.centre = cm  # centroid inside the crop, pixels

    def match(self, frame, c_pred, s_pred, margin, scales):
        """Best (centroid, scale, score) over ``scales`` x ``s_pred`` at half resolution; score None if nowhere fits."""
        h, w = frame.shape[:2]
        best = None
        small = None
        for k in scales:
            s = s_pred * k
            tw, th = max(3, round(self.crop.shape[1] * s / 2)), max(3, round(self.crop.shape[0] * s / 2))
            templ = cv2.resize(self.crop, (tw, th), interpolation=cv2.INTER_AREA)
            tmask = cv2.resize(self.mask, (tw, th), interpolation=cv2.INTER_NEAREST)
            if tmask.sum() < 4:
                continue
            # the window (full resolution) the template's top-left corner may take
            tl = c_pred - self.centre * s
            x0, y0 = int(max(0, tl[0] - margin)), int(max(0, tl[1] - margin))
            x1 = int(min(w, tl[0] + margin + 2 * tw + 2))
            y1 = int(min(h, tl[1] + margin + 2 * th + 2))
            if x1 - x0 < 2 * tw + 2 or y1 - y0 < 2 * th + 2:
                continue
            if small is None or small[0] != (x0, y0, x1, y1):
                win = cv2.resize(frame[y0:y1, x0:x1], ((x1 - x0) // 2, (y1 - y0) // 2), interpolation=cv2.INTER_AREA)
                small = ((x0, y0, x1, y1), win.astype(np.float32))
            win = small[1]
            if win.shape[0] < th or win.shape[1] < tw:
                continue
            res = cv2.matchTemplate(win, templ, cv2.TM_SQDIFF, mask=np.repeat(tmask[:, :, None], 3, axis=2))
            res = np.where(np.isfinite(res), res, np.inf) / (3 * tmask.sum())
            _, _, loc, _ = cv2.minMaxLoc(res)
            err = float(res[loc[1], loc[0]])
            if best is None or err < best[0]:
                dx, dy = _subpixel(res, loc)
                tl_full = np.array([x0 + 2 * (loc[0] + dx), y0 + 2 * (loc[1] + dy)])
                best = (err, tl_full + self.centre * s, s)
        if best is None:
            return c_pred, s_pred, None
        return best[1], best[2], best[0]

    def confidence(self, frame, c0, c, s, a, rmse_scale) -> float:
        """1 - RMSE / rmse_scale of frame-0 object pixels against their place in ``frame``, clipped to [0, 1]."""
        vs, us = np.nonzero(self.mask0)
        step = max(1, len(vs) // 2000)
        vs, us = vs[::step], us[::step]
        M = similarity(c0, c, s, a)
        q = np.stack([us, vs], axis=1) @ M[:, :2].T + M[:, 2]
        h, w = frame.shape[:2]
        qi = np.round(q).astype(int)
        inside = (qi[:, 0] >= 0) & (qi[:, 0] < w) & (qi[:, 1] >= 0) & (qi[:, 1] < h)
        if inside.mean() < 0.3:
            return 0.0
        diff = frame[qi[inside, 1], qi[inside, 0]].astype(np.float32) - self.frame0[vs[inside], us[inside]]
        rmse = float(np.sqrt(np.mean(diff**2)))
        return float(np.clip(1.0 - rmse / rmse_scale, 0.0, 1.0) * min(1.0, inside.mean() / 0.9))


class _Anchor:
    """A frame tracked well (its pixels under the tracked mask, its pose's scale and angle), matched against a later
    frame that frame 0's look no longer explains. Most anchors are replaced before any frame needs them, so their
    template and colour blob are built on first use."""

    def __init__(self, frame: np.ndarray, mask: np.ndarray, scale: float, angle: float):
        self.frame, self.mask = frame, mask
        self.scale, self.angle = scale, angle

    @cached_property
    def templ(self) -> _Template:
        return _Template(self.frame, self.mask)

    @cached_property
    def blob(self) -> _ColourBlob:
        return _ColourBlob(self.frame, self.mask)

    @cached_property
    def _pixels(self) -> tuple[np.ndarray, np.ndarray]:
        return np.nonzero(self.mask)

    @cached_property
    def c(self) -> np.ndarray:
        vs, us = self._pixels
        return np.array([us.mean(), vs.mean()])

    @cached_property
    def size(self) -> float:
        vs, us = self._pixels
        return float(max(np.ptp(us), np.ptp(vs)) + 1)

    def match(self, frame: np.ndarray, c_pred: np.ndarray, s_pred: float, margin: float,
              p: TrackParams) -> tuple[np.ndarray, float, float, float] | None:
        """(centroid, scale, angle, confidence) in ``frame`` from the anchor's look (scales relative to frame 0's
        size), or None when nowhere fits. As for frame 0, the colour blob measures a texture-less object's scale."""
        c, s_rel, score = self.templ.match(frame, c_pred, s_pred / self.scale, margin, p.scales)
        if score is None:
            return None
        c, s_rel = self.blob.measure(frame, c, s_rel, self.size) or (c, s_rel)
        conf = self.templ.confidence(frame, self.c, c, s_rel, 0.0, p.rmse_scale)
        return c, s_rel * self.scale, self.angle, conf


class _ColourBlob:
    """The object's colour (median Lab over its eroded frame-0 mask) and the blob of pixels of that colour around a
    point: its area against frame 0's blob gives the scale of a texture-less object, its centroid the position."""

    def __init__(self, frame0: np.ndarray, mask0: np.ndarray):
        lab = self._lab(frame0)
        inner = cv2.erode(mask0.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        core = lab[inner if inner.sum() >= 10 else mask0]
        self.colour = np.median(core, axis=0)
        spread = float(np.median(np.linalg.norm(core - self.colour, axis=1)))
        self.tol = float(np.clip(2.0 * spread + 12.0, 12.0, 30.0))  # one face's shading in, the table out
        vs, us = np.nonzero(mask0)
        c0 = np.array([us.mean(), vs.mean()])
        first = self._blob(frame0, c0, float(max(np.ptp(us), np.ptp(vs)) + 1))
        self.area0 = first[0] if first is not None else 0.0
        self.offset0 = first[1] - c0 if first is not None else np.zeros(2)  # blob centroid from the mask centroid
        # the blob must be most of the object (a segment's mask may take a rim of what it stands on)
        self.ok = first is not None and 0.3 < first[0] / max(float(mask0.sum()), 1.0) < 1.4

    @staticmethod
    def _lab(rgb: np.ndarray) -> np.ndarray:
        """Lab with lightness at half weight: a shaded face changes L far more than a* b*."""
        lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB).astype(np.float32)
        lab[..., 0] *= 0.5
        return lab

    def _blob(self, frame: np.ndarray, c: np.ndarray, size: float) -> tuple[float, np.ndarray] | None:
        h, w = frame.shape[:2]
        r = int(1.5 * size) + 4
        x0, y0 = max(0, int(c[0]) - r), max(0, int(c[1]) - r)
        x1, y1 = min(w, int(c[0]) + r + 1), min(h, int(c[1]) + r + 1)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        lab = self._lab(frame[y0:y1, x0:x1])
        near = (np.linalg.norm(lab - self.colour, axis=2) < self.tol).astype(np.uint8)
        n, lab_img, stats, cents = cv2.connectedComponentsWithStats(near)
        if n < 2:
            return None
        d = np.linalg.norm(cents[1:] - (c - [x0, y0]), axis=1)
        k = 1 + int(np.argmin(d))
        if d[k - 1] > 0.5 * size:
            return None
        x, y, bw, bh = stats[k, :4]
        if x == 0 or y == 0 or x + bw >= x1 - x0 or y + bh >= y1 - y0:  # runs out of the window: not one object
            return None
        return float(stats[k, cv2.CC_STAT_AREA]), cents[k] + [x0, y0]

    def measure(self, frame: np.ndarray, c: np.ndarray, s: float, size0: float) -> tuple[np.ndarray, float] | None:
        """(centroid, scale) of the blob near ``c``, or None when it is not a clean blob consistent with scale ``s``."""
        if not self.ok:
            return None
        found = self._blob(frame, c, size0 * s)
        if found is None:
            return None
        scale = float(np.sqrt(found[0] / self.area0))
        if not 0.7 * s < scale < 1.4 * s:
            return None
        return found[1] - self.offset0 * scale, scale


def _subpixel(res: np.ndarray, loc: tuple[int, int]) -> tuple[float, float]:
    """Parabolic sub-pixel offset of a minimum of ``res`` at ``loc`` (x, y)."""
    x, y = loc
    out = []
    for _axis, (a, b, c) in (
        ("x", (res[y, x - 1], res[y, x], res[y, x + 1]) if 0 < x < res.shape[1] - 1 else (0, 0, 0)),
        ("y", (res[y - 1, x], res[y, x], res[y + 1, x]) if 0 < y < res.shape[0] - 1 else (0, 0, 0)),
    ):
        den = a - 2 * b + c
        out.append(float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if np.isfinite(den) and den > 1e-9 else 0.0)
    return out[0], out[1]
