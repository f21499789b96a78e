"""Settings of the robot service, read from `ROBOT_*` environment variables."""

from __future__ import annotations

from pydantic import Field
from supermimic.settings import ServiceSettings, service_config


class Settings(ServiceSettings):
    model_config = service_config("ROBOT_")

    port: int = 8004
    backend: str = Field(default="sim", description="'sim' (robosuite/MuJoCo) or 'xarm' (UFACTORY xArm7 hardware)")
    task: str = Field(default="meal_prep", description="bundled task name or path to a task YAML (sim)")
    seed: int = 0
    scene: str = "robot"
    scoring: bool = Field(default=False, description="serve GET /v1/sim/evaluation (benchmark scorer only)")
    gl: str = Field(default="auto", description="MuJoCo offscreen GL: auto (egl, else osmesa), egl or osmesa")
    width: int = 640
    height: int = 480
    fence_path: str = Field(default="var/robot/fence.sqlite", description="persistent store of seen command ids and "
                            "of the highest lease token accepted")
    sim_reset_per_job: bool = Field(default=False, description="simulation only: the first lease a new job registers "
                                    "re-lays the scene (task, seed, scene above), as a lab resets the table between "
                                    "jobs; for soaks and scale-out tests that run many jobs on one arm")
    demo_cache: str = Field(default="var/robot/demos", description="simulation only: folder where POST /v1/demos "
                            "keeps each rendered demo (MP4 and ground-truth sidecar), reused for the same task, seed "
                            "and subtasks")
    require_lease: bool = Field(default=True, description="refuse POST /v1/execute without a current lease token "
                                "(X-Lease-Token): only the job holding the robot's lease moves the arm")
    # Safety limits, base frame, metres. The grip point must stay inside the box.
    workspace_min: list[float] = [0.10, -0.50, -0.12]
    workspace_max: list[float] = [0.75, 0.50, 0.45]
    min_height: float = Field(default=0.02, description="grip point above the table surface, m")
    max_speed: float = Field(default=0.5, description="m/s")
    max_acceleration: float = Field(default=2.5, description="m/s^2")
    max_gripper_width: float = 0.086
    # xArm7 hardware
    xarm_ip: str = "192.168.1.185"
    camera: str = Field(default="orbbec", description="'orbbec', 'realsense' or 'module:callable' (a factory taking "
                        "the camera calibration) (xarm backend)")
    calibration_path: str = Field(default="", description="YAML with K, T_base_cam and the arm's table/TCP/gripper "
                                  "calibration (see sm_robot/calibration.example.yaml)")
    xarm_api_factory: str = Field(default="", description="'module:callable' building an XArmAPI-like object from "
                                  "the IP; empty = xarm.wrapper.XArmAPI")
    xarm_approach_speed: float = Field(default=0.05, description="final approach, lift and retreat speed cap, m/s")
    xarm_reach_tol: float = Field(default=0.005, description="a move counts as reached within this distance, m")
    xarm_move_timeout: float = Field(default=30.0, description="longest blocking move or gripper action, s")
    xarm_gripper_speed: int = Field(default=3000, description="xArm Gripper speed, r/min (SDK units)")
