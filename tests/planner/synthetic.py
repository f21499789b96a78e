"""Synthetic tabletop demos for planner tests: coloured blocks, coloured plates and a drawn hand with 21 landmarks.

The timing follows the demo renderer (settle, reach, pause with the grasp mid-pause, carry, pause with the release
mid-pause, retreat), so keyframe and parser behaviour carry over. Also builds robot-scene ``SceneObject`` lists with
a toy pixel -> metre mapping (1 px = 1 mm on a table at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from supermimic.appearance import describe_region
from supermimic.codec import mask_to_rle
from supermimic.contracts import Box3D, HandFrame, SceneObject

TABLE = (150, 160, 140)
SKIN = (224, 172, 140)
OBJECTS = {"red": (210, 30, 30), "blue": (30, 70, 220), "green": (40, 170, 40), "orange": (240, 130, 20)}
PLATES = {"white": (240, 240, 240), "black": (25, 25, 25), "cyan": (30, 200, 215), "pink": (240, 115, 190)}


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0, 1)
    return s**3 * (10 - 15 * s + 6 * s**2)


@dataclass
class SynthDemo:
    frames: np.ndarray  # (T, H, W, 3)
    hands: list[HandFrame]
    grasps: list[int]
    releases: list[int]
    sequence: list[tuple[str, str]]
    fps: float = 30.0
    truth_wrist: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def layout(rng: np.random.Generator, w: int, h: int, objects: list[str], plates: list[str], scale: float):
    """Plates on a grid with jitter, objects in free spots between them; pixel centres."""
    pos: dict[str, np.ndarray] = {}
    cols = max(2, (len(plates) + 1) // 2)
    for i, p in enumerate(plates):
        cx = (i % cols + 0.5) / cols * w
        cy = (0.3 if i < cols else 0.75) * h
        pos[p] = np.array([cx, cy]) + rng.uniform(-6, 6, 2) * scale
    placed = list(pos.values())
    for o in objects:
        for _ in range(500):
            c = rng.uniform([0.1 * w, 0.15 * h], [0.9 * w, 0.9 * h])
            if all(np.linalg.norm(c - q) > 40 * scale for q in placed):
                break
        pos[o] = c
        placed.append(c)
    return pos


def hand_landmarks(point: np.ndarray, size: float, closed: bool) -> np.ndarray:
    """21 MediaPipe-ordered landmarks of an upright hand whose fingertips meet around ``point``."""
    wrist = point + np.array([0.0, 0.55 * size])
    lm = [wrist]
    spread = 0.12 if closed else 0.22
    length = 0.55 if closed else 0.75
    for f, ang in enumerate(np.linspace(-1.0, 1.0, 5)):
        base = wrist + np.array([ang * 0.25 * size, -0.35 * size])
        tip_dir = np.array([ang * spread, -1.0])
        tip_dir /= np.linalg.norm(tip_dir)
        seg = (length - (0.15 if f == 0 else 0.0)) * size / 3
        for k in range(1, 5):
            lm.append(base + tip_dir * seg * (k - 1) if k > 1 else base)
    return np.asarray(lm[:21])


def draw_hand(img: np.ndarray, lm: np.ndarray, size: float) -> None:
    hull = cv2.convexHull(lm.astype(np.float32)).astype(np.int32)
    cv2.fillConvexPoly(img, hull, SKIN)
    wrist = lm[0]
    h, w = img.shape[:2]
    shoulder = (int(0.62 * w), int(1.5 * h))  # below the frame, as in the demo renderer
    cv2.line(img, tuple(int(x) for x in wrist), shoulder, SKIN, thickness=int(0.45 * size))


def draw_scene(w, h, pos, objects, plates, scale, skip=()):
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = TABLE
    for p in plates:
        cv2.circle(img, tuple(int(x) for x in pos[p]), int(28 * scale), PLATES[p], -1)
    for o in objects:
        if o in skip:
            continue
        c, r = pos[o], int(7 * scale)
        cv2.rectangle(img, (int(c[0]) - r, int(c[1]) - r), (int(c[0]) + r, int(c[1]) + r), OBJECTS[o], -1)
    return img


def render(
    sequence: list[tuple[str, str]],
    seed: int = 0,
    size: tuple[int, int] = (320, 240),
    landmarks: bool = True,
    noise_px: float = 0.3,
    dropout: float = 0.0,
) -> SynthDemo:
    rng = np.random.default_rng(seed)
    w, h = size
    scale = w / 320
    objects = sorted({o for o, _ in sequence}, key=list(OBJECTS).index)
    plates = sorted({p for _, p in sequence}, key=list(PLATES).index)
    pos = layout(rng, w, h, objects, plates, scale)
    hand_size = 60 * scale
    rest = np.array([0.5 * w, 0.55 * h])
    path: list[tuple[np.ndarray, bool, str | None]] = []

    def move(a, b, n, closed, carry=None):
        for s in min_jerk(np.arange(1, n + 1) / n):
            path.append((a * (1 - s) + b * s, closed, carry))

    def hold(n, closed):
        for _ in range(n):
            path.append((path[-1][0].copy(), closed, None))

    path.append((rest.copy(), False, None))
    hold(20, False)
    grasps, releases = [], []
    occupancy: dict[str, int] = {}
    for obj, dst in sequence:
        move(path[-1][0], pos[obj].copy(), 24, False)
        hold(7, False)
        grasps.append(len(path))
        hold(8, True)
        k = occupancy.get(dst, 0)
        occupancy[dst] = k + 1
        target = pos[dst] + np.array([(k % 3 - 1) * 13.0, (k // 3 - 0.5) * 13.0]) * scale
        move(pos[obj].copy(), target, 36, True, obj)
        pos[obj] = target
        hold(7, True)
        releases.append(len(path))
        hold(8, False)
    move(path[-1][0], rest, 21, False)
    hold(15, False)

    frames, hands, truth = [], [], []
    # replay the object positions frame by frame from the initial layout (same rng stream as above)
    cur = {k: v.copy() for k, v in layout(np.random.default_rng(seed), w, h, objects, plates, scale).items()}
    for i, (p, closed, carry) in enumerate(path):
        if carry is not None:
            cur[carry] = p.copy()
        img = draw_scene(w, h, cur, objects, plates, scale)
        lm = hand_landmarks(p, hand_size, closed)
        draw_hand(img, lm, hand_size)
        img = np.clip(img.astype(np.int16) + rng.integers(-3, 4, img.shape), 0, 255).astype(np.uint8)
        frames.append(img)
        jitter = rng.normal(0, noise_px, (21, 2))
        det = rng.random() >= dropout
        lmj = lm + jitter
        hands.append(HandFrame(index=i, detected=det, wrist_px=lmj[0].tolist() if det else None,
                               landmarks_px=lmj.tolist() if det and landmarks else None))
        truth.append(lm[0])
    return SynthDemo(np.stack(frames), hands, grasps, releases, list(sequence), truth_wrist=np.asarray(truth))


def robot_scene(
    names: list[str], seed: int, size: tuple[int, int] = (320, 240), placed: dict[str, str] | None = None,
    tint: int = 0,
) -> tuple[np.ndarray, list[SceneObject], dict[str, str]]:
    """A robot-side scene with the named objects and plates in a new layout; (rgb, objects, id -> name).

    ``placed`` maps object -> plate for objects already inside a plate. Ids are shuffled per seed, as a fresh
    segmentation's would be. ``tint`` shifts all colours (another camera's white balance)."""
    rng = np.random.default_rng(1000 + seed)
    w, h = size
    scale = w / 320
    objects = [n for n in names if n in OBJECTS]
    plates = [n for n in names if n in PLATES]
    pos = layout(rng, w, h, objects, plates, scale)
    for o, p in (placed or {}).items():
        pos[o] = pos[p] + rng.uniform(-6, 6, 2) * scale
    img = draw_scene(w, h, pos, objects, plates, scale)
    img = np.clip(img.astype(np.int16) + tint, 0, 255).astype(np.uint8)
    order = rng.permutation(len(names))
    out, ids = [], {}
    for k in order:
        n = names[k]
        m = np.zeros((h, w), np.uint8)
        c = pos[n]
        if n in PLATES:
            cv2.circle(m, tuple(int(x) for x in c), int(28 * scale), 1, -1)
            for o in objects:  # the plate's visible pixels exclude what rests on it
                r = int(7 * scale)
                cv2.rectangle(m, (int(pos[o][0]) - r, int(pos[o][1]) - r), (int(pos[o][0]) + r, int(pos[o][1]) + r), 0, -1)
        else:
            r = int(7 * scale)
            cv2.rectangle(m, (int(c[0]) - r, int(c[1]) - r), (int(c[0]) + r, int(c[1]) + r), 1, -1)
        mask = m.astype(bool)
        vs, us = np.nonzero(mask)
        oid = f"obj_{len(out)}_{rng.integers(1000)}"
        ids[oid] = n
        xyz = [c[0] / 1000, c[1] / 1000, 0.005 if n in PLATES else 0.012]
        is_rec = n in PLATES
        opening = Box3D(min=[xyz[0] - 0.028, xyz[1] - 0.028, 0.0], max=[xyz[0] + 0.028, xyz[1] + 0.028, 0.08]) \
            if is_rec else None
        out.append(SceneObject(
            id=oid, mask=mask_to_rle(mask), box=[float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)],
            centroid=xyz, extent=[0.056, 0.056, 0.01] if is_rec else [0.014, 0.014, 0.024],
            appearance=describe_region(img, mask), is_receptacle=is_rec, opening=opening,
        ))
    return img, out, ids
