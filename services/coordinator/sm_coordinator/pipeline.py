"""The paper's loop (docs/architecture.md, "One job, as data flows"): watch the demo, then plan–imagine–execute–verify.

Every stage is one function that calls one service through ``JobContext.stage``, so its output is checkpointed and a
reclaimed job replays from the checkpoints instead of calling the services again. The loop's state (``LoopState``:
verified steps, attempts, replans, ...) is checkpointed as one object after every iteration, so a reclaimed job resumes
at the iteration it was in, and that iteration's stages replay from their own checkpoints.
"""

from __future__ import annotations

import asyncio
import importlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel
from supermimic import codec
from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    DemoFrame,
    DepthRequest,
    DepthVideo,
    ExecuteCommand,
    ExecuteResult,
    Generation,
    GenerationHints,
    GenerationRequest,
    GraspCandidate,
    GraspsRequest,
    GraspsResponse,
    HandsRequest,
    JobError,
    JobPublic,
    JobResult,
    KeptRequest,
    KeptResult,
    KeptStep,
    Keyframes,
    KeyframesRequest,
    MaskRLE,
    ObjectsRequest,
    ObjectsResponse,
    Observation,
    PlanCoverage,
    PlanRequest,
    PlanResponse,
    SafetyLimits,
    SceneObject,
    SelectGraspRequest,
    SelectGraspResponse,
    Subtask,
    SubtaskRecord,
    Track2D,
    TrackRequest,
    VerifyCheck,
    VerifyRequest,
    VerifyResult,
    Video,
    WristTrack,
)
from supermimic.contracts.errors import (
    Category,
    CommonCode,
    CoordinatorCode,
    TrajectoryError,
    UnmatchedDetails,
    meaning,
)

from . import evidence
from .context import JobCancelled, JobContext, JobFailed

DEMO_SHARE = 10.0  # percent of the progress bar the demo parsing takes; the subtasks share the rest


class ImaginedVideo(BaseModel):
    """Checkpoint of the imagine stage: where the lossless frames are stored, not the frames themselves."""

    artifact: str
    fps: float
    generation_id: str


class TrajectoryOutcome(BaseModel):
    command: ExecuteCommand | None = None
    error_code: str | None = None
    message: str = ""


class Attempt(BaseModel):
    """How one attempt at a subtask ended."""

    success: bool
    reason: str
    executed: bool = False
    object_after: SceneObject | None = None  # the target as re-found after the motion, when verified
    execution: ExecuteResult | None = None  # the robot's report of the motion, when it moved
    checks: list[VerifyCheck] = []  # the verifier's evidence


# ================================================================ the loop's state

MAX_ITERATIONS = 1000  # a bound on the loop, far above max_replans + the plan's length


class SceneKeys(BaseModel):
    """Checkpoint keys of one observation and its segmentation."""

    observation: str
    objects: str


@dataclass(frozen=True)
class AttemptId:
    """One attempt at a plan step: every checkpoint key, seed and command id of the attempt is made here."""

    step: int
    attempt: int

    @property
    def key(self) -> str:
        return f"s{self.step}a{self.attempt}"

    def seed(self, base: int) -> int:
        """The imagination's seed: another one per attempt, so a retry imagines another future."""
        return base + self.attempt

    def command_id(self, job_id: str) -> str:
        """Fences execution: the robot runs an id at most once."""
        return f"{job_id}:{self.step}:{self.attempt}"

    @property
    def after(self) -> SceneKeys:
        return SceneKeys(observation=f"{self.key}-after", objects=f"{self.key}-after-obj")


class StepResult(BaseModel):
    """What a verified step left, for ``recheck_done``: the observation it shows in (``shown_in``, a checkpoint key)
    and the region of it where it lies (the target's segment, or its destination's when the target was not segmented
    on its own); and how it was verified: the observation before its attempt, the subtask on that observation's
    segmentation, and the robot's report of its motion."""

    shown_in: str
    region: MaskRLE
    before: SceneKeys
    subtask: Subtask
    execution: ExecuteResult | None = None


def first_scene(iteration: int) -> SceneKeys:
    """The keys of a fresh observation at ``iteration`` (the first one, before anything moved)."""
    return SceneKeys(observation=f"it{iteration}-obs", objects=f"it{iteration}-obj")


def plan_key(iteration: int) -> str:
    return f"it{iteration}"


class LoopState(BaseModel):
    """The plan–imagine–execute–verify loop between two iterations. It is checkpointed as one object after every
    iteration, so a reclaimed job resumes at the iteration it was in; the stages of that iteration replay from their
    own checkpoints."""

    iteration: int = 0
    verified: list[int] = []  # plan steps verified done, in order
    abandoned: list[int] = []  # plan steps given up (attempts ran out, or nothing in view matches them)
    attempts: dict[int, int] = {}  # plan step -> attempts made
    replans: int = 0  # failed attempts so far
    M: int | None = None  # steps in the plan, once planned
    memory: dict[str, list[float]] = {}  # baseline ref -> where it was last seen: receptacles stay, objects move
    results: dict[int, StepResult] = {}  # verified step -> where its result showed, checked by ``recheck_done``
    scene: SceneKeys | None = None  # the observation the next plan starts from (None: observe anew)

    @property
    def finished(self) -> list[int]:
        return self.verified + self.abandoned


LOOP_KEY = "loop"


# ================================================================ the job


