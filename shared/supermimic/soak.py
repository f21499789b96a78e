"""`make soak`: the local stack under a steady stream of jobs while a seeded chaos loop kills its processes.

For a set time (``--minutes``, default 20) it submits a mix of good jobs, jobs it cancels, and bad uploads, and follows
every job's Server-Sent Events (reconnecting with ``Last-Event-ID`` whenever the coordinator goes away). Meanwhile the
chaos loop SIGKILLs a random process at random intervals, the services, the two coordinator worker processes and
Redis (AOF, fsync always), and starts it again; every kill is logged. Then it stops the chaos, lets the jobs drain,
and reports:

- jobs submitted, succeeded, failed (by code), cancelled, and lost (no terminal state after the drain; must be 0);
- motions executed twice for one command id, from the robot's own log (must be 0);
- events missing or duplicated on the SSE streams, against each job's event counter in Redis (must be 0);
- bad uploads that did not get a 4xx, or left a job behind;
- each service's resident memory (RSS) at the start, at half time and at the end, and how often it was restarted;
- each worker process's idle RSS: what it holds with no job in hand. A worker's RSS while it runs a job says how
  big that job is (its demo, imagined video and depth arrays take it from ~130 MB to over 1.5 GB), not whether the
  process leaks, so for workers the growth target is judged on the idle RSS that every worker process records in
  Redis after each job (``sm_coordinator.worker.ProcessMemory``), beside the raw swings.

The memory target: no service's RSS, and no worker's idle RSS, grows by more than ``rss_growth_max_pct`` (20 %) in
the second half of the run (the issue's "from the tenth minute to the end" of a 20-minute soak). Redis's growth is
reported but not judged: it holds every job's record and events for ``COORDINATOR_RETENTION_S``, by design.

Results go to ``results/<time>-soak/`` (``soak.json``, ``soak.md``, ``chaos.jsonl``).
"""

from __future__ import annotations

import argparse
import json
import random
import re
import shutil
import sys
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import redis

from supermimic.client import parse_sse
from supermimic.demos import fetch_demo
from supermimic.stack import ROOT, SERVICES, Stack, ensure_secrets

TERMINAL = {"succeeded", "failed", "cancelled"}
WORKERS = ("worker-1", "worker-2")


@dataclass
class SoakParams:
    minutes: float = 20.0
    seed: int = 0
    submit_every_s: float = 40.0  # mean gap between submissions
    chaos_min_s: float = 25.0  # gap between kills, drawn uniformly
    chaos_max_s: float = 75.0
    down_s: float = 3.0  # how long a killed process stays down
    drain_minutes: float = 15.0
    mix: tuple[float, float, float] = (0.5, 0.25, 0.25)  # good, cancelled, bad upload
    rss_every_s: float = 30.0  # RSS of every process, sampled this often
    min_life_s: float = 300.0  # a process must live this long in the second half for its growth to count
    rss_growth_max_pct: float = 20.0  # the memory target: a service's RSS, a worker's idle RSS, in the second half


@dataclass
class JobWatch:
    """One job as the soak saw it: its SSE events, in arrival order, across reconnects."""

    id: str
    kind: str
    seqs: list[int] = field(default_factory=list)
    status: str | None = None
    code: str | None = None


