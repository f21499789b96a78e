"""Pixels an earlier landing hides in the after state are not "seen" at the grasp (issue 20): a ball picked from
behind a bin that the previous step had just set a tall box in. After the ball's step the box hides where the ball
lay, so "nothing like the ball left the grasp point, which is seen both before and after" rejected the step, though
both of its keyframes were right (MediaPipe wrists, meal_prep demo seed 6112). Pixels an earlier landing, hidden by
the hand in the before state and seen again after, covers are not seen there (``_reseen``).

Synthetic demos: every frame's hand mask is given, so what each composite sees is known exactly.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from sm_planner.abstraction import DemoImage, baseline_plan, find_events
from supermimic.contracts import HandFrame

H, W = 240, 320
FLOOR = (120, 120, 120)
N = 120  # frames
G1, R1, G2, R2 = 10, 30, 50, 70  # keyframes: grasp, release, grasp, release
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


def test_a_thing_picked_where_the_previous_step_then_hides_it_is_still_a_step():
    bin_ = rect(60, 120, 30, 110)
    tray = rect(150, 210, 220, 300)
    src_box, land_box = rect(150, 200, 140, 180), rect(45, 100, 50, 90)  # a tall box, standing in the bin
    src_ball, land_ball = rect(48, 62, 63, 77), rect(172, 186, 253, 267)  # the ball lay behind the bin's wall
    stops = [(0, FAR), (5, FAR), (G1, centre(src_box)), (R1, centre(land_box)), (G2, centre(src_ball)),
             (R2, centre(land_ball)), (80, FAR)]

    # the box is drawn last: standing in front of where the ball lay, it hides that from the camera
    draw = drawer([(bin_, (30, 60, 200)), (tray, (235, 235, 235))],
                  [(src_ball, land_ball, (40, 190, 40), G2, R2), (src_box, land_box, (230, 110, 20), G1, R1)])

    # between the box's release and the ball's grasp the hand stays over the box and the ball behind it
    over = rect(35, 110, 40, 100)
    frames = demo(draw, lambda t: path(t, stops), lambda t: over if R1 <= t <= G2 else None)

    events = find_events(frames, [G1, R1, G2, R2])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2)]
    ball = events[1]
    assert (ball.dest_mask & land_ball).sum() > 0.8 * land_ball.sum()
    assert not ball.evidence["source_seen"]  # the box hides its source: the hand's grasp point stands for it
    assert len(baseline_plan(events).steps) == 2