async def run_job(ctx: JobContext) -> JobResult:
    """The paper's loop: watch the demo, then plan -> imagine -> execute -> verify until the plan is done."""
    opts, ablation = ctx.options, ctx.job.ablation
    # 1. Watch (HIT): the wrist track, keyframes and the baseline plan; the robot's safety limits.
    baseline = await watch_demo(ctx)
    limits = await ctx.stage("limits", "observe", SafetyLimits, lambda: ctx.call("robot", "GET", "/v1/limits", None, SafetyLimits))
    state = await ctx.load_state(LOOP_KEY, LoopState) or LoopState()
    queries = object_queries(baseline)
    while state.iteration < MAX_ITERATIONS:
        # 2. Observe: the scene the plan starts from (after an attempt, that attempt's own after-observation).
        scene = state.scene or first_scene(state.iteration)
        before = await observe(ctx, scene.observation)
        objects = await segment(ctx, scene.objects, before, queries=queries)
        # 3. Plan the steps not yet finished on this observation; a step nothing in view matches is given up.
        try:
            plan = await plan_subtasks(ctx, plan_key(state.iteration), baseline, before, objects, state.finished,
                                       state.memory)
        except JobFailed as exc:
            await give_up_unmatched(ctx, state, baseline, exc)
            state.iteration += 1
            state.scene = scene
            await ctx.save_state(LOOP_KEY, state)
            continue
        if state.M is None:
            state.M = len(baseline.steps) if baseline is not None else len(plan.subtasks)
            await _init_records(ctx, plan.subtasks, state.M)
        if not plan.subtasks or len(state.finished) >= state.M:
            break
        remember(state.memory, baseline, plan.subtasks, objects)
        # 4. The plan's first subtask (scene ids change between segmentations: always the fresh plan's first):
        #    imagine -> track -> depth -> grasp -> trajectory -> execute -> observe -> verify.
        sub = plan.subtasks[0]
        step = sub.step if sub.step is not None else len(state.finished)
        state.attempts[step] = state.attempts.get(step, 0) + 1
        aid = AttemptId(step, state.attempts[step])
        await _record_subtask(ctx, step, sub, status="running", attempts=aid.attempt)
        timings: dict[str, float] = {}
        # what the plan brings to the same receptacle later: this object is set down so as to leave room for it
        room_for = [s.obj for s in plan.subtasks[1:] if s.loc == sub.loc]
        outcome, after = await attempt_subtask(ctx, aid, sub, before, objects, limits, timings, ablation,
                                               room_for=room_for, queries=queries)
        await ctx.recording.attempt(await evidence.publish_attempt(ctx, aid, sub, scene.observation, outcome, timings))
        # 5. Decide: the next subtask, another attempt at this one, or give it up.
        if outcome.success:
            state.verified.append(step)
            shown = outcome.object_after or _find(objects, sub.loc)
            if shown is not None:
                state.results[step] = StepResult(shown_in=aid.after.observation, region=shown.mask, before=scene,
                                                 subtask=sub, execution=outcome.execution)
            if baseline is not None and outcome.object_after is not None and sub.step is not None:
                state.memory[baseline.refs(sub.step)[0]] = list(outcome.object_after.centroid)
        elif aid.attempt >= opts.max_attempts_per_subtask:
            state.abandoned.append(step)
        status = "succeeded" if outcome.success else ("failed" if step in state.abandoned else "pending")
        await _record_subtask(ctx, step, sub, status=status, attempts=aid.attempt, timings=timings,
                              reason=outcome.reason, checks=outcome.checks)
        # 5b. The motion may have undone an earlier step (the block carried off with the cube gripped on it).
        if after is not None:
            await recheck_done(ctx, aid, state, baseline, opts.max_attempts_per_subtask, queries)
        await ctx.progress(DEMO_SHARE + (100 - DEMO_SHARE) * len(state.finished) / max(state.M, 1), 100.0,
                           f"subtask {step}: {outcome.reason}")
        state.iteration += 1
        state.scene = aid.after if after is not None else scene  # plan again from the newest observation
        if not outcome.success:
            state.replans += 1
            await ctx.update(lambda j, r=state.replans: setattr(j, "replans", r))
        await ctx.save_state(LOOP_KEY, state)
        if state.replans > opts.max_replans:
            break
    await _close_records(ctx)
    # 6. The honest outcome: succeeded only when every step was verified and the plan covers the demo.
    return judge_outcome(ctx.job, baseline, state.verified, state.M or 0)


def watched_steps(state: LoopState, baseline: BaselinePlan | None, step: int) -> list[int]:
    """The verified steps whose results must still hold after an attempt at ``step``: all but that one, and but those
    whose object a later plan step has been attempted on since (an object moved twice leaves its first place by
    design). Without a baseline plan the steps' objects have no identity across segmentations: none is watched."""
    if baseline is None:
        return []
    obj = {k: baseline.refs(k)[0] for k in range(len(baseline.steps))}
    return [s for s in state.verified if s != step and s in state.results and s in obj
            and not any(t > s and obj.get(t) == obj[s] for t in state.attempts)]


