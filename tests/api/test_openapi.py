"""Each service's OpenAPI document says what it does: Schemathesis, with every check, over all five services of a
real stack (token on, Redis with a password), bounded in examples and time, must find nothing.

The run is seeded, so a failure reproduces; its report names the check, the operation and a curl command.
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from supermimic.service import SERVICE_TOKEN_HEADER
from supermimic.stack import Stack

pytestmark = pytest.mark.slow

CONFIG = Path(__file__).with_name("schemathesis.toml")
API_KEY = "schemathesis-key"
SEED = 20261215
# Seconds of generation per service (coverage and fuzzing phases; videogen's and the coordinator's stateful phase
# too). Measured on two cores: at 15 s each service's every operation is reached and every phase completes, with
# 300-1300 cases per service; doubling the budget adds cases, not operations or phases.
BUDGET_S = {"planner": 15, "videogen": 15, "perception": 15, "robot": 15, "coordinator": 20}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory):
    run_dir = tmp_path_factory.mktemp("st-stack")
    # ROBOT_SCORING serves /v1/sim/evaluation, so that route is tested too.
    s = Stack(run_dir, free_port(), "meal_prep", {"ROBOT_SCORING": "true", "COORDINATOR_WORKERS": "1"},
              port_offset=2000)
    s.start(f"tester={API_KEY}")
    try:
        s.wait_ready(240)
        yield s
    finally:
        s.stop()


@pytest.mark.parametrize("service", list(BUDGET_S))
def test_the_openapi_document_matches_what_the_service_does(stack: Stack, service: str, tmp_path: Path) -> None:
    exe = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    assert exe, "schemathesis is not installed: run `make setup`"
    cmd = [exe, "--config-file", str(CONFIG), "run", f"{stack.url(service)}/openapi.json", "--checks", "all",
           "--seed", str(SEED), "--generation-deterministic", "--max-time", str(BUDGET_S[service]),
           "--request-timeout", "150",  # a first demo render (POST /v1/demos) takes up to a minute
           "-H", f"{SERVICE_TOKEN_HEADER}: {stack.service_token}", "-H", f"Authorization: Bearer {API_KEY}",
           "--report", "junit", "--report-dir", str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    report = out.stdout + out.stderr
    assert out.returncode == 0, f"schemathesis found problems in {service}:\n{report[-8000:]}"
    tested = re.search(r"Tested: (\d+)", report)
    assert tested and int(tested.group(1)) >= 5, report[-2000:]  # it reached the service's operations
    assert re.search(r"(\d+) generated, \1 passed", report), report[-2000:]
