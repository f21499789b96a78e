"""Settings of the coordinator service, read from `COORDINATOR_*` environment variables."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from pydantic import Field, model_validator
from supermimic.contracts.jobs import ROBOT_NAME_PATTERN
from supermimic.settings import ServiceSettings, service_config

ROBOT_NAME = re.compile(ROBOT_NAME_PATTERN.strip("^$"))
KEY_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}")


@dataclass(frozen=True)
class ApiKey:
    """One Bearer key: the id that owns the jobs it creates, and whether it may see everyone's (``admin``)."""

    owner: str
    secret: str = field(repr=False)
    admin: bool = False


@dataclass(frozen=True)
class WorkDeadline:
    """How long one service call may take: ``floor_s`` (start-up, transfer, a small input) plus ``s_per_unit`` for
    each unit of its input. A fixed deadline failed a 10.7 s 1080p demo whose abstraction needed 64 s."""

    floor_s: float
    s_per_unit: float
    unit: str  # what one unit is, for messages

    def seconds(self, units: float) -> float:
        return self.floor_s + self.s_per_unit * max(0.0, float(units))


@dataclass(frozen=True)
class StageDeadlines:
    """The per-call deadline of each stage whose work grows with its input; the other calls take ``service_timeout_s``.
    A megapixel-frame (Mpx·frame) is one frame of one million pixels: 320 frames of 1920x1080 are 663 of them."""

    hands: WorkDeadline  # MediaPipe over every demo frame
    abstract: WorkDeadline  # the reference parse reads the whole demo, not only its keyframes
    imagine: WorkDeadline  # per Mpx·frame·denoising step of the imagined video; POST then poll, bounded by this
    track: WorkDeadline  # per Mpx·frame of the imagined video
    depth: WorkDeadline  # per Mpx·frame given depth


