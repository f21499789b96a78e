"""Foundation planner: a VLM (Qwen2.5-VL-72B-Instruct in the paper) behind an OpenAI-compatible chat API.

Every call sends a versioned prompt file, set-of-marks images (base64 data URLs) and a JSON schema through
``response_format``; every answer is validated with pydantic and against the request (scene object ids that exist,
candidate indices in range). An invalid answer is sent back with the validation error, a bounded number of times,
before the call fails with ``vlm_invalid_output`` carrying the raw text.
"""

from __future__ import annotations

import asyncio
import json
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from supermimic.appearance import colour_name
from supermimic.client import ServiceCallError, ServiceClient, ServiceUnavailable
from supermimic.codec import blob_image
from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    ObjectDescriptor,
    PlanRequest,
    PlanResponse,
    PlanStep,
    SceneObject,
    SelectGraspRequest,
    SelectGraspResponse,
    Subtask,
    VerifyCheck,
    VerifyRequest,
    VerifyResult,
)
from supermimic.contracts.errors import CommonCode, PlannerCode
from supermimic.service import ServiceError

from sm_planner.marks import data_url, draw_grasps, draw_marks
from sm_planner.planning import motion_checks, scene_descriptors
from sm_planner.prompts import load_prompt
from sm_planner.settings import Settings

A = TypeVar("A", bound=BaseModel)
SYSTEM = "You are the task planner of a robot arm. You answer with one JSON object that matches the given schema."


# ---------------------------------------------------------------- answer schemas


class _Answer(BaseModel):
    model_config = ConfigDict(extra="ignore")


class StepAnswer(_Answer):
    object: str = Field(min_length=1)
    destination: str = Field(min_length=1)
    keyframes: list[int] = Field(default_factory=list)


class AbstractAnswer(_Answer):
    steps: list[StepAnswer]


class SubtaskAnswer(_Answer):
    step: int | None = None
    desc: str = Field(min_length=1)
    obj: str
    loc: str
    guide: str = Field(min_length=1)
    precond: list[str] = Field(default_factory=list)


class PlanAnswer(_Answer):
    subtasks: list[SubtaskAnswer]
    rule: str | None = None


class VerifyAnswer(_Answer):
    success: bool
    reason: str
    object_id_after: str | None = None


class GraspAnswer(_Answer):
    index: int
    reason: str


# ---------------------------------------------------------------- transports


@dataclass
class ChatAnswer:
    text: str
    prompt_tokens: int | None = None
    completion_tokens: int | None = None


class ChatTransport(Protocol):
    """One chat completion: OpenAI-style messages and a JSON schema in, the answer's text out."""

    def complete(self, messages: list[dict[str, Any]], schema: dict[str, Any], schema_name: str) -> ChatAnswer: ...


class OpenAIChat:
    """``POST {base_url}/chat/completions`` through the project's one HTTP client (deadline, retries, backoff)."""

    def __init__(self, settings: Settings, transport: Any | None = None):
        self.settings = settings
        self._transport = transport

    def complete(self, messages: list[dict[str, Any]], schema: dict[str, Any], schema_name: str) -> ChatAnswer:
        s = self.settings
        body: dict[str, Any] = {
            "model": s.vlm_model,
            "messages": messages,
            "temperature": 0.0,
            "max_tokens": s.vlm_max_tokens,
        }
        if s.vlm_json_schema:
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": schema_name, "schema": schema, "strict": True},
            }
        return asyncio.run(self._post(body))

    async def _post(self, body: dict[str, Any]) -> ChatAnswer:
        s = self.settings
        client = ServiceClient("vlm", s.vlm_base_url or "", timeout_s=s.vlm_timeout_s, retries=2,
                               transport=self._transport)
        if s.vlm_api_key:
            # the shared client sends no Authorization header itself; OpenAI-compatible servers want a bearer token
            client._http.headers["Authorization"] = f"Bearer {s.vlm_api_key}"
        try:
            resp = await client.request("POST", "/chat/completions", json=body)
        except ServiceUnavailable as exc:
            raise ServiceError(503, PlannerCode.VLM_UNAVAILABLE, str(exc), {"status": exc.status}) from exc
        except ServiceCallError as exc:
            raise ServiceError(502, PlannerCode.VLM_REJECTED, str(exc), {"status": exc.status, "details": exc.details}) from exc
        finally:
            await client.aclose()
        try:
            data = resp.json()
            text = data["choices"][0]["message"]["content"] or ""
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise ServiceError(502, PlannerCode.VLM_INVALID_OUTPUT, "the VLM server's answer is not a chat completion",
                               {"raw": resp.text[:4000]}) from exc
        usage = data.get("usage") or {}
        return ChatAnswer(text, usage.get("prompt_tokens"), usage.get("completion_tokens"))


