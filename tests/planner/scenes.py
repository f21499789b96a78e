"""Synthetic demo scenes for the abstraction's tests: every frame's hand mask is given, so what each composite sees
is known exactly."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from sm_planner.abstraction import DemoImage
from supermimic.contracts import HandFrame

H, W = 240, 320
FLOOR = (120, 120, 120)
N = 120  # frames
FAR = np.array([300.0, 225.0])  # where the hand waits, away from everything


def rect(top: int, bottom: int, left: int, right: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[top:bottom, left:right] = True
    return m


def centre(m: np.ndarray) -> np.ndarray:
    vs, us = np.nonzero(m)
    return np.array([us.mean() + 0.5, vs.mean() + 0.5])


def disc(point: np.ndarray, r: float = 18.0) -> np.ndarray:
    vs, us = np.ogrid[:H, :W]
    return (us + 0.5 - point[0]) ** 2 + (vs + 0.5 - point[1]) ** 2 <= r**2


def hand(i: int, point: np.ndarray) -> HandFrame:
    """A hand acting at ``point``: 21 landmarks in a small cross around it (``hand_point`` is their centre)."""
    offsets = np.array([[0, 6], [-6, 0], [6, 0], [0, -6]] * 5 + [[0, 0]], float)
    lm = point + offsets
    return HandFrame(index=i, detected=True, wrist_px=lm[0].tolist(), landmarks_px=lm.tolist())


def path(t: int, stops: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """The hand's point at frame ``t``: linear between (frame, point) stops."""
    for (t0, p0), (t1, p1) in zip(stops, stops[1:], strict=False):
        if t0 <= t <= t1:
            return p0 + (p1 - p0) * (t - t0) / max(t1 - t0, 1)
    return stops[-1][1]


def drawer(fixed: list[tuple[np.ndarray, tuple[int, int, int]]],
           things: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int], int, int]]) -> Callable[[int], np.ndarray]:
    """The scene at frame t: the floor, the ``fixed`` (region, colour) receptacles, and each of the ``things``
    (source, landing, colour, grasp, release) at its source before its grasp and at its landing from its release
    (in the hand between), later ones drawn over earlier ones."""
    def draw(t: int) -> np.ndarray:
        img = np.full((H, W, 3), FLOOR, np.uint8)
        for region, colour in fixed:
            img[region] = colour
        for src, land, colour, grasp, release in things:
            if t < grasp:
                img[src] = colour
            if t >= release:
                img[land] = colour
        return img
    return draw


def demo(draw: Callable[[int], np.ndarray], point: Callable[[int], np.ndarray],
         covers: Callable[[int], np.ndarray | None]) -> list[DemoImage]:
    """Frames 0..N-1: the scene ``draw(t)`` with the hand's mask (a disc at its point, or ``covers(t)`` where that
    says the hand lies over a region) painted skin-coloured, as a camera would see it."""
    frames = []
    for t in range(N):
        img = draw(t)
        pt = point(t)
        mask = covers(t)
        mask = disc(pt) if mask is None else mask | disc(pt)
        img[mask] = (224, 172, 140)
        frames.append(DemoImage(t, img, hand(t, pt), hand_mask=mask))
    return frames
