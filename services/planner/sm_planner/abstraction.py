"""Classical demo parser: keyframes -> baseline plan (Super-Mimic, HIT "baseline plan"; reference backend).

Each grasp-release pair of keyframes is one pick-and-place. The moved object is found by visual differencing between
the scene just before the grasp and just after the release, with the demonstrator's hand masked out using its
landmarks: where something vanished near the grasp is the source (the object), where something appeared near the
release is the destination. Both are described by appearance; the destination by the region under the hand at release.

Hand-free scene states are composites over the frames between keyframes, in which nothing but the hand moves: each
pixel is the median of the frames in which the hand does not cover it. Pixels the hand covers in every frame of the
interval are unknown and never count as change. The request should carry the whole demo video (or frames sampled
through it); keyframe images alone give composites of only a few frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from supermimic.appearance import colour_name, describe_region, similarity
from supermimic.contracts import AppearanceDescriptor, BaselinePlan, HandFrame, ObjectDescriptor, PlanCoverage, PlanStep

# With the wrist only (no landmarks) the hand's extent is assumed: the demonstrator's arm enters from below the image
# (a person across the table, or an egocentric view), from a shoulder at SHOULDER_GUESS (fractions of width, height),
# and the upright hand extends WRIST_ONLY_HAND_LEN (fraction of the image diagonal) upwards from the wrist.
WRIST_ONLY_HAND_LEN = 0.2
SHOULDER_GUESS = (0.6, 1.5)
STANDS_OUT = 0.75  # a region whose look is less similar than this to its surroundings shows a thing
MIN_SAME_OBJECT = 0.5
MIN_CARRY = 0.05  # of the image diagonal: a source and a landing closer than this are one thing at rest
MIN_HAND_TRAVEL = 0.03  # of the image diagonal: a hand that moved less between two keyframes paused, it did not carry
MIN_SOURCE_SEEN = 0.6  # seen fraction around the grasp point above which the source must be found for an event
LANDING_SPREAD = 0.07  # landings this close (fraction of the image diagonal) are in the same receptacle
MAX_RECEPTACLE_FRACTION = 0.12  # of the image area  # appearance similarity above which a vanished and an appeared region are one object


@dataclass
class DemoImage:
    index: int
    image: np.ndarray  # (H, W, 3) RGB uint8
    hand: HandFrame | None = None
    hand_mask: np.ndarray | None = None  # (H, W) bool, filled by prepare_frames


@dataclass
class PickPlaceEvent:
    grasp: int
    release: int
    source_mask: np.ndarray
    dest_mask: np.ndarray
    source_px: np.ndarray
    dest_px: np.ndarray
    object_desc: AppearanceDescriptor
    dest_desc: AppearanceDescriptor
    dest_region: np.ndarray | None = None  # the receptacle's pixels around the landing point, before the release
    evidence: dict = field(default_factory=dict)


def hand_size_px(hand: HandFrame) -> float:
    lm = np.asarray(hand.landmarks_px, dtype=float)
    return float(np.linalg.norm(lm.max(axis=0) - lm.min(axis=0)))


def _away_from_shoulder(wrist: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Unit vector from the assumed shoulder to the wrist: the hand extends this way from the wrist."""
    h, w = shape
    d = wrist - np.array([SHOULDER_GUESS[0] * w, SHOULDER_GUESS[1] * h])
    return d / max(float(np.linalg.norm(d)), 1e-6)


def hand_point(hand: HandFrame | None, shape: tuple[int, int]) -> np.ndarray | None:
    """Where the hand acts: the centre of the fingertips and palm; with the wrist only, most of a hand length above
    the wrist (see ``hand_mask``). ``shape`` is the image (height, width)."""
    if hand is None or not hand.detected:
        return None
    if hand.landmarks_px:
        lm = np.asarray(hand.landmarks_px, dtype=float)
        return lm[[0, 4, 5, 8, 9, 12, 13, 17]].mean(axis=0)
    if hand.wrist_px is None:
        return None
    wrist = np.asarray(hand.wrist_px, dtype=float)
    h, w = shape
    return wrist - [0.0, 0.75 * WRIST_ONLY_HAND_LEN * float(np.hypot(h, w))]


