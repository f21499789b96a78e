"""Planner (Human Intent Translator) contracts: keyframes, baseline plan, subtasks, verification, grasp choice."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .common import Ablation, Blob, Contract, MaskRLE, Setting, Vec3
from .perception import AppearanceDescriptor, GraspCandidate, HandFrame, SceneObject, Video, WristTrack
from .robot import ExecuteResult, Observation


class KeyframesRequest(Contract):
    track: WristTrack
    window: int | None = Field(default=None, ge=1, le=10_000, description="half window Δt in frames")
    epsilon: float | None = Field(default=None, gt=0, le=1, description="speed threshold, fraction of the image "
                                                                        "diagonal")
    min_gap: int | None = Field(default=None, ge=1, le=10_000, description="minimum frames between keyframes")


class Keyframes(Contract):
    """Keyframe indices by the paper's stationarity criterion, plus the speed curve they came from."""

    indices: list[int]
    speed: list[float] = Field(description="windowed mean wrist speed per frame, px/frame (NaN-free; -1 = no hand)")
    epsilon_px: float
    grip_changes: list[int] = Field(
        default_factory=list, description="frames where the hand closed or opened (grip aperture from the 21 "
                                          "landmarks); empty for a track of wrists only")


class DemoFrame(Contract):
    """A frame of the demonstration with its hand detection (used to mask the hand out)."""

    index: int
    image: Blob
    hand: HandFrame | None = None


class AbstractRequest(Contract):
    frames: list[DemoFrame] = Field(min_length=1)
    keyframe_indices: list[int] = Field(default_factory=list)
    fps: float = 30.0
    mode: Literal["keyframes", "raw"] = Field(
        default="keyframes", description="'raw' for the no_parsing ablation: evenly sampled frames, no keyframes"
    )
    setting: Setting = "video"
    video: Video | None = Field(
        default=None, description="the whole demo; the reference parser builds hand-free scene states from it"
    )
    track: WristTrack | None = Field(default=None, description="hands per frame of ``video`` (masks the hand out)")


class ObjectDescriptor(Contract):
    """An object or destination of the demonstration, described so it can be found in another scene."""

    text: str
    appearance: AppearanceDescriptor | None = None
    is_receptacle: bool | None = None
    ref: str | None = Field(default=None, description="identity within the demo: steps moving the same thing share it")


class PlanStep(Contract):
    """One step of the baseline plan: what was moved where."""

    action: Literal["pick_and_place"] = "pick_and_place"
    object: ObjectDescriptor
    destination: ObjectDescriptor
    keyframe_refs: list[int] = Field(default_factory=list)


class PlanCoverage(Contract):
    """Does the plan account for everything the demo shows? Two pieces of evidence beside the parsed steps.

    ``unexplained`` are places (demo pixels, u, v) where the scene at the end of the demo differs from the scene at its
    start and no step's source or landing covers the change. ``unpaired_carries`` are pairs of consecutive keyframes
    that no step uses, between which the hand travelled: each pick-and-place shows as a grasp and a release keyframe
    with a carry between them. Either is an event the parse missed."""

    complete: bool = Field(description="no unexplained change and no unpaired carry")
    unexplained: list[list[float]] = Field(default_factory=list, description="centres of unexplained changes, px")
    keyframes: int = 0
    keyframes_unpaired: list[int] = Field(default_factory=list)
    unpaired_carries: list[list[int]] = Field(
        default_factory=list, description="pairs of keyframes no step uses, with the hand carrying between them")
    implied_steps: int = Field(default=0, description="the parsed steps plus the unpaired carries")


class BaselinePlan(Contract):
    steps: list[PlanStep]
    source: str = Field(description="backend that produced it")
    coverage: PlanCoverage | None = Field(default=None, description="how the plan was checked against the demo")

    def refs(self, i: int) -> tuple[str, str]:
        """The demo identities (object ref, destination ref) of step ``i``; a step without refs is its own."""
        s = self.steps[i]
        return s.object.ref or f"o@{i}", s.destination.ref or f"d@{i}"


class Subtask(Contract):
    """τ_n = (desc, obj, loc, guide, precond). ``obj`` and ``loc`` are ids of scene objects."""

    index: int = Field(ge=0, description="position in the plan")
    step: int | None = Field(default=None, description="the baseline plan step it comes from")
    desc: str
    obj: str
    loc: str
    guide: str = Field(description="prompt for the image-to-video model")
    precond: list[str] = Field(default_factory=list)


class PlanRequest(Contract):
    baseline: BaselinePlan | None
    observation: Observation
    objects: list[SceneObject]
    instruction: str | None = Field(default=None, max_length=2000)
    setting: Setting = "video"
    ablation: Ablation | None = None
    done_steps: list[int] = Field(default_factory=list, description="baseline steps already verified")
    memory: dict[str, Vec3] = Field(
        default_factory=dict,
        description="where each baseline identity (object/destination ref) was last seen, base frame, m: the "
                    "caller's memory across replans, a prior for matching the baseline to the scene",
    )


class PlanResponse(Contract):
    subtasks: list[Subtask]


class VerifyRequest(Contract):
    before: Observation
    after: Observation
    objects_before: list[SceneObject] = Field(default_factory=list)
    objects_after: list[SceneObject]
    subtask: Subtask
    execution: ExecuteResult | None = Field(
        default=None, description="the robot's report of the motion (proprioception: grip widths, release point)")


VerifyCheckName = Literal["execution", "grip", "release", "at_rest", "absence", "destination", "placement", "kept"]


class VerifyCheck(Contract):
    """One independent piece of evidence the verifier weighed. A step is verified only when every check passed."""

    name: VerifyCheckName
    passed: bool
    detail: str = ""


class VerifyResult(Contract):
    success: bool
    reason: str
    checks: list[VerifyCheck] = Field(default_factory=list, description="the evidence, in the order it was weighed")
    object_id_after: str | None = Field(default=None, description="the target as re-segmented after the motion")


class KeptStep(Contract):
    """A step verified earlier: where what it left showed in the observation it was verified on."""

    step: int = Field(ge=0, description="the plan step")
    since: Observation = Field(description="the observation the step was verified on")
    region: MaskRLE = Field(description="where its result showed in ``since``: the target's segment, or its "
                                        "destination's where the target was not segmented on its own")


class KeptRequest(Contract):
    """Whether steps verified earlier are still done in ``now``: a later motion may have carried off, knocked over
    or pushed out what they left."""

    now: Observation
    steps: list[KeptStep] = Field(min_length=1, max_length=64)


class KeptVerdict(Contract):
    step: int
    kept: bool = Field(description="False: what the step left is gone from where it was verified")
    fallen_share: float = Field(ge=0, le=1, description="share of the region's pixels whose surface fell away")
    pixels: int = Field(ge=0, description="pixels judged (valid in both depth images)")
    detail: str


class KeptResult(Contract):
    steps: list[KeptVerdict]


class SelectGraspRequest(Contract):
    observation: Observation
    candidates: list[GraspCandidate] = Field(min_length=1)
    subtask: Subtask | None = None


class SelectGraspResponse(Contract):
    index: int
    reason: str
