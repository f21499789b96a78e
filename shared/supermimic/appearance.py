"""Appearance descriptors and their similarity: how an object of the demo is found again in the robot's scene.

One descriptor for every service: perception describes the objects it segments with it, and the planner describes the
demo's regions and re-describes scene objects with it, so both sides of a match are computed the same way.

The descriptor follows ``AppearanceDescriptor``: an L1-normalised hue-saturation histogram (OpenCV HSV, hue 0-180,
saturation 0-256), the mean RGB, the pixel area, the box aspect, and the scene's reference colour. Similarity leans on
colour, since demo and robot cameras differ in distance (area) and viewpoint (aspect).

Real light (``LightParams``):
- **White balance.** A phone's white balance or a warm lamp tints every pixel alike. The scene around the region
  (mostly the table) is the reference: the histogram is taken on the image with the reference brought to grey (von
  Kries gains, a grey-world over the table), and the mean colours are compared relative to their own scene's
  reference, so one object under two casts compares as itself.
- **Shadows**, the hand's own included, scale a pixel's brightness, not its chromaticity: hue and saturation are
  nearly unchanged (the histogram), and the colour term compares chromaticity, with brightness a minor part. A shadow
  over much of a white object still makes its mean look like a grey one's: brightness is all that tells them apart.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from supermimic.contracts import AppearanceDescriptor

HIST_BINS = (12, 4)  # hue x saturation; coarse on purpose so lighting changes between scenes do not dominate


@dataclass(frozen=True)
class LightParams:
    """How the descriptor copes with the light of a real scene."""

    reference_stride: int = 4  # px: the scene around a region is sampled on this grid for its reference colour
    max_gain: float = 2.5  # a white-balance gain is clipped to [1/max_gain, max_gain]: a reference that is itself
    # strongly coloured (a red tablecloth) is not pulled all the way to grey
    chroma_scale: float = 0.15  # distance of chromaticities (r, g, b)/(r+g+b) at which the colour term reaches 0
    brightness_scale: float = 1.6  # |ln| of the brightness ratio (relative to the reference) at which the brightness
    # term reaches 0: ln 5; a shadow that halves the light costs 0.43 of it
    chroma_weight: float = 0.75  # chromaticity's share of the colour term for coloured objects; brightness the rest
    chromatic_at: float = 0.1  # chromaticity distance from grey at which a colour counts as fully coloured. Below
    # it chromaticity says less, and brightness more: white, grey and black differ in nothing else
    hist_weight: float = 0.6  # the histogram's share of the similarity; the colour term the rest


LIGHT = LightParams()


def scene_reference(image: np.ndarray, mask: np.ndarray, params: LightParams = LIGHT) -> np.ndarray:
    """Median RGB of the pixels outside ``mask`` on a ``reference_stride`` grid (the whole image if none): the colour
    the scene's light gives its dominant surface, the table."""
    s = max(1, params.reference_stride)
    sub, outside = image[::s, ::s].reshape(-1, 3), ~np.asarray(mask, bool)[::s, ::s].ravel()
    pixels = sub[outside] if outside.sum() >= 16 else sub
    return np.median(pixels, axis=0).astype(float)


def white_balance_gains(reference: np.ndarray, params: LightParams = LIGHT) -> np.ndarray:
    """Per-channel gains that bring ``reference`` to grey of the same brightness (grey-world on the reference)."""
    ref = np.maximum(np.asarray(reference, float), 1.0)
    return np.clip(ref.mean() / ref, 1.0 / params.max_gain, params.max_gain)


