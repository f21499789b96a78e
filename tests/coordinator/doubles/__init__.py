"""Test doubles of the four services the coordinator calls: small FastAPI apps that follow the shared contracts.

They share one ``World``: a tiny geometry-consistent tabletop (64x48 camera looking straight down from 1 m, object
``o1`` left, receptacle ``r1`` right), counters of what was called, and knobs for faults (slow execute, a generation
that never ends, verify failures). ``DoubleServer`` runs an app with uvicorn in a thread and can stop and restart it
on the same port, so a service is really down (connection refused) in between.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from supermimic import codec
from supermimic.contracts import (
    AppearanceDescriptor,
    BaselinePlan,
    Blob,
    CameraIntrinsics,
    DepthVideo,
    ExecuteResult,
    Generation,
    GraspCandidate,
    GraspsResponse,
    HandFrame,
    KeptResult,
    KeptVerdict,
    Keyframes,
    LeaseGrant,
    LeaseState,
    ObjectDescriptor,
    ObjectsResponse,
    Observation,
    PlanCoverage,
    PlanResponse,
    PlanStep,
    RobotState,
    SafetyLimits,
    SceneObject,
    SelectGraspResponse,
    Subtask,
    Track2D,
    TrackFrame,
    Transform,
    VerifyCheck,
    VerifyResult,
    Video,
    WristTrack,
)
from supermimic.contracts.common import Box3D
from supermimic.contracts.errors import (
    CommonCode,
    ErrorCode,
    PlannerCode,
    RobotCode,
    TrajectoryCode,
    TrajectoryError,
    UnmatchedDetails,
)
from supermimic.service import LEASE_TOKEN_HEADER

W, H = 64, 48
K = CameraIntrinsics(fx=60.0, fy=60.0, cx=32.0, cy=24.0, width=W, height=H)
# Camera 1 m above the base origin's (0.5, 0) looking down: x_cam = x_base, y_cam = -y_base, z_cam = -z_base.
T_BASE_CAM = np.array([[1, 0, 0, 0.5], [0, -1, 0, 0.0], [0, 0, -1, 1.0], [0, 0, 0, 1.0]])
OBJ_BOX = [16.0, 20.0, 24.0, 28.0]
LOC_BOX = [40.0, 20.0, 48.0, 28.0]
IMAGINED_FRAMES = 12


@dataclass
class World:
    M: int = 2
    execute_delay_s: float = 0.0
    verify_delay_s: float = 0.0  # /v1/verify answers this late (slower work than the caller's deadline)
    generation_never_ends: bool = False
    forget_generations: int = 0  # videogen "restarts" and forgets this many generations right after creating them
    verify_failures: int = 0  # this many verifications fail before the rest succeed
    undo_checks: int = 0  # this many /v1/still-done answers find every step asked about gone
    moved_within: bool = False  # a step found gone is, verified again on the scene now, still in its destination
    watched: list[list[int]] = field(default_factory=list)  # the steps of every /v1/still-done call
    reject_grasps: ErrorCode | None = None  # /v1/grasps answers 422 with this error code
    unmatched_step: int | None = None  # /v1/plan answers 422 unmatched_objects for this step while it is not done
    unexplained: list[list[float]] = field(default_factory=list)  # demo changes the baseline plan does not cover
    verify_executions: list[dict] = field(default_factory=list)  # the robot reports the verifier was given
    executions: list[str] = field(default_factory=list)  # command ids that really moved the robot
    robot_log: list[tuple[str, int | None, str]] = field(default_factory=list)  # (call, lease token, command id)
    lease_mark: int = 0  # the highest lease token the robot accepted
    stale_refused: list[int] = field(default_factory=list)  # tokens the robot refused as superseded
    duplicates: list[str] = field(default_factory=list)
    results: dict[str, ExecuteResult] = field(default_factory=dict)
    calls: dict[str, int] = field(default_factory=dict)
    object_queries: list[list[str] | None] = field(default_factory=list)  # the queries of every /v1/objects call
    grasp_receptacles: list[list[dict]] = field(default_factory=list)  # the receptacle masks of every /v1/grasps call
    generations: dict[str, Generation] = field(default_factory=dict)
    cancelled_generations: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def count(self, name: str) -> None:
        with self.lock:
            self.calls[name] = self.calls.get(name, 0) + 1

    def reset(self) -> None:
        fresh = World()
        for name in ("M", "execute_delay_s", "verify_delay_s", "generation_never_ends", "forget_generations",
                     "verify_failures", "undo_checks", "moved_within",
                     "reject_grasps",
                     "unmatched_step", "unexplained"):
            setattr(self, name, getattr(fresh, name))
        with self.lock:
            self.robot_log.clear()
            self.lease_mark = 0
            self.stale_refused.clear()
            self.verify_executions.clear()
            self.watched.clear()
            self.executions.clear()
            self.duplicates.clear()
            self.results.clear()
            self.calls.clear()
            self.object_queries.clear()
            self.grasp_receptacles.clear()
            self.generations.clear()
            self.cancelled_generations.clear()


def _box_mask(box: list[float]) -> np.ndarray:
    m = np.zeros((H, W), dtype=bool)
    m[int(box[1]):int(box[3]), int(box[0]):int(box[2])] = True
    return m


def scene_image() -> np.ndarray:
    img = np.full((H, W, 3), 200, dtype=np.uint8)
    img[_box_mask(OBJ_BOX)] = (220, 40, 40)
    img[_box_mask(LOC_BOX)] = (40, 40, 220)
    return img


def _base_point(u: float, v: float, z: float = 1.0) -> list[float]:
    p = np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z, 1.0])
    return (T_BASE_CAM @ p)[:3].round(4).tolist()


def scene_object(obj_id: str, box: list[float], receptacle: bool) -> SceneObject:
    u, v = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    return SceneObject(
        id=obj_id, mask=codec.mask_to_rle(_box_mask(box)), box=box, centroid=_base_point(u, v, 0.98),
        extent=[0.13, 0.13, 0.04], is_receptacle=receptacle, top_z=0.04, label=None,
        appearance=AppearanceDescriptor(hist=[1.0 / 48] * 48, mean_rgb=[200.0, 40.0, 40.0], area_px=64.0, aspect=1.0),
    )


OBSERVATION: Observation | None = None


def observation() -> Observation:
    global OBSERVATION
    if OBSERVATION is None:
        OBSERVATION = Observation(
            rgb=codec.image_blob(scene_image()), depth=codec.depth_blob(np.ones((H, W), np.float32)), K=K,
            T_base_cam=Transform.from_array(T_BASE_CAM),
            robot_state=RobotState(joint_positions=[0.0] * 7, ee_position=[0.3, 0.0, 0.4], ee_quat=[1, 0, 0, 0],
                                   gripper_width=0.08),
            timestamp=0.0,
        )
    return OBSERVATION


# ---------------------------------------------------------------- the four services


def perception_app(world: World) -> FastAPI:
    app = FastAPI()

    @app.post("/v1/hands")
    async def hands(request: Request) -> WristTrack:
        body = await request.json()
        frames = codec.video_frames(Video.model_validate(body["video"]))
        world.count("hands")
        t, h, w = frames.shape[:3]
        return WristTrack(fps=body["video"]["fps"], width=w, height=h, frames=[
            HandFrame(index=i, detected=True, wrist_px=[float(i), 10.0]) for i in range(t)])

    @app.post("/v1/objects")
    async def objects(request: Request) -> ObjectsResponse:
        body = await request.json()
        world.count("objects")
        with world.lock:
            world.object_queries.append(body.get("queries"))
        return ObjectsResponse(objects=[scene_object("o1", OBJ_BOX, False), scene_object("r1", LOC_BOX, True)],
                               table_z=0.0)

    @app.post("/v1/track")
    async def track(request: Request) -> Track2D:
        await request.body()
        world.count("track")
        start, end = np.array([20.0, 24.0]), np.array([44.0, 24.0])
        frames = []
        for i in range(IMAGINED_FRAMES):
            c = start + (end - start) * i / (IMAGINED_FRAMES - 1)
            frames.append(TrackFrame(index=i, box=[c[0] - 4, c[1] - 4, c[0] + 4, c[1] + 4], centroid_px=c.tolist(),
                                     scale=1.0, confidence=0.9))
        return Track2D(fps=8.0, width=W, height=H, frames=frames)

    @app.post("/v1/depth")
    async def depth(request: Request) -> DepthVideo:
        await request.body()
        world.count("depth")
        d = np.full((IMAGINED_FRAMES, H, W), 1.0, np.float32)
        payload = codec.encode_npz(depth=d, indices=np.arange(IMAGINED_FRAMES))
        return DepthVideo(depth=Blob.from_bytes(payload, "application/x-npz"), indices=list(range(IMAGINED_FRAMES)), scale=1.0, shift=0.0)

    @app.post("/v1/grasps")
    async def grasps(request: Request) -> Response:
        body = await request.json()
        world.count("grasps")
        with world.lock:
            world.grasp_receptacles.append(body.get("receptacles", []))
        if world.reject_grasps:
            return JSONResponse(status_code=422, content={
                "code": world.reject_grasps, "message": "object mask has fewer than 50 valid depth points",
                "details": {}})
        pos = _base_point(20.0, 24.0, 0.98)
        resp = GraspsResponse(candidates=[GraspCandidate(position=pos, quat=[1, 0, 0, 0], width=0.05, quality=0.9,
                                                         approach=[0, 0, -1])])
        return JSONResponse(resp.model_dump(mode="json"))

    return app


def planner_app(world: World) -> FastAPI:
    app = FastAPI()

    @app.post("/v1/keyframes")
    async def keyframes(request: Request) -> Keyframes:
        body = await request.json()
        world.count("keyframes")
        n = len(body["track"]["frames"])
        return Keyframes(indices=[0, n - 1], speed=[0.0] * n, epsilon_px=1.0)

    @app.post("/v1/abstract")
    async def abstract(request: Request) -> BaselinePlan:
        await request.body()
        world.count("abstract")
        coverage = PlanCoverage(complete=not world.unexplained, unexplained=world.unexplained, keyframes=2,
                                implied_steps=1) if world.unexplained else None
        return BaselinePlan(source="double", coverage=coverage, steps=[
            PlanStep(object=ObjectDescriptor(text=f"thing {i}"), destination=ObjectDescriptor(text="bowl"))
            for i in range(world.M)])

    @app.post("/v1/plan")
    async def plan(request: Request) -> PlanResponse:
        body = await request.json()
        world.count("plan")
        done = set(body.get("done_steps") or [])
        todo = [s for s in range(world.M) if s not in done]
        if world.unmatched_step in todo:
            return JSONResponse(status_code=422, content={
                "code": PlannerCode.UNMATCHED_OBJECTS, "message": f"step {world.unmatched_step}: no object looks like it",
                "details": UnmatchedDetails(step=world.unmatched_step).model_dump()})
        return PlanResponse(subtasks=[
            Subtask(index=k, step=s, desc=f"put thing {s} in the bowl", obj="o1", loc="r1", guide="move it")
            for k, s in enumerate(todo)])

    @app.post("/v1/select-grasp")
    async def select(request: Request) -> SelectGraspResponse:
        await request.body()
        world.count("select-grasp")
        return SelectGraspResponse(index=0, reason="best quality")

    @app.post("/v1/verify")
    async def verify(request: Request) -> VerifyResult:
        body = await request.json()
        world.count("verify")
        await asyncio.sleep(world.verify_delay_s)
        again = "-still" in request.headers.get("Idempotency-Key", "")  # a step verified again after a later motion
        with world.lock:
            fail = not world.moved_within if again else world.verify_failures > 0
            world.verify_failures -= 1 if fail and not again else 0
            world.verify_executions.append(body.get("execution"))
        checks = [VerifyCheck(name="grip", passed=True, detail="held"),
                  VerifyCheck(name="placement", passed=not fail, detail="not in the bowl" if fail else "in the bowl")]
        return VerifyResult(success=not fail, reason="placement: not in the bowl" if fail else "in the bowl",
                            checks=checks)

    @app.post("/v1/still-done")
    async def still_done(request: Request) -> KeptResult:
        body = await request.json()
        world.count("still-done")
        steps = [k["step"] for k in body["steps"]]
        with world.lock:
            gone = world.undo_checks > 0
            world.undo_checks -= 1 if gone else 0
            world.watched.append(steps)
        return KeptResult(steps=[KeptVerdict(step=k, kept=not gone, fallen_share=0.9 if gone else 0.0, pixels=64,
                                             detail="gone from there" if gone else "still there") for k in steps])

    return app


def videogen_app(world: World) -> FastAPI:
    app = FastAPI()
    frames = [scene_image() for _ in range(IMAGINED_FRAMES)]
    frames_zip = codec.encode_png_frames(frames)

    @app.post("/v1/generations", status_code=202)
    async def create(request: Request) -> Generation:
        body = await request.json()
        world.count("generate")
        gen = Generation(id=uuid.uuid4().hex, status="running" if world.generation_never_ends else "succeeded",
                         backend="double", created_at=time.time(), num_frames=IMAGINED_FRAMES, fps=8.0,
                         height=body["height"], width=body["width"])
        with world.lock:
            forget = world.forget_generations > 0
            world.forget_generations -= 1 if forget else 0
        if not forget:
            world.generations[gen.id] = gen
        return gen

    @app.get("/v1/generations/{gen_id}")
    async def get(gen_id: str) -> Response:
        if gen_id not in world.generations:
            return JSONResponse(status_code=404, content={"code": CommonCode.NOT_FOUND, "details": {},
                                                          "message": f"no generation {gen_id}"})
        return JSONResponse(world.generations[gen_id].model_dump(mode="json"))

    @app.post("/v1/generations/{gen_id}:cancel")
    async def cancel(gen_id: str) -> Generation:
        world.cancelled_generations.append(gen_id)
        world.generations[gen_id].status = "cancelled"
        return world.generations[gen_id]

    @app.get("/v1/generations/{gen_id}/video")
    async def video(gen_id: str, format: str = "mp4") -> Response:
        assert format == "frames"
        if gen_id not in world.generations:
            return JSONResponse(status_code=404, content={"code": CommonCode.NOT_FOUND, "details": {},
                                                          "message": f"no generation {gen_id}"})
        return Response(frames_zip, media_type=codec.PNG_FRAMES)

    return app


def robot_app(world: World) -> FastAPI:
    """The robot's contract, leases included: motion under a token older than the newest seen is a 409."""
    app = FastAPI()

    def token(request: Request) -> int | None:
        raw = request.headers.get(LEASE_TOKEN_HEADER)
        return int(raw) if raw else None

    def admit(t: int | None) -> JSONResponse | None:
        with world.lock:
            if t is None:
                return JSONResponse(status_code=428, content={"code": RobotCode.LEASE_REQUIRED, "message": "no lease",
                                                              "details": {}})
            if t < world.lease_mark:
                world.stale_refused.append(t)
                return JSONResponse(status_code=409, content={"code": RobotCode.STALE_LEASE, "message": "superseded",
                                                              "details": {"token": t, "current": world.lease_mark}})
            world.lease_mark = t
        return None

    @app.post("/v1/lease")
    async def lease(request: Request) -> JSONResponse:
        grant = LeaseGrant.model_validate(await request.json())
        refused = admit(grant.token)
        if refused is not None:
            return refused
        world.robot_log.append(("lease", grant.token, grant.holder))
        return JSONResponse(LeaseState(token=grant.token, holder=grant.holder).model_dump(mode="json"))

    @app.get("/v1/observation")
    async def obs(request: Request) -> Observation:
        world.count("observe")
        world.robot_log.append(("observe", token(request), ""))
        return observation()

    @app.get("/v1/limits")
    async def limits() -> SafetyLimits:
        return SafetyLimits(workspace=Box3D(min=[-1, -1, -0.1], max=[1.5, 1, 1.5]), min_height=0.0, table_z=0.0,
                            max_speed=0.5, max_acceleration=2.0, max_gripper_width=0.085)

    @app.post("/v1/execute")
    async def execute(request: Request) -> JSONResponse:
        body = await request.json()
        cid = body["command_id"]
        refused = admit(token(request))
        if refused is not None:
            return refused
        world.robot_log.append(("execute", token(request), cid))
        with world.lock:
            first = world.results.get(cid)
            if first is None:
                world.executions.append(cid)
                world.results[cid] = ExecuteResult(command_id=cid, status="completed", reached=True,
                                                   grasp_detected=True)
            else:
                world.duplicates.append(cid)
        if first is not None:
            return JSONResponse(first.model_copy(update={"duplicate": True}).model_dump(mode="json"))
        await asyncio.sleep(world.execute_delay_s)
        return JSONResponse(world.results[cid].model_dump(mode="json"))

    return app


