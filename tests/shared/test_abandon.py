"""Work whose caller has gone stops: a client that disconnects, or whose X-Timeout-S passed, does not keep a
service computing (``supermimic.service.run_abandonable`` / ``check_abandoned``)."""

from __future__ import annotations

import socket
import threading
import time

import httpx
import pytest
import uvicorn
from fastapi import APIRouter, Request
from supermimic.service import TIMEOUT_HEADER, check_abandoned, create_service_app, run_abandonable
from supermimic.settings import ServiceSettings

FRAMES, FRAME_S = 200, 0.02  # 4 s of work, one check between frames


class Work:
    def __init__(self) -> None:
        self.done = 0
        self.finished = threading.Event()

    def run(self) -> int:
        try:
            for _ in range(FRAMES):
                check_abandoned()
                time.sleep(FRAME_S)  # one frame of CPU work
                self.done += 1
            return self.done
        finally:
            self.finished.set()


@pytest.fixture
def served():
    work = Work()
    router = APIRouter()

    @router.post("/v1/work")
    async def route(request: Request) -> dict:
        return {"frames": await run_abandonable(request, work.run)}

    app = create_service_app("abandon-test", ServiceSettings(), None, [router])
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error", lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    yield f"http://127.0.0.1:{port}", work
    server.should_exit = True
    thread.join(timeout=10)


def _abandoned(url: str, reason: str) -> float:
    for line in httpx.get(f"{url}/metrics").text.splitlines():
        if line.startswith("supermimic_requests_abandoned_total{") and f'reason="{reason}"' in line:
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_a_client_that_disconnects_mid_way_stops_the_work(served):
    url, work = served
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(f"{url}/v1/work", timeout=0.3)  # the client gives up and closes its connection
    assert work.finished.wait(2.0), "the work went on after its caller left"
    assert work.done < FRAMES // 2, work.done
    assert _abandoned(url, "disconnected") == 1.0


def test_work_past_the_callers_timeout_header_stops_and_says_so(served):
    url, work = served
    t0 = time.monotonic()
    resp = httpx.post(f"{url}/v1/work", headers={TIMEOUT_HEADER: "0.3"}, timeout=10)
    assert resp.status_code == 503 and resp.json()["code"] == "request_abandoned", resp.text
    assert time.monotonic() - t0 < 2.0 and work.done < FRAMES // 2, work.done
    assert _abandoned(url, "deadline") == 1.0


def test_work_whose_caller_waits_finishes(served):
    url, work = served
    resp = httpx.post(f"{url}/v1/work", headers={TIMEOUT_HEADER: "30"}, timeout=30)
    assert resp.status_code == 200 and resp.json() == {"frames": FRAMES}
    assert _abandoned(url, "disconnected") == 0.0 and _abandoned(url, "deadline") == 0.0
