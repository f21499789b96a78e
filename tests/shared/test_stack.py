"""The local stack behind `make run`: every service comes up ready, and Ctrl-C leaves no process behind."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import psutil
import pytest
from supermimic.stack import ROOT, SERVICES

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_stack_up_ready_then_ctrl_c_stops_everything(tmp_path) -> None:
    offset = 1500
    # started with SIGINT ignored, as a shell without job control starts a background command (``make test &``): the
    # stack must stop on Ctrl-C all the same (it never did under such a make test)
    # (through an exec that keeps SIG_IGN: a preexec_fn can deadlock the fork of a threaded pytest)
    argv = [sys.executable, "-m", "supermimic.stack", "up", "--run-dir", str(tmp_path), "--redis-port",
            str(free_port()), "--port-offset", str(offset), "--timeout", "150"]
    ignore_then_exec = "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); os.execv(sys.argv[1], sys.argv[1:])"
    proc = subprocess.Popen(
        [sys.executable, "-c", ignore_then_exec, *argv],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    children: list[psutil.Process] = []
    try:
        lines = []
        deadline = time.monotonic() + 170
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "press Ctrl-C" in line or proc.poll() is not None:
                break
        assert "press Ctrl-C" in lines[-1], "".join(lines)
        # keep reading what it prints, so a full pipe never blocks its shutdown
        threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
        for spec in SERVICES:
            r = httpx.get(f"http://127.0.0.1:{spec.port + offset}/readyz", timeout=5)
            assert r.status_code == 200, (spec.name, r.text)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= len(SERVICES) + 1  # the services and redis-server
        # Ctrl-C twice, as an impatient user (or make forwarding its own signal) would
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:  # where is it stuck? (the stack registers faulthandler on SIGUSR1)
            proc.send_signal(signal.SIGUSR1)
            time.sleep(2)
            raise AssertionError("the stack did not stop in 30 s:\n" + "".join(lines[-80:])) from None
        assert rc == 0, "".join(lines[-40:])
        _, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, [p.cmdline() for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
        for child in children:  # never leave a stack behind for the next tests
            with contextlib.suppress(psutil.Error):
                child.kill()