async def recheck_done(ctx: JobContext, aid: AttemptId, state: LoopState, baseline: BaselinePlan | None,
                       max_attempts: int, queries: list[str] | None) -> None:
    """Each watched step (``watched_steps``) is checked still done on this attempt's after-observation. The
    planner's ``still-done`` compares the depth where its result lay, in the observation it showed in, with now; where
    that fell away, the step is verified again on now (its own before-observation, subtask and motion report), since a
    thing knocked over in its bin is still in its bin. One the verifier no longer passes goes back to pending, to be
    planned again, or is given up when its attempts are spent; its record says which motion undid it."""
    watched = watched_steps(state, baseline, aid.step)
    if not watched:
        return
    now = await observe(ctx, aid.after.observation)  # each observation replays from its checkpoint
    steps = [KeptStep(step=s, since=await observe(ctx, state.results[s].shown_in), region=state.results[s].region)
             for s in watched]
    verdicts = await ctx.stage(f"{aid.key}-kept", "verify", KeptResult, lambda: ctx.call(
        "planner", "POST", "/v1/still-done", KeptRequest(now=now, steps=steps), KeptResult, key=f"{aid.key}-kept"))
    objects_now: list[SceneObject] | None = None
    for v in verdicts.steps:
        if v.kept or v.step not in state.verified:
            continue
        done = state.results[v.step]
        if objects_now is None:
            objects_now = await segment(ctx, aid.after.objects, now, queries=queries)
        before = await observe(ctx, done.before.observation)
        again = await verify(ctx, f"{aid.key}-still{v.step}", before, now,
                             await segment(ctx, done.before.objects, before, queries=queries), objects_now,
                             done.subtask, done.execution, {})
        if again.success:
            found = _find(objects_now, again.object_id_after or "")
            if found is not None:  # moved within its destination: watched where it lies now
                state.results[v.step] = done.model_copy(update={"shown_in": aid.after.observation,
                                                                "region": found.mask})
            continue
        state.verified.remove(v.step)
        state.results.pop(v.step, None)
        if baseline is not None:
            state.memory.pop(baseline.refs(v.step)[0], None)  # it is no longer where it was last seen
        spent = state.attempts.get(v.step, 0) >= max_attempts
        if spent:
            state.abandoned.append(v.step)
        checks = [VerifyCheck(name="kept", passed=False, detail=v.detail)] + again.checks
        await _record_subtask(ctx, v.step, None, status="failed" if spent else "pending",
                              attempts=state.attempts.get(v.step, 0), reason=(
                                  f"undone by the motion of step {aid.step}, attempt {aid.attempt}: {v.detail}; "
                                  f"verified again: {again.reason}"
                                  + ("; its attempts are spent" if spent else "; it is planned again")),
                              checks=checks, append_checks=True, closes_attempt=False)


async def give_up_unmatched(ctx: JobContext, state: LoopState, baseline: BaselinePlan | None, exc: JobFailed) -> None:
    """A baseline step whose object the planner cannot find in this scene (knocked over, or already lying in a bin and
    merged) is given up and recorded with why; the remaining steps are planned again without it. Any other planning
    failure ends the job."""
    step = _unmatched_step(exc)
    if step is None or step in state.finished:
        raise exc
    state.abandoned.append(step)
    if baseline is not None and 0 <= step < len(baseline.steps):
        given = baseline.steps[step]
        given_up = Subtask(index=step, step=step, desc=f"put the {given.object.text} in the {given.destination.text}",
                           obj="", loc="", guide="")
        await _record_subtask(ctx, step, given_up, status="failed", attempts=state.attempts.get(step, 0),
                              reason=f"planning failure: {exc.error.code}: {exc.error.message}", closes_attempt=False)


def judge_outcome(job: JobPublic, baseline: BaselinePlan | None, verified: Sequence[int], M: int) -> JobResult:
    """The job's honest outcome. It succeeded only when every step of its plan was verified done and the plan accounts
    for every change the demo shows; otherwise it fails with a code, the steps not done and the check that failed."""
    coverage = baseline.coverage if baseline is not None else None
    not_done = sorted(set(range(M)) - set(verified))
    result = JobResult(subtasks_succeeded=len(set(verified)), M=M, not_done=not_done, coverage=coverage,
                       task_succeeded=M > 0 and not not_done and (coverage is None or coverage.complete))
    if M == 0:
        raise JobFailed(JobError(code=CoordinatorCode.EMPTY_PLAN, message="the plan has no step", stage="plan"), result=result)
    if not_done:
        records = {_step_key(r.subtask): r for r in job.subtasks}
        steps = []
        for k in not_done:
            rec = records.get(k)
            failed = next((c.name for c in rec.checks if not c.passed), None) if rec else None
            steps.append({"step": k, "desc": rec.subtask.desc if rec else None, "status": rec.status if rec else
                          "skipped", "attempts": rec.attempts if rec else 0, "reason": rec.reason if rec else None,
                          "failed_check": failed})
        raise JobFailed(JobError(
            code=CoordinatorCode.SUBTASKS_FAILED, stage="verify",
            message=f"{len(not_done)} of {M} steps not verified done: " + "; ".join(
                f"step {d['step']} ({d['status']}): {d['reason'] or 'never attempted'}" for d in steps),
            details={"steps": steps}), result=result)
    if coverage is not None and not coverage.complete:
        raise JobFailed(JobError(
            code=CoordinatorCode.PLAN_INCOMPLETE, stage="abstract",
            message=f"every planned step was verified, but {coverage_gap(coverage)}: the parse missed an event",
            details=coverage.model_dump()), result=result)
    return result


def coverage_gap(coverage: PlanCoverage) -> str:
    """What the plan's coverage check found that no step accounts for, in words."""
    found = []
    if coverage.unpaired_carries:
        found.append(f"the hand carried between keyframes no step uses ({', '.join(f'{a}-{b}' for a, b in coverage.unpaired_carries)}: "
                     f"{coverage.implied_steps} steps implied, {coverage.implied_steps - len(coverage.unpaired_carries)} parsed)")
    if coverage.unexplained:
        found.append(f"the demo shows {len(coverage.unexplained)} change(s) no step accounts for (at px "
                     f"{coverage.unexplained})")
    return " and ".join(found) or "the plan's coverage check failed"


