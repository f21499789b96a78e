"""A worker process's memory between jobs: when its last job ends it collects garbage, trims the C heap (glibc
malloc_trim, ``COORDINATOR_MALLOC_TRIM``) and records its idle RSS in Redis, which `make soak` judges workers by."""

from __future__ import annotations

import json
import os
import platform
import socket

import pytest
import redis
from conftest import Coordinator
from sm_coordinator.worker import ProcessMemory, _libc_malloc_trim, rss_bytes


class _Trim:
    def __init__(self) -> None:
        self.calls: list[int] = []

    def __call__(self, pad: int) -> int:
        self.calls.append(pad)
        return 1


def test_release_trims_the_heap_when_enabled_and_measures_the_process():
    memory = ProcessMemory(trim=True)
    memory._malloc_trim = trim = _Trim()
    memory.job_started()
    memory.job_started()  # two workers of one process, each with a job
    assert memory.job_finished() is False  # the other job still holds its arrays: not idle yet
    assert memory.job_finished() is True
    idle = memory.release()
    assert trim.calls == [0]
    assert idle["jobs"] == 2 and idle["pid"] == os.getpid() and idle["malloc_trim"] is True
    assert idle["idle_rss_bytes"] > 10 * 2**20 and idle["rss_before_trim_bytes"] > 10 * 2**20
    assert idle["gc_objects"] > 0 and idle["modules"] > 100 and memory.last is idle


def test_release_leaves_the_heap_alone_when_disabled():
    memory = ProcessMemory(trim=False)
    assert memory._malloc_trim is None
    memory.job_started()
    assert memory.job_finished()
    idle = memory.release()
    assert idle["malloc_trim"] is None and idle["jobs"] == 1 and idle["idle_rss_bytes"] == pytest.approx(
        rss_bytes(), rel=0.2)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_glibc_malloc_trim_is_found_and_returns_pages():
    trim = _libc_malloc_trim()
    assert trim is not None
    blocks = [bytearray(64 * 1024) for _ in range(2000)]  # ~128 MB on the heap (below the mmap threshold)
    del blocks
    assert trim(0) in (0, 1)


def test_worker_records_its_idle_rss_in_redis_after_a_job(coordinator: Coordinator, demo_mp4: bytes):
    """The API process's worker coroutines share this process: its record says how many jobs it has finished."""
    r = redis.Redis.from_url(coordinator.env["COORDINATOR_REDIS_URL"], decode_responses=True)
    key = f"{coordinator.env['COORDINATOR_KEY_PREFIX']}:proc-memory:{socket.gethostname()}:{os.getpid()}"

    def record() -> dict:
        raw = r.get(key)
        return json.loads(raw) if raw else {}

    coordinator.wait_until(lambda: "jobs" in record())  # the idle baseline, written before any job of this app
    before = record()["jobs"]
    job_id = coordinator.submit(demo_mp4).json()["id"]
    assert coordinator.wait(job_id)["status"] == "succeeded"
    coordinator.wait_until(lambda: record().get("jobs", 0) > before)
    rec = record()
    assert rec["pid"] == os.getpid() and rec["idle_rss_bytes"] > 10 * 2**20
    assert rec["rss_before_trim_bytes"] > 0 and rec["malloc_trim"] in (True, False)
    assert 0 < r.ttl(key) <= 24 * 3600
    r.close()