# ---------------------------------------------------------------- the planner


def _parse(text: str, model: type[A], check: Callable[[A], None] | None) -> A:
    raw = text.strip()
    fenced = re.search(r"```(?:json)?\s*(.*?)```", raw, re.S)
    if fenced:
        raw = fenced.group(1).strip()
    try:
        value = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not valid JSON ({exc.msg} at character {exc.pos})") from exc
    try:
        answer = model.model_validate(value)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(root)'}: {e['msg']}" for e in exc.errors())
        raise ValueError(f"does not match the schema: {problems}") from exc
    if check is not None:
        check(answer)
    return answer


def _objects_text(rgb: np.ndarray | None, objects: list[SceneObject]) -> str:
    looks = scene_descriptors(rgb, objects)
    lines = []
    for o in objects:
        kind = "receptacle" if o.is_receptacle or o.opening is not None else "object"
        label = f", label {o.label}" if o.label else ""
        c = ", ".join(f"{x:.3f}" for x in o.centroid)
        lines.append(f"- {o.id}: {colour_name(looks[o.id].mean_rgb)} {kind}{label}, centre ({c}) m in the base frame")
    return "\n".join(lines)


def _subsample(items: list, n: int) -> list:
    if len(items) <= n:
        return items
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


class VLMPlanner:
    name = "foundation"

    def __init__(self, settings: Settings, transport: ChatTransport | None = None):
        self.settings = settings
        if transport is None:
            if settings.vlm_local_path:
                from sm_planner.backends.qwen_local import QwenLocalChat

                transport = QwenLocalChat(settings)
            elif settings.vlm_base_url:
                transport = OpenAIChat(settings)
            else:
                raise ValueError(
                    "PLANNER_BACKEND=foundation needs PLANNER_VLM_BASE_URL (an OpenAI-compatible server, e.g. vLLM) "
                    "or PLANNER_VLM_LOCAL_PATH (a local Qwen2.5-VL checkpoint)"
                )
        self.chat = transport
        self.usage: deque[dict[str, Any]] = deque(maxlen=1000)  # per request: prompt, tokens, images, attempts

    def load(self) -> None:
        load = getattr(self.chat, "load", None)
        if callable(load):
            load()
        for name in ("abstraction", "plan_video", "plan_video_constraints", "plan_skill_generalization",
                     "plan_short_language", "verify", "select_grasp"):
            load_prompt(name)

    def warmup(self) -> None:
        pass

    # -- one structured question, with the repair loop

    def ask(self, prompt: str, text: str, images: list[np.ndarray], model: type[A],
            check: Callable[[A], None] | None = None) -> A:
        instructions, version = load_prompt(prompt)
        images = images[: self.settings.vlm_max_images]
        content: list[dict[str, Any]] = [{"type": "text", "text": f"{instructions}\n\n{text}".strip()}]
        for img in images:
            content.append({"type": "image_url", "image_url": {"url": data_url(img, self.settings.vlm_image_max_side)}})
        messages: list[dict[str, Any]] = [{"role": "system", "content": SYSTEM}, {"role": "user", "content": content}]
        schema = model.model_json_schema()
        errors: list[str] = []
        tokens = {"prompt_tokens": 0, "completion_tokens": 0}
        answer = ChatAnswer("")
        for attempt in range(1 + self.settings.vlm_max_repairs):
            answer = self.chat.complete(messages, schema, model.__name__)
            tokens["prompt_tokens"] += answer.prompt_tokens or 0
            tokens["completion_tokens"] += answer.completion_tokens or 0
            try:
                parsed = _parse(answer.text, model, check)
            except ValueError as exc:
                errors.append(str(exc))
                messages = [
                    *messages,
                    {"role": "assistant", "content": answer.text},
                    {"role": "user", "content": f"That answer is invalid: {exc}. Reply again with JSON only, "
                                                f"matching the schema."},
                ]
                continue
            self.usage.append({"prompt": prompt, "version": version, "images": len(images),
                               "attempts": attempt + 1, **tokens})
            return parsed
        self.usage.append({"prompt": prompt, "version": version, "images": len(images),
                           "attempts": len(errors), "failed": True, **tokens})
        raise ServiceError(
            502,
            PlannerCode.VLM_INVALID_OUTPUT,
            f"the VLM gave no valid answer to '{prompt}' in {len(errors)} attempts: {errors[-1]}",
            {"raw": answer.text[:8000], "errors": errors, "prompt": prompt, "prompt_version": version},
        )

    # -- the Protocol

    def abstract(self, req: AbstractRequest) -> BaselinePlan:
        frames = sorted(req.frames, key=lambda f: f.index)
        if req.mode == "keyframes" and req.keyframe_indices:
            keys = set(req.keyframe_indices)
            chosen = [f for f in frames if f.index in keys] or frames
        else:
            chosen = frames
        chosen = _subsample(chosen, self.settings.vlm_max_images)
        indices = [f.index for f in chosen]
        known = {f.index for f in frames}
        text = f"The images are frames {indices} of a {req.fps:g} fps video, in this order."
        if req.mode == "raw":
            text += " They are evenly sampled from the video (no keyframe selection)."

        def check(a: AbstractAnswer) -> None:
            bad = sorted({k for s in a.steps for k in s.keyframes if k not in known})
            if bad:
                raise ValueError(f"keyframes {bad} are not frames of this demonstration; use the labels {indices}")

        answer = self.ask("abstraction", text, [blob_image(f.image) for f in chosen], AbstractAnswer, check)
        if not answer.steps:
            raise ServiceError(422, PlannerCode.NO_ACTIONS_FOUND, "the VLM found no pick-and-place action in the demonstration",
                               {"keyframes": list(req.keyframe_indices), "frames": indices})
        return BaselinePlan(
            steps=[PlanStep(object=ObjectDescriptor(text=s.object), destination=ObjectDescriptor(text=s.destination,
                            is_receptacle=True), keyframe_refs=s.keyframes) for s in answer.steps],
            source=f"{self.name}:{self.settings.vlm_model}",
        )

    def plan(self, req: PlanRequest) -> PlanResponse:
        setting = "short_language" if req.ablation == "no_hit" else req.setting
        if setting in ("video", "video_constraints", "skill_generalization") and req.baseline is None:
            raise ServiceError(422, PlannerCode.BASELINE_REQUIRED, f"setting {setting!r} plans from a baseline plan")
        if setting in ("short_language", "video_constraints") and not (req.instruction or "").strip():
            raise ServiceError(422, CommonCode.INSTRUCTION_REQUIRED, f"setting {setting!r} needs an instruction")
        if not req.objects:
            raise ServiceError(422, PlannerCode.NO_SCENE_OBJECTS, "perception found no objects in the robot's scene")
        rgb = blob_image(req.observation.rgb)
        ids = {o.id for o in req.objects}
        n_steps = len(req.baseline.steps) if req.baseline else 0
        parts = [f"Objects in the robot's scene:\n{_objects_text(rgb, req.objects)}"]
        if req.baseline is not None and setting != "short_language":
            steps = [{"step": i, "object": s.object.text, "destination": s.destination.text}
                     for i, s in enumerate(req.baseline.steps)]
            parts.append(f"Baseline plan:\n{json.dumps(steps)}")
        if req.instruction:
            parts.append(f"Instruction: {req.instruction}")
        parts.append(f"Done steps: {sorted(req.done_steps)}")

        def check(a: PlanAnswer) -> None:
            for k, s in enumerate(a.subtasks):
                unknown = [x for x in (s.obj, s.loc) if x not in ids]
                if unknown:
                    raise ValueError(f"subtask {k} refers to {unknown}, which are not scene object ids; the ids are "
                                     f"{sorted(ids)}")
                if s.obj == s.loc:
                    raise ValueError(f"subtask {k} has the same object as target and destination")
                if s.step is not None and setting == "video" and not 0 <= s.step < n_steps:
                    raise ValueError(f"subtask {k} has step {s.step}, the baseline has steps 0..{n_steps - 1}")

        answer = self.ask(f"plan_{setting}", "\n\n".join(parts), [draw_marks(rgb, req.objects)], PlanAnswer, check)
        subtasks = [Subtask(index=i, step=s.step, desc=s.desc, obj=s.obj, loc=s.loc, guide=s.guide, precond=s.precond)
                    for i, s in enumerate(answer.subtasks)]
        return PlanResponse(subtasks=subtasks)

    def verify(self, req: VerifyRequest) -> VerifyResult:
        before_rgb, after_rgb = blob_image(req.before.rgb), blob_image(req.after.rgb)
        after_ids = {o.id for o in req.objects_after}
        st = req.subtask
        text = (f"Subtask: {st.desc} (target {st.obj}, destination {st.loc} in the first image).\n"
                f"Objects before:\n{_objects_text(before_rgb, req.objects_before)}\n"
                f"Objects after:\n{_objects_text(after_rgb, req.objects_after)}\n"
                f"Gripper holding after: {req.after.robot_state.holding}")

        def check(a: VerifyAnswer) -> None:
            if a.object_id_after is not None and a.object_id_after not in after_ids:
                raise ValueError(f"object_id_after {a.object_id_after!r} is not an id of the second image; the ids "
                                 f"are {sorted(after_ids)}")

        images = [draw_marks(before_rgb, req.objects_before), draw_marks(after_rgb, req.objects_after)]
        a = self.ask("verify", text, images, VerifyAnswer, check)
        # The VLM judges the images; the robot's own evidence is weighed beside it, never overruled by it.
        dest = next((o for o in req.objects_before if o.id == st.loc), None)
        checks = motion_checks(req.execution, dest, req.after.robot_state.holding, self.settings.verify_params()) \
            if dest is not None else []
        checks.append(VerifyCheck(name="placement", passed=a.success, detail=a.reason))
        failed = [c for c in checks if not c.passed]
        reason = a.reason if not failed else f"{failed[0].name}: {failed[0].detail}"
        return VerifyResult(success=not failed, reason=reason, object_id_after=a.object_id_after, checks=checks)

    def select_grasp(self, req: SelectGraspRequest) -> SelectGraspResponse:
        rgb = blob_image(req.observation.rgb)
        n = len(req.candidates)
        lines = [f"- {i}: quality {c.quality:.3f}, width {c.width:.3f} m, approach {np.round(c.approach, 2).tolist()}"
                 f"{'' if c.collision_free else ', COLLIDES'}" for i, c in enumerate(req.candidates)]
        text = (f"Subtask: {req.subtask.desc}\n" if req.subtask else "") + "Candidates:\n" + "\n".join(lines)

        def check(a: GraspAnswer) -> None:
            if not 0 <= a.index < n:
                raise ValueError(f"index {a.index} is not a candidate; choose 0..{n - 1}")

        a = self.ask("select_grasp", text, [draw_grasps(rgb, req.observation, req.candidates)], GraspAnswer, check)
        return SelectGraspResponse(index=a.index, reason=a.reason)