async def attempt_subtask(ctx: JobContext, aid: AttemptId, sub: Subtask, before: Observation,
                          objects: list[SceneObject], limits: SafetyLimits, timings: dict[str, float],
                          ablation: str | None, *, room_for: Sequence[str] = (),
                          queries: list[str] | None = None) -> tuple[Attempt, Observation | None]:
    """One attempt at τ; (how it ended, the observation after its motion when it moved the robot). A refusal whose
    declared category is ``attempt`` (a refused waypoint, a segment too sparse to grasp, a lost track) fails this
    attempt, not the job: the loop replans from a new observation. ``room_for``: ids of the objects later subtasks
    bring to the same destination; ``queries``: what the scene is segmented for (``object_queries``)."""
    try:
        return await _attempt(ctx, aid, sub, before, objects, limits, timings, ablation, room_for, queries)
    except JobFailed as exc:
        m = meaning(exc.error.code)
        if m.category is not Category.ATTEMPT:
            raise
        return Attempt(success=False, reason=f"{m.cause} failure: {exc.error.code}: {exc.error.message}"), None


async def _attempt(ctx: JobContext, aid: AttemptId, sub: Subtask, before: Observation, objects: list[SceneObject],
                   limits: SafetyLimits, timings: dict[str, float], ablation: str | None,
                   room_for: Sequence[str] = (), queries: list[str] | None = None,
                   ) -> tuple[Attempt, Observation | None]:
    """One attempt at τ: imagine -> track -> depth -> grasp -> trajectory -> execute -> observe -> verify."""
    p = aid.key
    # 1. check inputs: the plan's ids must name objects of this segmentation
    obj, loc = _find(objects, sub.obj), _find(objects, sub.loc)
    if obj is None or loc is None:
        missing = sub.obj if obj is None else sub.loc
        return Attempt(success=False, reason=f"planning failure: scene object {missing!r} not found"), None
    # 2. imagine the future (FDP), track the object through it, and give it metric depth
    video = track = depth = None
    depth_indices: list[int] | None = None
    if ablation != "no_fdp":
        video = await imagine(ctx, aid, before, sub, obj, loc, timings)
        track = await track_object(ctx, p, video, obj, timings)
        depth_video = await estimate_depth(ctx, p, video, before, track, timings)
        depth, depth_indices = _decode_depth(depth_video)
    # 3. choose a grasp
    grasp = await choose_grasp(ctx, p, before, obj, sub, timings, objects)
    if grasp is None:
        return Attempt(success=False, reason="execution failure: no grasp candidate"), None
    # 4. the 3D path: RDP -> lift -> base frame -> refine
    first = _first_frame(ctx, video) if video is not None else None
    plan = await trajectory(ctx, p, track, depth, depth_indices, before, objects, sub, grasp, limits,
                            aid.command_id(ctx.id), ablation, timings, first, room_for=room_for)
    if plan.command is None:
        return Attempt(success=False, reason=f"prediction failure: {plan.error_code}: {plan.message}"), None
    # 5. execute (fenced), observe again, verify on the images and the robot's report
    result = await execute(ctx, p, plan.command, timings)
    after_keys = aid.after
    after = await observe(ctx, after_keys.observation, timings)
    objects_after = await segment(ctx, after_keys.objects, after, timings, queries=queries)
    verdict = await verify(ctx, p, before, after, objects, objects_after, sub, result, timings)
    reason = verdict.reason if verdict.success else f"execution failure: {result.status}: {verdict.reason}"
    found = _find(objects_after, verdict.object_id_after) if verdict.object_id_after else None
    return Attempt(success=verdict.success, reason=reason, executed=True, object_after=found, checks=verdict.checks,
                   execution=result), after


# ================================================================ 1. watch (HIT)


async def watch_demo(ctx: JobContext) -> BaselinePlan | None:
    """hands -> keyframes -> abstract. ``no_hit`` and ``short_language`` skip the demo; ``no_parsing`` sends raw frames."""
    if ctx.job.setting == "short_language" or ctx.job.ablation == "no_hit" or "demo.mp4" not in ctx.job.artifacts:
        return None
    payload = await asyncio.to_thread(ctx.artifacts.get, ctx.id, "demo.mp4")
    frames, fps = await asyncio.to_thread(codec.decode_video, payload, ctx.settings.max_video_frames)
    # The demo and its frames go by reference to the artifact store (inline, a 1080p demo made a 29 MB request).
    video = Video(blob=await ctx.blob("demo.mp4", payload, "video/mp4", stored=True), fps=fps)
    await ctx.progress(1.0, 0.0, "tracking the demonstrator's hand")
    work = _mpx_frames(len(frames), frames.shape[1], frames.shape[2])  # the demo's size, for the deadlines
    hands = await ctx.stage("hands", "hands", WristTrack, lambda: ctx.call(
        "perception", "POST", "/v1/hands", HandsRequest(video=video), WristTrack, key="hands",
        timeout_s=ctx.deadlines.hands.seconds(work)))
    if ctx.job.ablation == "no_parsing":
        indices = np.linspace(0, len(frames) - 1, min(len(frames), ctx.settings.demo_max_frames)).round().astype(int)
        request = AbstractRequest(frames=await _demo_frames(ctx, frames, hands, sorted(set(indices.tolist()))), fps=fps,
                                  mode="raw", setting=ctx.job.setting, video=video, track=hands)
        await ctx.recording.demo(frames, fps, hands, None)
    else:
        keyframes = await ctx.stage("keyframes", "keyframes", Keyframes, lambda: ctx.call(
            "planner", "POST", "/v1/keyframes", KeyframesRequest(track=hands), Keyframes, key="keyframes"))
        await ctx.put_artifact("keyframes.png", await asyncio.to_thread(_montage, frames, keyframes.indices))
        await evidence.publish_demo(ctx, frames, keyframes, fps)
        await ctx.recording.demo(frames, fps, hands, keyframes)
        c = ctx.settings.demo_context
        around = sorted({i + d for i in keyframes.indices for d in range(-c, c + 1) if 0 <= i + d < len(frames)})
        # The whole demo and its hand track go along: the reference parser builds hand-free scene states from them.
        request = AbstractRequest(frames=await _demo_frames(ctx, frames, hands, around), keyframe_indices=keyframes.indices,
                                  fps=fps, mode="keyframes", setting=ctx.job.setting, video=video, track=hands)
    baseline = await ctx.stage("abstract", "abstract", BaselinePlan, lambda: ctx.call(
        "planner", "POST", "/v1/abstract", request, BaselinePlan, key="abstract",
        timeout_s=ctx.deadlines.abstract.seconds(work)))
    await evidence.publish_baseline(ctx, baseline)
    await ctx.recording.baseline(baseline)
    await ctx.progress(DEMO_SHARE, 100.0, f"baseline plan: {len(baseline.steps)} steps")
    return baseline


