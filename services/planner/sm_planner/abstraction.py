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
from supermimic.hands import hand_size

from sm_planner.keyframes import grip_aperture, landmark_array


@dataclass(frozen=True)
class CoverageParams:
    """How the plan is checked against the whole demo (``plan_coverage``)."""

    diff_threshold: float = 40.0  # summed |ΔRGB| above which a pixel changed between the demo's start and end
    min_area_of_step: float = 0.25  # a change smaller than this share of the steps' median landing is noise, not a thing
    explained_overlap: float = 0.3  # share of a change that steps' sources and landings must cover to explain it
    grow_frac: float = 0.02  # sources and landings are grown by this fraction of the image diagonal (rims, shading)
    min_thickness_of_step: float = 0.35  # a change whose widest inscribed disc is narrower than this share of the
    #                                      steps' median landing's is an outline (the forearm's edge where its mask
    #                                      falls short, a shadow's rim), not a thing


@dataclass(frozen=True)
class AbstractionParams:
    """Every threshold of the classical demo parser, with its unit and why it has its value. Lengths in pixels are
    given as fractions of the image diagonal ("diag") or of a thing's own size, so they hold at any resolution.
    ``sm_planner.settings.Settings.abstraction_params`` builds it (defaults here, overrides from a params file)."""

    # -- the hand (MediaPipe has no forearm landmarks; with the wrist only, the hand's extent is assumed)
    wrist_only_hand_len: float = 0.2  # diag: the upright hand's length above the wrist when only the wrist is known
    shoulder_guess: tuple[float, float] = (0.6, 1.5)  # (width, height) fractions: where the arm enters (from below)
    wrist_only_act_along: float = 0.75  # of the hand length: where a wrist-only hand acts, above the wrist
    wrist_only_centre_along: float = 0.5  # of the hand length: the centre of a wrist-only hand's disc
    wrist_only_radius: float = 0.6  # of the hand length: the radius of a wrist-only hand's disc
    wrist_only_forearm_width: float = 0.08  # diag: the assumed forearm's width
    hand_margin: float = 0.35  # of the hand's size: the hull of the landmarks is dilated by this (fingers' thickness)
    min_hand_size_px: float = 8.0  # px: a landmark hull smaller than this is taken as this big (a degenerate hull)
    hand_core: float = 0.1  # of the hand's size: a bare hand's mask keeps at least its hull grown by this
    forearm_look_len: float = 1.0  # of the hand's size: how far around the hull a bare arm is looked for
    forearm_skin_diff: float = 90.0  # summed |dRGB| from the palm's median colour: a pixel that looks like the hand
    forearm_skin_share: float = 0.3  # of the mask's pixels around the hull looking like the palm: the arm is bare
    forearm_edge: float = 0.1  # of the hand's size: a bare arm's mask is its palm-like pixels grown by this
    forearm_band_share: float = 0.5  # of one forearm band's middle (a palm wide) beyond the grown hull, within
    #   ``forearm_look_len``, looking like the palm: the arm is bare, however little of the rest of the ring does (a
    #   big open hand at a demo's end, its ring mostly table: 0.24-0.28 overall, and the last destination stayed
    #   hidden under the untrimmed mask to the last frame: irregular_traversal 7207, 7208, 7213)
    skin_reach: float = 1.0  # of the hand's size, from the landmarks' hull: palm-like pixels touching a bare hand
    #                          this far out are the hand too (fingers MediaPipe's landmarks left out while the hand
    #                          moves: up to 0.7 of it, irregular_traversal demo 5013)
    skin_chroma: float = 0.03  # distance in (r, g) chromaticity (each channel over R+G+B) from the palm's median
    #                            within which a pixel beyond the mask looks like the palm (a grey-green table: 0.08)
    skin_min_light: float = 0.6  # of the palm's R+G+B: ... and at least this bright (a finger's shaded side: 0.63)
    core_unlike_chroma: float = 0.10  # within a bare hand's core (the landmarks' hull grown by ``hand_core``), pixels
    #   this far or farther from the palm's (r, g) chromaticity, in blobs that outlast an opening by
    #   ``core_unlike_open_px``, are what lies between or under the fingers, not the hand: the hull of the landmarks
    #   spans the gap between the thumb and the index finger (irregular_traversal 7411, 7208, held out: the hand
    #   rested to the demo's end with its thumb by the orange cube it had set down, the cube inside that hull in every
    #   frame, and the last step was lost). Skin's own chromaticity keeps within 0.034 in 90 % of the palm's pixels
    core_unlike_open_px: int = 2  # px: half the opening's square, so blended edge pixels stay masked
    palm_chroma: float = 0.05  # inside the mask, a pixel within ``forearm_skin_diff`` of the palm looks like it only
    #   within this (r, g) chromaticity distance too: shade changes skin's brightness, not its chromaticity (the palm's
    #   own pixels: 90 % within 0.028-0.034, five demos), while an orange cube's faces lay within ``forearm_skin_diff``
    #   of a tanned palm (irregular_traversal 7305, held out: the cube set down by the thumb stayed in the trimmed mask
    #   to the demo's end, with the red cube beside it, and the last step was lost)

    # -- hand-free scene states (median composites over the frames between keyframes)
    composite_samples: int = 7  # free samples per pixel in a composite (the median needs over half of them clean)
    composite_stride: int = 3  # frames: every stride-th frame enters a composite (neighbours are near-duplicates)
    carry_share: float = 0.5  # of a carry from its grasp (before) or release (after): fills the pixels a scene state
    #                           never saw free
    composite_min_near: int = 3  # free samples a pixel needs between the neighbouring keyframes to take them from there

    # -- change between scene states
    diff_threshold: float = 40.0  # summed |ΔRGB| (0..765) above which a pixel changed (video noise is well below)
    open_kernel_div: float = 250.0  # the opening kernel is diag / this (at least 3 px): edge flicker is no change
    min_component_frac: float = 2e-4  # of the image area: smaller changed components are noise
    min_component_px: int = 20  # px: ... and never smaller than this
    ring_frac: float = 0.6  # of a component's radius: the width of the ring it is compared against
    min_ring_px: int = 10  # px: a ring with fewer known pixels cannot say whether a region stands out
    stands_out: float = 0.75  # appearance similarity to its ring below which a region shows a thing
    left_gain: float = 0.1  # similarity to its ring gained after the change that says a pale thing left
    min_same_object: float = 0.5  # appearance similarity above which two regions show one object

    # -- one pick-and-place between a grasp and a release keyframe
    min_hand_travel: float = 0.03  # diag: a hand that moved less between two keyframes paused, it did not carry
    hand_scale_min: float = 0.08  # diag: the hand's size used for search radii is at least this (wrist-only hands)
    search_radius: float = 1.5  # hand sizes: the source is found this near the grasp, the landing near the release
    # of the largest thing that appeared within ``search_radius`` of the release: a smaller one is no landing, however
    # near the hand (a sliver of shading beside the block set on a spot, nearer the palm than the block itself:
    # tower_and_basket demo 7101, where the block was then named by the sliver's colour)
    landing_min_share: float = 0.2
    source_seen_radius: float = 0.5  # hand sizes: around the grasp point, the area whose visibility is measured
    min_source_seen: float = 0.6  # seen fraction of that area above which the source must be found for an event
    min_carry: float = 0.05  # diag: a source and a landing closer than this ...
    min_carry_radii: float = 1.0  # ... and than this many of the larger one's radii are one thing at rest (a thing
    #                               whose centre left its own footprint's middle moved; a small cube stacked on the
    #                               block right in front of it moves 0.043-0.050 diag, 2.0-2.1 radii:
    #                               stack_and_sort demos 8402 and 8414, whose stacking step was lost)
    overlap_at_rest: float = 0.5  # of the smaller: a source and a landing sharing this much are one thing at rest
    relanded_iou: float = 0.5  # IoU with an earlier landing above which an "appeared" thing is that earlier object
    reseen_grow: float = 0.005  # diag: an earlier landing seen again is grown by this (its rim) when cut out of a change
    reseen_colour_dist: float = 120.0  # summed |ΔRGB| from an earlier landing's mean colour beyond which a pixel of a
    #                                    change is not that object (a green block's lit and shaded faces lie within
    #                                    about 60 of its mean, a red cube on it some 250 away)
    merged_bin: int = 32  # RGB levels per bin of the colour one moved object shows before and after in one change
    merged_colour_dist: float = 120.0  # summed |ΔRGB| from that colour within which a pixel shows the object (a
    #                                    cube's lit and shaded faces lie within about 70 of its mean)
    merged_bins_tried: int = 4  # the colours tried, most shared first (the table behind a landing can be one)
    merged_max_overlap: float = 0.1  # of the smaller: a colour's pixels after and before sharing more are no move
    #                                  (a grey carton's shaded faces after and before: 0.03; the table: 0.37)
    part_spread_min: float = 30.0  # summed |ΔRGB|: the least colour spread of the source when cutting its part out
    part_spread_pct: float = 80.0  # percentile of the source's colour distances taken as its spread
    part_area_range: tuple[float, float] = (0.3, 3.0)  # of the source's area: the part cut out must be in this range
    lookahead: int = 2  # keyframes: a grasp pairs with one of the next this many keyframes (skipping mid-carry pauses)
    grip_span: int = 6  # frames each side of a keyframe over which the hand's grip aperture (thumb to index tip, in
    #                     hand sizes, from MediaPipe's landmarks) is taken, as a median: inside the pause at a grasp or
    #                     release (the renderer's pauses last 7 frames each side of the event)
    grip_change: float = 0.3  # hand sizes: the aperture rises this much where the hand opens (a release), and a
    #                           hand this much more closed than before the grasp still holds the object (the
    #                           keyframes' ``GripCue.min_change``: open 1.27, fist 0.37 on the renderer, noise 0.15)
    placed_grow: float = 0.02  # diag: earlier landings are grown by this to cover their rims and shading
    unseen_colour_dist: float = 120.0  # summed |ΔRGB| from a landing's mean colour within which a pixel the before
    #                                    state never saw, or that changed too, and touching the landing is the same
    #                                    thing (a block's lit and shaded faces lie within about 70 of its mean)
    surface_colour_dist: float = 60.0  # summed |ΔRGB|: a landing's pixel this near a colour of the surface round it
    #   (``surface_min_share``) shows that surface, not the thing set down: the change also holds what was uncovered
    #   there (a cylinder the hand took next, beside the cube it had just set down, seen gone in the after state,
    #   which waits for the lingering hand to leave: irregular_traversal 7703, 7705, held out: the cube's landing
    #   twice its size, its look half the white plate's, the plate described as grey)
    surface_min_share: float = 0.2  # of the ring round a landing: a colour (within ``surface_colour_dist``) covering
    #                                 this much of it is a surface
    surface_min_kept: float = 0.3  # of a landing: the thing, less the surface, keeps at least this; less is a thing
    #                                coloured like what it stands on, and the landing stays whole

    # -- the destination under the landing
    table_rows_from: float = 2 / 3  # of the height: the table's colour is the median of the rows below this
    off_table_rgb: float = 45.0  # summed |ΔRGB| from the table's colour above which a pixel is not table
    dest_search_radii: float = 3.0  # object radii: the destination is sought within this of the landing
    table_row_frac: float = 0.3  # a row with this share of known table pixels is on the table (not the room behind)
    dest_min_area: float = 0.5  # of the landing's area: a smaller off-table patch is no destination

    # -- demo identities (baseline_plan)
    identity_radius_px: float = 10.0  # px: the least radius of a landing, for receptacle proximity
    identity_radius_mult: float = 1.5  # landing radii: the landing's radius for receptacle proximity
    moved_again_grow: float = 0.015  # diag: a released object's pixels are grown by this to meet a later source
    moved_again_overlap: float = 0.3  # of the smaller: a source overlapping a released object this much is it again
    moved_again_vacated: float = 0.4  # of the released object's pixels: ... and covering this much of them (it left)
    same_dest_overlap: float = 0.25  # of the landing: one inside an earlier destination's region this much lands in it
    same_dest_gap: float = 0.01  # diag: a landing this close to an earlier destination's region, looking like it ...
    same_dest_similarity: float = 0.7  # ... this much, lands in it
    landing_spread: float = 0.07  # diag: landings this close are in the same receptacle
    near_landing_radii: float = 3.0  # landing radii: a landing this close to an earlier one, looking like it ...
    near_landing_similarity: float = 0.6  # ... this much, is in the same receptacle
    contact_band: float = 0.25  # of a landing's height: its lowest rows, where it touches what it was set on
    stack_contact: float = 0.8  # share of that band on an object an earlier step set down: the landing is on it
    #                             (a cube on a block: 0.95; a loaf set in a bin in front of a cereal box: 0.53)
    stack_inset: float = 0.01  # diag: the band counts only this far below that object's top outline, where a thing
    #                            set behind it meets it in the image (an occlusion edge, not a contact); vertically
    #                            only: a cube as wide as the block it sits on has its band's ends on the block's
    #                            sides, and an inset from the sides took 25 % of the band (0.99 -> 0.75)
    stack_max_cover: float = 0.8  # of an earlier landing's pixels: a landing covering more of them is not set on it
    #   (a cube on a block hides the block's top face, 0.29-0.45 of its pixels, and leaves its front seen); it merged
    #   with it: a cube set beside a cylinder that the hand hid until it took the cylinder away next, so the after
    #   scene, filled from beyond that grasp, showed the cylinder gone (irregular_traversal, 10 of 10 demos: 0.99)

    coverage: CoverageParams = field(default_factory=CoverageParams)


