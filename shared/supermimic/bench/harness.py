"""Runs benchmark trials against a running stack through its public APIs.

Each trial: reset the simulator with the trial seed, render the demo of the analogous scene from a different seed
(the robot renders it and caches it per seed), submit the job to the coordinator, wait for it, then score every subtask with the simulator's
evaluation endpoint. Only this scorer reads that endpoint; the pipeline never does.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import httpx

from supermimic.bench.scoring import Trial, knocks
from supermimic.demos import fetch_demo
from supermimic.service import SERVICE_TOKEN_HEADER

TERMINAL = {"succeeded", "failed", "cancelled"}
VLM_SETTINGS = {"short_language", "video_constraints", "skill_generalization"}

# What a user of each setting would say, per task (used only for the settings that take language).
INSTRUCTIONS = {
    "short_language": "Do the same task as in the demonstration: put each object where it belongs.",
    "video_constraints": "Do as in the video, but put everything into the first container instead.",
    "skill_generalization": "Apply the skill shown in the video to the objects on this table.",
}


@dataclass
class Lane:
    """One independent stack: a coordinator and the robot (simulator) it drives."""

    coordinator_url: str
    robot_url: str
    api_key: str
    service_token: str | None = None  # the scorer resets and reads the simulator through the robot's internal API

    def robot_headers(self) -> dict[str, str]:
        return {SERVICE_TOKEN_HEADER: self.service_token} if self.service_token else {}


@dataclass
class TrialSpec:
    task: str
    task_ref: str  # name of a built-in task, or a path to a task file the robot service can read
    setting: str
    ablation: str | None
    seed: int
    demo_seed: int


def demo_for(lane: Lane, task_ref: str, demo_seed: int) -> bytes:
    """The MP4 of the task's demo from ``demo_seed``, rendered by the lane's simulated robot (``POST /v1/demos``),
    which caches it per seed: only the first trial of a seed waits for the render."""
    return fetch_demo(lane.robot_url, task_ref, demo_seed, token=lane.service_token)


def job_events(http: httpx.Client, lane: Lane, job_id: str, headers: dict[str, str]) -> list[dict]:
    """A finished job's whole event stream."""
    from supermimic.client import parse_sse

    with http.stream("GET", f"{lane.coordinator_url}/v1/jobs/{job_id}/events", headers=headers) as resp:
        if resp.status_code >= 400:
            return []
        return list(parse_sse(resp.iter_lines()))


def stage_seconds(events: list[dict]) -> dict[str, float]:
    """Seconds per pipeline stage (watch, plan, every subtask stage, ...) summed from a job's events."""
    out: dict[str, float] = {}
    for ev in events:
        if ev.get("event") == "stage_finished":
            d = ev["data"]
            out[d["stage"]] = round(out.get(d["stage"], 0.0) + float(d["seconds"]), 3)
    return out


def attempt_done(job_id: str, motions: list[dict]) -> list[tuple[tuple[int, int], bool]]:
    """((step, attempt), the scorer says the step is done after it) for each of the job's motions, in order (command id
    ``{job}:{step}:{attempt}``): the motion advanced the task, or it is a retry of a step that an earlier attempt
    already advanced (the verifier failed a done step) and everything that attempt achieved still holds, nothing
    undone. Such a retry advances nothing, since the step held before it, yet a verifier passing it passed a step
    that is done: not a false success."""
    gained: dict[int, set[int]] = {}
    before: set[int] = set()
    out = []
    for m in motions:
        achieved = set(m.get("achieved") or [])
        job, _, rest = str(m.get("command_id", "")).partition(":")
        step, _, attempt = rest.partition(":")
        if job == job_id and step.isdigit() and attempt.isdigit():
            s = int(step)
            if m["advanced"]:
                gained[s] = achieved - before
            done = bool(m["advanced"]) or (s in gained and gained[s] <= achieved and before <= achieved)
            out.append(((s, int(attempt)), done))
        before = achieved
    return out


def verifier_verdicts(job_id: str, events: list[dict], motions: list[dict]) -> list[tuple[bool, bool]]:
    """(verifier passed, the scorer says the step is done after the motion: ``attempt_done``) for every executed
    attempt of the job: the verifier's verdict is the subtask event that closed that attempt."""
    verdict: dict[tuple[int, int], bool] = {}
    for ev in events:
        d = ev.get("data") or {}
        if ev.get("event") == "subtask" and d.get("status") in ("succeeded", "failed", "pending") and \
                d.get("closes_attempt", True):  # not: a step a later motion undid, or given up unmatched
            verdict[(int(d["step"]), int(d["attempts"]))] = d["status"] == "succeeded"
    return [(verdict[k], done) for k, done in attempt_done(job_id, motions) if k in verdict]