# ================================================================ 2. observe, objects, plan


async def observe(ctx: JobContext, key: str, timings: dict[str, float] | None = None) -> Observation:
    """The robot's observation, its images stored once (``<key>.png``, ``<key>-depth.npz``) and passed by reference to
    every stage that reads them: segmentation, planning, imagination, depth, grasps and verification."""

    async def run() -> Observation:
        obs = await ctx.call("robot", "GET", "/v1/observation", None, Observation)
        rgb, depth = codec.blob_bytes(obs.rgb), codec.blob_bytes(obs.depth)
        await ctx.put_artifact(f"{key}.png", rgb)
        return obs.model_copy(update={
            "rgb": await ctx.blob(f"{key}.png", rgb, obs.rgb.media_type, stored=True),
            "depth": await ctx.blob(f"{key}-depth.npz", depth, obs.depth.media_type)})

    obs = await ctx.stage(key, "observe", Observation, run, timings)
    name = f"{key}.png"
    if name not in ctx.job.artifacts:
        await ctx.put_artifact(name, codec.blob_bytes(obs.rgb))
    return obs


def object_queries(baseline: BaselinePlan | None) -> list[str] | None:
    """What a text-prompted segmentation (perception's foundation objects backend, Grounded SAM 2) looks for in the
    robot's scene: every object and destination the baseline plan names, once each, in plan order. None without a
    baseline (short language): the reference segmentation needs no queries, and a text-prompted one refuses with
    ``queries_required``."""
    if baseline is None:
        return None
    texts = (d.text.strip() for s in baseline.steps for d in (s.object, s.destination))
    return list(dict.fromkeys(t for t in texts if t)) or None


async def segment(ctx: JobContext, key: str, obs: Observation, timings: dict[str, float] | None = None,
                  queries: list[str] | None = None) -> list[SceneObject]:
    resp = await ctx.stage(key, "observe", ObjectsResponse, lambda: ctx.call(
        "perception", "POST", "/v1/objects", ObjectsRequest(observation=obs, queries=queries), ObjectsResponse,
        key=key), timings)
    return resp.objects


async def plan_subtasks(ctx: JobContext, p: str, baseline: BaselinePlan | None, obs: Observation,
                        objects: list[SceneObject], done_steps: list[int],
                        memory: dict[str, list[float]] | None = None) -> PlanResponse:
    request = PlanRequest(baseline=baseline, observation=obs, objects=objects, instruction=ctx.job.instruction,
                          setting=ctx.job.setting, ablation=ctx.job.ablation, done_steps=sorted(done_steps),
                          memory=memory or {})
    return await ctx.stage(f"{p}-plan", "plan", PlanResponse, lambda: ctx.call(
        "planner", "POST", "/v1/plan", request, PlanResponse, key=f"{p}-plan"))


# ================================================================ 3. one subtask (FDP, then the executor)


async def imagine(ctx: JobContext, aid: AttemptId, obs: Observation, sub: Subtask, obj: SceneObject,
                  loc: SceneObject, timings: dict[str, float]) -> ImaginedVideo:
    """V_future = G(O_rgb, guide): POST a generation, poll it, fetch its frames losslessly."""
    p = aid.key

    async def run() -> ImaginedVideo:
        depth = codec.blob_depth(obs.depth)
        request = GenerationRequest(
            image=obs.rgb, prompt=sub.guide or sub.desc, num_frames=ctx.options.num_frames,
            height=obs.K.height, width=obs.K.width, seed=aid.seed(ctx.options.seed),
            hints=GenerationHints(
                object_mask=obj.mask, object_box=obj.box, destination_box=loc.box,
                object_depth=_mask_depth(depth, obj), destination_depth=_mask_depth(depth, loc),
                K=obs.K, T_base_cam=obs.T_base_cam,
            ),
        )
        for resubmit in range(ctx.settings.generation_resubmits + 1):
            gen = await ctx.call("videogen", "POST", "/v1/generations", request, Generation, key=f"{p}-gen")
            try:
                gen = await _await_generation(ctx, gen, _mpx_frames(request.num_frames, request.height, request.width))
                body, media = await ctx.raw("videogen", "GET", f"/v1/generations/{gen.id}/video", {"format": "frames"})
                break
            except JobFailed as exc:
                # videogen no longer knows the generation (it restarted and kept it in memory): the same request,
                # under the same key, makes it again on the videogen now running
                if exc.error.code != CommonCode.NOT_FOUND or resubmit == ctx.settings.generation_resubmits:
                    raise
                await ctx.progress(None, 0.0, f"videogen lost generation {gen.id}: submitting it again")
        if "json" in media:  # a Video message rather than raw bytes
            body = codec.blob_bytes(Video.model_validate_json(body).blob)
        name = f"{p}-imagined-frames.zip"
        await ctx.put_artifact(name, body)
        return ImaginedVideo(artifact=name, fps=gen.fps, generation_id=gen.id)

    return await ctx.stage(f"{p}-imagine", "imagine", ImaginedVideo, run, timings)