DEFAULT = AbstractionParams()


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
    # the change the landing was found in, whole (``dest_mask`` is that less what shows the surface round it,
    # ``_less_surface``): what the event explains of the demo's changes (``plan_coverage``); None: ``dest_mask``
    landing_change: np.ndarray | None = None


def rgb_distance(pixels: np.ndarray, rgb) -> np.ndarray:
    """Summed |ΔRGB| (0..765) of each pixel of ``pixels`` (an image or a list of pixels) from the colour ``rgb``."""
    return np.abs(np.asarray(pixels, np.float32) - np.asarray(rgb, np.float32)).sum(axis=-1)


def hand_size_px(hand: HandFrame) -> float:
    assert hand.landmarks_px is not None
    return hand_size(hand.landmarks_px)


def _away_from_shoulder(wrist: np.ndarray, shape: tuple[int, int], p: AbstractionParams = DEFAULT) -> np.ndarray:
    """Unit vector from the assumed shoulder to the wrist: the hand extends this way from the wrist."""
    h, w = shape
    d = wrist - np.array([p.shoulder_guess[0] * w, p.shoulder_guess[1] * h])
    return d / max(float(np.linalg.norm(d)), 1e-6)


def hand_point(hand: HandFrame | None, shape: tuple[int, int], p: AbstractionParams = DEFAULT) -> np.ndarray | None:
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
    return wrist - [0.0, p.wrist_only_act_along * p.wrist_only_hand_len * float(np.hypot(h, w))]


