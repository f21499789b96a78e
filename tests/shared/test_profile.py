"""The deployed profile: a service without the internal token refuses to start, and the token is checked on /v1."""

from __future__ import annotations

import pytest
from fastapi import APIRouter
from fastapi.testclient import TestClient
from pydantic import ValidationError
from supermimic.service import SERVICE_TOKEN_HEADER, create_service_app
from supermimic.settings import ServiceSettings


def test_deployed_profile_refuses_to_start_without_a_token(monkeypatch):
    monkeypatch.delenv("SM_SERVICE_TOKEN", raising=False)
    monkeypatch.setenv("SM_PROFILE", "deployed")
    with pytest.raises(ValidationError, match="SM_SERVICE_TOKEN"):
        ServiceSettings()
    monkeypatch.setenv("SM_SERVICE_TOKEN", "t0ken")
    assert ServiceSettings().service_token == "t0ken"
    monkeypatch.setenv("SM_PROFILE", "production")
    with pytest.raises(ValidationError):  # an unknown profile is an error, not silently local
        ServiceSettings()


def test_local_profile_runs_open_unless_a_token_is_set(monkeypatch):
    monkeypatch.delenv("SM_SERVICE_TOKEN", raising=False)
    monkeypatch.delenv("SM_PROFILE", raising=False)
    assert ServiceSettings().service_token is None and ServiceSettings().profile == "local"


def test_token_guards_every_v1_route_and_leaves_the_probes_open(monkeypatch):
    monkeypatch.setenv("SM_PROFILE", "deployed")
    monkeypatch.setenv("SM_SERVICE_TOKEN", "s3cret")
    router = APIRouter(prefix="/v1")

    @router.post("/work")
    async def work() -> dict:
        return {"done": True}

    with TestClient(create_service_app("probe", ServiceSettings(), None, [router])) as client:
        assert client.post("/v1/work").status_code == 401
        wrong = client.post("/v1/work", headers={SERVICE_TOKEN_HEADER: "s3creT"})
        assert wrong.status_code == 401 and wrong.json()["code"] == "unauthorized"
        assert client.post("/v1/work", headers={SERVICE_TOKEN_HEADER: "s3cret"}).json() == {"done": True}
        assert client.get("/healthz").status_code == 200 and client.get("/metrics").status_code == 200