async def _await_generation(ctx: JobContext, gen: Generation, mpx_frames: float) -> Generation:
    """Poll a generation until it ends, within its deadline (``StageDeadlines.imagine``: per Mpx·frame·step, the steps
    as videogen reports them once it runs); past it, or on a cancel, the generation is stopped."""
    started = asyncio.get_running_loop().time()
    while gen.status in ("queued", "running"):
        allowed = ctx.deadlines.imagine.seconds(mpx_frames * max(1, gen.progress.total))
        late = asyncio.get_running_loop().time() - started > allowed
        if late or await ctx.store.cancel_requested(ctx.id):
            # Ask the generator to stop at its next denoising step; the job stops at this boundary either way.
            try:
                await ctx.clients.clients["videogen"].request("POST", f"/v1/generations/{gen.id}:cancel", retries=0,
                                                              timeout_s=5.0)
            except Exception:  # best effort: the job stops regardless
                pass
            if late:
                raise JobFailed(JobError(
                    code=CoordinatorCode.DEADLINE_EXCEEDED, stage="imagine", service="videogen", retryable=False,
                    message=f"videogen did not finish generation {gen.id} in {allowed:.0f} s "
                            f"(step {gen.progress.step}/{gen.progress.total})", details={"timeout_s": round(allowed, 3)}))
            raise JobCancelled()
        total = gen.progress.total or 0
        await ctx.progress(None, 100.0 * gen.progress.step / total if total else 0.0,
                           f"imagining: step {gen.progress.step}/{total}")
        await asyncio.sleep(ctx.settings.generation_poll_s)
        gen = await ctx.call("videogen", "GET", f"/v1/generations/{gen.id}", None, Generation)
    if gen.status != "succeeded":
        code = CoordinatorCode.GENERATION_CANCELLED if gen.status == "cancelled" else CoordinatorCode.GENERATION_FAILED
        raise JobFailed(JobError(code=code, message=f"videogen: {gen.error or gen.status}",
                                 stage="imagine", service="videogen"))
    return gen


async def _imagined(ctx: JobContext, video: ImaginedVideo) -> Video:
    """The imagined frames (stored by the imagine stage) for a track or depth call, by reference when large."""
    payload = await asyncio.to_thread(ctx.artifacts.get, ctx.id, video.artifact)
    return Video(blob=await ctx.blob(video.artifact, payload, codec.PNG_FRAMES, stored=True), fps=video.fps)


async def track_object(ctx: JobContext, p: str, video: ImaginedVideo, obj: SceneObject,
                       timings: dict[str, float]) -> Track2D:
    async def run() -> Track2D:
        # The label lets a foundation tracker re-acquire the object by detection after an occlusion.
        request = TrackRequest(video=await _imagined(ctx, video), mask=obj.mask, box=obj.box, query=obj.label)
        height, width = obj.mask.size
        track = await ctx.call("perception", "POST", "/v1/track", request, Track2D, key=f"{p}-track",
                               timeout_s=ctx.deadlines.track.seconds(_mpx_frames(ctx.options.num_frames, height, width)))
        await ctx.put_artifact(f"{p}-track.json", track.model_dump_json().encode())
        return track

    return await ctx.stage(f"{p}-track", "track", Track2D, run, timings)


async def estimate_depth(ctx: JobContext, p: str, video: ImaginedVideo, obs: Observation, track: Track2D,
                         timings: dict[str, float]) -> DepthVideo:
    async def run() -> DepthVideo:
        request = DepthRequest(video=await _imagined(ctx, video), K=obs.K, reference_depth=obs.depth, track=track)
        work = _mpx_frames(ctx.options.num_frames, obs.K.height, obs.K.width)  # every frame is given depth
        return await ctx.call("perception", "POST", "/v1/depth", request, DepthVideo, key=f"{p}-depth",
                              timeout_s=ctx.deadlines.depth.seconds(work))

    return await ctx.stage(f"{p}-depth", "depth", DepthVideo, run, timings)


