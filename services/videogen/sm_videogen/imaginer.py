"""The kinematic imaginer: V_future = G(O_rgb, guide) without a video model.

It imagines a pick-and-place by moving the object's own pixels: the object is cut out of the observation, the hole is
inpainted, and the object is pasted along a lift -> carry -> place arc that ends over the destination. It knows only the
image and the hints (the object's mask or box, the destination's box, optionally depths and the camera), never the
simulator's state.

Pixels follow OpenCV in continuous coordinates: a pixel (u, v) covers [u, u + 1) x [v, v + 1), so the centroid of a mask
is the mean of its pixel centres (u + 0.5, v + 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

HOLD_FRACTION = 0.1  # of the video spent still at each end: grasp before, release after
LIFT_GAIN = 0.06  # apparent growth at the top of the arc (closer to a camera looking down)
SHADE_GAIN = 0.06  # brightening at the top of the arc (nearer the light)
SHADOW_STRENGTH = 0.35  # darkening at the centre of the cast shadow at the top of the arc
LIFT_M = 0.12  # arc height above the higher of start and destination, metres (3D planning)


@dataclass(frozen=True)
class ImagePath:
    """The object's planned motion in image space, one row per frame.

    uv: (T, 2) centroid in px; scale: (T,) size relative to frame 0; lift: (T,) 0 resting .. 1 top of the arc;
    ground: (T, 2) the point on the table below the centroid, px (where the shadow falls).
    """

    uv: np.ndarray
    scale: np.ndarray
    lift: np.ndarray
    ground: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)


def mask_centroid(mask: np.ndarray) -> np.ndarray:
    """(u, v) centroid of a boolean mask in continuous pixel coordinates."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        raise ValueError("the object mask is empty")
    return np.array([us.mean() + 0.5, vs.mean() + 0.5])


def box_centre(box: list[float] | np.ndarray) -> np.ndarray:
    u0, v0, u1, v1 = (float(x) for x in box)
    return np.array([(u0 + u1) / 2.0, (v0 + v1) / 2.0])


def motion_profile(num_frames: int) -> np.ndarray:
    """Path parameter s per frame: still for the first and last HOLD_FRACTION, smoothstep (ease in/out) between."""
    t = np.linspace(0.0, 1.0, num_frames)
    x = np.clip((t - HOLD_FRACTION) / (1.0 - 2.0 * HOLD_FRACTION), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, s: np.ndarray) -> np.ndarray:
    s = s[:, None]
    return (1 - s) ** 3 * p0 + 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s**2 * p2 + s**3 * p3


