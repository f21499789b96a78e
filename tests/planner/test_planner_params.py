"""The planner's named parameters: built from Settings in one place, overridden from a params file, refused when a
key is unknown."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sm_planner.abstraction import AbstractionParams
from sm_planner.app import create_app
from sm_planner.settings import Settings
from supermimic.codec import image_blob, video_message
from supermimic.contracts import DemoFrame, WristTrack


def _abstract(settings: Settings, demo) -> tuple[int, dict]:
    track = WristTrack(fps=demo.fps, width=320, height=240, frames=demo.hands)
    with TestClient(create_app(settings)) as c:
        for _ in range(100):
            if c.get("/readyz").status_code == 200:
                break
            time.sleep(0.05)
        kf = c.post("/v1/keyframes", json={"track": track.model_dump(mode="json")}).json()["indices"]
        frames = [DemoFrame(index=k, image=image_blob(demo.frames[k]), hand=demo.hands[k]) for k in kf]
        r = c.post("/v1/abstract", json={
            "frames": [f.model_dump(mode="json") for f in frames], "keyframe_indices": kf,
            "video": video_message(demo.frames, demo.fps).model_dump(mode="json"),
            "track": track.model_dump(mode="json")})
        return r.status_code, r.json()


def test_defaults_are_the_dataclasses(monkeypatch):
    monkeypatch.delenv("PLANNER_PARAMS_FILE", raising=False)
    s = Settings()
    assert s.abstraction_params() == AbstractionParams()
    assert s.match_params().min_match_similarity == 0.35
    assert s.verify_params().margin_m == s.verify_margin_m


def test_a_params_file_changes_the_running_planner(tmp_path, demo):
    ok, plan = _abstract(Settings(), demo)
    assert ok == 200 and len(plan["steps"]) == len(demo.sequence)
    # no hand travels 2 image diagonals between keyframes: with this override the parse finds no event
    f = tmp_path / "params.yaml"
    f.write_text("abstraction:\n  min_hand_travel: 2.0\n  coverage: {diff_threshold: 35}\nmatching:\n"
                 "  claim_m: 0.05\nverify: {still_m: 0.025}\n")
    s = Settings(params_file=str(f))
    assert s.abstraction_params().min_hand_travel == 2.0 and s.abstraction_params().coverage.diff_threshold == 35.0
    assert s.match_params().claim_m == 0.05 and s.verify_params().still_m == 0.025
    status, body = _abstract(s, demo)
    assert status == 422 and body["code"] == "no_actions_found", body


def test_the_env_variable_names_the_file(tmp_path, monkeypatch):
    f = tmp_path / "p.json"
    f.write_text('{"matching": {"share_margin": 0.2}}')
    monkeypatch.setenv("PLANNER_PARAMS_FILE", str(f))
    assert Settings().match_params().share_margin == 0.2


@pytest.mark.parametrize("text, words", [
    ("abstraction: {min_hand_travle: 0.04}\n", "unknown parameter 'min_hand_travle'"),
    ("abstraction: {coverage: {nope: 1}}\n", "unknown parameter 'nope'"),
    ("tracking: {x: 1}\n", "unknown section 'tracking'"),
    ("verify: {still_m: fast}\n", "expected a number"),
    ("abstraction: {lookahead: 2.5}\n", "expected an integer"),
    ("abstraction: {shoulder_guess: [1]}\n", "expected 2 numbers"),
])
def test_an_unknown_key_or_a_bad_value_is_refused_at_start_up(tmp_path, text, words):
    f = tmp_path / "params.yaml"
    f.write_text(text)
    with pytest.raises(ValidationError, match=words):
        Settings(params_file=str(f))


def test_the_params_file_sets_keyframe_smoothing_and_the_grip_cue(tmp_path) -> None:
    """Keyframe selection's parameters come from the same one place: the settings, the file's ``keyframes`` section,
    then a request's own overrides."""
    from sm_planner.settings import Settings

    f = tmp_path / "p.yaml"
    f.write_text("keyframes:\n  smooth_sigma_s: 0.05\n  grip: {min_change: 0.4}\n")
    p = Settings(params_file=str(f)).keyframe_params(window=6, min_gap=None)
    assert (p.smooth_sigma_s, p.grip.min_change, p.window, p.min_gap) == (0.05, 0.4, 6, Settings().keyframe_min_gap)
    f.write_text("keyframes:\n  smoothing: 0.05\n")
    with pytest.raises(ValueError, match="smoothing"):
        Settings(params_file=str(f))
