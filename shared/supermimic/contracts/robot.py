"""Robot contracts: what a real robot sees (observation) and does (execute), nothing more."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .common import MAX_SEED, Blob, Box3D, CameraIntrinsics, Contract, Quat, Transform, Vec3

MAX_LEASE_TOKEN = 2**53 - 1  # exact in every JSON reader, and within the robot store's 64-bit integers


class RobotState(Contract):
    """Proprioception. Positions in the base frame, metres; joints in radians."""

    joint_positions: list[float]
    ee_position: Vec3 = Field(description="end-effector (grip point) position, base frame, m")
    ee_quat: Quat = Field(description="end-effector orientation, base frame, (x, y, z, w)")
    gripper_width: float = Field(description="finger opening, m")
    holding: bool = Field(default=False, description="grasp detected from finger width and pad contact")
    moving: bool = False
    estopped: bool = False


class Observation(Contract):
    """One RGB-D frame with its calibration and the robot's state, exactly what a real setup provides.

    ``rgb`` is a PNG (H x W x 3, uint8). ``depth`` is an NPZ holding ``depth`` as float32 metres along the camera z
    axis, 0 where the sensor has no return. ``T_base_cam`` maps camera-frame points to the base frame.
    """

    rgb: Blob
    depth: Blob
    K: CameraIntrinsics
    T_base_cam: Transform
    robot_state: RobotState
    timestamp: float = Field(description="seconds; simulation time in simulation, UNIX time on hardware")
    seq: int = Field(default=0, description="monotonic observation counter")


class GraspPose(Contract):
    """A parallel-jaw grasp: the grip point (between the finger pads) and the gripper orientation, base frame."""

    position: Vec3
    quat: Quat
    width: float = Field(ge=0.0, description="opening before closing, m")


class ExecuteCommand(Contract):
    """One pick-and-place: approach -> grasp -> lift -> follow waypoints -> release -> retreat.

    The approach crosses at the robot's home height and goes down to the pre-grasp (``approach_height`` above the
    grasp, along its approach axis) vertically; after the retreat the gripper rises to home's height before it goes
    home. So the only strokes near the table are the column above the grasp and the planned waypoints.
    ``waypoints`` are grip-point positions in the base frame (m), after the lift and ending at the release point.
    ``command_id`` fences execution: the robot performs a given id at most once.
    """

    command_id: str = Field(min_length=1, max_length=200)
    grasp: GraspPose
    waypoints: list[Vec3] = Field(min_length=1)
    approach_height: float = Field(default=0.10, ge=0.0, description="pre-grasp offset above the grasp, m")
    lift_height: float = Field(default=0.12, ge=0.0, description="lift after closing, m")
    release_width: float = Field(default=0.08, ge=0.0)
    retreat_height: float = Field(default=0.10, ge=0.0)
    max_speed: float | None = Field(default=None, gt=0, description="m/s; capped by the safety layer's limit")


ExecuteStatus = Literal["completed", "grasp_failed", "contact_lost", "limit_hit", "not_reached", "stopped", "error"]
"""``not_reached``: the arm did not come within tolerance of the release point, so the object was not let go there;
it was set back down where it was picked up (a carry that lost its path must not drop the object off the table)."""


class ExecuteResult(Contract):
    command_id: str
    status: ExecuteStatus
    reached: bool = Field(description="the grasp pose and the release point (the last waypoint) were reached within "
                                      "tolerance; the waypoints between may be via points, passed near at speed")
    grasp_detected: bool
    contact_lost: bool = False
    duplicate: bool = Field(default=False, description="this id was already executed; the robot did not move")
    message: str = ""
    duration_s: float = Field(default=0.0, description="wall time of the motion")
    sim_time_s: float | None = None
    final_state: RobotState | None = None
    # Proprioception along the motion: what a real arm reports, and what the verifier weighs besides the images.
    grip_width_closed: float | None = Field(default=None, ge=0.0,
                                            description="finger opening right after closing on the object, m")
    grip_width_min_carry: float | None = Field(default=None, ge=0.0,
                                               description="smallest finger opening seen while carrying, m (a slip "
                                                           "closes the fingers)")
    release_position: Vec3 | None = Field(default=None, description="grip point when the fingers opened, base "
                                                                    "frame, m (None when the motion never released)")


class LeaseGrant(Contract):
    """A job's exclusive lease on this robot, registered before its first command (``POST /v1/lease``).

    ``token`` is the fencing token the coordinator drew for the lease (strictly increasing per robot). The robot
    remembers the highest token registered or used and refuses motion under a lower one, so a job whose lease was
    taken over can no longer move the arm, even if it still believes it holds it.
    """

    token: int = Field(ge=1, le=MAX_LEASE_TOKEN, description="fencing token, strictly increasing per robot")
    holder: str = Field(default="", max_length=200, description="who holds it (job id and worker), for the logs")


class LeaseState(Contract):
    token: int = Field(ge=0, description="the highest fencing token this robot has accepted (0: none yet)")
    holder: str = ""


class ResetRequest(Contract):
    task: str = Field(min_length=1, max_length=4096, description="a bundled task's name, or a task file's path")
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    scene: Literal["robot", "demo"] = "robot"


class DemoRequest(Contract):
    """A synthetic human demonstration of a task (``POST /v1/demos``, simulation only): a hand moves the task's objects
    in its order through the task's *demo scene* (same kinds of objects, another layout and table, no robot)."""

    task: str = Field(min_length=1, max_length=4096,
                      description="a bundled task's name, or the path of a task file the robot service can read")
    seed: int = Field(default=0, ge=0, le=MAX_SEED, description="layout seed of the demo scene")
    subtasks: int | None = Field(default=None, ge=1, le=100,
                                 description="render only the first n steps of the task's sequence (short demos)")


