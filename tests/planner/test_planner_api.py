"""The planner's HTTP API on the reference backend: every endpoint, and bad input as clear 4xx answers."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import observation
from fastapi.testclient import TestClient
from sm_planner.app import create_app
from sm_planner.settings import Settings
from supermimic.codec import image_blob, video_message
from supermimic.contracts import BaselinePlan, DemoFrame, PlanResponse, WristTrack
from synthetic import robot_scene

NAMES = ["red", "blue", "green", "white", "black", "cyan"]


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(Settings(max_instruction_chars=100))) as c:
        for _ in range(100):
            if c.get("/readyz").status_code == 200:
                break
            time.sleep(0.05)
        yield c


@pytest.fixture(scope="module")
def track(demo):
    return WristTrack(fps=demo.fps, width=320, height=240, frames=demo.hands)


@pytest.fixture(scope="module")
def keyframes(client, track):
    r = client.post("/v1/keyframes", json={"track": track.model_dump(mode="json")})
    assert r.status_code == 200, r.text
    return r.json()


@pytest.fixture(scope="module")
def baseline(client, demo, track, keyframes):
    frames = [DemoFrame(index=k, image=image_blob(demo.frames[k]), hand=demo.hands[k]) for k in keyframes["indices"]]
    body = {
        "frames": [f.model_dump(mode="json") for f in frames],
        "keyframe_indices": keyframes["indices"],
        "video": video_message(demo.frames, demo.fps).model_dump(mode="json"),
        "track": track.model_dump(mode="json"),
    }
    r = client.post("/v1/abstract", json=body)
    assert r.status_code == 200, r.text
    return BaselinePlan.model_validate(r.json())


def test_keyframes_endpoint(keyframes, demo):
    assert len(keyframes["speed"]) == len(demo.hands)
    truth = demo.grasps + demo.releases
    assert all(any(abs(k - t) <= 5 for k in keyframes["indices"]) for t in truth)
    assert keyframes["epsilon_px"] == pytest.approx(0.0035 * 400)


def test_abstract_from_mp4(baseline):
    assert [s.object.ref for s in baseline.steps] == ["o1", "o2", "o1", "o3"]
    assert [s.object.text for s in baseline.steps] == ["red object", "blue object", "red object", "green object"]
    assert baseline.source == "reference"


def test_plan_and_replan(client, baseline, demo):
    rgb, objects, ids = robot_scene(NAMES, seed=11)
    body = {"baseline": baseline.model_dump(mode="json"), "observation": observation(rgb).model_dump(mode="json"),
            "objects": [o.model_dump(mode="json") for o in objects], "setting": "video"}
    r = client.post("/v1/plan", json=body)
    assert r.status_code == 200, r.text
    plan = PlanResponse.model_validate(r.json())
    assert [(ids[s.obj], ids[s.loc]) for s in plan.subtasks] == demo.sequence
    r = client.post("/v1/plan", json={**body, "done_steps": [0, 1]})
    assert [s["step"] for s in r.json()["subtasks"]] == [2, 3]


def test_plan_rejections(client, baseline):
    rgb, objects, _ = robot_scene(NAMES, seed=11)
    body = {"baseline": baseline.model_dump(mode="json"), "observation": observation(rgb).model_dump(mode="json"),
            "objects": [o.model_dump(mode="json") for o in objects]}
    r = client.post("/v1/plan", json={**body, "setting": "short_language", "instruction": "tidy up"})
    assert r.status_code == 422 and r.json()["code"] == "setting_requires_vlm"
    assert set(r.json()["details"]["vlm_settings"]) == {"short_language", "video_constraints", "skill_generalization"}
    r = client.post("/v1/plan", json={**body, "instruction": "x" * 101})
    assert r.status_code == 422 and r.json()["code"] == "instruction_too_long"
    r = client.post("/v1/plan", json={**body, "baseline": None})
    assert r.status_code == 422 and r.json()["code"] == "baseline_required"
    r = client.post("/v1/plan", json={**body, "objects": []})
    assert r.status_code == 422 and r.json()["code"] == "no_scene_objects"


def test_abstract_without_actions(client, demo):
    still = [DemoFrame(index=i, image=image_blob(demo.frames[0]), hand=demo.hands[0]).model_dump(mode="json")
             for i in range(0, 40, 5)]
    r = client.post("/v1/abstract", json={"frames": still, "keyframe_indices": [5, 30]})
    assert r.status_code == 422 and r.json()["code"] == "no_actions_found"
    assert r.json()["details"]["keyframes"] == [5, 30]
    r = client.post("/v1/abstract", json={"frames": still, "setting": "skill_generalization"})
    assert r.status_code == 422 and r.json()["code"] == "setting_requires_vlm"


def test_abstract_raw_mode_no_parsing(client, demo):
    """no_parsing ablation: evenly sampled frames (every 3rd), no keyframes."""
    frames = [DemoFrame(index=i, image=image_blob(demo.frames[i]), hand=demo.hands[i]).model_dump(mode="json")
              for i in range(0, len(demo.frames), 3)]
    r = client.post("/v1/abstract", json={"frames": frames, "mode": "raw"})
    assert r.status_code == 200, r.text
    assert len(r.json()["steps"]) >= 1


def test_bad_payloads(client):
    r = client.post("/v1/abstract", json={"frames": [{"index": 0, "image": {"media_type": "image/png", "data": "AAAA"}}]})
    assert r.status_code == 400 and r.json()["code"] == "bad_payload"
    r = client.post("/v1/keyframes", json={"track": {"fps": 30, "width": 0, "height": 0, "frames": []}})
    assert r.status_code == 422
    r = client.post("/v1/abstract", json={"frames": []})
    assert r.status_code == 422 and r.json()["code"] == "invalid_request"


def test_verify_endpoint(client):
    rgb_b, before, ids_b = robot_scene(NAMES, seed=3)
    inv = {v: k for k, v in ids_b.items()}
    st = {"index": 0, "desc": "d", "obj": inv["blue"], "loc": inv["black"], "guide": "g"}
    rgb_a, after, ids_a = robot_scene(NAMES, seed=3, placed={"blue": "black"})
    body = {"before": observation(rgb_b).model_dump(mode="json"), "after": observation(rgb_a).model_dump(mode="json"),
            "objects_before": [o.model_dump(mode="json") for o in before],
            "objects_after": [o.model_dump(mode="json") for o in after], "subtask": st}
    r = client.post("/v1/verify", json=body)
    assert r.status_code == 200 and r.json()["success"], r.text
    assert ids_a[r.json()["object_id_after"]] == "blue"
    r = client.post("/v1/verify", json={**body, "subtask": {**st, "loc": inv["white"]}})
    assert r.status_code == 200 and not r.json()["success"]
    r = client.post("/v1/verify", json={**body, "subtask": {**st, "obj": "ghost"}})
    assert r.status_code == 422 and r.json()["code"] == "unknown_object"


def test_select_grasp_endpoint(client):
    obs = observation(np.zeros((24, 32, 3), np.uint8)).model_dump(mode="json")
    cands = [{"position": [0.4, 0, 0.02], "quat": [0, 0, 0, 1], "width": 0.04, "quality": q, "approach": [0, 0, -1]}
             for q in (0.2, 0.8, 0.5)]
    r = client.post("/v1/select-grasp", json={"observation": obs, "candidates": cands})
    assert r.status_code == 200 and r.json()["index"] == 1
    r = client.post("/v1/select-grasp", json={"observation": obs, "candidates": []})
    assert r.status_code == 422
    r = client.post("/v1/select-grasp", json={"observation": obs, "candidates": [{**cands[0], "collision_free": False}]})
    assert r.status_code == 422 and r.json()["code"] == "no_feasible_grasp"
