"""Service plumbing: health, readiness, metrics, request ids, upload limit and error mapping."""

from __future__ import annotations

import threading
import time

import numpy as np
from fastapi import APIRouter, Depends
from fastapi.testclient import TestClient
from supermimic import codec
from supermimic.contracts import Subtask, Video
from supermimic.service import BackendMissing, create_service_app, get_backend
from supermimic.settings import ServiceSettings


class SlowBackend:
    name = "slow-test"

    def __init__(self) -> None:
        self.gate = threading.Event()

    def load(self) -> None:
        self.gate.wait(5)

    def warmup(self) -> None:
        pass


def _app(backend, **settings):
    router = APIRouter()

    @router.post("/v1/subtask")
    def echo(task: Subtask, b=Depends(get_backend)) -> dict:
        return {"desc": task.desc, "backend": b.name}

    @router.post("/v1/frames")
    def frames(video: Video) -> dict:
        return {"n": int(len(codec.video_frames(video)))}

    @router.get("/v1/missing")
    def missing() -> dict:
        raise BackendMissing("the foundation grasp model", "set PERCEPTION_ANYGRASP_PATH")

    return create_service_app("testsvc", ServiceSettings(**settings), lambda s: backend, [router])


def test_ready_only_after_load() -> None:
    backend = SlowBackend()
    with TestClient(_app(backend)) as client:
        assert client.get("/healthz").status_code == 200
        assert client.get("/readyz").status_code == 503
        r = client.post("/v1/subtask", json={"index": 0, "desc": "d", "obj": "a", "loc": "b", "guide": "g"})
        assert r.status_code == 503 and r.json()["code"] == "not_ready"
        backend.gate.set()
        for _ in range(100):
            if client.get("/readyz").status_code == 200:
                break
            time.sleep(0.02)
        assert client.get("/readyz").json()["backend"] == "slow-test"
        r = client.post("/v1/subtask", json={"index": 0, "desc": "d", "obj": "a", "loc": "b", "guide": "g"})
        assert r.json() == {"desc": "d", "backend": "slow-test"}


def _ready_client(**settings) -> TestClient:
    backend = SlowBackend()
    backend.gate.set()
    client = TestClient(_app(backend, **settings))
    client.__enter__()
    for _ in range(100):
        if client.get("/readyz").status_code == 200:
            break
        time.sleep(0.02)
    return client


def test_contract_violation_is_422_with_field_path() -> None:
    client = _ready_client()
    r = client.post("/v1/subtask", json={"index": -1, "desc": "d", "obj": "a", "loc": "b", "guide": "g"})
    assert r.status_code == 422
    body = r.json()
    assert body["code"] == "invalid_request" and body["details"]["errors"][0]["loc"] == "body.index"


def test_undecodable_payload_is_400() -> None:
    client = _ready_client()
    bad = {"blob": {"media_type": "video/mp4", "data": "bm90IGEgdmlkZW8="}, "fps": 30}
    r = client.post("/v1/frames", json=bad)
    assert r.status_code == 400 and r.json()["code"] == "bad_payload"
    good = codec.video_message(np.zeros((3, 16, 16, 3), np.uint8), fps=30)
    assert client.post("/v1/frames", json=good.model_dump(mode="json")).json() == {"n": 3}


def test_oversize_upload_is_413() -> None:
    client = _ready_client(max_upload_mb=0.001)
    r = client.post("/v1/frames", content=b"x" * 5000, headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["code"] == "payload_too_large"


def test_backend_missing_is_501_naming_what_is_missing() -> None:
    client = _ready_client()
    r = client.get("/v1/missing")
    assert r.status_code == 501 and "PERCEPTION_ANYGRASP_PATH" in r.json()["message"]


def test_request_id_propagates_and_metrics_count() -> None:
    client = _ready_client()
    r = client.get("/healthz", headers={"X-Request-ID": "abc123"})
    assert r.headers["X-Request-ID"] == "abc123"
    metrics = client.get("/metrics").text
    assert 'supermimic_requests_total{method="GET",route="/healthz",service="testsvc",status="200"}' in metrics
    assert 'supermimic_backend_info{backend="slow-test",service="testsvc"} 1.0' in metrics


def test_service_token_guards_v1_routes_only() -> None:
    client = _ready_client(service_token="s3cret")
    body = {"index": 0, "desc": "d", "obj": "a", "loc": "b", "guide": "g"}
    assert client.post("/v1/subtask", json=body).status_code == 401
    assert client.post("/v1/subtask", json=body, headers={"X-Service-Token": "s3cret"}).status_code == 200
    assert client.get("/readyz").status_code == 200


def test_openapi_is_served() -> None:
    client = _ready_client()
    assert "/v1/subtask" in client.get("/openapi.json").json()["paths"]
