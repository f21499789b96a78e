"""Robot-area fixtures: one simulated world and one service app per session (building a world takes seconds)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def world():
    from sm_robot.sim.world import SimWorld

    return SimWorld("meal_prep", seed=1)


@pytest.fixture(scope="session")
def client(tmp_path_factory):
    import time

    from fastapi.testclient import TestClient
    from sm_robot.app import create_app
    from sm_robot.settings import Settings
    from supermimic.service import LEASE_TOKEN_HEADER

    settings = Settings(task="irregular_traversal", seed=0, scoring=True, max_upload_mb=1.0,
                        fence_path=str(tmp_path_factory.mktemp("fence") / "fence.sqlite"),
                        demo_cache=str(tmp_path_factory.mktemp("demos")))
    with TestClient(create_app(settings), headers={LEASE_TOKEN_HEADER: "1"}) as c:  # the tests hold lease 1
        deadline = time.monotonic() + 120
        while c.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, c.get("/readyz").json()
            time.sleep(0.2)
        yield c
