"""The planner bench keeps MediaPipe's raw detections beside each demo video, so a second run parses without the
detector; a different video under the same name is detected again."""

from __future__ import annotations

import numpy as np


def test_mediapipe_detections_are_kept_per_video_and_refreshed_when_it_changes(tmp_path, monkeypatch) -> None:
    from sm_bench import planner
    from sm_perception.algorithms import hands
    from sm_perception.algorithms.hands import Detection

    calls = []

    class CountingHands:  # stands in for MediaPipe: one detection per frame, at the frame's index
        def detect(self, frames):
            calls.append(len(frames))
            return [[Detection(np.full((21, 2), float(i) + 0.25), "Right", 0.9)] if i % 2 == 0 else []
                    for i in range(len(frames))]

    monkeypatch.setattr(hands, "MediaPipeHands", CountingHands)
    video = tmp_path / "demo.mp4"
    video.write_bytes(b"first video")
    frames = np.zeros((3, 4, 4, 3), np.uint8)
    first = planner.mediapipe_detections(video.read_bytes(), str(video), frames)
    again = planner.mediapipe_detections(video.read_bytes(), str(video), frames)
    assert calls == [3]  # the second call read the kept detections
    assert [len(d) for d in again] == [1, 0, 1]
    assert np.array_equal(again[2][0].landmarks, first[2][0].landmarks) and again[2][0].handedness == "Right"
    assert again[2][0].landmarks.dtype == float and again[0][0].score == 0.9
    video.write_bytes(b"another video")  # re-rendered under the same name: its detections are not reused
    planner.mediapipe_detections(video.read_bytes(), str(video), frames)
    assert calls == [3, 3]