def rejudge_verdicts(job_id: str, verdicts: list[tuple[bool, bool]], motions: list[dict]) -> list[tuple[bool, bool]]:
    """A per-trial log's (verdict, truth) pairs with the truth taken again by ``attempt_done``'s rules. The pairs were
    stored in the order of the job's motions; when their counts differ (an attempt without a verdict) the log's own
    pairs stand."""
    done = attempt_done(job_id, motions)
    if len(done) != len(verdicts):
        return verdicts
    return [(bool(v), d) for (v, _), (_, d) in zip(verdicts, done, strict=True)]


def run_trial(lane: Lane, spec: TrialSpec, log_dir: Path, timeout_s: float = 900.0) -> Trial:
    headers = {"Authorization": f"Bearer {lane.api_key}"}
    files = {}
    if spec.setting != "short_language" and spec.ablation != "no_hit":
        # rendered once per seed and cached by the robot: the first render is not part of the trial's wall time
        video = demo_for(lane, spec.task_ref, spec.demo_seed)
        files["video"] = (f"demo_seed{spec.demo_seed}.mp4", video, "video/mp4")
    t0 = time.monotonic()
    with httpx.Client(timeout=60.0) as http:
        r = http.post(f"{lane.robot_url}/v1/reset", json={"task": spec.task_ref, "seed": spec.seed, "scene": "robot"},
                      headers=lane.robot_headers())
        r.raise_for_status()
        data = {"setting": spec.setting, "options": json.dumps({"seed": spec.seed})}
        if spec.ablation:
            data["ablation"] = spec.ablation
        instruction = INSTRUCTIONS.get(spec.setting) or (INSTRUCTIONS["short_language"] if spec.ablation == "no_hit" else None)
        if instruction:
            data["instruction"] = instruction
        r = http.post(f"{lane.coordinator_url}/v1/jobs", headers=headers, data=data, files=files or None)
        if r.status_code >= 400:
            body = r.json() if r.headers.get("content-type", "").startswith("application/json") else {}
            evaluation = http.get(f"{lane.robot_url}/v1/sim/evaluation", headers=lane.robot_headers()).json()
            return Trial(spec.task, spec.setting, spec.ablation, spec.seed,
                         [False] * len(evaluation["subtasks"]), "rejected", "plan", body.get("code"), time.monotonic() - t0)
        job = r.json()
        while job["status"] not in TERMINAL:
            if time.monotonic() - t0 > timeout_s:
                http.post(f"{lane.coordinator_url}/v1/jobs/{job['id']}:cancel", headers=headers)
                break
            time.sleep(1.0)
            job = http.get(f"{lane.coordinator_url}/v1/jobs/{job['id']}", headers=headers).json()
        evaluation = http.get(f"{lane.robot_url}/v1/sim/evaluation", headers=lane.robot_headers()).json()
        wall_s = time.monotonic() - t0
        events = job_events(http, lane, job["id"], headers) if job["status"] in TERMINAL else []
    verdicts = [bool(s["success"]) for s in evaluation["subtasks"]]
    err = job.get("error") or {}
    stage = failure_stage(job, verdicts)
    trial = Trial(spec.task, spec.setting, spec.ablation, spec.seed, verdicts, job["status"], stage, err.get("code"),
                  wall_s, stage_seconds(events), verifier_verdicts(job["id"], events, evaluation.get("motions", [])),
                  list(evaluation.get("displaced", [])), list(evaluation.get("off_table", [])),
                  knocks(evaluation.get("motions", [])))
    log_dir.mkdir(parents=True, exist_ok=True)
    name = f"{spec.task}-{spec.setting}-{spec.ablation or 'full'}-{spec.seed}.json"
    (log_dir / name).write_text(json.dumps({"trial": asdict(trial), "job": job, "evaluation": evaluation}, indent=1))
    return trial


# the job's own verdict that some step was not done: the blame lies with the step records, not the verdict's stage
OUTCOME_CODES = {"subtasks_failed", "plan_incomplete"}
# the coordinator's subtask reasons begin with the paper's category ("planning failure: ...")
_REASON_STAGE = {"planning failure": "plan", "prediction failure": "trajectory", "execution failure": "execute"}


def failure_stage(job: dict, verdicts: list[bool]) -> str | None:
    """The stage to blame for a trial the scorer failed (None when it succeeded), from the job record only:
    the job's error stage; ``abstract`` when the plan parsed from the demo has fewer steps than the task (a step
    never planned); else the category of the first failed subtask record's reason; ``verify`` when the job believed
    every subtask succeeded (its verifier passed an outcome the scorer did not)."""
    if all(verdicts):
        return None
    err = job.get("error") or {}
    if err.get("code") == "plan_incomplete":
        return "abstract"
    if err.get("stage") and err.get("code") not in OUTCOME_CODES:
        return str(err["stage"])
    planned = (job.get("result") or {}).get("M")
    if planned is not None and planned < len(verdicts):
        return "abstract"
    for rec in job.get("subtasks", []):
        if rec.get("status") not in ("succeeded", None):
            reason = rec.get("reason") or ""
            for prefix, stage in _REASON_STAGE.items():
                if reason.startswith(prefix):
                    return stage
            return "execute"
    return "verify" if job.get("subtasks") else "plan"