def hand_mask(shape: tuple[int, int], hand: HandFrame | None, margin: float = 0.35) -> np.ndarray:
    """Pixels of the hand and forearm: the dilated convex hull of the 21 landmarks, plus palm-wide bands from the
    wrist away from the fingers and towards the assumed shoulder, out to the image border (MediaPipe has no forearm
    landmarks). ``margin`` is a fraction
    of the hand's size."""
    import cv2

    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    if hand is None or not hand.detected:
        return mask.astype(bool)
    if hand.landmarks_px:
        lm = np.asarray(hand.landmarks_px, dtype=np.float64)
        size = max(hand_size_px(hand), 8.0)
        hull = cv2.convexHull(lm.astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(mask, hull, 1)
        pad = int(round(margin * size))
        # dilation by a disc of radius pad, as a distance threshold: linear time whatever the radius
        dist = cv2.distanceTransform((1 - mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        mask = (dist <= pad).astype(np.uint8)
        wrist, mcp = lm[0], lm[9]
        width = max(3, int(round(np.linalg.norm(lm[5] - lm[17]) + 2 * pad)))
        # the forearm: along the hand's axis away from the fingers, and towards the assumed shoulder (a bent wrist)
        for direction in (wrist - mcp, -_away_from_shoulder(wrist, (h, w))):
            norm = float(np.linalg.norm(direction))
            if norm > 1e-6:
                far = wrist + direction / norm * float(np.hypot(h, w))
                cv2.line(mask, tuple(int(x) for x in wrist), tuple(int(x) for x in far), 1, thickness=width)
    elif hand.wrist_px:
        wrist = np.asarray(hand.wrist_px, dtype=float)
        diag = float(np.hypot(h, w))
        centre = wrist - [0.0, 0.5 * WRIST_ONLY_HAND_LEN * diag]
        cv2.circle(mask, tuple(int(x) for x in centre), int(0.6 * WRIST_ONLY_HAND_LEN * diag), 1, thickness=-1)
        shoulder = wrist - _away_from_shoulder(wrist, (h, w)) * 2 * diag
        cv2.line(mask, tuple(int(x) for x in wrist), tuple(int(x) for x in shoulder), 1, thickness=int(0.08 * diag))
    return mask.astype(bool)


def _mask_of(f: DemoImage) -> np.ndarray:
    if f.hand_mask is None:  # computed on first use: only frames that enter a composite need one
        f.hand_mask = hand_mask(f.image.shape[:2], f.hand)
    return f.hand_mask


def prepare_frames(frames: list[DemoImage]) -> list[DemoImage]:
    return sorted(frames, key=lambda f: f.index)


def _composite(ordered: list[DemoImage], samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the lower median of the first ``samples`` frames of ``ordered`` whose hand mask leaves it free;
    (image, number of samples)."""
    h, w = ordered[0].image.shape[:2]
    acc = np.full((samples, h, w, 3), np.inf, np.float32)
    count = np.zeros((h, w), np.int32)
    for f in ordered:
        free = ~_mask_of(f) & (count < samples)
        if not free.any():
            continue
        vs, us = np.nonzero(free)
        acc[count[vs, us], vs, us] = f.image[vs, us]
        count[vs, us] += 1
        if count.min() >= samples:
            break
    acc.sort(axis=0)  # inf (missing samples) sorts last, so the lower median of the n real ones is at (n - 1) // 2
    pick = np.clip((count - 1) // 2, 0, None)[None, :, :, None]
    med = np.take_along_axis(acc, np.broadcast_to(pick, (1, h, w, 3)), axis=0)[0]
    return np.where(count[..., None] > 0, med, 0).astype(np.uint8), count


def scene_state(
    frames: list[DemoImage], anchor: int, backwards: bool, bound: int | None = None, samples: int = 7, stride: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Hand-free composite of the scene just before (``backwards``) or just after ``anchor``; (image, known mask).

    Per pixel, the median of the ``samples`` frames nearest in time to ``anchor`` in which the hand mask leaves it
    free, taking every ``stride``-th frame. Frames up to ``bound`` (the neighbouring keyframe, while nothing else
    has moved) come first; a pixel with fewer than 3 free samples there takes them from further on, since after a
    release the hand often lingers over the destination until it leaves for the next object. The median removes hand
    pixels no mask covers (e.g. when only the wrist is known) as long as they stay under half the samples."""
    ordered = [f for f in frames if (f.index <= anchor if backwards else f.index >= anchor)]
    ordered.sort(key=lambda f: -f.index if backwards else f.index)
    ordered = ordered[::stride]
    if not ordered:
        raise ValueError(f"no frames {'before' if backwards else 'after'} {anchor}")
    img, count = _composite(ordered, samples)
    if bound is not None:
        near = [f for f in ordered if (f.index >= bound if backwards else f.index <= bound)]
        if near:
            img_near, count_near = _composite(near, samples)
            use = count_near >= min(3, samples)
            img = np.where(use[..., None], img_near, img)
    return img, count > 0


def changed_pixels(before: np.ndarray, after: np.ndarray, known: np.ndarray, diff_threshold: float) -> np.ndarray:
    """Where two hand-free scene states differ: summed |ΔRGB| above ``diff_threshold`` on pixels ``known`` in both,
    opened by a kernel of 1/250 of the image diagonal (at least 3 px) so edge flicker is no change."""
    import cv2

    delta = np.abs(before.astype(np.int16) - after.astype(np.int16)).sum(axis=2)
    change = (delta > diff_threshold) & known
    k = max(3, int(round(float(np.hypot(*before.shape[:2])) / 250)))
    return cv2.morphologyEx(change.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8)).astype(bool)


def _components(change: np.ndarray, min_area: int) -> list[np.ndarray]:
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(change.astype(np.uint8), connectivity=8)
    return [labels == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area]


def _ring(comp: np.ndarray, known: np.ndarray) -> np.ndarray:
    import cv2

    r = max(3, int(np.sqrt(comp.sum() / np.pi) * 0.6)) | 1
    return (cv2.dilate(comp.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
            > 0) & ~comp & known


def _stands_out(image: np.ndarray, comp: np.ndarray, known: np.ndarray) -> bool:
    """Whether ``image`` shows a thing in ``comp``: it looks unlike the ring around it. Where something vanished, the
    uncovered surface looks like its surroundings; where something appeared, it does not."""
    ring = _ring(comp, known)
    if ring.sum() < 10:
        return True
    return similarity(describe_region(image, comp), describe_region(image, ring)) < STANDS_OUT


def _left(before: np.ndarray, after: np.ndarray, comp: np.ndarray, known: np.ndarray) -> bool:
    """Whether a thing left ``comp``: it stands out before, or (a pale thing on a pale table, which hardly stands out)
    the region looks clearly more like its surroundings after than before."""
    if _stands_out(before, comp, known):
        return True
    ring = _ring(comp, known)
    if ring.sum() < 10:
        return False
    sim_b = similarity(describe_region(before, comp), describe_region(before, ring))
    sim_a = similarity(describe_region(after, comp), describe_region(after, ring))
    return sim_a - sim_b > 0.1


def _seen_near(known: np.ndarray, point: np.ndarray, radius: float) -> float:
    """Fraction of the pixels within ``radius`` of ``point`` that ``known`` marks as seen."""
    h, w = known.shape
    vs, us = np.ogrid[:h, :w]
    disc = (us + 0.5 - point[0]) ** 2 + (vs + 0.5 - point[1]) ** 2 <= radius**2
    return float(known[disc].mean()) if disc.any() else 0.0


def _by_distance(components: list[np.ndarray], point: np.ndarray, radius: float) -> list[int]:
    """Indices of the components within ``radius`` of ``point``, nearest first."""
    ds = []
    for i, comp in enumerate(components):
        vs, us = np.nonzero(comp)
        d = float(np.min(np.hypot(us + 0.5 - point[0], vs + 0.5 - point[1])))
        if d < radius:
            ds.append((d, i))
    return [i for _, i in sorted(ds)]


def _part_like(after: np.ndarray, landing: np.ndarray, before: np.ndarray, source: np.ndarray) -> np.ndarray | None:
    """The largest connected part of ``landing`` whose colours (in ``after``) are the source's (in ``before``), when
    it is about the source's size and looks like it; else None."""
    import cv2

    ref = before[source].astype(np.float32)
    centre = np.median(ref, axis=0)
    spread = max(30.0, float(np.percentile(np.abs(ref - centre).sum(axis=1), 80)))
    close = landing & (np.abs(after.astype(np.float32) - centre).sum(axis=2) <= spread)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(close.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    part = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if not 0.3 * source.sum() <= part.sum() <= 3.0 * source.sum():
        return None
    if similarity(describe_region(after, part), describe_region(before, source)) < MIN_SAME_OBJECT:
        return None
    return part


def _nearest(components: list[np.ndarray], point: np.ndarray, radius: float) -> int | None:
    best, best_d = None, radius
    for i, comp in enumerate(components):
        vs, us = np.nonzero(comp)
        d = float(np.min(np.hypot(us + 0.5 - point[0], vs + 0.5 - point[1])))
        if d < best_d:
            best, best_d = i, d
    return best


def table_colour(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """The table's colour: the median of the known pixels of the image's bottom third (the camera looks down at it)."""
    h = image.shape[0]
    sel = known[2 * h // 3 :]
    pixels = image[2 * h // 3 :][sel]
    return np.median(pixels, axis=0) if len(pixels) else np.array([np.nan] * 3)


def _region_under(image: np.ndarray, known: np.ndarray, object_mask: np.ndarray,
                  placed: np.ndarray | None = None) -> np.ndarray:
    """The destination as seen before the object arrived: within three object radii of where the object landed, the
    largest connected patch that is neither the table's colour nor an object put down earlier (``placed``); the
    pixels under the object when there is none."""
    import cv2

    h, w = image.shape[:2]
    area = float(object_mask.sum())
    r_obj = max(3.0, float(np.sqrt(area / np.pi)))
    k = int(max(3, r_obj)) | 1
    under = (cv2.dilate(object_mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0) & known
    vs, us = np.nonzero(object_mask)
    disc = np.zeros((h, w), np.uint8)
    cv2.circle(disc, (int(us.mean()), int(vs.mean())), int(3 * r_obj), 1, thickness=-1)
    table = table_colour(image, known)
    if not np.isfinite(table).all():
        return under
    off_table = np.abs(image.astype(np.float32) - table).sum(axis=2) > 45
    cand = (disc > 0) & known & off_table
    # nothing beyond the table's far edge (the room behind it): rows above the first one that is mostly table
    on_table_rows = (~off_table & known).mean(axis=1) > 0.3
    if on_table_rows.any():
        cand[: int(np.argmax(on_table_rows))] = False
    if placed is not None:
        cand &= ~placed
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=4)
    if n <= 1:
        return under
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = labels == best
    return region if region.sum() >= 0.5 * area else under


def detect_event(
    frames: list[DemoImage],
    grasp: int,
    release: int,
    lo: int,
    hi: int,
    diff_threshold: float = 40.0,
    placed: np.ndarray | None = None,
    landed: list[tuple[np.ndarray, AppearanceDescriptor]] | None = None,
) -> PickPlaceEvent | None:
    """A pick-and-place between keyframes ``grasp`` and ``release``, or None when the images show none.

    ``lo``/``hi`` are the neighbouring keyframes: the scene states prefer frames between them (see ``scene_state``).
    ``placed`` covers what earlier events put down (grown), ``landed`` their exact landings and looks."""

    diag = float(np.hypot(*frames[0].image.shape[:2]))
    g_frame = min(frames, key=lambda f: abs(f.index - grasp) + (0 if hand_point(f.hand, f.image.shape[:2]) is not None else 1e6))
    r_frame = min(frames, key=lambda f: abs(f.index - release) + (0 if hand_point(f.hand, f.image.shape[:2]) is not None else 1e6))
    g_pt, r_pt = hand_point(g_frame.hand, g_frame.image.shape[:2]), hand_point(r_frame.hand, r_frame.image.shape[:2])
    if g_pt is None or r_pt is None:
        return None
    before, known_b = scene_state(frames, grasp, backwards=True, bound=lo)
    after, known_a = scene_state(frames, release, backwards=False, bound=hi)
    h, w = before.shape[:2]
    if np.linalg.norm(g_pt - r_pt) < MIN_HAND_TRAVEL * diag:
        return None  # the hand did not travel: a pause, not a pick-and-place
    change = changed_pixels(before, after, known_b & known_a, diff_threshold)
    comps = _components(change, min_area=max(20, int(h * w * 2e-4)))
    if not comps:
        return None
    hand_scale = max(hand_size_px(g_frame.hand) if g_frame.hand.landmarks_px else 0.0, 0.08 * diag)
    # The destination is required: the object, now at rest where the hand released it. The source is optional: the
    # hand may hide the object during the whole approach (a hand resting over it at the start).
    appeared = [c for c in comps if _stands_out(after, c, known_a)]
    dst = _nearest(appeared, r_pt, radius=1.5 * hand_scale)
    if dst is None:
        return None
    dest_mask = appeared[dst]
    for m, look in landed or []:
        if (m & dest_mask).sum() > 0.5 * (m | dest_mask).sum() and similarity(describe_region(after, dest_mask),
                                                                             look) >= MIN_SAME_OBJECT:
            # where an earlier step put its object down, looking like it: that object, hidden by the hand in the
            # before state and seen again (an object moved away and back to the same spot would be no step)
            return None
    # the object as it now rests at its destination (the after state), since the hand may hide it before the grasp
    obj_desc = describe_region(after, dest_mask)
    # the source: near the grasp, a thing in the before state that looks like the object (unmasked bits of the arm
    # also "vanish", but do not look like it)
    rest = [c for c in comps if c is not dest_mask and _stands_out(before, c, known_b)
            and similarity(describe_region(before, c), obj_desc) >= MIN_SAME_OBJECT]
    src = _nearest(rest, g_pt, radius=1.5 * hand_scale)
    if src is None:
        # The landing may be merged with unmasked bits of the arm lingering over it, whose look then hides the
        # object's: try the things that vanished near the grasp, nearest first, and keep the part of the landing
        # that looks like one of them.
        vanished = [c for c in comps if c is not dest_mask and _left(before, after, c, known_b & known_a)]
        for i in _by_distance(vanished, g_pt, radius=1.5 * hand_scale):
            part = _part_like(after, dest_mask, before, vanished[i])
            if part is not None:
                dest_mask, rest, src = part, [vanished[i]], 0
                obj_desc = describe_region(after, dest_mask)
                break
    if src is None and _seen_near(known_b & known_a, g_pt, 0.5 * hand_scale) >= MIN_SOURCE_SEEN:
        # The scene around the grasp is seen both before and after, yet nothing like the object left it: no object
        # was picked there. What "appeared" near the release is then something the hand had hidden in the before
        # state (e.g. the previous step's object, still covered by the lingering hand), not this step's object.
        return None
    source_mask = rest[src] if src is not None else np.zeros_like(dest_mask)
    vs, us = np.nonzero(dest_mask)
    dest_px = np.array([us.mean() + 0.5, vs.mean() + 0.5])
    if source_mask.any():
        vs2, us2 = np.nonzero(source_mask)
        source_px = np.array([us2.mean() + 0.5, vs2.mean() + 0.5])
        if np.linalg.norm(source_px - dest_px) < MIN_CARRY * diag or (source_mask & dest_mask).sum() > 0.5 * min(
                source_mask.sum(), dest_mask.sum()):
            # "vanished" and "appeared" at one place: the hand lingered over an object at rest (a pause after a
            # release, half hiding it in one state), not a pick-and-place
            return None
    else:
        source_px = g_pt
    # the region under the hand at release, as it looked before the object arrived
    region = _region_under(before, known_b, dest_mask, placed)
    dest_desc = describe_region(before, region if region.any() else dest_mask)
    return PickPlaceEvent(
        grasp=grasp,
        release=release,
        source_mask=source_mask,
        dest_mask=dest_mask,
        source_px=source_px,
        dest_px=dest_px,
        object_desc=obj_desc,
        dest_desc=dest_desc,
        dest_region=region,
        evidence={"changed_px": int(change.sum()), "components": len(comps), "source_seen": bool(source_mask.any())},
    )


def find_events(frames: list[DemoImage], keyframes: list[int], lookahead: int = 2) -> list[PickPlaceEvent]:
    """Pair keyframes into pick-and-place events: from each unpaired keyframe, the first of the next ``lookahead``
    keyframes that closes an event visible in the images (extra keyframes, e.g. a pause mid-carry, are skipped)."""
    frames = prepare_frames(frames)
    ks = sorted(set(int(k) for k in keyframes))
    first, last = frames[0].index, frames[-1].index
    events: list[PickPlaceEvent] = []
    i = 0
    placed: np.ndarray | None = None  # where earlier events put objects down
    landed: list[tuple[np.ndarray, AppearanceDescriptor]] = []
    while i < len(ks) - 1:
        found = None
        for j in range(i + 1, min(i + 1 + lookahead, len(ks))):
            lo = ks[i - 1] if i > 0 else first
            hi = ks[j + 1] if j + 1 < len(ks) else last
            ev = detect_event(frames, ks[i], ks[j], lo=lo, hi=hi, placed=placed, landed=landed)
            if ev is not None:
                found = (j, ev)
                break
        if found is None:
            i += 1
            continue
        j, ev = found
        if j > i + 1:
            # a keyframe skipped between grasp and release may be the real grasp (the earlier one a pause after the
            # previous release): the latest grasp that still closes an event with the same release wins
            lo = ks[j - 2] if j > 1 else first
            hi = ks[j + 1] if j + 1 < len(ks) else last
            tighter = detect_event(frames, ks[j - 1], ks[j], lo=lo, hi=hi, placed=placed, landed=landed)
            if tighter is not None and similarity(tighter.object_desc, ev.object_desc) >= MIN_SAME_OBJECT:
                ev = tighter
        events.append(ev)
        landed.append((ev.dest_mask, ev.object_desc))
        put = _grown(ev.dest_mask, px=max(3, int(0.02 * np.hypot(*ev.dest_mask.shape))))  # its rim and shading too
        placed = put if placed is None else placed | put
        i = j + 1
    return events


def _describe(desc: AppearanceDescriptor, receptacle: bool) -> str:
    noun = "container" if receptacle else "object"
    return f"{colour_name(desc.mean_rgb)} {noun}"


def _grown(region: np.ndarray | None, px: int = 5) -> np.ndarray | None:
    import cv2

    if region is None or not region.any():
        return None
    return cv2.dilate(region.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def baseline_plan(events: list[PickPlaceEvent], source: str = "reference",
                  coverage: PlanCoverage | None = None) -> BaselinePlan:
    """Events -> ordered plan steps, with demo identities: an object picked where an earlier step put something down
    is that same object; a destination whose landing falls in an earlier destination's region (or next to an earlier
    landing) is that same receptacle."""
    steps: list[PlanStep] = []
    obj_refs: list[tuple[str, np.ndarray, AppearanceDescriptor]] = []  # (ref, its pixels where it lies now, look)
    dst_refs: list[tuple[str, np.ndarray, AppearanceDescriptor, np.ndarray | None]] = []
    import cv2

    diag = float(np.hypot(*events[0].dest_mask.shape)) if events else 1.0
    for ev in events:
        radius = max(10.0, float(np.sqrt(ev.dest_mask.sum() / np.pi)) * 1.5)
        # An object moved again is the exception: it takes an earlier ref only when this step's source lies where
        # that object was released (location continuity: the source's pixels overlap the released object's, or the
        # grasp point falls on them when the source was not seen) AND it looks like it (appearance similarity).
        near = []
        for r, m, d in obj_refs:
            sim = similarity(d, ev.object_desc)
            if sim < MIN_SAME_OBJECT:
                continue
            grown = _grown(m, px=max(2, int(0.015 * diag)))
            if ev.evidence.get("source_seen"):
                overlap = float((grown & ev.source_mask).sum()) / max(1.0, min(float(m.sum()), float(ev.source_mask.sum())))
                if overlap >= 0.3:
                    near.append((overlap + sim, r))
            else:
                u, v = (int(np.clip(x, 0, n - 1)) for x, n in zip(ev.source_px, (m.shape[1], m.shape[0]), strict=True))
                if grown[v, u]:
                    near.append((sim, r))
        oref = max(near)[1] if near else None
        if oref is None:
            oref = f"o{len(obj_refs) + 1}"
            obj_refs.append((oref, ev.dest_mask, ev.object_desc))
        else:
            obj_refs = [(r, ev.dest_mask if r == oref else m, d) for r, m, d in obj_refs]
        # receptacles stay put in the demo: landing inside an earlier destination's region is landing in it again
        # (its look may have changed, as things were put in it); a tall object's pixels rise above the receptacle's
        # in the image, so overlap counts, not the centre
        touching = []
        # what the hand released over now: a cube set on a plate in front of another plate covers part of that one
        # in the image, yet lies mostly over its own
        own = float((ev.dest_region & ev.dest_mask).sum()) if ev.dest_region is not None else 0.0
        for r, _, d, reg in dst_refs:
            if reg is None:
                continue
            gap = float(cv2.distanceTransform((~reg).astype(np.uint8), cv2.DIST_L2, 3)[ev.dest_mask].min())
            overlap = float((reg & ev.dest_mask).sum())
            if (overlap > 0.25 * ev.dest_mask.sum() and overlap >= own) or \
                    (gap <= 0.01 * diag and similarity(d, ev.dest_desc) > 0.7):
                touching.append((-overlap, gap, r))
        # else: landing close to an earlier landing (receptacles are larger than the spread of landings in them)
        close = sorted((float(np.linalg.norm(p - ev.dest_px)), r) for r, p, d, _ in dst_refs
                       if np.linalg.norm(p - ev.dest_px) < LANDING_SPREAD * diag
                       or (np.linalg.norm(p - ev.dest_px) < 3 * radius and similarity(d, ev.dest_desc) > 0.6))
        dref = min(touching)[2] if touching else (close[0][1] if close else None)
        if dref is None:
            dref = f"d{len(dst_refs) + 1}"
            dst_refs.append((dref, ev.dest_px, ev.dest_desc, ev.dest_region))
        steps.append(
            PlanStep(
                object=ObjectDescriptor(text=_describe(ev.object_desc, False), appearance=ev.object_desc,
                                        is_receptacle=False, ref=oref),
                destination=ObjectDescriptor(text=_describe(ev.dest_desc, True), appearance=ev.dest_desc,
                                             is_receptacle=True, ref=dref),
                keyframe_refs=[ev.grasp, ev.release],
            )
        )
    return BaselinePlan(steps=steps, source=source, coverage=coverage)


@dataclass(frozen=True)
class CoverageParams:
    """How the plan is checked against the whole demo (``plan_coverage``)."""

    diff_threshold: float = 40.0  # summed |ΔRGB| above which a pixel changed between the demo's start and end
    min_area_of_step: float = 0.25  # a change smaller than this share of the steps' median landing is noise, not a thing
    explained_overlap: float = 0.3  # share of a change that steps' sources and landings must cover to explain it
    grow_frac: float = 0.02  # sources and landings are grown by this fraction of the image diagonal (rims, shading)


def plan_coverage(frames: list[DemoImage], keyframes: list[int], events: list[PickPlaceEvent],
                  params: CoverageParams = CoverageParams()) -> PlanCoverage:
    """Check the parsed events against independent evidence: the hand-free scene at the demo's start against the one
    at its end. Every thing that vanished or appeared between them must lie under some event's source or landing;
    one that does not is an event the parse missed. Keyframes no event uses are reported beside it."""

    frames = prepare_frames(frames)
    ks = sorted(set(int(k) for k in keyframes))
    used = {k for ev in events for k in (ev.grasp, ev.release)}
    unpaired = [k for k in ks if k not in used]
    missed = _unpaired_carries(frames, ks, used)
    base = PlanCoverage(complete=not missed, keyframes=len(ks), keyframes_unpaired=unpaired,
                        implied_steps=len(events) + len(missed), unpaired_carries=missed)
    if not events or len(frames) < 2:
        return base
    first, last = frames[0].index, frames[-1].index
    start, known_s = scene_state(frames, first, backwards=False, bound=ks[0] if ks else None)
    end, known_e = scene_state(frames, last, backwards=True, bound=ks[-1] if ks else None)
    diag = float(np.hypot(*start.shape[:2]))
    change = changed_pixels(start, end, known_s & known_e, params.diff_threshold)
    landing = float(np.median([ev.dest_mask.sum() for ev in events]))
    comps = _components(change, min_area=max(20, int(params.min_area_of_step * landing)))
    explained = np.zeros_like(change)
    for ev in events:
        explained |= ev.source_mask | ev.dest_mask
    explained = _grown(explained, px=max(2, int(params.grow_frac * diag)))
    unexplained = []
    for c in comps:
        if not (_stands_out(start, c, known_s) or _stands_out(end, c, known_e)):
            continue  # a change of light, not a thing
        if float((c & explained).sum()) >= params.explained_overlap * float(c.sum()):
            continue
        vs, us = np.nonzero(c)
        unexplained.append([round(float(us.mean()) + 0.5, 1), round(float(vs.mean()) + 0.5, 1)])
    return base.model_copy(update={"complete": base.complete and not unexplained, "unexplained": unexplained})


def _unpaired_carries(frames: list[DemoImage], ks: list[int], used: set[int]) -> list[list[int]]:
    """Keyframe pairs no event uses between which the hand travelled: each pick-and-place shows as a grasp keyframe
    and a release keyframe with a carry between them, so such a pair is an event the parse did not find. Two keyframes
    with the hand still between them are a pause (mid-carry, or resting), not a carry."""
    by_index = {f.index: f for f in frames}
    diag = float(np.hypot(*frames[0].image.shape[:2])) if frames else 1.0
    out: list[list[int]] = []
    i = 0
    while i < len(ks) - 1:
        a, b = ks[i], ks[i + 1]
        fa, fb = by_index.get(a), by_index.get(b)
        pa = hand_point(fa.hand, fa.image.shape[:2]) if fa is not None else None
        pb = hand_point(fb.hand, fb.image.shape[:2]) if fb is not None else None
        if a not in used and b not in used and pa is not None and pb is not None and \
                float(np.linalg.norm(pa - pb)) >= MIN_HAND_TRAVEL * diag:
            out.append([a, b])
            i += 2
        else:
            i += 1
    return out