def describe_region(image: np.ndarray, mask: np.ndarray, bins: tuple[int, int] = HIST_BINS,
                    extent_m: list[float] | None = None, params: LightParams = LIGHT) -> AppearanceDescriptor:
    """Descriptor of the pixels of ``image`` (H, W, 3 RGB uint8) under the boolean ``mask``; ``extent_m`` is the
    object's metric size when the caller knows it (perception, from depth)."""
    import cv2

    m = np.asarray(mask, dtype=bool)
    if m.shape != image.shape[:2]:
        raise ValueError(f"mask {m.shape} does not match image {image.shape[:2]}")
    area = int(m.sum())
    if area == 0:
        return AppearanceDescriptor(
            hist=[0.0] * (bins[0] * bins[1]), hist_bins=list(bins), mean_rgb=[0.0, 0.0, 0.0], area_px=0.0, aspect=1.0,
            extent_m=extent_m,
        )
    reference = scene_reference(image, m, params)
    vs, us = np.nonzero(m)
    pixels = image[vs, us].reshape(-1, 1, 3).astype(np.float32)
    balanced = np.clip(pixels * white_balance_gains(reference, params).astype(np.float32), 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(balanced, cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1], None, list(bins), [0, 180, 0, 256]).ravel()
    hist = hist / max(float(hist.sum()), 1.0)
    w, h = us.max() - us.min() + 1, vs.max() - vs.min() + 1
    mean_rgb = pixels.reshape(-1, 3).mean(axis=0)
    return AppearanceDescriptor(
        hist=[float(x) for x in hist],
        hist_bins=list(bins),
        mean_rgb=[float(x) for x in mean_rgb],
        area_px=float(area),
        aspect=float(w / h),
        extent_m=extent_m,
        scene_rgb=[float(x) for x in reference],
    )


def colour_similarity(a: AppearanceDescriptor, b: AppearanceDescriptor, params: LightParams = LIGHT) -> float:
    """In [0, 1]: the mean colours compared as chromaticity and brightness, each relative to its own scene's
    reference (the cast divides out). Without references (an older descriptor), the raw mean colours are compared."""
    ra = np.asarray(a.scene_rgb if a.scene_rgb is not None and b.scene_rgb is not None else [128.0] * 3, float)
    rb = np.asarray(b.scene_rgb if a.scene_rgb is not None and b.scene_rgb is not None else [128.0] * 3, float)
    # von Kries: each colour relative to its reference, back in the reference's own grey level
    ca = np.asarray(a.mean_rgb, float) * white_balance_gains(ra, params) + 1.0
    cb = np.asarray(b.mean_rgb, float) * white_balance_gains(rb, params) + 1.0
    xa, xb = ca / ca.sum(), cb / cb.sum()
    chroma = float(np.linalg.norm(xa - xb))
    colourful = max(float(np.linalg.norm(xa - 1 / 3)), float(np.linalg.norm(xb - 1 / 3)))
    weight = params.chroma_weight * min(1.0, colourful / params.chromatic_at)
    brightness = abs(float(np.log((ca.sum() / max(ra.mean(), 1.0)) / (cb.sum() / max(rb.mean(), 1.0)))))
    term_c = 1.0 - min(1.0, chroma / params.chroma_scale)
    term_v = 1.0 - min(1.0, brightness / params.brightness_scale)
    return weight * term_c + (1.0 - weight) * term_v


def similarity(a: AppearanceDescriptor, b: AppearanceDescriptor, params: LightParams = LIGHT) -> float:
    """In [0, 1]: Bhattacharyya coefficient of the histograms blended with a colour term (``colour_similarity``).

    The colour term covers achromatic objects (white bowl vs grey plate), which the hue histogram hardly separates.
    """
    col = colour_similarity(a, b, params)
    if a.hist_bins != b.hist_bins or len(a.hist) != len(b.hist) or sum(a.hist) <= 0 or sum(b.hist) <= 0:
        return col
    ha, hb = np.asarray(a.hist, float), np.asarray(b.hist, float)
    bc = float(np.sum(np.sqrt(ha / ha.sum() * hb / hb.sum())))
    return params.hist_weight * bc + (1.0 - params.hist_weight) * col


_HUES = [
    (15, "red"), (40, "orange"), (70, "yellow"), (160, "green"), (200, "cyan"), (260, "blue"), (320, "purple"),
    (345, "pink"), (361, "red"),
]


def colour_name(rgb: list[float] | np.ndarray) -> str:
    """A plain colour word for a mean RGB (0-255), for guides and descriptions."""
    r, g, b = (float(x) / 255.0 for x in rgb)
    h, s, v = colorsys.rgb_to_hsv(r, g, b)
    if v < 0.22:
        return "black"
    if s < 0.18:
        return "white" if v > 0.75 else "grey"
    if s < 0.45 and v < 0.6 and 0.03 < h < 0.15:
        return "brown"
    deg = h * 360.0
    return next(name for limit, name in _HUES if deg < limit)