# ---------------------------------------------------------------- trajectory stand-in


class _Plan:
    def __init__(self, command, artifacts):
        self.command, self.artifacts = command, artifacts


def trajectory_double(track, depth, depth_indices, observation, objects, subtask, grasp, *, command_id, limits,
                      ablation, room_for=()):
    """Stands in for ``supermimic.geometry.trajectory_from_imagination`` when that module is not importable: lifts
    the track's last centroid with the depth and the camera pose, nothing more."""
    from supermimic.contracts import ExecuteCommand, GraspPose

    if track is not None and all(f.centroid_px is None for f in track.frames):
        raise TrajectoryError(TrajectoryCode.TRACK_LOST, "no frame of the track has the object")
    end = _base_point(44.0, 24.0, float(depth[-1, 24, 44]) if depth is not None else 0.98)
    end[2] += 0.08
    cmd = ExecuteCommand(command_id=command_id, grasp=GraspPose(position=grasp.position, quat=grasp.quat,
                                                                width=grasp.width), waypoints=[end])
    return _Plan(cmd, {"trajectory.json": {"points": [end], "frame": "base"}})


def refusing_trajectory(*args, **kwargs):
    """The real geometry, whose every path is then refused as a carry that would hit something (what the geometry
    raises when its hand check fails), with the plan's intermediates kept on the error."""
    from supermimic.geometry import trajectory_from_imagination

    plan = trajectory_from_imagination(*args, **kwargs)
    artifacts = {**plan.artifacts, "refusal": "the palm would reach an obstacle"}
    raise TrajectoryError(TrajectoryCode.PATH_INFEASIBLE, "the palm would reach an obstacle", artifacts=artifacts)


def trajectory_fn_path() -> str:
    """The real geometry function when it exists, else this module's stand-in."""
    try:
        from supermimic.geometry import trajectory_from_imagination  # noqa: F401
    except ImportError:
        return "doubles:trajectory_double"
    return "supermimic.geometry:trajectory_from_imagination"


# ---------------------------------------------------------------- serving


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DoubleServer:
    """Serve an ASGI app with uvicorn in a background thread; ``stop()`` then ``start()`` reuses the port."""

    def __init__(self, app, port: int | None = None):
        self.app, self.port = app, port or free_port()
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> DoubleServer:
        config = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_level="error", lifespan="on",
                                access_log=False, timeout_graceful_shutdown=1)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError(f"server on port {self.port} did not start")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
            self.thread.join(timeout=10)
            self.server = None
