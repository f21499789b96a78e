"""`make soak`'s memory target: services on their RSS, workers on the idle RSS they record between jobs."""

from __future__ import annotations

from supermimic.soak import Soak, SoakParams, _markdown


def _soak(minutes: float = 20.0) -> Soak:
    soak = Soak.__new__(Soak)  # the measures only: no stack
    soak.p = SoakParams(minutes=minutes)
    soak.idle = {}
    return soak


def _rec(soak: Soak, name: str, pid: int, jobs: int, t_s: float, mb: float, modules: int = 900) -> None:
    soak.idle[(pid, jobs)] = {"t_s": t_s, "process": name, "pid": pid, "jobs": jobs, "mb": mb,
                              "before_trim_mb": mb * 1.5, "malloc_trim": True, "gc_objects": 1, "modules": modules}


def test_idle_growth_is_from_the_record_in_force_at_half_time_to_the_lifes_last_after_a_first_job():
    soak = _soak()  # half time: 600 s
    _rec(soak, "worker-1", 11, 0, 5, 130.0)  # before any job: the pipeline's lazy imports are not in yet
    _rec(soak, "worker-1", 11, 1, 300, 300.0)
    _rec(soak, "worker-1", 11, 2, 500, 310.0)  # in force at half time
    _rec(soak, "worker-1", 11, 3, 800, 320.0)
    _rec(soak, "worker-1", 11, 4, 1100, 341.0)
    _rec(soak, "worker-1", 12, 1, 1150, 900.0)  # a later, shorter life (one record): not the one judged
    _rec(soak, "worker-2", 21, 0, 5, 130.0)
    _rec(soak, "worker-2", 21, 1, 700, 300.0)
    _rec(soak, "worker-2", 21, 2, 1000, 390.0)  # +30 %: past the target
    growth = soak._idle_growth()
    assert growth["worker-1"] == {"from_mb": 310.0, "to_mb": 341.0, "from_jobs": 2, "to_jobs": 4, "over_s": 600,
                                  "growth_pct": 10.0}
    assert growth["worker-2"]["growth_pct"] == 30.0 and growth["worker-2"]["from_jobs"] == 1
    services = {"planner": {"growth_pct": 25.0}, "robot": {"growth_pct": 1.0}, "redis": {"growth_pct": 40.0},
                "worker-1": {"growth_pct": 200.0}}  # raw worker swings and Redis's records are not judged
    assert soak._over_limit(services, growth) == {"planner": 25.0, "worker-2": 30.0}


def test_records_before_the_worker_has_loaded_its_code_are_not_taken_for_a_baseline():
    soak = _soak()
    _rec(soak, "worker-1", 11, 1, 650, 149.0, modules=700)  # a job cancelled before it ran: no pipeline imports
    _rec(soak, "worker-1", 11, 2, 800, 300.0)  # the first job that ran imported SciPy, OpenCV, Rerun
    _rec(soak, "worker-1", 11, 3, 1100, 306.0)
    assert soak._idle_growth()["worker-1"] == {"from_mb": 300.0, "to_mb": 306.0, "from_jobs": 2, "to_jobs": 3,
                                                "over_s": 300, "growth_pct": 2.0}


def test_a_worker_without_two_idle_records_after_a_job_in_the_second_half_is_not_judged():
    soak = _soak()
    _rec(soak, "worker-1", 11, 0, 5, 130.0)
    _rec(soak, "worker-1", 11, 1, 300, 300.0)
    _rec(soak, "worker-1", 11, 2, 500, 900.0)  # ended before half time
    _rec(soak, "worker-2", 21, 0, 700, 130.0)
    _rec(soak, "worker-2", 21, 1, 900, 300.0)  # one record after a job
    assert soak._idle_growth() == {"worker-1": None, "worker-2": None}
    assert soak._over_limit({}, soak._idle_growth()) == {}


def test_the_markdown_shows_every_idle_record_and_the_target():
    soak = _soak()
    _rec(soak, "worker-1", 11, 1, 300, 300.0)
    _rec(soak, "worker-1", 11, 2, 900, 330.0)
    idle = soak._idle_growth()
    rep = {"minutes": 20.0, "seed": 1, "wall_s": 1.0, "jobs_submitted": 1, "by_status": {}, "failed_by_code": {},
           "jobs_lost": [], "motions": 0, "motions_executed_twice": {}, "sse_streams_with_gaps_or_duplicates": [],
           "bad_uploads": 0, "bad_uploads_not_4xx": [], "chaos_kills": {}, "rss_mb": {}, "rss_growth_second_half": {},
           "worker_idle_rss_growth_second_half": idle, "worker_idle_rss": list(soak.idle.values()),
           "rss_growth_max_pct": 20.0, "rss_over_limit": soak._over_limit({}, idle)}
    text = _markdown(rep)
    assert "+10.0 % (300.0 MB after job 1 to 330.0 MB after job 2, over 600 s)" in text
    assert "pid 11: 300.0 (1, 300 s, 450.0), 330.0 (2, 900 s, 495.0)" in text
    assert "no life with two idle records after a job" in text and text.rstrip().endswith("met")


def test_the_soak_reads_the_workers_idle_records_from_redis(redis_url: str):
    """What a worker writes (ProcessMemory.record) is what the soak reads, matched to its process by pid."""
    import json
    import time
    from types import SimpleNamespace

    import redis

    r = redis.Redis.from_url(redis_url)
    rec = {"host": "h", "pid": 4242, "t": time.time(), "jobs": 3, "idle_rss_bytes": 300 * 2**20,
           "rss_before_trim_bytes": 450 * 2**20, "malloc_trim": True, "gc_objects": 7, "modules": 900}
    r.set("sm:proc-memory:h:4242", json.dumps(rec))
    r.set("sm:proc-memory:h:1", json.dumps({**rec, "pid": 1}))  # not a process of this stack
    r.set("sm:proc-memory:h:2", "{not json")
    soak = _soak()
    soak.wall0 = rec["t"] - 100
    soak.pid_names = {}
    soak.stack = SimpleNamespace(redis_url=redis_url, procs=[("worker-2", SimpleNamespace(pid=4242))])
    soak._sample_idle()
    assert list(soak.idle.values()) == [{"t_s": 100.0, "process": "worker-2", "pid": 4242, "jobs": 3, "mb": 300.0,
                                         "before_trim_mb": 450.0, "malloc_trim": True, "gc_objects": 7,
                                         "modules": 900}]
    r.close()
