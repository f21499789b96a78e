"""Foundation planner: a VLM (Qwen2.5-VL-72B-Instruct in the paper) behind an OpenAI-compatible chat API.

Every call sends a versioned prompt file, set-of-marks images (base64 data URLs) and a JSON schema through
``response_format``. The schema is restricted to the request (``sm_planner.answers``): ids that exist, bounded text,
so a server that decodes under the schema (vLLM) can only answer with existing ids. Every answer is still validated
with pydantic and against the request (scene object ids that exist, candidate indices in range). An answer cut off by
``max_tokens`` (``finish_reason == "length"``) is asked again with a larger budget; an invalid one is sent back with
the validation error. Both count against a bounded number of repairs, after which the call fails with
``vlm_invalid_output`` carrying the raw text.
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
from pydantic import BaseModel, ValidationError
from supermimic.appearance import colour_name
from supermimic.client import ServiceCallError, ServiceClient, ServiceUnavailable
from supermimic.codec import blob_image
from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    KeptRequest,
    KeptResult,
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

from sm_planner.answers import (
    AbstractAnswer,
    Choices,
    GraspAnswer,
    PlanAnswer,
    VerifyAnswer,
    answer_schema,
)
from sm_planner.backends import planning_error
from sm_planner.marks import data_url, draw_frame_label, draw_grasps, draw_marks, fit_side
from sm_planner.planning import PlanningError, motion_checks, scene_descriptors, still_done
from sm_planner.prompts import load_prompt
from sm_planner.settings import Settings

A = TypeVar("A", bound=BaseModel)
SYSTEM = "You are the task planner of a robot arm. You answer with one JSON object that matches the given schema."


# ---------------------------------------------------------------- transports


@dataclass
class ChatAnswer:
    text: str
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    finish_reason: str | None = None  # OpenAI's: "stop", or "length" when max_tokens cut the answer off


class ChatTransport(Protocol):
    """One chat completion: OpenAI-style messages, a JSON schema and a token budget in, the answer out."""

    def complete(self, messages: list[dict[str, Any]], schema: dict[str, Any], schema_name: str,
                 max_tokens: int) -> ChatAnswer: ...


class OpenAIChat:
    """``POST {base_url}/chat/completions`` through the project's one HTTP client (deadline, retries, backoff)."""

    def __init__(self, settings: Settings, transport: Any | None = None):
        self.settings = settings
        self._transport = transport

    def complete(self, messages: list[dict[str, Any]], schema: dict[str, Any], schema_name: str,
                 max_tokens: int) -> ChatAnswer:
        s = self.settings
        body: dict[str, Any] = {
            "model": s.vlm_model,
            "messages": messages,
            "temperature": 0.0,
            "max_tokens": max_tokens,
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
            choice = data["choices"][0]
            text = choice["message"]["content"] or ""
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise ServiceError(502, PlannerCode.VLM_INVALID_OUTPUT, "the VLM server's answer is not a chat completion",
                               {"raw": resp.text[:4000]}) from exc
        usage = data.get("usage") or {}
        return ChatAnswer(text, usage.get("prompt_tokens"), usage.get("completion_tokens"), choice.get("finish_reason"))


# ---------------------------------------------------------------- the planner


def _parse(text: str, model: type[A], check: Callable[[A], None] | None) -> A:
    raw = text.strip()
    fenced = re.search(r"```(?:json)?\s*(.*?)```", raw, re.S)
    if fenced:
        raw = fenced.group(1).strip()
    try:
        # strict=False admits control characters inside strings: JSON forbids them unescaped, but the grammars of
        # constrained decoders (xgrammar's) let a model write them, and they make a string no less readable
        value = json.loads(raw, strict=False)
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
            check: Callable[[A], None] | None = None, choices: Choices | None = None) -> A:
        """One question, answered as ``model``. ``choices`` restricts fields of the schema sent to the values this
        request has (scene ids, frame indices); ``check`` validates what a schema cannot express."""
        s = self.settings
        instructions, version = load_prompt(prompt)
        images = images[: s.vlm_max_images]
        content: list[dict[str, Any]] = [{"type": "text", "text": f"{instructions}\n\n{text}".strip()}]
        for img in images:
            content.append({"type": "image_url", "image_url": {"url": data_url(img, s.vlm_image_max_side)}})
        messages: list[dict[str, Any]] = [{"role": "system", "content": SYSTEM}, {"role": "user", "content": content}]
        schema = answer_schema(model, s.answer_limits(), choices)
        errors: list[str] = []
        tokens = {"prompt_tokens": 0, "completion_tokens": 0}
        budget = s.vlm_max_tokens
        answer = ChatAnswer("")

        def record(attempts: int, **extra: Any) -> None:
            self.usage.append({"prompt": prompt, "version": version, "images": len(images), "attempts": attempts,
                               "max_tokens": budget, **tokens, **extra})

        for attempt in range(1 + s.vlm_max_repairs):
            answer = self.chat.complete(messages, schema, model.__name__, max_tokens=budget)
            tokens["prompt_tokens"] += answer.prompt_tokens or 0
            tokens["completion_tokens"] += answer.completion_tokens or 0
            try:
                parsed = _parse(answer.text, model, check)
            except ValueError as exc:
                if answer.finish_reason == "length":
                    # Cut off, not malformed: the same question again with room for the whole answer. The partial
                    # text is not sent back (it would only lengthen the prompt); at the ceiling, ask for less.
                    errors.append(f"cut off at max_tokens={budget} ({exc})")
                    if budget < s.vlm_max_tokens_limit:
                        budget = min(2 * budget, s.vlm_max_tokens_limit)
                    else:
                        messages = [*messages, {"role": "user", "content": (
                            f"An answer to this did not fit in {budget} tokens. Reply again with JSON only, matching "
                            f"the schema, with every text field one short sentence.")}]
                    continue
                errors.append(str(exc))
                messages = [
                    *messages,
                    {"role": "assistant", "content": answer.text},
                    {"role": "user", "content": f"That answer is invalid: {exc}. Reply again with JSON only, "
                                                f"matching the schema."},
                ]
                continue
            record(attempt + 1)
            return parsed
        record(len(errors), failed=True)
        raise ServiceError(
            502,
            PlannerCode.VLM_INVALID_OUTPUT,
            f"the VLM gave no valid answer to '{prompt}' in {len(errors)} attempts: {errors[-1]}",
            {"raw": answer.text[:8000], "errors": errors, "prompt": prompt, "prompt_version": version,
             "max_tokens": budget, "finish_reason": answer.finish_reason},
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
        text = (f"The images are frames {indices} of a {req.fps:g} fps video, in this order; each has its frame index "
                f"written in its top-left corner.")
        if req.mode == "raw":
            text += " They are evenly sampled from the video (no keyframe selection)."

        def check(a: AbstractAnswer) -> None:
            bad = sorted({k for s in a.steps for k in s.keyframes if k not in known})
            if bad:
                raise ValueError(f"keyframes {bad} are not frames of this demonstration; use the labels {indices}")

        # each frame carries its index where the VLM can read it: the prompt refers to frames by those labels
        side = self.settings.vlm_image_max_side
        images = [draw_frame_label(fit_side(blob_image(f.image), side), f.index) for f in chosen]
        answer = self.ask("abstraction", text, images, AbstractAnswer, check, {"keyframes": sorted(known)})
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

        scene_ids = list(dict.fromkeys(o.id for o in req.objects))
        # the prompts ask for the baseline step a subtask comes from where there is one to follow, else null
        steps = list(range(n_steps)) if setting in ("video", "video_constraints") else []
        answer = self.ask(f"plan_{setting}", "\n\n".join(parts), [draw_marks(rgb, req.objects)], PlanAnswer, check,
                          {"obj": scene_ids, "loc": scene_ids, "step": steps})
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
        a = self.ask("verify", text, images, VerifyAnswer, check,
                     {"object_id_after": list(dict.fromkeys(o.id for o in req.objects_after))})
        # The VLM judges the images; the robot's own evidence is weighed beside it, never overruled by it.
        dest = next((o for o in req.objects_before if o.id == st.loc), None)
        checks = motion_checks(req.execution, dest, req.after.robot_state.holding, self.settings.verify_params()) \
            if dest is not None else []
        checks.append(VerifyCheck(name="placement", passed=a.success, detail=a.reason))
        failed = [c for c in checks if not c.passed]
        reason = a.reason if not failed else f"{failed[0].name}: {failed[0].detail}"
        return VerifyResult(success=not failed, reason=reason, object_id_after=a.object_id_after, checks=checks)

    def still_done(self, req: KeptRequest) -> KeptResult:
        # the robot's own depth sensor judges this, as in the reference verifier: no image question for the VLM
        try:
            return still_done(req, self.settings.verify_params().kept)
        except PlanningError as exc:
            raise planning_error(exc) from exc

    def select_grasp(self, req: SelectGraspRequest) -> SelectGraspResponse:
        rgb = blob_image(req.observation.rgb)
        n = len(req.candidates)
        lines = [f"- {i}: quality {c.quality:.3f}, width {c.width:.3f} m, approach {np.round(c.approach, 2).tolist()}"
                 f"{'' if c.collision_free else ', COLLIDES'}" for i, c in enumerate(req.candidates)]
        text = (f"Subtask: {req.subtask.desc}\n" if req.subtask else "") + "Candidates:\n" + "\n".join(lines)

        def check(a: GraspAnswer) -> None:
            if not 0 <= a.index < n:
                raise ValueError(f"index {a.index} is not a candidate; choose 0..{n - 1}")

        a = self.ask("select_grasp", text, [draw_grasps(rgb, req.observation, req.candidates)], GraspAnswer, check,
                     {"index": list(range(n))})
        return SelectGraspResponse(index=a.index, reason=a.reason)