def plan_image_path(
    start_uv: np.ndarray,
    end_uv: np.ndarray,
    num_frames: int,
    object_height_px: float,
    image_shape: tuple[int, int],
    object_depth: float | None = None,
    destination_depth: float | None = None,
    K: np.ndarray | None = None,
    T_base_cam: np.ndarray | None = None,
    seed: int = 0,
) -> ImagePath:
    """Plan a lift -> carry -> place arc from ``start_uv`` to ``end_uv`` (the destination's centre).

    The arc is a cubic Bezier whose inner control points sit above both ends, so the object leaves the table vertically,
    travels over, and comes down vertically onto the destination. With K, T_base_cam and both depths the arc is planned in
    the robot base frame (``LIFT_M`` above the higher end, +z up) and projected; the scale then follows the pinhole law
    (size ~ 1 / z_cam). Without them the arc is planned in the image, and the scale goes from 1 to
    object_depth / destination_depth when both depths are known. ``seed`` varies the arc height by up to +-15 %, so
    best-of-N candidates differ.
    """
    h, w = image_shape
    start_uv, end_uv = np.asarray(start_uv, float), np.asarray(end_uv, float)
    s = motion_profile(num_frames)
    jitter = 1.0 + 0.15 * (np.random.default_rng(seed).uniform(-1.0, 1.0) if seed else 0.0)
    bump = 4.0 * s * (1.0 - s)  # 0 at both ends, 1 mid-way

    if K is not None and T_base_cam is not None and object_depth and destination_depth:
        K, T = np.asarray(K, float), np.asarray(T_base_cam, float)
        K_inv, T_inv = np.linalg.inv(K), np.linalg.inv(T)

        def to_base(uv: np.ndarray, z: float) -> np.ndarray:
            p = K_inv @ np.array([uv[0], uv[1], 1.0]) * z
            return (T @ np.append(p, 1.0))[:3]

        def project(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            cam = (T_inv[:3, :3] @ points.T).T + T_inv[:3, 3]
            z = np.maximum(cam[:, 2], 1e-3)
            uv = (K @ (cam / z[:, None]).T).T[:, :2]
            return uv, z

        q0, q3 = to_base(start_uv, object_depth), to_base(end_uv, destination_depth)
        top = max(q0[2], q3[2]) + LIFT_M * jitter / 0.75  # the Bezier peaks at 0.75 of its control height
        q1, q2 = np.array([q0[0], q0[1], top]), np.array([q3[0], q3[1], top])
        air = _bezier(q0, q1, q2, q3, s)
        floor = air.copy()
        floor[:, 2] = q0[2] + (q3[2] - q0[2]) * s
        uv, z = project(air)
        ground, _ = project(floor)
        rise = air[:, 2] - floor[:, 2]
        lift = rise / max(float(rise.max()), 1e-9)
        scale = object_depth / z
        uv[0], uv[-1] = start_uv, end_uv  # exact round trip at the ends, despite float error
    else:
        # A Bezier whose inner points are raised by L rises 0.75 L at mid-way; keep the object's top in the image.
        distance = float(np.linalg.norm(end_uv - start_uv))
        lift_px = (0.25 * distance + 0.6 * object_height_px) * jitter
        headroom = min(start_uv[1], end_uv[1]) - 0.6 * object_height_px - 2.0
        lift_px = float(np.clip(lift_px, 0.0, max(headroom, 0.0) / 0.75))
        up = np.array([0.0, lift_px])
        uv = _bezier(start_uv, start_uv - up, end_uv - up, end_uv, s)
        ground = uv + np.outer(3.0 * s * (1.0 - s), up)
        lift = bump
        end_scale = object_depth / destination_depth if object_depth and destination_depth else 1.0
        scale = (1.0 + (end_scale - 1.0) * s) * (1.0 + LIFT_GAIN * lift)

    uv = np.clip(uv, [0.0, 0.0], [w - 1e-3, h - 1e-3])
    ground = np.clip(ground, [0.0, 0.0], [w - 1e-3, h - 1e-3])
    return ImagePath(uv=uv, scale=np.asarray(scale, float), lift=np.asarray(lift, float), ground=ground)


def mask_from_box(image: np.ndarray, box: list[float] | np.ndarray, iterations: int = 3) -> np.ndarray:
    """The object's mask when only its box is known: GrabCut initialised with the box, on a crop around it."""
    h, w = image.shape[:2]
    u0, v0, u1, v1 = (int(round(x)) for x in box)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    if u1 - u0 < 2 or v1 - v0 < 2:
        raise ValueError(f"object box {list(box)} is empty inside the {w}x{h} image")
    pad = max(8, (u1 - u0) // 2, (v1 - v0) // 2)
    cu0, cv0, cu1, cv1 = max(u0 - pad, 0), max(v0 - pad, 0), min(u1 + pad, w), min(v1 + pad, h)
    crop = np.ascontiguousarray(image[cv0:cv1, cu0:cu1, ::-1])
    gc = np.zeros(crop.shape[:2], np.uint8)
    rect = (u0 - cu0, v0 - cv0, u1 - u0, v1 - v0)
    box_mask = np.zeros((h, w), bool)
    box_mask[v0:v1, u0:u1] = True
    try:
        cv2.grabCut(crop, gc, rect, np.zeros((1, 65)), np.zeros((1, 65)), iterations, cv2.GC_INIT_WITH_RECT)
    except cv2.error:
        return box_mask
    fg = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    if fg.sum() < 0.1 * (u1 - u0) * (v1 - v0):  # GrabCut found nothing convincing: the box is the best guess
        return box_mask
    mask = np.zeros((h, w), bool)
    mask[cv0:cv1, cu0:cu1] = fg
    return mask


def inpaint_hole(image: np.ndarray, mask: np.ndarray, downscale: int = 2, grow_px: int = 2) -> np.ndarray:
    """The background without the object: the mask (grown by ``grow_px`` to take the edge pixels) is filled by Telea
    inpainting on a ``downscale``-times smaller crop around it, upsampled, and written into the hole only."""
    h, w = image.shape[:2]
    hole = cv2.dilate(mask.astype(np.uint8), np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)) > 0
    vs, us = np.nonzero(hole)
    pad = 12 * downscale
    v0, v1 = max(vs.min() - pad, 0), min(vs.max() + 1 + pad, h)
    u0, u1 = max(us.min() - pad, 0), min(us.max() + 1 + pad, w)
    crop, crop_hole = image[v0:v1, u0:u1], hole[v0:v1, u0:u1].astype(np.uint8)
    ch, cw = crop.shape[:2]
    sw, sh = max(cw // downscale, 1), max(ch // downscale, 1)
    small = cv2.resize(crop, (sw, sh), interpolation=cv2.INTER_AREA)
    small_hole = cv2.dilate(cv2.resize(crop_hole, (sw, sh), interpolation=cv2.INTER_NEAREST), np.ones((3, 3), np.uint8))
    filled = cv2.inpaint(np.ascontiguousarray(small), small_hole * 255, 3, cv2.INPAINT_TELEA)
    up = cv2.resize(filled, (cw, ch), interpolation=cv2.INTER_LINEAR)
    out = image.copy()
    region = out[v0:v1, u0:u1]
    region[crop_hole > 0] = up[crop_hole > 0]
    return out


def _shadow_kernel(width: int, height: int) -> np.ndarray:
    """A soft elliptical blob, peak 1, as float32 (height, width)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    r2 = ((xx - cx) / max(cx, 1.0)) ** 2 + ((yy - cy) / max(cy, 1.0)) ** 2
    return np.exp(-2.5 * r2).astype(np.float32)


def _paste(dst: np.ndarray, src: np.ndarray, alpha: np.ndarray, u0: int, v0: int) -> None:
    """Alpha-composite ``src`` (float32 RGB) with ``alpha`` (float32 0..1) into ``dst`` at (u0, v0), clipped."""
    h, w = dst.shape[:2]
    ph, pw = alpha.shape
    a0, b0 = max(0, -v0), max(0, -u0)
    a1, b1 = min(ph, h - v0), min(pw, w - u0)
    if a1 <= a0 or b1 <= b0:
        return
    roi = dst[v0 + a0 : v0 + a1, u0 + b0 : u0 + b1].astype(np.float32)
    a = alpha[a0:a1, b0:b1, None]
    dst[v0 + a0 : v0 + a1, u0 + b0 : u0 + b1] = (roi * (1.0 - a) + src[a0:a1, b0:b1] * a + 0.5).astype(np.uint8)


def render_imagination(image: np.ndarray, mask: np.ndarray, path: ImagePath, shadow: bool = True) -> np.ndarray:
    """Frames (T, H, W, 3) uint8 of the object carried along ``path``.

    Frames that have not moved yet are the input image itself (frame 0 always is: the tracker is initialised on it with
    the object's mask). The others are the inpainted background, a soft shadow at the ground point that darkens as the
    object rises, and the object's own pixels scaled by ``path.scale`` and lightly brightened with height, placed so
    their centroid lands on ``path.uv``.
    """
    image = np.ascontiguousarray(image, dtype=np.uint8)
    mask = np.asarray(mask, bool)
    h, w = image.shape[:2]
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        raise ValueError("the object mask is empty")
    pv0, pv1, pu0, pu1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
    patch = image[pv0:pv1, pu0:pu1].astype(np.float32)
    alpha = mask[pv0:pv1, pu0:pu1].astype(np.float32)
    centre = mask_centroid(mask) - [pu0, pv0]  # centroid inside the patch, continuous px
    obj_w, obj_h = pu1 - pu0, pv1 - pv0
    background = inpaint_hole(image, mask)
    kernel = _shadow_kernel(max(int(obj_w * 1.2), 3), max(int(obj_h * 0.45), 3))
    start = path.uv[0]

    frames = np.empty((len(path), h, w, 3), np.uint8)
    for i in range(len(path)):
        uv, sc, lift = path.uv[i], float(path.scale[i]), float(path.lift[i])
        if i == 0 or (np.allclose(uv, start, atol=1e-6) and abs(sc - 1.0) < 1e-9 and lift < 1e-9):
            frames[i] = image
            continue
        frame = background.copy()
        if shadow and lift > 1e-3:
            kw, kh = max(int(round(kernel.shape[1] * sc)), 3), max(int(round(kernel.shape[0] * sc)), 3)
            k = cv2.resize(kernel, (kw, kh), interpolation=cv2.INTER_LINEAR) * (SHADOW_STRENGTH * lift)
            gu, gv = path.ground[i][0], path.ground[i][1] + 0.5 * obj_h * sc  # under the object's bottom
            _paste(frame, np.zeros((kh, kw, 3), np.float32), k, int(round(gu - kw / 2)), int(round(gv - kh / 2)))
        if abs(sc - 1.0) < 1e-6:
            src, a, c = patch, alpha, centre
        else:
            nw, nh = max(int(round(obj_w * sc)), 1), max(int(round(obj_h * sc)), 1)
            src = cv2.resize(patch, (nw, nh), interpolation=cv2.INTER_LINEAR)
            a = cv2.resize(alpha, (nw, nh), interpolation=cv2.INTER_LINEAR)
            c = centre * [nw / obj_w, nh / obj_h]
        if lift > 1e-3:
            src = np.minimum(src * (1.0 + SHADE_GAIN * lift), 255.0)
        _paste(frame, src, a, int(round(uv[0] - c[0])), int(round(uv[1] - c[1])))
        frames[i] = frame
    return frames


def imagine_pick_and_place(
    image: np.ndarray,
    mask: np.ndarray,
    destination_box: list[float] | np.ndarray,
    num_frames: int,
    object_depth: float | None = None,
    destination_depth: float | None = None,
    K: np.ndarray | None = None,
    T_base_cam: np.ndarray | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, ImagePath]:
    """Plan and render: the object's mask goes to the centre of ``destination_box`` (a receptacle's opening)."""
    vs = np.nonzero(mask)[0]
    if len(vs) == 0:
        raise ValueError("the object mask is empty")
    path = plan_image_path(
        mask_centroid(mask),
        box_centre(destination_box),
        num_frames,
        float(vs.max() - vs.min() + 1),
        image.shape[:2],
        object_depth=object_depth,
        destination_depth=destination_depth,
        K=K,
        T_base_cam=T_base_cam,
        seed=seed,
    )
    return render_imagination(image, mask, path), path
