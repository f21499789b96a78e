"""Reference planner: the classical demo parser and the geometric verifier (CPU, no weights)."""

from __future__ import annotations

import numpy as np
from supermimic.codec import blob_depth, blob_image, video_frames
from supermimic.contracts import (
    AbstractRequest,
    BaselinePlan,
    KeptRequest,
    KeptResult,
    Observation,
    PlanRequest,
    PlanResponse,
    SelectGraspRequest,
    SelectGraspResponse,
    VerifyRequest,
    VerifyResult,
)
from supermimic.contracts.errors import CommonCode, PlannerCode
from supermimic.geometry.change import DepthChange
from supermimic.service import ServiceError, check_abandoned

from sm_planner.abstraction import DemoImage, baseline_plan, find_events, plan_coverage
from sm_planner.backends import planning_error, setting_requires_vlm
from sm_planner.keyframes import select_keyframes
from sm_planner.planning import (
    PlanningError,
    VerifyParams,
    plan_subtasks,
    same_camera,
    select_grasp,
    still_done,
    verify_step,
)
from sm_planner.settings import Settings


def raw_keyframes(frames: list[DemoImage], settings: Settings) -> list[int]:
    """``no_parsing`` ablation: evenly sampled frames instead of keyframes. Every sampled frame with a near-still hand
    is a candidate (speed measured per original frame across the sampling stride)."""
    idx = np.array([f.index for f in frames], dtype=float)
    wrist = np.array([f.hand.wrist_px if f.hand and f.hand.detected and f.hand.wrist_px else [np.nan, np.nan]
                      for f in frames], dtype=float)
    if len(frames) < 3:
        return [f.index for f in frames]
    stride = float(np.median(np.diff(idx))) or 1.0
    h, w = frames[0].image.shape[:2]
    res = select_keyframes(wrist / stride, fps=30.0, window=1, epsilon=settings.keyframe_epsilon, min_gap=1,
                           diagonal_px=float(np.hypot(h, w)), skip_rest=True)
    return [frames[i].index for i in res.indices]


def demo_images(req: AbstractRequest) -> list[DemoImage]:
    """The demo frames to parse: every frame of ``req.video`` when given (hands from ``req.track``), else the frames."""
    if req.video is None:
        return [DemoImage(f.index, blob_image(f.image), f.hand) for f in req.frames]
    video = video_frames(req.video)
    hands = {h.index: h for h in req.track.frames} if req.track else {}
    if req.track and not hands and req.track.frames:
        hands = dict(enumerate(req.track.frames))
    return [DemoImage(i, img, hands.get(i)) for i, img in enumerate(video)]


def change_between(before: Observation, after: Observation, params: VerifyParams) -> DepthChange | None:
    """The depth evidence of the motion between two observations (``supermimic.geometry.change``), or None when
    they do not come from one camera pose and size (a moved camera changes every pixel's depth)."""
    if not same_camera(before, after):
        return None
    d_b, d_a = blob_depth(before.depth), blob_depth(after.depth)
    if d_b.shape != d_a.shape:
        return None
    return DepthChange(d_b, d_a, after.K.matrix(), np.asarray(after.T_base_cam.matrix, float), params.change)


class ReferencePlanner:
    name = "reference"

    def __init__(self, settings: Settings):
        self.settings = settings
        # built once: the named parameters of this process (defaults, settings, the params file)
        self.abstraction_params = settings.abstraction_params()
        self.match_params = settings.match_params()
        self.verify_params = settings.verify_params()

    def load(self) -> None:
        pass

    def warmup(self) -> None:
        pass

    def abstract(self, req: AbstractRequest) -> BaselinePlan:
        if req.setting != "video":
            raise setting_requires_vlm(req.setting)
        frames = demo_images(req)
        check_abandoned()  # between the parse's phases: its caller may have gone while the demo decoded
        if len({f.image.shape for f in frames}) != 1:
            raise ServiceError(422, CommonCode.INVALID_REQUEST, "demo frames differ in size")
        frames.sort(key=lambda f: f.index)
        keyframes = raw_keyframes(frames, self.settings) if req.mode == "raw" else list(req.keyframe_indices)
        p = self.abstraction_params
        events = find_events(frames, keyframes, p=p)
        check_abandoned()
        if not events:
            raise ServiceError(
                422,
                PlannerCode.NO_ACTIONS_FOUND,
                "the keyframes yield no pick-and-place event (no grasp-release pair with a visible change)",
                {"keyframes": keyframes, "frames": [f.index for f in frames], "mode": req.mode},
            )
        return baseline_plan(events, source=self.name, coverage=plan_coverage(frames, keyframes, events, p=p), p=p)

    def plan(self, req: PlanRequest) -> PlanResponse:
        if req.setting != "video" or req.ablation == "no_hit":
            raise setting_requires_vlm(req.setting if req.setting != "video" else "short_language")
        if req.baseline is None:
            raise ServiceError(422, PlannerCode.BASELINE_REQUIRED, "the reference planner plans from a baseline plan")
        rgb = blob_image(req.observation.rgb)
        try:
            subtasks = plan_subtasks(req.baseline, rgb, req.objects, req.done_steps, req.memory,
                                     params=self.match_params)
        except PlanningError as exc:
            raise planning_error(exc) from exc
        return PlanResponse(subtasks=subtasks)

    def verify(self, req: VerifyRequest) -> VerifyResult:
        try:
            return verify_step(req.subtask, blob_image(req.before.rgb), blob_image(req.after.rgb), req.objects_before,
                               req.objects_after, holding_after=req.after.robot_state.holding,
                               execution=req.execution, params=self.verify_params,
                               change=lambda: change_between(req.before, req.after, self.verify_params))
        except PlanningError as exc:
            raise planning_error(exc) from exc

    def still_done(self, req: KeptRequest) -> KeptResult:
        try:
            return still_done(req, self.verify_params.kept)
        except PlanningError as exc:
            raise planning_error(exc) from exc

    def select_grasp(self, req: SelectGraspRequest) -> SelectGraspResponse:
        try:
            index, reason = select_grasp(req.candidates, self.settings.max_gripper_width)
        except PlanningError as exc:
            raise planning_error(exc) from exc
        return SelectGraspResponse(index=index, reason=reason)
