"""The HTTP surface on the reference backends: contracts, errors, health, readiness and OpenAPI."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from supermimic.codec import decode_npz, depth_blob, image_blob, mask_to_rle, rle_to_mask, video_message
from supermimic.contracts import (
    Blob,
    CameraIntrinsics,
    DepthVideo,
    GraspsResponse,
    ObjectsResponse,
    Observation,
    RobotState,
    Track2D,
    Transform,
)

from .scenes import iou


@pytest.fixture(scope="module")
def client():
    from sm_perception.app import create_app
    from sm_perception.settings import Settings

    with TestClient(create_app(Settings(backend="reference"))) as c:
        deadline = time.monotonic() + 60
        while c.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, c.get("/readyz").json()
            time.sleep(0.05)
        yield c


def observation(scene) -> dict:
    h, w = scene.depth.shape
    K = CameraIntrinsics(fx=scene.K[0, 0], fy=scene.K[1, 1], cx=scene.K[0, 2], cy=scene.K[1, 2], width=w, height=h)
    state = RobotState(joint_positions=[0.0] * 7, ee_position=[0.3, 0, 0.4], ee_quat=[0, 0, 0, 1], gripper_width=0.08)
    return Observation(rgb=image_blob(scene.rgb), depth=depth_blob(scene.depth), K=K,
                       T_base_cam=Transform.from_array(scene.T_base_cam), robot_state=state, timestamp=0.0
                       ).model_dump(mode="json")


def test_health_readiness_and_openapi(client):
    assert client.get("/healthz").json()["status"] == "alive"
    ready = client.get("/readyz").json()
    assert ready["ready"] and "objects=tabletop" in ready["backend"]
    paths = client.get("/openapi.json").json()["paths"]
    for route in ("/v1/hands", "/v1/objects", "/v1/track", "/v1/depth", "/v1/grasps"):
        assert route in paths
    assert "supermimic_requests_total" in client.get("/metrics").text


def test_objects_endpoint(client, scene):
    r = client.post("/v1/objects", json={"observation": observation(scene)})
    assert r.status_code == 200, r.text
    res = ObjectsResponse.model_validate(r.json())
    assert len(res.objects) == len(scene.names)
    assert len({o.id for o in res.objects}) == len(res.objects)
    for o in res.objects:
        m = rle_to_mask(o.mask)
        best = max(range(len(scene.names)), key=lambda i: iou(m, scene.seg == i))
        assert iou(m, scene.seg == best) >= 0.7
        assert o.is_receptacle == scene.receptacle[best]
        assert abs(sum(o.appearance.hist) - 1) < 1e-6 and o.appearance.extent_m == o.extent


def test_grasps_endpoint_and_insufficient_points(client, scene):
    obs = observation(scene)
    mask = scene.seg == scene.names.index("can")
    r = client.post("/v1/grasps", json={"observation": obs, "mask": mask_to_rle(mask).model_dump(), "max_candidates": 4})
    assert r.status_code == 200, r.text
    res = GraspsResponse.model_validate(r.json())
    assert 1 <= len(res.candidates) <= 4 and res.frame == "base"
    assert res.candidates[0].collision_free and res.candidates[0].width <= 0.085
    tiny = np.zeros_like(mask)
    tiny[0, :5] = True
    r = client.post("/v1/grasps", json={"observation": obs, "mask": mask_to_rle(tiny).model_dump()})
    assert r.status_code == 422 and r.json()["code"] == "insufficient_points"
    r = client.post("/v1/grasps", json={"observation": obs, "mask": mask_to_rle(np.zeros((10, 10), bool)).model_dump()})
    assert r.status_code == 422 and r.json()["code"] == "mask_size_mismatch"
    r = client.post("/v1/grasps", json={"observation": obs, "mask": mask_to_rle(mask).model_dump(),
                                        "receptacles": [mask_to_rle(np.zeros((10, 10), bool)).model_dump()]})
    assert r.status_code == 422 and r.json()["code"] == "mask_size_mismatch" and "receptacles[0]" in r.json()["message"]


def test_track_and_depth_endpoints(client, motion):
    t, h, w, _ = motion.frames.shape
    video = video_message(motion.frames, fps=10, lossless=True).model_dump(mode="json")
    r = client.post("/v1/track", json={"video": video, "mask": mask_to_rle(motion.mask0).model_dump()})
    assert r.status_code == 200, r.text
    track = Track2D.model_validate(r.json())
    assert len(track.frames) == t and not any(f.lost for f in track.frames)
    err = np.mean([np.linalg.norm(np.subtract(f.centroid_px, c)) for f, c in zip(track.frames, motion.centroids)])
    assert err <= 3.0

    K = CameraIntrinsics(fx=300, fy=300, cx=w / 2, cy=h / 2, width=w, height=h).model_dump()
    reference = np.where(motion.mask0, 0.97, 1.0).astype(np.float32)
    body = {"video": video, "K": K, "reference_depth": depth_blob(reference).model_dump(), "track": r.json(),
            "frames": [0, 10, 20]}
    r = client.post("/v1/depth", json=body)
    assert r.status_code == 200, r.text
    dv = DepthVideo.model_validate(r.json())
    arrays = decode_npz(Blob.model_validate(dv.depth).to_bytes())
    assert dv.indices == [0, 10, 20] and arrays["depth"].shape == (3, h, w) and arrays["depth"].dtype == np.float32
    assert np.allclose(arrays["depth"][0], reference)
    body["frames"] = [t + 5]
    assert client.post("/v1/depth", json=body).status_code == 422
    del body["frames"], body["track"]
    r = client.post("/v1/depth", json=body)
    assert r.status_code == 422 and r.json()["code"] == "track_required"


def test_bad_inputs(client, motion):
    empty = {"blob": {"media_type": "video/mp4", "data": ""}, "fps": 10}
    r = client.post("/v1/hands", json={"video": empty})
    assert r.status_code == 400 and r.json()["code"] == "bad_payload"
    r = client.post("/v1/track", json={"video": empty, "mask": mask_to_rle(motion.mask0).model_dump()})
    assert r.status_code == 400
    video = video_message(motion.frames[:3], fps=10, lossless=True).model_dump(mode="json")
    r = client.post("/v1/track", json={"video": video, "mask": mask_to_rle(np.ones((5, 7), bool)).model_dump()})
    assert r.status_code == 422 and r.json()["code"] == "mask_size_mismatch"
    r = client.post("/v1/track", json={"video": video})
    assert r.status_code == 422 and r.json()["code"] == "target_required"
    r = client.post("/v1/track", json={"video": video, "mask": {"size": [2, 2], "counts": [-1]}})
    assert r.status_code == 422 and r.json()["code"] == "invalid_request"


def test_hands_without_a_hand_is_an_error(client, motion):
    video = video_message(motion.frames[:4], fps=10).model_dump(mode="json")
    r = client.post("/v1/hands", json={"video": video})
    assert r.status_code == 422 and r.json()["code"] == "no_hand_detected"