async def choose_grasp(ctx: JobContext, p: str, obs: Observation, obj: SceneObject, sub: Subtask,
                       timings: dict[str, float], objects: Sequence[SceneObject]) -> GraspCandidate | None:
    """Perception's candidates for ``obj``, told which of ``objects`` (the same segmentation) are receptacles; the
    planner's choice among them."""
    receptacles = [o.mask for o in objects if o.is_receptacle and o.id != obj.id]
    grasps = await ctx.stage(f"{p}-grasps", "grasp", GraspsResponse, lambda: ctx.call(
        "perception", "POST", "/v1/grasps", GraspsRequest(observation=obs, mask=obj.mask, receptacles=receptacles),
        GraspsResponse, key=f"{p}-grasps"), timings)
    if not grasps.candidates:
        return None
    choice = await ctx.stage(f"{p}-select", "grasp", SelectGraspResponse, lambda: ctx.call(
        "planner", "POST", "/v1/select-grasp",
        SelectGraspRequest(observation=obs, candidates=grasps.candidates, subtask=sub), SelectGraspResponse,
        key=f"{p}-select"), timings)
    if not 0 <= choice.index < len(grasps.candidates):
        raise JobFailed(JobError(code=CoordinatorCode.BAD_GRASP_CHOICE, message=f"planner chose grasp {choice.index} of "
                                 f"{len(grasps.candidates)}", stage="grasp", service="planner"))
    return grasps.candidates[choice.index]


async def trajectory(ctx: JobContext, p: str, track: Track2D | None, depth: np.ndarray | None,
                     depth_indices: list[int] | None, obs: Observation, objects: list[SceneObject], sub: Subtask,
                     grasp: GraspCandidate, limits: SafetyLimits, command_id: str, ablation: str | None,
                     timings: dict[str, float], video_first_frame: np.ndarray | None = None, *,
                     room_for: Sequence[str] = ()) -> TrajectoryOutcome:
    """RDP -> lift to 3D -> base frame -> refine, behind the geometry module's one function."""

    async def run() -> TrajectoryOutcome:
        # The first import pulls in scipy and OpenCV: off the event loop, which keeps renewing the lease.
        trajectory_from_imagination, overlay_png = await asyncio.to_thread(_geometry, ctx.settings.trajectory_fn)
        try:
            plan = await asyncio.to_thread(
                trajectory_from_imagination, track, depth, depth_indices, obs, objects, sub, grasp,
                command_id=command_id, limits=limits, ablation=ablation, room_for=list(room_for),
            )
        except TrajectoryError as exc:
            if meaning(exc.code).category is not Category.ATTEMPT:
                # bad_input: the geometry was called wrongly, a defect, not a property of the scene
                raise JobFailed(JobError(code=exc.code, message=str(exc), stage="trajectory")) from exc
            # track_lost, depth_invalid, path_infeasible: this attempt failed; a new one imagines again. A refused
            # path keeps its intermediates, the contact that refused it included, as a planned one does.
            if exc.artifacts is not None:
                await ctx.put_artifacts({f"{p}-trajectory.json": _artifact_bytes(exc.artifacts)})
            return TrajectoryOutcome(error_code=exc.code, message=str(exc))
        files = {f"{p}-trajectory.json": _artifact_bytes(plan.artifacts),
                 f"{p}-command.json": plan.command.model_dump_json().encode()}
        if overlay_png is not None:
            first = video_first_frame if video_first_frame is not None else codec.blob_image(obs.rgb)
            files[f"{p}-overlay.png"] = await asyncio.to_thread(overlay_png, first, plan)
        await ctx.put_artifacts(files)
        return TrajectoryOutcome(command=plan.command)

    return await ctx.stage(f"{p}-trajectory", "trajectory", TrajectoryOutcome, run, timings)


async def execute(ctx: JobContext, p: str, command: ExecuteCommand, timings: dict[str, float]) -> ExecuteResult:
    # A reclaimed job re-sends the same command id; the robot answers with the first result and does not move.
    return await ctx.stage(f"{p}-execute", "execute", ExecuteResult, lambda: ctx.call(
        "robot", "POST", "/v1/execute", command, ExecuteResult, key=command.command_id), timings)


async def verify(ctx: JobContext, p: str, before: Observation, after: Observation, objects_before: list[SceneObject],
                 objects_after: list[SceneObject], sub: Subtask, execution: ExecuteResult | None,
                 timings: dict[str, float]) -> VerifyResult:
    """The verifier weighs the images and the robot's report of the motion (``execution``: grip widths, release)."""
    request = VerifyRequest(before=before, after=after, objects_before=objects_before, objects_after=objects_after,
                            subtask=sub, execution=execution)
    return await ctx.stage(f"{p}-verify", "verify", VerifyResult, lambda: ctx.call(
        "planner", "POST", "/v1/verify", request, VerifyResult, key=f"{p}-verify"), timings)


# ================================================================ helpers


def remember(memory: dict[str, list[float]], baseline: BaselinePlan | None, subtasks: list[Subtask],
             objects: list[SceneObject]) -> None:
    """First sightings: where the planner found each baseline identity the first time it was matched. Later matches
    do not overwrite them (a receptacle does not move; an object moves only by a verified step, recorded then)."""
    if baseline is None:
        return
    by_id = {o.id: o for o in objects}
    for sub in subtasks:
        if sub.step is None or not 0 <= sub.step < len(baseline.steps):
            continue
        for ref, oid in zip(baseline.refs(sub.step), (sub.obj, sub.loc), strict=True):
            if oid in by_id:
                memory.setdefault(ref, list(by_id[oid].centroid))


def _geometry(path: str):
    """(``module:function``, the module's ``overlay_png`` or None); by default ``supermimic.geometry``'s."""
    module_name, _, name = path.partition(":")
    try:
        module = importlib.import_module(module_name)
        return getattr(module, name), getattr(module, "overlay_png", None)
    except (ImportError, AttributeError) as exc:
        raise JobFailed(JobError(code=CoordinatorCode.GEOMETRY_UNAVAILABLE, message=f"cannot load {path}: {exc}",
                                 stage="trajectory")) from exc