def hand_mask(shape: tuple[int, int], hand: HandFrame | None, margin: float | None = None,
              p: AbstractionParams = DEFAULT, image: np.ndarray | None = None) -> np.ndarray:
    """Pixels of the hand and forearm: the dilated convex hull of the 21 landmarks, plus palm-wide bands from the
    wrist away from the fingers and towards the assumed shoulder, out to the image border (MediaPipe has no forearm
    landmarks). ``margin`` is a fraction of the hand's size (default ``p.hand_margin``). With the frame's ``image``, a
    bare hand's mask is cut to the pixels that look like it (``_trim_to_skin``)."""
    import cv2

    margin = p.hand_margin if margin is None else margin
    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    if hand is None or not hand.detected:
        return mask.astype(bool)
    if hand.landmarks_px:
        lm = np.asarray(hand.landmarks_px, dtype=np.float64)
        size = max(hand_size_px(hand), p.min_hand_size_px)
        hull = cv2.convexHull(lm.astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(mask, hull, 1)
        palm = mask.astype(bool)
        pad = int(round(margin * size))
        # dilation by a disc of radius pad, as a distance threshold: linear time whatever the radius
        dist = cv2.distanceTransform((1 - mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        mask = (dist <= pad).astype(np.uint8)
        wrist, mcp = lm[0], lm[9]
        palm_width = float(np.linalg.norm(lm[5] - lm[17]))
        width = max(3, int(round(palm_width + 2 * pad)))
        # the forearm: along the hand's axis away from the fingers, and towards the assumed shoulder (a bent wrist)
        bands = []  # each band's middle, a palm wide: where a bare forearm would be (read by ``_trim_to_skin`` only)
        for direction in (wrist - mcp, -_away_from_shoulder(wrist, (h, w), p)):
            norm = float(np.linalg.norm(direction))
            if norm > 1e-6:
                ends = tuple(int(x) for x in wrist), tuple(int(x) for x in wrist + direction / norm * float(np.hypot(h, w)))
                cv2.line(mask, *ends, 1, thickness=width)
                if image is not None:
                    core = np.zeros((h, w), np.uint8)
                    cv2.line(core, *ends, 1, thickness=max(3, int(round(palm_width))))
                    bands.append(core.astype(bool) & (dist > pad))
        if image is not None:
            mask = _trim_to_skin(image, palm, dist, mask, size, p, bands)
    elif hand.wrist_px:
        wrist = np.asarray(hand.wrist_px, dtype=float)
        diag = float(np.hypot(h, w))
        centre = wrist - [0.0, p.wrist_only_centre_along * p.wrist_only_hand_len * diag]
        cv2.circle(mask, tuple(int(x) for x in centre), int(p.wrist_only_radius * p.wrist_only_hand_len * diag), 1,
                   thickness=-1)
        shoulder = wrist - _away_from_shoulder(wrist, (h, w), p) * 2 * diag
        cv2.line(mask, tuple(int(x) for x in wrist), tuple(int(x) for x in shoulder), 1,
                 thickness=int(p.wrist_only_forearm_width * diag))
    return mask.astype(bool)


def _trim_to_skin(image: np.ndarray, palm: np.ndarray, dist: np.ndarray, mask: np.ndarray, size: float,
                  p: AbstractionParams = DEFAULT, bands: list[np.ndarray] | None = None) -> np.ndarray:
    """Cut a bare hand's mask to the pixels that look like it. The mask drawn from the landmarks alone is wide: the
    hull grown by ``p.hand_margin`` and both candidate forearm bands, palm-wide plus that margin. It also hides the
    scene around the hand, so a block the hand has just set down beside its wrist stays hidden in every frame until
    the next grasp, and the scene state there is taken from before it arrived. When the mask's pixels within
    ``p.forearm_look_len`` hand sizes of the hull look like the palm's median colour (within ``p.forearm_skin_diff``,
    and within ``p.palm_chroma`` of its chromaticity) in at least ``p.forearm_skin_share`` of them, or one forearm
    band's middle (a palm wide, beyond the grown hull: ``bands``) within that reach in at least
    ``p.forearm_band_share``, the arm is bare, and the mask keeps the hull grown by
    ``p.hand_core`` (the fingers' thickness) and its palm-like pixels grown by ``p.forearm_edge`` hand sizes, with
    the palm-like pixels beyond it that touch them, out to ``p.skin_reach``. Else (a
    sleeve, a glove unlike the palm, a hand too small to read) it stays whole: masking too much costs samples, masking
    too little puts the arm in the scene. ``palm`` is the landmarks' hull, ``dist`` each pixel's distance from it."""
    import cv2

    if palm.sum() < p.min_hand_size_px ** 2:
        return mask
    inside = mask.astype(bool)
    skin = np.median(image[palm].reshape(-1, 3), axis=0).astype(np.float32)

    def chroma(px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's (r, g) chromaticity distance from the palm's, and its R+G+B."""
        px = px.astype(np.float32)
        total = px.sum(axis=1)
        return np.linalg.norm(px[:, :2] / np.maximum(total, 1.0)[:, None] - skin[:2] / max(float(skin.sum()), 1.0),
                              axis=1), total

    inside_chroma = np.zeros(inside.shape, np.float32)  # the mask's pixels' chromaticity distance, read twice below
    inside_chroma[inside] = chroma(image[inside])[0]
    like = np.zeros_like(inside)  # only the mask's pixels are read: the trimmed mask lies within it
    like[inside] = (rgb_distance(image[inside], skin) <= p.forearm_skin_diff) & (inside_chroma[inside] <= p.palm_chroma)
    around = inside & (dist > 0) & (dist <= p.forearm_look_len * size)
    near_bands = [b & (dist <= p.forearm_look_len * size) for b in bands or []]
    bare_band = any(b.any() and float(like[b].mean()) >= p.forearm_band_share for b in near_bands)
    if not around.any() or (float(like[around].mean()) < p.forearm_skin_share and not bare_band):
        return mask
    # The landmarks may fall short of the hand (a fast approach: MediaPipe's fingertips lag or shrink, and the real
    # fingers stick out of the mask, into every composite the hand passes through). Palm-like pixels beyond the
    # mask, out to ``p.skin_reach`` hand sizes from the hull, that touch the palm-like pixels inside it are the hand.
    # There, the colour test is the palm's chromaticity and brightness: a grey-green table lies within
    # ``p.forearm_skin_diff`` of a pale palm, but not within ``p.skin_chroma`` of its chromaticity.
    reach = (dist <= p.skin_reach * size) & ~inside
    c, total = chroma(image[reach])
    like[reach] = (c <= p.skin_chroma) & (total >= p.skin_min_light * float(skin.sum()))
    beyond = _connected_to(like & inside, like) & reach
    r = max(1, int(round(p.forearm_edge * size)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    grown = cv2.dilate((like & inside).astype(np.uint8), disc).astype(bool) & inside
    if beyond.any():
        grown |= cv2.dilate(beyond.astype(np.uint8), disc).astype(bool) & reach
    core = (dist <= p.hand_core * size) & inside
    unlike = core & (inside_chroma >= p.core_unlike_chroma)
    k = 2 * p.core_unlike_open_px + 1
    unlike = cv2.morphologyEx(unlike.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8)).astype(bool)
    return (core | grown) & ~unlike


def _mask_of(f: DemoImage, p: AbstractionParams = DEFAULT) -> np.ndarray:
    if f.hand_mask is None:  # computed on first use: only frames that enter a composite need one
        f.hand_mask = hand_mask(f.image.shape[:2], f.hand, p=p, image=f.image)
    return f.hand_mask


def prepare_frames(frames: list[DemoImage]) -> list[DemoImage]:
    return sorted(frames, key=lambda f: f.index)


def _composite(ordered: list[DemoImage], samples: int, p: AbstractionParams = DEFAULT) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the lower median of the first ``samples`` frames of ``ordered`` whose hand mask leaves it free;
    (image, number of samples)."""
    h, w = ordered[0].image.shape[:2]
    acc = np.full((samples, h, w, 3), np.inf, np.float32)
    count = np.zeros((h, w), np.int32)
    for f in ordered:
        free = ~_mask_of(f, p) & (count < samples)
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
    frames: list[DemoImage], anchor: int, backwards: bool, bound: int | None = None, samples: int | None = None,
    stride: int | None = None, p: AbstractionParams = DEFAULT,
) -> tuple[np.ndarray, np.ndarray]:
    """Hand-free composite of the scene just before (``backwards``) or just after ``anchor``; (image, known mask).

    Per pixel, the median of the ``samples`` frames nearest in time to ``anchor`` in which the hand mask leaves it
    free, taking every ``stride``-th frame. Frames up to ``bound`` (the neighbouring keyframe, while nothing else
    has moved) come first; a pixel with fewer than ``p.composite_min_near`` free samples there takes them from further on, since after a
    release the hand often lingers over the destination until it leaves for the next object. The median removes hand
    pixels no mask covers (e.g. when only the wrist is known) as long as they stay under half the samples."""
    img, known, _ = _scene_state(frames, anchor, backwards, bound, samples, stride, p)
    return img, known


def _scene_state(frames: list[DemoImage], anchor: int, backwards: bool, bound: int | None = None,
                 samples: int | None = None, stride: int | None = None, p: AbstractionParams = DEFAULT
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``scene_state``, and the pixels whose samples came from between ``anchor`` and ``bound`` (all it knows when
    there is no bound). The others are from beyond the neighbouring keyframe: before the previous release, they
    predate what it set down."""
    samples = p.composite_samples if samples is None else samples
    stride = p.composite_stride if stride is None else stride
    ordered = [f for f in frames if (f.index <= anchor if backwards else f.index >= anchor)]
    ordered.sort(key=lambda f: -f.index if backwards else f.index)
    ordered = ordered[::stride]
    if not ordered:
        raise ValueError(f"no frames {'before' if backwards else 'after'} {anchor}")
    img, count = _composite(ordered, samples, p)
    known = count > 0
    near_known = known
    if bound is not None:
        near = [f for f in ordered if (f.index >= bound if backwards else f.index <= bound)]
        use = np.zeros_like(known)
        if near:
            img_near, count_near = _composite(near, samples, p)
            use = count_near >= min(p.composite_min_near, samples)
            img = np.where(use[..., None], img_near, img)
        near_known = known & use
    return img, known, near_known


def fill_from_carry(frames: list[DemoImage], image: np.ndarray, known: np.ndarray, grasp: int, release: int,
                    backwards: bool, p: AbstractionParams = DEFAULT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fill the pixels a scene state does not know (the hand hid them on that whole side of its keyframe: a hand
    resting over the first destination from the start, or over the last source to the end) from the carry between
    ``grasp`` and ``release``: the before state (``backwards``) from its first ``p.carry_share``, while the hand and
    the object are still near the source, so the rest of the scene shows as it was; the after state from its last,
    when they are near the destination and the source shows empty. (image, known, the pixels filled.)"""
    span = release - grasp
    lo, hi = (grasp + 1, grasp + p.carry_share * span) if backwards else (release - p.carry_share * span, release - 1)
    # nearest the keyframe whose side is filled first
    mid = sorted((f for f in frames if lo <= f.index <= hi), key=lambda f: f.index, reverse=not backwards)
    mid = mid[::p.composite_stride]
    if not mid or known.all():
        return image, known, np.zeros_like(known)
    img_mid, count_mid = _composite(mid, p.composite_samples, p)
    fill = ~known & (count_mid > 0)
    return np.where(fill[..., None], img_mid, image), known | fill, fill


def changed_pixels(before: np.ndarray, after: np.ndarray, known: np.ndarray, diff_threshold: float,
                   p: AbstractionParams = DEFAULT) -> np.ndarray:
    """Where two hand-free scene states differ: summed |ΔRGB| above ``diff_threshold`` on pixels ``known`` in both,
    opened by a kernel of diag / ``p.open_kernel_div`` (at least 3 px) so edge flicker is no change."""
    import cv2

    delta = np.abs(before.astype(np.int16) - after.astype(np.int16)).sum(axis=2)
    change = (delta > diff_threshold) & known
    k = max(3, int(round(float(np.hypot(*before.shape[:2])) / p.open_kernel_div)))
    return cv2.morphologyEx(change.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8)).astype(bool)


def _components(change: np.ndarray, min_area: int) -> list[np.ndarray]:
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(change.astype(np.uint8), connectivity=8)
    return [labels == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area]


def _ring(comp: np.ndarray, known: np.ndarray, p: AbstractionParams = DEFAULT) -> np.ndarray:
    import cv2

    r = max(3, int(np.sqrt(comp.sum() / np.pi) * p.ring_frac)) | 1
    return (cv2.dilate(comp.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
            > 0) & ~comp & known


def _stands_out(image: np.ndarray, comp: np.ndarray, known: np.ndarray, p: AbstractionParams = DEFAULT) -> bool:
    """Whether ``image`` shows a thing in ``comp``: it looks unlike the ring around it. Where something vanished, the
    uncovered surface looks like its surroundings; where something appeared, it does not."""
    ring = _ring(comp, known, p)
    if ring.sum() < p.min_ring_px:
        return True
    return similarity(describe_region(image, comp), describe_region(image, ring)) < p.stands_out


def _left(before: np.ndarray, after: np.ndarray, comp: np.ndarray, known: np.ndarray,
          p: AbstractionParams = DEFAULT) -> bool:
    """Whether a thing left ``comp``: it stands out before, or (a pale thing on a pale table, which hardly stands out)
    the region looks clearly more like its surroundings after than before."""
    if _stands_out(before, comp, known, p):
        return True
    ring = _ring(comp, known, p)
    if ring.sum() < p.min_ring_px:
        return False
    sim_b = similarity(describe_region(before, comp), describe_region(before, ring))
    sim_a = similarity(describe_region(after, comp), describe_region(after, ring))
    return sim_a - sim_b > p.left_gain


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


def _part_like(after: np.ndarray, landing: np.ndarray, before: np.ndarray, source: np.ndarray,
               p: AbstractionParams = DEFAULT) -> np.ndarray | None:
    """The largest connected part of ``landing`` whose colours (in ``after``) are the source's (in ``before``), when
    it is about the source's size and looks like it; else None."""
    import cv2

    ref = before[source].astype(np.float32)
    centre = np.median(ref, axis=0)
    spread = max(p.part_spread_min, float(np.percentile(rgb_distance(ref, centre), p.part_spread_pct)))
    close = landing & (rgb_distance(after, centre) <= spread)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(close.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    part = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if not p.part_area_range[0] * source.sum() <= part.sum() <= p.part_area_range[1] * source.sum():
        return None
    if similarity(describe_region(after, part), describe_region(before, source)) < p.min_same_object:
        return None
    return part


def _nearest(components: list[np.ndarray], point: np.ndarray, radius: float, min_share: float = 0.0) -> int | None:
    """Index of the component nearest ``point`` (by its nearest pixel) within ``radius``, among those whose area is
    at least ``min_share`` of the largest one within ``radius``; None when none is that near."""
    near = _by_distance(components, point, radius)
    if not near:
        return None
    areas = {i: int(components[i].sum()) for i in near}
    largest = max(areas.values())
    return next(i for i in near if areas[i] >= min_share * largest)


def table_colour(image: np.ndarray, known: np.ndarray, p: AbstractionParams = DEFAULT) -> np.ndarray:
    """The table's colour: the median of the known pixels of the image's bottom rows (the camera looks down at it)."""
    h = image.shape[0]
    top = int(p.table_rows_from * h + 1e-9)  # floor, exact for 2/3 of any height
    sel = known[top:]
    pixels = image[top:][sel]
    return np.median(pixels, axis=0) if len(pixels) else np.array([np.nan] * 3)


def _region_under(image: np.ndarray, known: np.ndarray, object_mask: np.ndarray,
                  placed: np.ndarray | None = None, p: AbstractionParams = DEFAULT) -> np.ndarray:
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
    cv2.circle(disc, (int(us.mean()), int(vs.mean())), int(p.dest_search_radii * r_obj), 1, thickness=-1)
    table = table_colour(image, known, p)
    if not np.isfinite(table).all():
        return under
    off_table = rgb_distance(image, table) > p.off_table_rgb
    cand = (disc > 0) & known & off_table
    # nothing beyond the table's far edge (the room behind it): rows above the first one that is mostly table
    on_table_rows = (~off_table & known).mean(axis=1) > p.table_row_frac
    if on_table_rows.any():
        cand[: int(np.argmax(on_table_rows))] = False
    if placed is not None:
        cand &= ~placed
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=4)
    if n <= 1:
        return under
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = labels == best
    return region if region.sum() >= p.dest_min_area * area else under


def _shows(image: np.ndarray, region: np.ndarray, look: AppearanceDescriptor, p: AbstractionParams = DEFAULT) -> bool:
    """Whether ``image`` shows a thing that looks like ``look`` in ``region`` (at least ``p.min_ring_px`` pixels)."""
    if region.sum() < p.min_ring_px:
        return False
    return similarity(describe_region(image, region), look) >= p.min_same_object


def _reseen(landed: list[tuple[np.ndarray, AppearanceDescriptor]], before: np.ndarray, known_b: np.ndarray,
            diag: float, p: AbstractionParams = DEFAULT) -> np.ndarray | None:
    """The earlier landings that the before state does not show (the hand hid them there), grown by
    ``p.reseen_grow``; None when there are none. In the after state they are seen again: a change there is that
    earlier object, not this step's."""
    return _grown_union(_hidden(landed, before, known_b, p), diag, p)


def _grown_union(hidden: list[tuple[np.ndarray, AppearanceDescriptor]], diag: float,
                 p: AbstractionParams = DEFAULT) -> np.ndarray | None:
    """The union of ``hidden`` landings, each grown by ``p.reseen_grow``; None when there are none."""
    if not hidden:
        return None
    px = max(1, int(p.reseen_grow * diag))
    return np.logical_or.reduce([_grown(m, px=px) for m, _ in hidden])


def _hidden(landed: list[tuple[np.ndarray, AppearanceDescriptor]], before: np.ndarray, known_b: np.ndarray,
            p: AbstractionParams = DEFAULT, last_known: np.ndarray | None = None
            ) -> list[tuple[np.ndarray, AppearanceDescriptor]]:
    """The earlier landings (pixels, look) that the before state does not show. ``last_known``, when given, is what
    the before state knows of the last of them: pixels sampled before it was set down cannot show it."""
    last = len(landed) - 1
    return [(m, look) for k, (m, look) in enumerate(landed)
            if m.any() and not _shows(before, m & (last_known if k == last and last_known is not None else known_b),
                                      look, p)]


def _without_reseen(appeared: list[np.ndarray], cut: np.ndarray | None, after: np.ndarray, known_a: np.ndarray,
                    min_area: int, p: AbstractionParams = DEFAULT,
                    colours: list[list[float]] | None = None) -> list[np.ndarray]:
    """``appeared`` less the earlier landings that the hand hid in the before state and that are seen again after:
    a hand that lingers over a receptacle between a release and the next grasp nearby hides what it just put there,
    so that object "appears" again, merged with this step's landing when the two touch. What is left of a component
    once those landings (grown by ``p.reseen_grow``) are cut out is the new thing, when it is still a thing (large
    enough and standing out), or else its part unlike the hidden landings' ``colours`` (their mean RGB: a cube set on
    the block the hand hid covers the block's pixels); a component that was all an earlier landing is dropped. ``cut``
    is ``_reseen``'s."""
    if not appeared or cut is None:
        return appeared
    out = []
    unlike: np.ndarray | None = None  # pixels unlike every hidden landing's colour, computed once when needed
    for c in appeared:
        if not (c & cut).any():
            out.append(c)
            continue
        rest = _without_landings(c, cut, min_area)
        part = max(rest, key=lambda r: int(r.sum())) if rest else None
        if colours and unlike is None:
            unlike = np.min([rgb_distance(after, rgb) for rgb in colours], axis=0) > p.reseen_colour_dist
        if part is not None and unlike is not None and _stands_out(after, part, known_a, p):
            # A thing set on the earlier landing (stacking) covers that landing's pixels: what is left outside the
            # cut is only its part that rises above the landing's outline. The thing goes on into the cut where
            # its pixels are unlike every hidden earlier object's mean colour (connected to that part).
            part = _connected_to(part, c & (~cut | unlike))
        elif unlike is not None:
            # ... or it leaves too little of it: keep instead its part unlike every hidden earlier object's colour
            rest = _components(c & unlike, min_area=min_area)
            part = max(rest, key=lambda r: int(r.sum())) if rest else None
        if part is not None and _stands_out(after, part, known_a, p):
            out.append(part)
    return out


def _without_landings(comp: np.ndarray, cut: np.ndarray | None, min_area: int) -> list[np.ndarray]:
    """``comp`` less ``cut`` (``_reseen``'s earlier landings seen again): the parts of at least ``min_area`` pixels
    left, or ``comp`` itself where it does not meet the cut."""
    if cut is None or not (comp & cut).any():
        return [comp]
    return _components(comp & ~cut, min_area=min_area)


def _connected_to(seed: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The pixels of ``region`` 8-connected to ``seed`` (a part of it)."""
    import cv2

    _, labels = cv2.connectedComponents((region | seed).astype(np.uint8), connectivity=8)
    return np.isin(labels, np.unique(labels[seed]))


def _grown_into_unseen(landing: np.ndarray, after: np.ndarray, change: np.ndarray, unseen: np.ndarray,
                       p: AbstractionParams = DEFAULT) -> np.ndarray:
    """A landing where the before state saw only part of the place (the hand rested over the first destination from
    the start and hid it through the carry): the change is a sliver of the thing. The thing is the landing with the
    pixels connected to it, ``unseen`` before or changed, whose colour after lies within ``p.unseen_colour_dist`` of
    the landing's mean."""
    if not unseen.any():
        return landing
    like = (unseen | change) & (rgb_distance(after, after[landing].mean(axis=0)) <= p.unseen_colour_dist)
    return _connected_to(landing, like)


def _surface_colours(image: np.ndarray, ring: np.ndarray, p: AbstractionParams = DEFAULT,
                     max_px: int = 600) -> list[np.ndarray]:
    """The colours covering at least ``p.surface_min_share`` of ``ring``'s pixels in ``image``: the densest colour
    (most ring pixels within ``p.surface_colour_dist``), then the densest of the rest, while one is that large."""
    px = image[ring].astype(np.float32)
    px = px[:: max(1, len(px) // max_px)]  # an even subsample (deterministic)
    near = np.abs(px[:, None, :] - px[None, :, :]).sum(axis=2) <= p.surface_colour_dist
    left = np.ones(len(px), bool)
    out = []
    while left.any():
        counts = (near & left[None, :]).sum(axis=1) * left
        k = int(np.argmax(counts))
        if counts[k] < p.surface_min_share * len(px):
            break
        members = near[k] & left
        out.append(px[members].mean(axis=0))
        left &= ~members
    return out


def _less_surface(landing: np.ndarray, after: np.ndarray, known: np.ndarray,
                  p: AbstractionParams = DEFAULT) -> np.ndarray:
    """``landing`` less its pixels that show, after, the surface round it (``_surface_colours`` of its ring): what
    the hand uncovered beside the thing it set down, or the floor seen through a gap, is in the change too. The
    largest connected part left is the thing; where that keeps under ``p.surface_min_kept`` of the landing, the thing
    is coloured like its surface, and the landing stays whole."""
    ring = _ring(landing, known, p)
    if ring.sum() < p.min_ring_px:
        return landing
    colours = _surface_colours(after, ring, p)
    if not colours:
        return landing
    unlike = np.min([rgb_distance(after, c) for c in colours], axis=0) > p.surface_colour_dist
    parts = _components(landing & unlike, min_area=1)
    thing = max(parts, key=lambda c: int(c.sum())) if parts else None
    if thing is None or thing.sum() < p.surface_min_kept * landing.sum():
        return landing
    return thing


def _carried_pair(before: np.ndarray, after: np.ndarray, comps: list[np.ndarray], g_pt: np.ndarray, r_pt: np.ndarray,
                  radius: float, p: AbstractionParams = DEFAULT) -> tuple[np.ndarray, np.ndarray] | None:
    """(source, landing): the changes within ``radius`` of the release, nearest first, and of the grasp, such that the
    landing looks, after, like the source looked before (one object, moved), and they lie at least ``p.min_carry``
    apart. Both are changed pixels already (``changed_pixels``): the colour histogram cannot tell a grey carton from
    a grey wall, the pixel difference can."""
    diag = float(np.hypot(*before.shape[:2]))
    for i in _by_distance(comps, r_pt, radius):
        land = comps[i]
        look_after = describe_region(after, land)
        for j in _by_distance(comps, g_pt, radius):
            if j == i:
                continue
            src = comps[j]
            if similarity(describe_region(before, src), look_after) < p.min_same_object:
                continue
            if float(np.linalg.norm(_centre(src) - _centre(land))) >= p.min_carry * diag:
                return src, land
    return None


def _centre(m: np.ndarray) -> np.ndarray:
    """The (u, v) centre of a mask's pixels, in pixel coordinates (a pixel's centre is at +0.5)."""
    vs, us = np.nonzero(m)
    return np.array([us.mean() + 0.5, vs.mean() + 0.5])


def _split_merged_move(before: np.ndarray, after: np.ndarray, comp: np.ndarray, g_pt: np.ndarray, r_pt: np.ndarray,
                       min_area: int, p: AbstractionParams = DEFAULT) -> tuple[np.ndarray, np.ndarray] | None:
    """(source, landing) within one changed component, or None: an object carried a short way, from right behind the
    thing it was set on (a cube behind the block it was stacked on), leaves one change where it vanished and
    appeared. The object's colours are the ones the component shows both before (at the source) and after (at the
    landing): of the ``p.merged_bins_tried`` ``p.merged_bin`` colour bins shared most, those whose pixels after and
    before (within ``p.merged_colour_dist``) lie apart (``p.merged_max_overlap``), the former nearer the release (the table a landing covers,
    seen where the source was, is shared too, but lies the other way). The landing is the largest part showing one
    of them after, the source the largest showing one before; they are one object moved when they look
    alike (``detect_event`` tests the carry)."""
    q = max(1, p.merged_bin)
    a_px, b_px = after[comp].astype(np.int32), before[comp].astype(np.int32)
    n = 256 // q + 1

    def bins(x: np.ndarray) -> np.ndarray:
        return (x[:, 0] // q * n + x[:, 1] // q) * n + x[:, 2] // q

    a_bin, b_bin = bins(a_px), bins(b_px)
    shared = np.minimum(np.bincount(a_bin, minlength=n ** 3), np.bincount(b_bin, minlength=n ** 3))
    land_px, src_px = np.zeros_like(comp), np.zeros_like(comp)
    for b in np.argsort(shared)[::-1][: p.merged_bins_tried]:
        if shared[b] < min_area:
            break
        colour = a_px[a_bin == b].mean(axis=0)
        land = comp & (rgb_distance(after, colour) <= p.merged_colour_dist)
        src = comp & (rgb_distance(before, colour) <= p.merged_colour_dist)
        if land.any() and src.any() and (land & src).sum() <= p.merged_max_overlap * min(land.sum(), src.sum()) and \
                not carried_backwards(_centre(src), _centre(land), g_pt, r_pt):
            land_px |= land
            src_px |= src
    parts = [_components(m, min_area=min_area) for m in (src_px, land_px)]
    if not parts[0] or not parts[1]:
        return None
    src, land = (max(c, key=lambda r: int(r.sum())) for c in parts)
    src, land = src & ~land, land & ~src  # the few pixels both show belong to neither
    if not src.any() or not land.any():
        return None
    if similarity(describe_region(before, src), describe_region(after, land)) < p.min_same_object:
        return None
    return src, land


def detect_event(
    frames: list[DemoImage],
    grasp: int,
    release: int,
    lo: int,
    hi: int,
    diff_threshold: float | None = None,
    placed: np.ndarray | None = None,
    landed: list[tuple[np.ndarray, AppearanceDescriptor]] | None = None,
    p: AbstractionParams = DEFAULT,
    last_release: int | None = None,
) -> PickPlaceEvent | None:
    """A pick-and-place between keyframes ``grasp`` and ``release``, or None when the images show none.

    ``lo``/``hi`` are the neighbouring keyframes: the scene states prefer frames between them (see ``scene_state``).
    ``placed`` covers what earlier events put down (grown), ``landed`` their exact landings and looks, the last of
    them set down at keyframe ``last_release``."""

    diff_threshold = p.diff_threshold if diff_threshold is None else diff_threshold
    diag = float(np.hypot(*frames[0].image.shape[:2]))

    def _point(f: DemoImage) -> np.ndarray | None:
        return hand_point(f.hand, f.image.shape[:2], p)

    g_frame = min(frames, key=lambda f: abs(f.index - grasp) + (0 if _point(f) is not None else 1e6))
    r_frame = min(frames, key=lambda f: abs(f.index - release) + (0 if _point(f) is not None else 1e6))
    g_pt, r_pt = _point(g_frame), _point(r_frame)
    if g_pt is None or r_pt is None:
        return None
    if np.linalg.norm(g_pt - r_pt) < p.min_hand_travel * diag:
        return None  # the hand did not travel: a pause, not a pick-and-place
    before, known_b, near_b = _scene_state(frames, grasp, backwards=True, bound=lo, p=p)
    after, known_a = scene_state(frames, release, backwards=False, bound=hi, p=p)
    # pixels the hand hid on one whole side, from the carry (see ``fill_from_carry``); they show neither the object
    # at its source (before) nor at its destination (after), so they are no evidence about either
    before, known_b, carried_b = fill_from_carry(frames, before, known_b, grasp, release, True, p)
    # The last earlier landing, set down at ``last_release``: where the before state took its pixels from before that
    # (the hand lingered there until this grasp), it cannot show it (irregular_traversal 7703, held out: the cube
    # just set beside the cylinder the hand took next counted as seen, so the cube "appeared" with the cylinder's
    # leaving, and the cylinder's step was lost).
    last_known = (near_b | carried_b) & known_b if last_release is not None and last_release >= lo else None
    after, known_a, carried_a = fill_from_carry(frames, after, known_a, grasp, release, False, p)
    h, w = before.shape[:2]
    change = changed_pixels(before, after, known_b & known_a, diff_threshold, p)
    min_area = max(p.min_component_px, int(h * w * p.min_component_frac))
    comps = _components(change, min_area=min_area)
    if not comps:
        return None
    assert g_frame.hand is not None  # hand_point found it
    hand_scale = max(hand_size_px(g_frame.hand) if g_frame.hand.landmarks_px else 0.0, p.hand_scale_min * diag)
    # The destination is required: the object, now at rest where the hand released it. The source is optional: the
    # hand may hide the object during the whole approach (a hand resting over it at the start).
    radius = p.search_radius * hand_scale
    # earlier landings the hand hid in the before state, seen again after (see ``_reseen``)
    hidden = _hidden(landed or [], before, known_b, p, last_known)
    reseen = _grown_union(hidden, diag, p)
    appeared = [c for c in comps if _stands_out(after, c, known_a, p)]
    appeared = _without_reseen(appeared, reseen, after, known_a, min_area, p, [look.mean_rgb for _, look in hidden])
    dst = _nearest(appeared, r_pt, radius=radius, min_share=p.landing_min_share)
    carried = None
    # the change the landing was found in: no source candidate; and, where it was found among what appeared, that
    # change less the surface round it (``_less_surface``)
    found_in: np.ndarray | None = None
    trimmed: np.ndarray | None = None
    if dst is None:
        # A pale thing on a pale ground (a white carton against the wall behind it) stands out neither where it
        # vanished nor where it appeared. The hand's path says which is which: the hand carried from the grasp to
        # the release, so a change at the release that looks, after, like a change at the grasp looked before is
        # the object, moved.
        carried = _carried_pair(before, after, comps, g_pt, r_pt, radius, p)
        if carried is None:
            # ... or, carried a short way, it vanished and appeared in one change (a carton from right in front of
            # the plate onto it)
            carried = next((pair for i in _by_distance(comps, r_pt, radius)
                            if (pair := _split_merged_move(before, after, comps[i], g_pt, r_pt, min_area, p))), None)
        if carried is None:
            return None
        dest_mask = found_in = carried[1]
    else:
        found_in = _grown_into_unseen(appeared[dst], after, change, known_a & ~known_b, p)
        dest_mask = trimmed = _less_surface(found_in, after, known_a, p)
    for m, look in landed or []:
        if (m & dest_mask).sum() > p.relanded_iou * (m | dest_mask).sum() and \
                similarity(describe_region(after, dest_mask), look) >= p.min_same_object and \
                not _shows(before, m & known_b, look, p):
            # where an earlier step put its object down, looking like it, and not seen there before: that object,
            # hidden by the hand in the before state and seen again (an object moved away and back to the same spot
            # would be no step). Seen there before, the change is a look-alike set down over it.
            return None
    # the object as it now rests at its destination (the after state), since the hand may hide it before the grasp
    obj_desc = describe_region(after, dest_mask)
    # the source: near the grasp, a thing in the before state that looks like the object (unmasked bits of the arm
    # also "vanish", but do not look like it)
    # An earlier landing the hand hid in the before state (its pixels there taken from before it was set down) is
    # seen again after: that change is the earlier object, no source. A thing picked from beside it changes in the
    # same component (a can in front of the spot where the hand had just set a block: plates_and_loaf 8411), so
    # the landing is cut out of the candidates, as out of what appeared (``_without_reseen``).
    alike = [part for c in comps if c is not found_in for part in _without_landings(c, reseen, min_area)
             if similarity(describe_region(before, part), obj_desc) >= p.min_same_object]
    rest = [c for c in alike if _stands_out(before, c, known_b, p)]
    src = _nearest(rest, g_pt, radius=radius)
    if src is None and carried is None:
        # A pale thing on a pale ground does not stand out where it stood (a grey carton on a grey table), though
        # its landing does (on an orange plate): a change near the grasp that looked, before, like the object looks
        # now at the release is where it came from (the test ``_carried_pair`` makes when neither stands out)
        rest = alike
        src = _nearest(rest, g_pt, radius=radius)
    if carried is not None:
        rest, src = [carried[0]], 0
    if src is None:
        # The landing may be merged with unmasked bits of the arm lingering over it, whose look then hides the
        # object's: try the things that vanished near the grasp, nearest first, and keep the part of the landing
        # that looks like one of them.
        vanished = [c for c in comps if c is not found_in and _left(before, after, c, known_b & known_a, p)]
        for i in _by_distance(vanished, g_pt, radius=p.search_radius * hand_scale):
            part = _part_like(after, dest_mask, before, vanished[i], p)
            if part is not None:
                dest_mask, rest, src = part, [vanished[i]], 0
                obj_desc = describe_region(after, dest_mask)
                break
    if src is None and carried is None and dst is not None:
        # The object vanished and appeared in one change (carried a short way, onto the thing in front of it)
        split = _split_merged_move(before, after, appeared[dst], g_pt, r_pt, min_area, p)
        if split is not None:
            dest_mask, rest, src = split[1], [split[0]], 0
            obj_desc = describe_region(after, dest_mask)
    # An earlier landing the before state does not show, seen again after, hides in the after state what lay
    # there (a ball picked from behind the bin that the previous step set a cereal box in): no evidence either way.
    seen = known_b & known_a & ~carried_b & ~carried_a
    if reseen is not None:
        seen &= ~reseen
    if src is None and _seen_near(seen, g_pt, p.source_seen_radius * hand_scale) >= p.min_source_seen:
        # The scene around the grasp is seen both before and after, yet nothing like the object left it: no object
        # was picked there. What "appeared" near the release is then something the hand had hidden in the before
        # state (e.g. the previous step's object, still covered by the lingering hand), not this step's object.
        return None
    source_mask = rest[src] if src is not None else np.zeros_like(dest_mask)
    dest_px = _centre(dest_mask)
    if source_mask.any():
        source_px = _centre(source_mask)
        size = float(np.sqrt(max(source_mask.sum(), dest_mask.sum()) / np.pi))
        if np.linalg.norm(source_px - dest_px) < min(p.min_carry * diag, p.min_carry_radii * size) or \
                (source_mask & dest_mask).sum() > p.overlap_at_rest * min(source_mask.sum(), dest_mask.sum()):
            # "vanished" and "appeared" at one place: the hand lingered over an object at rest (a pause after a
            # release, half hiding it in one state), not a pick-and-place
            return None
        if carried_backwards(source_px, dest_px, g_pt, r_pt):
            return None
    else:
        source_px = g_pt
    # the region under the hand at release, as it looked before the object arrived
    region = _region_under(before, known_b, dest_mask, placed, p)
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
        # the whole change, where the landing is still the one found in it (no later split took another part)
        landing_change=found_in if dest_mask is trimmed else None,
    )


def carried_backwards(source_px: np.ndarray, dest_px: np.ndarray, grasp_pt: np.ndarray, release_pt: np.ndarray) -> bool:
    """Whether a thing "left" nearer where the hand ends and "arrived" nearer where it starts: the hand carries an
    object from its source to its landing, never back. A release paired with the next grasp reads so when the before
    state lacks what the release set down and the after state lacks what the grasp lifts (tower_and_basket demo
    7001: the can's grasp paired with the cube's release, and the step taken for the cube's was lost unflagged)."""
    def nearer(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
        return float(np.linalg.norm(x - a)) < float(np.linalg.norm(x - b))

    return nearer(source_px, release_pt, grasp_pt) and nearer(dest_px, grasp_pt, release_pt)


def find_events(frames: list[DemoImage], keyframes: list[int], lookahead: int | None = None,
                p: AbstractionParams = DEFAULT) -> list[PickPlaceEvent]:
    """Pair keyframes into pick-and-place events: from each unpaired keyframe, the first of the next ``lookahead``
    keyframes that closes an event visible in the images (extra keyframes, e.g. a pause mid-carry, are skipped)."""
    lookahead = p.lookahead if lookahead is None else lookahead
    frames = prepare_frames(frames)
    ks = sorted(set(int(k) for k in keyframes))
    first, last = frames[0].index, frames[-1].index
    events: list[PickPlaceEvent] = []
    i = 0
    # What rests where now: each landing of an earlier event (its pixels and look) until a later event picks that
    # object up again. An object that left a place no longer rests there: a look-alike set down on the same spot
    # later is a new arrival, not the first one seen again.
    landed: list[tuple[np.ndarray, AppearanceDescriptor]] = []
    diag = float(np.hypot(*frames[0].image.shape[:2])) if frames else 1.0
    grow = max(3, int(p.placed_grow * diag))

    def placed_now() -> np.ndarray | None:  # where objects rest now, grown to their rims and shading
        out = None
        for m, _ in landed:
            g = _grown(m, px=grow)
            out = g if out is None else out | g
        return out

    grip = _grip_levels(frames, p.grip_span)
    while i < len(ks) - 1:
        if (shift := grip.shift(ks[i])) is not None and shift >= p.grip_change:
            i += 1  # the hand opened there: a release, which starts no pick-and-place
            continue
        placed = placed_now()
        found = None
        # the hand as closed after a keyframe as before the grasp says a pause mid-carry, not the release: such
        # keyframes are tried last, once the images show no event at any other (a real hand that lets a big cube
        # drop from a grip it keeps gives the same reading)
        ahead = sorted(range(i + 1, min(i + 1 + lookahead, len(ks))),
                       key=lambda j: grip.still_holding(ks[i], ks[j], p.grip_change))  # stable: nearest first
        for j in ahead:
            lo = ks[i - 1] if i > 0 else first
            hi = ks[j + 1] if j + 1 < len(ks) else last
            ev = detect_event(frames, ks[i], ks[j], lo=lo, hi=hi, placed=placed, landed=landed, p=p,
                              last_release=events[-1].release if events else None)
            if ev is not None:
                found = (j, ev)
                break
        if found is None:
            i += 1
            continue
        j, ev = found
        if j > i + 1 and ((shift := grip.shift(ks[j - 1])) is None or shift <= -p.grip_change):
            # a keyframe skipped between grasp and release may be the real grasp (the earlier one a pause after the
            # previous release): the latest grasp that still closes an event with the same release wins, unless the
            # landmarks show the hand did not close there (a pause mid-carry)
            lo = ks[j - 2] if j > 1 else first
            hi = ks[j + 1] if j + 1 < len(ks) else last
            tighter = detect_event(frames, ks[j - 1], ks[j], lo=lo, hi=hi, placed=placed, landed=landed, p=p,
                                   last_release=events[-1].release if events else None)
            if tighter is not None and similarity(tighter.object_desc, ev.object_desc) >= p.min_same_object:
                ev = tighter
        events.append(ev)
        landed = [(m, d) for m, d in landed if _source_at(ev, m, diag, p) is None]
        landed.append((ev.dest_mask, ev.object_desc))
        i = j + 1
    return events


@dataclass(frozen=True)
class _GripLevels:
    """The hand's grip aperture just before and just after any frame: the median over the ``span`` frames on that
    side with landmarks, None where fewer than half of them have. Evidence beside the images: where the hand opened or
    closed, and whether it still held what it grasped. A track of wrists only (no landmarks) gives no evidence."""

    aperture: dict[int, float]
    span: int

    def level(self, k: int, after: bool) -> float | None:
        rng = range(k + 1, k + 1 + self.span) if after else range(k - self.span, k)
        vals = [self.aperture[t] for t in rng if t in self.aperture]
        return float(np.median(vals)) if 2 * len(vals) >= self.span else None

    def shift(self, k: int) -> float | None:
        """How much the aperture rose across ``k`` (negative: the hand closed); None when the landmarks do not say."""
        before, after = self.level(k, after=False), self.level(k, after=True)
        return None if before is None or after is None else after - before

    def still_holding(self, grasp: int, k: int, change: float) -> bool:
        before, after = self.level(grasp, after=False), self.level(k, after=True)
        return before is not None and after is not None and after <= before - change


def _grip_levels(frames: list[DemoImage], span: int) -> _GripLevels:
    seen = [f for f in frames if f.hand is not None]
    lm = landmark_array([f.hand for f in seen])
    if lm is None:
        return _GripLevels({}, span)
    ap = grip_aperture(lm)
    return _GripLevels({f.index: float(a) for f, a in zip(seen, ap, strict=True) if np.isfinite(a)}, span)


def _source_at(ev: PickPlaceEvent, m: np.ndarray, diag: float, p: AbstractionParams = DEFAULT) -> float | None:
    """How surely ``ev`` picked its object up from ``m`` (the pixels where an earlier event released one), by
    location alone: the overlap of its source with ``m`` (grown by ``p.moved_again_grow``) as a share of the smaller,
    when at least ``p.moved_again_overlap`` and the source covers at least ``p.moved_again_vacated`` of ``m``; with the source unseen, 0 when the grasp point falls on ``m``; else None."""
    px = max(2, int(p.moved_again_grow * diag))
    grown = _grown(m, px=px)
    if grown is None:
        return None
    if ev.evidence.get("source_seen"):
        overlap = float((grown & ev.source_mask).sum()) / max(1.0, min(float(m.sum()), float(ev.source_mask.sum())))
        # The object that rested on ``m`` left it: the source covers most of ``m``. A thing picked from beside or
        # behind it (a loaf half hidden behind the cereal box set down earlier) overlaps ``m`` too, as a share of
        # itself, yet leaves ``m`` where it was.
        vacated = float((_grown(ev.source_mask, px=px) & m).sum()) / max(1.0, float(m.sum()))
        return overlap if overlap >= p.moved_again_overlap and vacated >= p.moved_again_vacated else None
    u, v = (int(np.clip(x, 0, n - 1)) for x, n in zip(ev.source_px, (m.shape[1], m.shape[0]), strict=True))
    return 0.0 if grown[v, u] else None


def _describe(desc: AppearanceDescriptor, receptacle: bool) -> str:
    noun = "container" if receptacle else "object"
    return f"{colour_name(desc.mean_rgb)} {noun}"


def _grown(region: np.ndarray | None, px: int = 5) -> np.ndarray | None:
    import cv2

    if region is None or not region.any():
        return None
    return cv2.dilate(region.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def baseline_plan(events: list[PickPlaceEvent], source: str = "reference",
                  coverage: PlanCoverage | None = None, p: AbstractionParams = DEFAULT) -> BaselinePlan:
    """Events -> ordered plan steps, with demo identities: an object picked where an earlier step put something down
    is that same object; a destination whose landing falls in an earlier destination's region (or next to an earlier
    landing) is that same receptacle."""
    steps: list[PlanStep] = []
    obj_refs: list[tuple[str, np.ndarray, AppearanceDescriptor]] = []  # (ref, its pixels where it lies now, look)
    dst_refs: list[tuple[str, np.ndarray, AppearanceDescriptor, np.ndarray | None]] = []
    import cv2

    diag = float(np.hypot(*events[0].dest_mask.shape)) if events else 1.0
    for ev in events:
        radius = max(p.identity_radius_px, float(np.sqrt(ev.dest_mask.sum() / np.pi)) * p.identity_radius_mult)
        # An object moved again is the exception: it takes an earlier ref only when this step's source lies where
        # that object was released (location continuity: the source's pixels overlap the released object's, or the
        # grasp point falls on them when the source was not seen) AND it looks like it (appearance similarity).
        near = []
        for r, m, d in obj_refs:
            sim = similarity(d, ev.object_desc)
            if sim < p.min_same_object:
                continue
            at = _source_at(ev, m, diag, p)
            if at is not None:
                near.append((at + sim, r))
        oref = max(near)[1] if near else None
        # The pixels this step's object was picked from show nothing resting there any more: an earlier landing that
        # took them in (a cup set beside a look-alike cup the hand had hidden, both seen as one landing) loses them,
        # or a thing later set where the picked one stood would seem to rest on it.
        if ev.source_mask.any():
            obj_refs = [(r, m if r == oref else m & ~ev.source_mask, d) for r, m, d in obj_refs]
        # Stacking: the landing's lowest rows, where it touches what it was set on, lie on an object an earlier step
        # set down (and that still rests there): the destination is that object. An object the demo never moved is
        # not known to be one, and is taken as a receptacle.
        support = _support(ev.dest_mask, [(r, m) for r, m, _ in obj_refs if r != oref], p)
        if oref is None:
            oref = f"o{len(obj_refs) + 1}"
            obj_refs.append((oref, ev.dest_mask, ev.object_desc))
        else:
            obj_refs = [(r, ev.dest_mask if r == oref else m, d) for r, m, d in obj_refs]
        if support is not None:
            base_desc = next(d for r, _, d in obj_refs if r == support)
            steps.append(PlanStep(
                object=ObjectDescriptor(text=_describe(ev.object_desc, False), appearance=ev.object_desc,
                                        is_receptacle=False, ref=oref),
                destination=ObjectDescriptor(text=_describe(base_desc, False), appearance=base_desc,
                                             is_receptacle=False, ref=support),
                keyframe_refs=[ev.grasp, ev.release]))
            continue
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
            if (overlap > p.same_dest_overlap * ev.dest_mask.sum() and overlap >= own) or \
                    (gap <= p.same_dest_gap * diag and similarity(d, ev.dest_desc) > p.same_dest_similarity):
                touching.append((-overlap, gap, r))
        # else: landing close to an earlier landing (receptacles are larger than the spread of landings in them)
        close = sorted((float(np.linalg.norm(q - ev.dest_px)), r) for r, q, d, _ in dst_refs
                       if np.linalg.norm(q - ev.dest_px) < p.landing_spread * diag
                       or (np.linalg.norm(q - ev.dest_px) < p.near_landing_radii * radius
                           and similarity(d, ev.dest_desc) > p.near_landing_similarity))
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


def _support(landing: np.ndarray, resting: list[tuple[str, np.ndarray]], p: AbstractionParams = DEFAULT) -> str | None:
    """The ref of the object in ``resting`` (ref, its pixels) that ``landing`` was set on, or None: the one holding at
    least ``p.stack_contact`` of the landing's contact band (its lowest ``p.contact_band`` of rows). An object set
    beside another, in front of it or behind it touches the floor or receptacle there, not the other object; behind
    it, its lowest visible rows meet the other's top outline, so only the band ``p.stack_inset`` below that outline
    counts (the object's pixels with ``p.stack_inset`` of it above them). A landing that covers nearly all of the
    other's pixels (``p.stack_max_cover``) is a change merged with it, not a thing resting on it."""
    import cv2

    vs, us = np.nonzero(landing)
    if not len(vs):
        return None
    top, bottom = int(vs.min()), int(vs.max())
    cut = bottom - max(1, int(round(p.contact_band * (bottom - top + 1))))
    band = landing.copy()
    band[: cut + 1] = False
    n = float(band.sum())
    if n == 0:
        return None
    inset = max(1, int(p.stack_inset * float(np.hypot(*landing.shape))))
    # an erosion by a vertical kernel anchored at its bottom: a pixel stays when the ``inset`` pixels above it are the
    # object too
    kernel = np.ones((inset + 1, 1), np.uint8)
    best: tuple[float, str | None] = (0.0, None)
    for r, m in resting:
        if float((landing & m).sum()) > p.stack_max_cover * float(m.sum()):
            continue  # the landing swallowed that object's pixels: a change merged with it, not a thing set on it
        inner = cv2.erode(m.astype(np.uint8), kernel, anchor=(0, inset)) > 0
        best = max(best, (float((band & inner).sum()) / n, r), key=lambda x: x[0])
    return best[1] if best[0] >= p.stack_contact else None


def plan_coverage(frames: list[DemoImage], keyframes: list[int], events: list[PickPlaceEvent],
                  params: CoverageParams | None = None, p: AbstractionParams = DEFAULT) -> PlanCoverage:
    """Check the parsed events against independent evidence: the hand-free scene at the demo's start against the one
    at its end. Every thing that vanished or appeared between them must lie under some event's source or landing;
    one that does not is an event the parse missed. Keyframes no event uses are reported beside it."""

    params = p.coverage if params is None else params
    frames = prepare_frames(frames)
    ks = sorted(set(int(k) for k in keyframes))
    used = {k for ev in events for k in (ev.grasp, ev.release)}
    unpaired = [k for k in ks if k not in used]
    missed = _unpaired_carries(frames, ks, used, p)
    base = PlanCoverage(complete=not missed, keyframes=len(ks), keyframes_unpaired=unpaired,
                        implied_steps=len(events) + len(missed), unpaired_carries=missed)
    if not events or len(frames) < 2:
        return base
    first, last = frames[0].index, frames[-1].index
    start, known_s = scene_state(frames, first, backwards=False, bound=ks[0] if ks else None, p=p)
    end, known_e = scene_state(frames, last, backwards=True, bound=ks[-1] if ks else None, p=p)
    diag = float(np.hypot(*start.shape[:2]))
    change = changed_pixels(start, end, known_s & known_e, params.diff_threshold, p)
    landings = [ev.dest_mask if ev.landing_change is None else ev.landing_change for ev in events]
    landing = float(np.median([m.sum() for m in landings]))
    thickness = float(np.median([_thickness(m) for m in landings]))
    comps = _components(change, min_area=max(p.min_component_px, int(params.min_area_of_step * landing)))
    comps = [c for c in comps if _thickness(c) >= params.min_thickness_of_step * thickness]
    explained = np.zeros_like(change)
    for ev, m in zip(events, landings, strict=True):
        explained |= ev.source_mask | m
    explained = _grown(explained, px=max(2, int(params.grow_frac * diag)))
    unexplained = []
    for c in comps:
        if not (_stands_out(start, c, known_s, p) or _stands_out(end, c, known_e, p)):
            continue  # a change of light, not a thing
        if float((c & explained).sum()) >= params.explained_overlap * float(c.sum()):
            continue
        vs, us = np.nonzero(c)
        unexplained.append([round(float(us.mean()) + 0.5, 1), round(float(vs.mean()) + 0.5, 1)])
    return base.model_copy(update={"complete": base.complete and not unexplained, "unexplained": unexplained})


def _thickness(region: np.ndarray) -> float:
    """The radius of the widest disc inside ``region``, px."""
    import cv2

    if not region.any():
        return 0.0
    padded = np.pad(region.astype(np.uint8), 1)
    return float(cv2.distanceTransform(padded, cv2.DIST_L2, 3).max())


def _unpaired_carries(frames: list[DemoImage], ks: list[int], used: set[int],
                      p: AbstractionParams = DEFAULT) -> list[list[int]]:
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
        pa = hand_point(fa.hand, fa.image.shape[:2], p) if fa is not None else None
        pb = hand_point(fb.hand, fb.image.shape[:2], p) if fb is not None else None
        if a not in used and b not in used and pa is not None and pb is not None and \
                float(np.linalg.norm(pa - pb)) >= p.min_hand_travel * diag:
            out.append([a, b])
            i += 2
        else:
            i += 1
    return out
