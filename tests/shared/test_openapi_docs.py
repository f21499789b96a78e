"""The plumbing's part of each OpenAPI document: every error a route can answer is declared with the shared error
body, framework errors (404, 405) answer with it too, and a 405's Allow lists every method of the path."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

ROOT = Path(__file__).resolve().parents[2]


def _app(service: str):
    sys.path.insert(0, str(ROOT / "services" / service))
    module = __import__(f"sm_{service}.app", fromlist=["create_app"])
    if service == "coordinator":
        from sm_coordinator.settings import Settings

        return module.create_app(Settings(api_keys="t=k", redis_url="redis://127.0.0.1:1/0"))
    return module.create_app()


@pytest.mark.parametrize("service", ["planner", "videogen", "perception", "robot", "coordinator"])
def test_every_error_is_declared_with_the_shared_body(service):
    doc = _app(service).openapi()
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    operations = [(p, m, op) for p, ops in doc["paths"].items() if p.startswith("/v1") for m, op in ops.items()]
    assert operations
    for path, method, op in operations:
        responses = op["responses"]
        errors = {s: r for s, r in responses.items() if s[0] in "45"}
        assert "422" in errors or not (op.get("parameters") or op.get("requestBody")), (method, path)
        if op.get("requestBody"):
            assert {"400", "413"} <= set(errors), (method, path)
        if service == "coordinator":
            assert "401" in errors, (method, path)  # Bearer keys on every route
        for status, answer in errors.items():
            schema = answer["content"]["application/json"]["schema"]
            assert schema == {"$ref": "#/components/schemas/ErrorBody"}, (method, path, status)
    assert doc["paths"]["/metrics"]["get"]["responses"]["200"]["content"].keys() == {"text/plain"}


def test_framework_errors_use_the_shared_body_and_allow_lists_every_method():
    client = TestClient(_app("robot"))  # no lifespan: the routing and the error handlers only
    missing = client.get("/v1/nothing-here")
    assert missing.status_code == 404 and set(missing.json()) == {"code", "message", "details"}
    wrong = client.request("DELETE", "/v1/lease")
    assert wrong.status_code == 405 and wrong.json()["code"] == "method_not_allowed"
    assert wrong.headers["allow"] == "GET, POST"  # two routes on one path: both methods
    coordinator = TestClient(_app("coordinator"))
    verb = coordinator.request("PUT", "/v1/jobs/abc123:cancel", headers={"Authorization": "Bearer k"})
    assert verb.status_code == 405 and verb.headers["allow"] == "POST"  # the :cancel route, not GET /v1/jobs/{id}


def test_a_body_that_is_not_multipart_gets_the_shared_error_body():
    coordinator = TestClient(_app("coordinator"))
    r = coordinator.post("/v1/jobs", content=b"--nope\r\nContent-Disposition: form-data\r\n\r\nbroken",
                         headers={"Authorization": "Bearer k", "Content-Type": "multipart/form-data; boundary=nope"})
    assert r.status_code == 400 and r.json()["code"] == "bad_payload" and set(r.json()) == {"code", "message", "details"}
