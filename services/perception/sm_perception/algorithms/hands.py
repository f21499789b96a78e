"""The demonstrator's wrist through a video, from MediaPipe Hands in video (tracking) mode (HIT's input, Sec. "Watch").

Two hands rule: MediaPipe may see both hands. Detections are linked into tracks frame to frame by nearest wrist (a
detection joins the track whose last wrist is closest, within ``link_px`` times the square root of the frames since
that track was last seen and within ``link_size_ratio`` of its hand's size; pairs are taken nearest first, one
detection per track), and the demonstrating hand is the
track whose wrist travels the longest path in pixels: the hand that moves the objects moves most. Ties go to the track
seen in more frames; tracks seen in fewer than a quarter of the frames with any hand are spurious and never chosen.
Frames where only the other hand is seen count as "no hand". Tracks never seen together with the chosen one are
fragments of it (a fist opening moves the wrist landmark far in one frame) and are merged into it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from supermimic.abandon import check_abandoned
from supermimic.hands import hand_size


@dataclass
class Detection:
    landmarks: np.ndarray  # (21, 2) pixels (u, v)
    handedness: str
    score: float


@dataclass
class _Track:
    last: np.ndarray
    last_t: int
    frames: dict[int, Detection] = field(default_factory=dict)
    path: float = 0.0
    size: float = 0.0  # the hand's size (its landmarks' box diagonal, px) where last seen


class MediaPipeHands:
    """MediaPipe 0.10.21 ``mp.solutions.hands`` with its bundled models, in video mode (``static_image_mode=False``)."""

    def __init__(self, model_complexity: int = 1, min_detection: float = 0.5, min_tracking: float = 0.5,
                 probe_every: int = 10):
        self.params = dict(
            static_image_mode=False,
            max_num_hands=1,
            model_complexity=model_complexity,
            min_detection_confidence=min_detection,
            min_tracking_confidence=min_tracking,
        )
        self.probe_every = probe_every

    def detect(self, frames: np.ndarray) -> list[list[Detection]]:
        """Per frame, the hands found. A new MediaPipe graph per video, so tracking never leaks across requests.

        Tracking one hand lets MediaPipe skip palm detection on tracked frames (about 3x faster than asking for two,
        which re-runs palm detection on every frame with fewer than two hands). A second hand is looked for on every
        ``probe_every``-th frame with per-frame detection; only if one is seen is the video tracked again with two
        hands, for the two-hands rule. Frames video mode leaves empty (it can follow a stale region after a fast change
        of hand shape) get a per-frame palm detection pass, which costs time only where tracking failed.
        """
        out = self._run(frames, range(len(frames)), max_hands=1, static=False)
        probes = self._run(frames, range(0, len(frames), self.probe_every), max_hands=2, static=True)
        if any(len(_dedupe(d)) > 1 for d in probes):
            out = self._run(frames, range(len(frames)), max_hands=2, static=False)
        missed = [t for t, d in enumerate(out) if not d]
        if missed:
            for t, d in zip(missed, self._run(frames, missed, max_hands=self._max(out), static=True)):
                out[t] = d
        return out

    @staticmethod
    def _max(out: list[list[Detection]]) -> int:
        return 2 if any(len(d) > 1 for d in out) else 1

    def _run(self, frames: np.ndarray, indices, max_hands: int, static: bool) -> list[list[Detection]]:
        import mediapipe as mp

        params = {**self.params, "max_num_hands": max_hands, "static_image_mode": static}
        with mp.solutions.hands.Hands(**params) as hands:
            out = []
            for t in indices:
                check_abandoned()  # the request's caller left: stop between frames
                out.append(_detections(hands.process(np.ascontiguousarray(frames[t])), frames[t].shape))
            return out


def _dedupe(dets: list[Detection], same_px: float = 25.0) -> list[Detection]:
    """MediaPipe can report one hand twice (as a fist and as an open hand while it opens); detections whose wrists lie
    within ``same_px`` are one hand, the more confident kept."""
    keep: list[Detection] = []
    for d in sorted(dets, key=lambda d: -d.score):
        if all(np.linalg.norm(d.landmarks[0] - k.landmarks[0]) > same_px for k in keep):
            keep.append(d)
    return keep


def _detections(res, shape) -> list[Detection]:
    h, w = shape[:2]
    dets = []
    for lms, hd in zip(res.multi_hand_landmarks or [], res.multi_handedness or []):
        pts = np.array([[lm.x * w, lm.y * h] for lm in lms.landmark], dtype=float)
        cls = hd.classification[0]
        dets.append(Detection(pts, cls.label, float(cls.score)))
    return dets


def pick_demonstrating_hand(detections: list[list[Detection]], link_px: float = 80.0,
                            link_size_ratio: float = 2.0) -> list[Detection | None]:
    """One detection (or None) per frame: the hand that moves most. See the module docstring for the rule.
    ``link_size_ratio``: a detection joins a track only when its hand's size is within this ratio of the track's
    last (a fist and the open hand differ by about 1.6): a hand passing over a small, still false detection (a
    picture on a box, 43 px against the hand's 115) does not swap tracks with it (meal_prep demo 7209: the chosen
    track was the false hand up to frame 252 and the real one after, and the first half of the demo had no hand)."""
    detections = [_dedupe(d) for d in detections]
    if all(len(d) <= 1 for d in detections):  # one hand only: nothing to choose, keep every detection
        return [d[0] if d else None for d in detections]
    tracks: list[_Track] = []
    for t, dets in enumerate(detections):
        # every (track, detection) pair inside the track's gate, nearest first: a detection joins the nearest track
        # that will have it, so a stale track (a spurious hand seen once, long ago) whose gate has grown with its
        # age never takes a detection from the track that followed the hand up to the frame before
        sizes = [hand_size(det.landmarks) for det in dets]
        pairs = sorted((float(np.linalg.norm(tr.last - det.landmarks[0])), k, j)
                       for k, tr in enumerate(tracks) for j, det in enumerate(dets))
        pairs = [(d, k, j) for d, k, j in pairs if d < link_px * max(1, t - tracks[k].last_t) ** 0.5
                 and max(tracks[k].size, sizes[j]) <= link_size_ratio * max(min(tracks[k].size, sizes[j]), 1e-6)]
        taken_tracks: set[int] = set()
        taken_dets: set[int] = set()
        for d, k, j in pairs:
            if k in taken_tracks or j in taken_dets:
                continue
            taken_tracks.add(k)
            taken_dets.add(j)
            tr = tracks[k]
            tr.path += d
            tr.last, tr.last_t, tr.size = dets[j].landmarks[0], t, sizes[j]
            tr.frames[t] = dets[j]
        for j, det in enumerate(dets):
            if j not in taken_dets:
                tracks.append(_Track(det.landmarks[0], t, {t: det}, size=sizes[j]))
    if not tracks:
        return [None] * len(detections)
    seen = sum(1 for d in detections if d)
    eligible = [tr for tr in tracks if len(tr.frames) >= 0.25 * seen] or tracks
    chosen = max(eligible, key=lambda tr: (tr.path, len(tr.frames)))
    frames = dict(chosen.frames)
    # a fast change of hand shape (fist to open hand) moves the wrist landmark by more than ``link_px`` and starts a new
    # track; a track never seen in the same frame as the chosen one is a fragment of the same hand
    for tr in sorted(tracks, key=lambda tr: -len(tr.frames)):
        if tr is not chosen and not set(tr.frames) & set(frames):
            frames.update(tr.frames)
    return [frames.get(t) for t in range(len(detections))]