class SubtaskEvaluation(Contract):
    index: int
    object: str
    destination: str
    success: bool
    detail: str = ""


class MotionEvaluation(Contract):
    """The scorer's record of one executed motion: what it achieved and what it disturbed."""

    command_id: str
    achieved: list[int] = Field(description="task steps whose predicate held right after this motion")
    advanced: bool = Field(description="this motion achieved a task step not held before it and undid none")
    moved: str | None = Field(default=None, description="the object the gripper held during the motion, if any")
    displaced: list[str] = Field(default_factory=list,
                                 description="other objects this motion moved by more than the displacement limit")
    displaced_by: dict[str, list[str]] = Field(
        default_factory=dict,
        description="for each displaced object, what touched it during the motion, as 'phase: part' (phase: approach, "
                    "descend, close, lift, carry, release, retreat, home, recover or settle; part: a robot body, "
                    "'held <object>' or 'object <object>'); an empty list: nothing but the table touched it")


class Evaluation(Contract):
    """Benchmark scorer's view. Served only when scoring is enabled; the pipeline never reads it."""

    task: str
    seed: int
    subtasks: list[SubtaskEvaluation]
    motions: list[MotionEvaluation] = Field(default_factory=list, description="one per executed motion, in order")
    displaced: list[str] = Field(default_factory=list,
                                 description="objects that some motion displaced while not holding them (> limit)")
    off_table: list[str] = Field(default_factory=list, description="objects no longer on the table or in a receptacle")
    displacement_limit_m: float = 0.03


class SafetyLimits(Contract):
    """The limits the robot layer enforces on every command; planners read them to stay inside."""

    workspace: Box3D = Field(description="grip point must stay inside, base frame")
    min_height: float = Field(description="minimum grip-point height above the table, m")
    table_z: float = Field(description="table surface height, base frame, m")
    max_speed: float = Field(description="m/s")
    max_acceleration: float = Field(description="m/s^2")
    max_gripper_width: float = Field(description="m")