class Settings(ServiceSettings):
    model_config = service_config("COORDINATOR_")

    port: int = 8000
    # Public API authentication: Bearer keys, each with the id that owns the jobs it creates.
    api_keys: str = Field(default="", description="comma-separated Bearer API keys, each 'id=key', 'id=key:admin' or "
                          "a bare 'key' (its id is derived from it). Two keys with one id share its jobs (rotation); "
                          "an admin key sees every job. Empty refuses every /v1 call")
    # `service_token` (inherited) is the token sent to the other services as X-Service-Token, not one checked here.

    redis_url: str = "redis://127.0.0.1:6379/0"
    key_prefix: str = Field(default="sm", description="namespace of every Redis key")
    artifact_root: str = Field(default="artifacts", description="folder or s3://bucket/prefix")
    s3_endpoint: str | None = None
    blobs_by_reference: bool = Field(default=True, description="send large media (the demo, its frames, observations, "
                                     "imagined videos, depth) to the services as artifact URIs, not inline base64. "
                                     "Needs a folder artifact store that every service mounts at the same path and "
                                     "lists in SM_BLOB_ROOTS (compose and deploy/ do); an s3:// store sends inline")
    blob_inline_max_bytes: int = Field(default=64 * 1024, ge=0, description="a blob up to this size, bytes, still "
                                       "travels inline: storing it would cost more than sending it")

    perception_url: str = "http://127.0.0.1:8003"
    planner_url: str = "http://127.0.0.1:8001"
    videogen_url: str = "http://127.0.0.1:8002"
    robot_url: str = Field(default="http://127.0.0.1:8004", description="the robot, when `robots` is empty")
    robots: str = Field(default="", description="the robots this coordinator drives, comma-separated name=url; a job "
                        "names one (options.robot) or takes any free one. Empty: one robot named 'robot' at robot_url")
    robot_lease_s: float = Field(default=30.0, gt=0, description="a job's lease on its robot, renewed while it runs; a "
                                 "dead worker's robot is free again after it")
    robot_wait_s: float = Field(default=3600.0, gt=0, description="longest a job waits in line for a robot")
    robot_poll_s: float = Field(default=0.25, gt=0, description="how often a waiting job asks for the robot again")

    workers: int = Field(default=2, ge=0, description="worker coroutines inside the API process (0: API only)")
    lease_s: float = Field(default=30.0, gt=0, description="a job's lease; a dead worker's job is reclaimed after it")
    max_deliveries: int = Field(default=3, ge=1, description="deliveries before a job goes to the dead-letter list")
    block_ms: int = Field(default=1000, ge=1, description="how long an idle worker blocks on the queue")
    retention_s: float = Field(default=7 * 24 * 3600.0, gt=0, description="finished jobs and artifacts expire after")
    events_maxlen: int = Field(default=10000, ge=100, description="cap of each job's event stream (approximate)")
    # Memory between jobs (worker.ProcessMemory).
    malloc_trim: bool = Field(default=True, description="when a worker process's last job ends, return the C "
                              "allocator's free pages to the system (glibc malloc_trim(0); no-op elsewhere), so its "
                              "idle RSS falls back instead of holding the biggest job's peak")

    trajectory_fn: str = Field(
        default="supermimic.geometry:trajectory_from_imagination", description="the one trajectory boundary, module:function"
    )
    service_timeout_s: float = Field(default=120.0, gt=0, description="per HTTP call to another service")
    service_retry_budget_s: float = Field(default=60.0, gt=0, description="how long a down service is retried")
    # Per-stage deadlines that follow the work (StageDeadlines): floor, s, plus seconds per unit of input. The rates
    # are about 5x what this project's reference backends measured on a shared 2-core CPU (the reference parse of a
    # 1080p demo: 64 s for 663 Mpx·frames, 0.1 s each), so a busy host is not mistaken for a stuck service.
    hands_deadline_floor_s: float = Field(default=30.0, gt=0, description="hands: seconds before any frame")
    hands_deadline_s_per_mpx_frame: float = Field(default=0.5, ge=0, description="hands: s per Mpx·frame of the demo")
    abstract_deadline_floor_s: float = Field(default=60.0, gt=0, description="abstract: seconds before any frame")
    abstract_deadline_s_per_mpx_frame: float = Field(default=0.5, ge=0, description="abstract: s per Mpx·frame of "
                                                     "the demo")
    imagine_deadline_floor_s: float = Field(default=120.0, gt=0, description="imagine: seconds before any step")
    imagine_deadline_s_per_mpx_frame_step: float = Field(default=5.0, ge=0, description="imagine: s per Mpx·frame·"
                                                         "denoising step (an estimate for Wan2.2 A14B on one H100 from "
                                                         "public figures, about 1.4; not measured here)")
    track_deadline_floor_s: float = Field(default=30.0, gt=0, description="track: seconds before any frame")
    track_deadline_s_per_mpx_frame: float = Field(default=0.5, ge=0, description="track: s per Mpx·frame imagined")
    depth_deadline_floor_s: float = Field(default=30.0, gt=0, description="depth: seconds before any frame")
    depth_deadline_s_per_mpx_frame: float = Field(default=1.0, ge=0, description="depth: s per Mpx·frame given depth")
    generation_poll_s: float = Field(default=0.5, gt=0)
    generation_resubmits: int = Field(default=2, ge=0, description="times a generation videogen lost (404: it "
                                      "restarted) is submitted again before the job fails")
    retry_after_s: int = Field(default=2, ge=1, description="poll hint on a running job")
    recording: bool = Field(default=True, description="write a Rerun recording of every job (artifact recording.rrd, "
                            "stored after the demo, after every attempt and at the end)")

    ui_session_ttl_s: float = Field(default=12 * 3600.0, gt=0, description="a dashboard session ends this long after "
                                    "its last request (and with the browser: its cookie has no Max-Age)")
    ui_vendor_dir: str = Field(default="", description="where `npm ci` put the dashboard's vendored assets; empty: "
                               "sm_coordinator/ui/node_modules")

    max_video_s: float = Field(default=600.0, gt=0, description="longest demo accepted, seconds")
    min_video_s: float = Field(default=0.0, ge=0)
    max_video_frames: int = Field(default=20000, ge=2)
    demo_max_side_px: int = Field(default=640, ge=64, description="longest side of the demo's working copy, px")
    demo_max_fps: float = Field(default=30.0, gt=0, description="frame rate of the demo's working copy, at most")
    demo_max_frames: int = Field(default=16, ge=1, description="frames sent to the planner's abstraction")
    demo_context: int = Field(default=1, ge=0, description="frames either side of a keyframe sent with it")

    @model_validator(mode="after")
    def _redis_auth(self) -> Settings:
        if self.profile != "local" and not urlsplit(self.redis_url).password:
            raise ValueError("SM_PROFILE=deployed needs a Redis password in COORDINATOR_REDIS_URL "
                             "(redis://:PASSWORD@host:6379/0)")
        return self

    def robot_urls(self) -> dict[str, str]:
        """name -> URL of every robot; raises ValueError on a malformed ``robots``."""
        if not self.robots.strip():
            return {"robot": self.robot_url}
        out: dict[str, str] = {}
        for item in self.robots.split(","):
            name, sep, url = item.strip().partition("=")
            if not sep or not ROBOT_NAME.fullmatch(name.strip()) or not url.strip():
                raise ValueError(f"COORDINATOR_ROBOTS entry {item!r} is not name=url (name: {ROBOT_NAME.pattern})")
            out[name.strip()] = url.strip()
        return out

    def keys(self) -> list[ApiKey]:
        """The configured API keys; raises ValueError on a malformed entry."""
        out = []
        for item in (k.strip() for k in self.api_keys.split(",")):
            if not item:
                continue
            owner, sep, secret = item.partition("=")
            if not sep:
                owner, secret = "key-" + hashlib.sha256(item.encode()).hexdigest()[:10], item
            secret, _, role = secret.partition(":")
            if not KEY_ID.fullmatch(owner) or not secret or role not in ("", "admin"):
                raise ValueError("COORDINATOR_API_KEYS entries are 'id=key', 'id=key:admin' or 'key' "
                                 f"(id: {KEY_ID.pattern}); one is not")
            out.append(ApiKey(owner=owner, secret=secret, admin=role == "admin"))
        return out

    def stage_deadlines(self) -> StageDeadlines:
        """The deadlines that follow the work, built here once."""
        mpx = "Mpx·frame"
        return StageDeadlines(
            hands=WorkDeadline(self.hands_deadline_floor_s, self.hands_deadline_s_per_mpx_frame, mpx),
            abstract=WorkDeadline(self.abstract_deadline_floor_s, self.abstract_deadline_s_per_mpx_frame, mpx),
            imagine=WorkDeadline(self.imagine_deadline_floor_s, self.imagine_deadline_s_per_mpx_frame_step,
                                 "Mpx·frame·step"),
            track=WorkDeadline(self.track_deadline_floor_s, self.track_deadline_s_per_mpx_frame, mpx),
            depth=WorkDeadline(self.depth_deadline_floor_s, self.depth_deadline_s_per_mpx_frame, mpx),
        )

    def ingest_params(self):
        """How a demo is brought to the working resolution and rate at submission, built here once."""
        from .ingest import IngestParams

        return IngestParams(max_side_px=self.demo_max_side_px, max_fps=self.demo_max_fps)