class Soak:
    def __init__(self, params: SoakParams, out: Path):
        self.p, self.out = params, out
        self.rng = random.Random(params.seed)  # the submissions
        self.chaos_rng = random.Random(params.seed + 1)  # the kills: a sequence of their own, whatever the timing
        local = ensure_secrets(ROOT / ".env")
        self.api_key = local["SUPERMIMIC_API_KEY"]
        run_dir = ROOT / ".run" / "soak"
        for stale in ("redis", "artifacts", "videogen", "robot-fence.json", "logs"):
            path = run_dir / stale
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        self.stack = Stack(run_dir, 6470, "meal_prep", {"COORDINATOR_WORKERS": "0", "COORDINATOR_LEASE_S": "15"},
                           port_offset=700, redis_fsync="always")
        self.jobs: dict[str, JobWatch] = {}
        self.bad: list[dict[str, Any]] = []
        self.chaos: list[dict[str, Any]] = []
        self.restarts: Counter[str] = Counter()
        self.rss: dict[str, dict[str, float | None]] = {}
        self.samples: list[tuple[float, str, int, float]] = []  # (t, process, pid, RSS MB)
        self.pid_names: dict[int, str] = {}  # every pid the stack ran, to its process name
        self.idle: dict[tuple[int, int], dict[str, Any]] = {}  # (pid, jobs done) -> the worker's idle record
        self.stop = threading.Event()
        self.t0 = time.monotonic()
        self.lock = threading.Lock()

    # ------------------------------------------------------------ the run

    def run(self) -> dict[str, Any]:
        self.stack.start(self.api_key)
        try:
            self.stack.wait_ready(300)
            for name in WORKERS:
                self.stack.spawn(name, [sys.executable, "-m", "sm_coordinator", "worker", "--count", "1"])
            self.demo = self._demo()
            self.t0 = time.monotonic()  # the clock starts with the load, not with the stack's start-up
            self.wall0 = time.time()
            self._sample_rss("start")
            chaos = threading.Thread(target=self._chaos, daemon=True)
            chaos.start()
            threading.Thread(target=self._sample_loop, daemon=True).start()
            half = threading.Timer(self.p.minutes * 30, self._sample_rss, args=("half",))
            half.start()
            end = self.t0 + self.p.minutes * 60
            while time.monotonic() < end:
                self._submit_one()
                time.sleep(self.rng.expovariate(1.0 / self.p.submit_every_s))
            self.stop.set()
            chaos.join()
            self._revive()
            self.stop.clear()  # the RSS sampling goes on through the drain (chaos has ended)
            threading.Thread(target=self._sample_loop, daemon=True).start()
            self._drain()
            self._sample_rss("end")
            self._sample_idle()
            return self._report()
        finally:
            self.stop.set()
            self.stack.stop()

    def _demo(self) -> bytes:
        return fetch_demo(self.stack.url("robot"), "meal_prep", 3, token=self.stack.service_token)

    def _http(self) -> httpx.Client:
        return httpx.Client(base_url=self.stack.url("coordinator"), timeout=30,
                            headers={"Authorization": f"Bearer {self.api_key}"})

    # ------------------------------------------------------------ submissions

    def _submit_one(self) -> None:
        good, cancel, _ = self.p.mix
        draw = self.rng.random()
        kind = "good" if draw < good else "cancel" if draw < good + cancel else "bad"
        if kind == "bad":
            self._bad_upload()
            return
        job_id = self._post(self.demo)
        if job_id is None:
            return
        watch = JobWatch(job_id, kind)
        with self.lock:
            self.jobs[job_id] = watch
        threading.Thread(target=self._follow, args=(watch,), daemon=True).start()
        if kind == "cancel":
            delay = self.rng.uniform(1.0, 30.0)
            threading.Timer(delay, self._cancel, args=(job_id,)).start()

    def _post(self, video: bytes) -> str | None:
        """Submit with one Idempotency-Key, retried while the coordinator is down: one job, however many tries."""
        key = uuid.uuid4().hex
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                with self._http() as http:
                    r = http.post("/v1/jobs", data={"setting": "video"}, headers={"Idempotency-Key": key},
                                  files={"video": ("demo.mp4", video, "video/mp4")})
                if r.status_code == 202:
                    return r.json()["id"]
                if r.status_code < 500:
                    self.bad.append({"kind": "good-refused", "status": r.status_code, "body": r.text[:200]})
                    return None
            except httpx.HTTPError:
                pass
            time.sleep(1.0)
        self.bad.append({"kind": "good-never-accepted"})
        return None

    def _bad_upload(self) -> None:
        payload = self.rng.choice([b"", self.demo[: len(self.demo) // 3], b"not a video at all" * 50])
        for _ in range(60):
            try:
                with self._http() as http:
                    r = http.post("/v1/jobs", data={"setting": "video"},
                                  files={"video": ("bad.mp4", payload, "video/mp4")})
                if r.status_code < 500:
                    body = r.json() if r.headers.get("content-type", "").startswith("application/json") else {}
                    self.bad.append({"kind": "bad", "status": r.status_code, "code": body.get("code")})
                    return
            except httpx.HTTPError:
                pass
            time.sleep(1.0)
        self.bad.append({"kind": "bad", "status": None})

    def _cancel(self, job_id: str) -> None:
        for _ in range(60):
            try:
                with self._http() as http:
                    r = http.post(f"/v1/jobs/{job_id}:cancel")
                if r.status_code in (202, 409):  # 409: it had already finished
                    return
            except httpx.HTTPError:
                pass
            time.sleep(1.0)

    def _follow(self, watch: JobWatch) -> None:
        """The job's SSE stream to its end, resuming after the last event seen on every disconnect."""
        last: str | None = None
        while True:
            try:
                headers = {"Last-Event-ID": last} if last else {}
                with self._http() as http, http.stream("GET", f"/v1/jobs/{watch.id}/events", headers=headers,
                                                       timeout=httpx.Timeout(30, read=60)) as resp:
                    if resp.status_code != 200:
                        raise httpx.TransportError(f"HTTP {resp.status_code}")
                    for event in parse_sse(resp.iter_lines()):
                        last = event.get("id", last)
                        data = event["data"]
                        watch.seqs.append(int(data["seq"]))
                        if event.get("event") == "job_finished" and data.get("status") in TERMINAL:
                            watch.status = data["status"]
                            watch.code = (data.get("error") or {}).get("code")
                            return
            except (httpx.HTTPError, ValueError, KeyError):
                pass
            if self.stop.is_set() and time.monotonic() > self._drain_end:
                return
            time.sleep(1.0)

    _drain_end = float("inf")

    # ------------------------------------------------------------ chaos

    def _chaos(self) -> None:
        targets = [s.name for s in SERVICES] + list(WORKERS) + ["redis"]
        while not self.stop.wait(self.chaos_rng.uniform(self.p.chaos_min_s, self.p.chaos_max_s)):
            name = self.chaos_rng.choice(targets)
            t = round(time.monotonic() - self.t0, 1)
            self.stack.kill(name)
            self.stop.wait(self.p.down_s)
            self.stack.restart(name)
            self.restarts[name] += 1
            entry = {"t_s": t, "killed": name, "down_s": self.p.down_s}
            self.chaos.append(entry)
            with (self.out / "chaos.jsonl").open("a") as fh:
                fh.write(json.dumps(entry) + "\n")
            print(f"  [{t:7.1f} s] chaos: killed and restarted {name}", flush=True)

    def _revive(self) -> None:
        for name, proc in list(self.stack.procs):
            if proc.poll() is not None:
                self.stack.restart(name)
        self.stack.wait_ready(300)

    def _drain(self) -> None:
        self._drain_end = time.monotonic() + self.p.drain_minutes * 60
        while time.monotonic() < self._drain_end:
            with self.lock:
                open_jobs = [w for w in self.jobs.values() if w.status is None]
            if not open_jobs:
                return
            time.sleep(2.0)

    # ------------------------------------------------------------ measures

    def _sample_rss(self, when: str) -> None:
        for name, proc in self.stack.procs:
            self.rss.setdefault(name, {})[when] = _rss_mb(proc.pid)

    def _sample_loop(self) -> None:
        while not self.stop.wait(self.p.rss_every_s):
            t = time.monotonic() - self.t0
            for name, proc in list(self.stack.procs):
                rss = _rss_mb(proc.pid)
                if rss is not None:
                    self.samples.append((t, name, proc.pid, rss))
            self._sample_idle()

    def _sample_idle(self) -> None:
        """The worker processes' idle-memory records in Redis (one per process, rewritten after each of its jobs)."""
        for name, proc in list(self.stack.procs):
            self.pid_names[proc.pid] = name
        try:
            r = redis.Redis.from_url(self.stack.redis_url, decode_responses=True, socket_timeout=5)
            try:
                keys = list(r.scan_iter("sm:proc-memory:*", count=100))
                found = [v for v in r.mget(keys) if v] if keys else []
            finally:
                r.close()
        except (redis.RedisError, OSError):
            return  # Redis is down (chaos): the records are still there at the next sample (AOF)
        for raw in found:
            try:
                rec = json.loads(raw)
                process = self.pid_names.get(int(rec["pid"]))
                if process is None or rec.get("idle_rss_bytes") is None:
                    continue  # not a process of this stack (the API process runs no worker here)
                self.idle.setdefault((int(rec["pid"]), int(rec["jobs"])), {
                    "t_s": round(float(rec["t"]) - self.wall0, 1), "process": process, "pid": int(rec["pid"]),
                    "jobs": int(rec["jobs"]), "mb": round(rec["idle_rss_bytes"] / 2**20, 1),
                    "before_trim_mb": round(rec["rss_before_trim_bytes"] / 2**20, 1)
                    if rec.get("rss_before_trim_bytes") else None,
                    "malloc_trim": rec.get("malloc_trim"), "gc_objects": rec.get("gc_objects"),
                    "modules": rec.get("modules")})
            except (KeyError, TypeError, ValueError):
                continue  # not a record this soak understands

    def _idle_growth(self) -> dict[str, dict[str, float] | None]:
        """Idle-RSS growth of each worker process in the second half of the run, once it has loaded its code: a
        life's records count from the first job on, and from the first record with as many modules loaded as its
        last one (the pipeline imports SciPy, OpenCV and Rerun in the first job that gets that far: code, not
        growth; a job cancelled before it ran loads none). From the record in force at half time (the last one
        before it, else the first after it) to the life's last record, for the life that spans the longest such
        stretch. None when no life had two such records reaching into the second half."""
        half = self.p.minutes * 30
        out: dict[str, dict[str, float] | None] = {}
        for name in sorted({rec["process"] for rec in self.idle.values()}):
            best: tuple[float, dict[str, Any], dict[str, Any]] | None = None
            for pid in {rec["pid"] for rec in self.idle.values() if rec["process"] == name}:
                life = sorted((rec for rec in self.idle.values() if rec["pid"] == pid and rec["jobs"] >= 1),
                              key=lambda rec: rec["jobs"])
                if life and life[-1].get("modules") is not None:  # its code loaded: as many modules as at its end
                    life = [rec for rec in life if (rec.get("modules") or 0) >= life[-1]["modules"]]
                if len(life) < 2 or life[-1]["t_s"] < half:
                    continue
                before = [rec for rec in life[:-1] if rec["t_s"] <= half]
                start = before[-1] if before else life[0]
                span = life[-1]["t_s"] - start["t_s"]
                if best is None or span > best[0]:
                    best = (span, start, life[-1])
            if best is None:
                out[name] = None
                continue
            span, start, last = best
            out[name] = {"from_mb": start["mb"], "to_mb": last["mb"], "from_jobs": start["jobs"],
                         "to_jobs": last["jobs"], "over_s": round(span),
                         "growth_pct": round(100.0 * (last["mb"] - start["mb"]) / start["mb"], 1)}
        return out

    def _over_limit(self, growth: dict[str, Any], idle: dict[str, Any]) -> dict[str, float]:
        """Processes past the memory target: the services on their RSS, the workers on their idle RSS."""
        judged = {**{n: g for n, g in growth.items() if n not in WORKERS and n != "redis"},
                  **{n: idle.get(n) for n in WORKERS}}
        return {n: g["growth_pct"] for n, g in judged.items() if g and g["growth_pct"] > self.p.rss_growth_max_pct}

    def _growth(self) -> dict[str, dict[str, float] | None]:
        """RSS growth of each process's longest life in the second half of the run (a restart starts a new life),
        from that life's midpoint to its end, so its warm-up (models loaded, first job) is not taken for growth.
        None when no life there lasted ``min_life_s``."""
        half = self.p.minutes * 30
        out: dict[str, dict[str, float] | None] = {}
        for name in {n for _, n, _, _ in self.samples}:
            lives: dict[int, list[tuple[float, float]]] = {}
            for t, n, pid, rss in self.samples:
                if n == name and t >= half:
                    lives.setdefault(pid, []).append((t, rss))
            best = max(lives.values(), key=lambda life: life[-1][0] - life[0][0], default=[])
            span = best[-1][0] - best[0][0] if best else 0.0
            if span < self.p.min_life_s:
                out[name] = None
                continue
            mid = next(sample for sample in best if sample[0] >= best[0][0] + span / 2)
            out[name] = {"from_mb": mid[1], "to_mb": best[-1][1], "over_s": round(best[-1][0] - mid[0]),
                         "life_s": round(span), "growth_pct": round(100.0 * (best[-1][1] - mid[1]) / mid[1], 1)}
        return out

    def _report(self) -> dict[str, Any]:
        r = redis.Redis.from_url(self.stack.redis_url, decode_responses=True)
        statuses: Counter[str] = Counter()
        codes: Counter[str] = Counter()
        lost, sse_bad = [], []
        with self._http() as http:
            for watch in self.jobs.values():
                job = http.get(f"/v1/jobs/{watch.id}").json()
                statuses[job["status"]] += 1
                if job["status"] not in TERMINAL:
                    lost.append(watch.id)
                elif job["status"] == "failed":
                    codes[(job.get("error") or {}).get("code", "?")] += 1
                count = int(r.get(f"sm:seq:{watch.id}") or 0)
                dupes = len(watch.seqs) - len(set(watch.seqs))
                missing = sorted(set(range(1, count + 1)) - set(watch.seqs))
                if dupes or missing:
                    sse_bad.append({"job": watch.id, "duplicated": dupes, "missing": missing[:20], "events": count})
        motions = _motions(self.stack.run_dir / "logs" / "robot.log")
        twice = {cid: n for cid, n in motions.items() if n > 1}
        growth, idle_growth = self._growth(), self._idle_growth()
        report = {
            "minutes": self.p.minutes, "seed": self.p.seed, "wall_s": round(time.monotonic() - self.t0, 1),
            "jobs_submitted": len(self.jobs), "by_status": dict(statuses), "failed_by_code": dict(codes),
            "jobs_lost": lost, "bad_uploads": len([b for b in self.bad if b["kind"] == "bad"]),
            "bad_uploads_not_4xx": [b for b in self.bad if b["kind"] == "bad" and not (400 <= (b["status"] or 0) < 500)],
            "good_submissions_refused": [b for b in self.bad if b["kind"] != "bad"],
            "motions": sum(motions.values()), "motions_executed_twice": twice,
            "sse_streams_with_gaps_or_duplicates": sse_bad, "chaos_kills": dict(self.restarts),
            "rss_mb": self.rss, "rss_growth_second_half": growth,
            "worker_idle_rss_growth_second_half": idle_growth,
            "rss_growth_max_pct": self.p.rss_growth_max_pct,
            "rss_over_limit": self._over_limit(growth, idle_growth),
            "worker_idle_rss": sorted(self.idle.values(), key=lambda rec: (rec["process"], rec["t_s"])),
            "rss_samples": [{"t_s": round(t, 1), "process": n, "pid": pid, "mb": mb} for t, n, pid, mb in self.samples],
        }
        (self.out / "soak.json").write_text(json.dumps(report, indent=2))
        (self.out / "soak.md").write_text(_markdown(report))
        return report


def _rss_mb(pid: int) -> float | None:
    try:
        match = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    except OSError:
        return None
    return round(int(match.group(1)) / 1024, 1) if match else None


def _motions(log: Path) -> Counter[str]:
    """Motions the robot started, per command id, from its structured log (across its restarts)."""
    seen: Counter[str] = Counter()
    if not log.exists():
        return seen
    for line in log.read_text(errors="replace").splitlines():
        if '"motion started"' in line:
            try:
                seen[json.loads(line)["command_id"]] += 1
            except (ValueError, KeyError):
                continue
    return seen


def _markdown(rep: dict[str, Any]) -> str:
    lines = [f"# Soak: {rep['minutes']} min, seed {rep['seed']} ({rep['wall_s']} s with the drain)", "",
             f"- jobs submitted: {rep['jobs_submitted']}; by status: {rep['by_status']}",
             f"- failed, by code: {rep['failed_by_code']}",
             f"- lost (no terminal state): {len(rep['jobs_lost'])}",
             f"- motions: {rep['motions']}; executed twice for one command id: {len(rep['motions_executed_twice'])}",
             f"- SSE streams with missing or duplicated events: {len(rep['sse_streams_with_gaps_or_duplicates'])}",
             f"- bad uploads: {rep['bad_uploads']}; answered other than 4xx: {len(rep['bad_uploads_not_4xx'])}",
             f"- chaos kills: {rep['chaos_kills']}", "",
             "RSS of each process (a restarted process starts again from its own start-up):", "",
             "| process | RSS start (MB) | half time | end | restarts | growth in the second half (longest life) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, rss in rep["rss_mb"].items():
        g = rep["rss_growth_second_half"].get(name)
        shown = f"{g['growth_pct']:+.1f} % ({g['from_mb']} to {g['to_mb']} MB, the last {g['over_s']} s of a " \
            f"{g['life_s']} s life)" if g else "no life long enough"
        lines.append(f"| {name} | {rss.get('start')} | {rss.get('half')} | {rss.get('end')} | "
                     f"{rep['chaos_kills'].get(name, 0)} | {shown} |")
    lines += ["", "Idle RSS of each worker process (recorded by the worker when it holds no job, after its garbage "
              "collection and heap trim; a restart starts a new life):", "",
              "| worker | idle-RSS growth in the second half (after a first job) | idle records: MB (jobs done, "
              "t in s, RSS before the trim) |", "| --- | --- | --- |"]
    for name in WORKERS:
        g = rep["worker_idle_rss_growth_second_half"].get(name)
        shown = f"{g['growth_pct']:+.1f} % ({g['from_mb']} MB after job {g['from_jobs']} to {g['to_mb']} MB after " \
            f"job {g['to_jobs']}, over {g['over_s']} s)" if g else "no life with two idle records after a job"
        lives: dict[int, list[str]] = {}
        for rec in rep["worker_idle_rss"]:
            if rec["process"] == name:
                lives.setdefault(rec["pid"], []).append(
                    f"{rec['mb']} ({rec['jobs']}, {rec['t_s']:.0f} s, {rec['before_trim_mb']})")
        records = "; ".join(f"pid {pid}: " + ", ".join(recs) for pid, recs in lives.items()) or "none"
        lines.append(f"| {name} | {shown} | {records} |")
    over = rep["rss_over_limit"]
    lines += ["", f"Memory target (services' RSS and workers' idle RSS grow at most {rep['rss_growth_max_pct']} % in "
              f"the second half; Redis not judged): " + (f"missed by {over}" if over else "met")]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m supermimic.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=SoakParams.minutes)
    parser.add_argument("--seed", type=int, default=SoakParams.seed)
    parser.add_argument("--drain-minutes", type=float, default=SoakParams.drain_minutes)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    out = args.out or ROOT / "results" / f"{time.strftime('%Y%m%d-%H%M%S')}-soak"
    out.mkdir(parents=True, exist_ok=True)
    params = SoakParams(minutes=args.minutes, seed=args.seed, drain_minutes=args.drain_minutes)
    report = Soak(params, out).run()
    print((out / "soak.md").read_text())
    ok = report["jobs_submitted"] > 0 and not report["jobs_lost"] and not report["motions_executed_twice"] and \
        not report["sse_streams_with_gaps_or_duplicates"] and not report["bad_uploads_not_4xx"] and \
        not report["rss_over_limit"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
