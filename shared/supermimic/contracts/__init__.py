"""Super-Mimic wire contracts (pydantic v2). Every service imports its requests and responses from here."""

from .common import (
    Ablation,
    Blob,
    Box3D,
    CameraIntrinsics,
    Contract,
    ErrorBody,
    FrameName,
    MaskRLE,
    Setting,
    Transform,
)
from .jobs import (
    ArtifactList,
    JobError,
    JobList,
    JobOptions,
    JobProgress,
    JobPublic,
    JobResult,
    JobStatus,
    Stage,
    SubtaskRecord,
)
from .perception import (
    AppearanceDescriptor,
    DepthRequest,
    DepthVideo,
    GraspCandidate,
    GraspsRequest,
    GraspsResponse,
    HandFrame,
    HandsRequest,
    ObjectsRequest,
    ObjectsResponse,
    SceneObject,
    Track2D,
    TrackFrame,
    TrackRequest,
    Video,
    WristTrack,
)
from .planner import (
    AbstractRequest,
    BaselinePlan,
    DemoFrame,
    Keyframes,
    KeyframesRequest,
    ObjectDescriptor,
    PlanCoverage,
    PlanRequest,
    PlanResponse,
    PlanStep,
    SelectGraspRequest,
    SelectGraspResponse,
    Subtask,
    VerifyCheck,
    VerifyRequest,
    VerifyResult,
)
from .robot import (
    DemoRequest,
    Evaluation,
    ExecuteCommand,
    ExecuteResult,
    GraspPose,
    LeaseGrant,
    LeaseState,
    MotionEvaluation,
    Observation,
    ResetRequest,
    RobotState,
    SafetyLimits,
    SubtaskEvaluation,
)
from .trajectory import Trajectory3D
from .videogen import Generation, GenerationHints, GenerationProgress, GenerationRequest, GenerationStatus

__all__ = [name for name in dir() if not name.startswith("_")]