def _first_frame(ctx: JobContext, video: ImaginedVideo) -> np.ndarray:
    import zipfile

    with zipfile.ZipFile(io.BytesIO(ctx.artifacts.get(ctx.id, video.artifact))) as zf:
        return codec.decode_png(zf.read(sorted(zf.namelist())[0]))


def _mpx_frames(frames: int, height: int, width: int) -> float:
    """The size of a video as work: frames times megapixels (``StageDeadlines``)."""
    return frames * height * width / 1e6


def _find(objects: list[SceneObject], obj_id: str) -> SceneObject | None:
    return next((o for o in objects if o.id == obj_id), None)


def _mask_depth(depth: np.ndarray, obj: SceneObject) -> float | None:
    """Median camera z over the object's mask, m (None when the sensor has no return there)."""
    mask = codec.rle_to_mask(obj.mask)
    if mask.shape != depth.shape:
        return None
    values = depth[mask & (depth > 0)]
    return float(np.median(values)) if values.size else None


def _decode_depth(video: DepthVideo) -> tuple[np.ndarray, list[int]]:
    arrays = codec.decode_npz(codec.blob_bytes(video.depth))
    depth = np.asarray(arrays["depth"], dtype=np.float32)
    indices = [int(i) for i in arrays["indices"]] if "indices" in arrays else list(video.indices)
    return depth, indices


def _unmatched_step(exc: JobFailed) -> int | None:
    """The baseline step of a refusal whose declared category is ``step`` (nothing in view matches it)."""
    if meaning(exc.error.code).category is not Category.STEP:
        return None
    try:
        return UnmatchedDetails.model_validate(exc.details).step
    except ValueError:
        return None


async def _demo_frames(ctx: JobContext, frames: np.ndarray, hands: WristTrack, indices: list[int]) -> list[DemoFrame]:
    """The demo frames the abstraction reads, as PNGs (stored as ``demo-frame-<index>.png`` when sent by reference)."""
    by_index = {h.index: h for h in hands.frames}
    pngs = await asyncio.to_thread(lambda: [codec.encode_png(frames[i]) for i in indices])
    return [DemoFrame(index=i, image=await ctx.blob(f"demo-frame-{i:05d}.png", png, codec.PNG), hand=by_index.get(i))
            for i, png in zip(indices, pngs, strict=True)]


def _montage(frames: np.ndarray, indices: list[int]) -> bytes:
    """The keyframes side by side, at most 8, each scaled to 160 px high."""
    chosen = [frames[i] for i in indices[:8]] or [frames[0]]
    step = max(1, chosen[0].shape[0] // 160)
    return codec.encode_png(np.concatenate([f[::step, ::step] for f in chosen], axis=1))


def _artifact_bytes(value: object) -> bytes:
    if isinstance(value, bytes):
        return value
    if isinstance(value, BaseModel):
        return value.model_dump_json().encode()
    if isinstance(value, np.ndarray):
        buf = io.BytesIO()
        np.save(buf, value, allow_pickle=False)
        return buf.getvalue()
    return json.dumps(value, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)).encode()


def _step_key(sub: Subtask) -> int:
    """What a job record is keyed by: the baseline step, or the plan index when the plan has no baseline."""
    return sub.step if sub.step is not None else sub.index


async def _init_records(ctx: JobContext, subtasks: list[Subtask], M: int) -> None:
    def mutate(j: JobPublic) -> None:
        have = {_step_key(r.subtask) for r in j.subtasks}
        j.subtasks += [SubtaskRecord(subtask=s) for s in subtasks[:M] if _step_key(s) not in have]

    await ctx.update(mutate, ("plan", {"M": M, "subtasks": [s.desc for s in subtasks]}))


async def _record_subtask(ctx: JobContext, step: int, sub: Subtask | None, status: str, attempts: int,
                          timings: dict[str, float] | None = None, reason: str | None = None,
                          checks: list[VerifyCheck] | None = None, append_checks: bool = False,
                          closes_attempt: bool = True) -> None:
    """Update step ``step``'s record (``sub`` None: keep its subtask; ``append_checks``: add ``checks`` to its own;
    ``closes_attempt`` False: the update is no verdict on an attempt, as for a verified step a later motion undid or
    a step given up when nothing in view matches it)."""
    desc = sub.desc if sub is not None else next(
        (r.subtask.desc for r in ctx.job.subtasks if _step_key(r.subtask) == step), None)

    def mutate(j: JobPublic) -> None:
        records = {_step_key(r.subtask): r for r in j.subtasks}
        rec = records.get(step)
        if rec is None:
            if sub is None:
                return
            rec = SubtaskRecord(subtask=sub)
            j.subtasks.append(rec)
        rec.status, rec.attempts = status, attempts
        if sub is not None:
            rec.subtask = sub
        if timings is not None:
            rec.timings = timings
        if reason is not None:
            rec.reason = reason
        if checks is not None:
            rec.checks = rec.checks + checks if append_checks else checks
        j.attempts = sum(r.attempts for r in j.subtasks)

    await ctx.update(mutate, ("subtask", {"step": step, "status": status, "attempts": attempts, "reason": reason,
                                          "desc": desc, "timings": timings or {},
                                          "checks": [c.model_dump() for c in checks or []],
                                          "closes_attempt": closes_attempt}))


async def _close_records(ctx: JobContext) -> None:
    def mutate(j: JobPublic) -> None:
        for r in j.subtasks:
            if r.status in ("pending", "running"):
                r.status = "skipped" if r.attempts == 0 else "failed"

    await ctx.update(mutate)

