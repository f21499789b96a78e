"""A Rerun recording of every job (``recording.rrd``), written as the job goes.

Robotics engineers inspect runs with Rerun (LeRobot's dataset viewer uses it): ``rerun recording.rrd`` opens one in
the viewer that ``pip install rerun-sdk`` brings (the version pinned in ``requirements.lock``). One recording per job
(application ``super-mimic``, recording id = the job id). 3D is in the robot's base frame (m); 2D in pixels.

Timeline ``demo_frame`` (the demo's frame index):
  ``demo/video``                 the demo's frames (JPEG; at most ``demo_max_images``, every keyframe among them)
  ``demo/video/wrist``           the wrist in each frame, keyframes labelled (cleared where no hand was found)
  ``demo/video/wrist_track``     the whole wrist track (static)
  ``demo/wrist_speed``           the windowed mean wrist speed, and ``demo/epsilon`` the threshold ε (px/frame)
  ``demo/keyframes``             one log line per keyframe
Static: ``plan/baseline`` (the baseline plan), ``job/outcome`` (how the job ended), ``recording`` (this recording's
status, as in ``recording.json``).
One timeline per attempt, named by its key ``s<step>a<attempt>``: 0 is the observation the attempt starts from,
0..T-1 the imagined frames, T the observation after the motion (T = 1 without imagined frames):
  ``attempts/<key>/summary``                          the subtask, how the attempt ended, the verdict's checks
  ``attempts/<key>/world/cloud``                      the observation's RGB-D back-projected (before at 0, after at T)
  ``attempts/<key>/world/camera`` (+ ``/rgb``)        the camera (``T_base_cam``, K) and the observation's image
  ``attempts/<key>/world/imagination`` (+ ``/rgb``)   the same camera for the imagined frames, with the tracked
                                                      object's ``/mask`` (class 1), ``/box`` and ``/centroid``
  ``attempts/<key>/world/paths/raw``                  the object's path lifted from the imagination (unrefined)
  ``attempts/<key>/world/paths/refined``              the path after refinement (smoothness + collision)
  ``attempts/<key>/world/grasps/candidates``          every candidate's grip point, an arrow along its approach
  ``attempts/<key>/world/grasps/chosen``              the one the planner chose
  ``attempts/<key>/world/robot/commanded_waypoints``  the grasp point, then the waypoints sent to the robot:
                                                      commanded, not measured (the robot reports no end-effector path)
  ``attempts/<key>/world/robot/reported_ee``          the grip point the robot did report: at the start (0), and at
                                                      the release and the end of the motion (T)
The camera views project the 3D paths, grasps and cloud onto the images. A default blueprint lays out one tab for the
demo and one per attempt.

The stream goes to a spool file on the worker. After the demo, after every attempt and at the end the file is stored
through the ``ArtifactStore`` as ``recording.rrd`` (a running job's partial recording is downloadable: Rerun reads a
file without its footer up to its last complete message), with ``recording.json``: its status, what it holds, and any
error. A recorder error never fails the job: it is logged, and the recording is marked incomplete. A reclaimed job
streams the stored partial recording into its new stream and records on from there.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import shutil
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from supermimic import codec
from supermimic.contracts import BaselinePlan, JobError, Keyframes, Observation, SafetyLimits, WristTrack

from .evidence import AttemptEvidence, cloud_points, trajectory_paths

if TYPE_CHECKING:
    from .context import JobContext

log = logging.getLogger("coordinator.recording")

RECORDING = "recording.rrd"
MANIFEST = "recording.json"
APPLICATION_ID = "super-mimic"
DEMO_TIMELINE = "demo_frame"
SPOOL_PREFIX = "sm-recording-"  # the worker's local folder for a job's stream: <tmp>/sm-recording-<job>-<random>
ATTEMPT_KEY = re.compile(r"s\d+a\d+")  # an attempt's key (``AttemptId.key``), which names its timeline

KEYFRAME_COLOR = (255, 60, 60)
WRIST_COLOR = (255, 220, 0)
RAW_COLOR = (255, 150, 40)
REFINED_COLOR = (40, 200, 90)
COMMANDED_COLOR = (90, 140, 255)
REPORTED_COLOR = (230, 60, 230)
MASK_COLOR = (40, 200, 255)


@dataclass(frozen=True)
class RecordingParams:
    demo_max_images: int = 300  # demo frames logged as images (evenly spaced): about 10 MB of JPEG at 640 px
    jpeg_quality: int = 85  # frames go in as JPEG, about a tenth of their PNG size, artefacts hard to see
    cloud_max_points: int = 30_000  # per observation, about 0.5 MB; the viewer draws millions without effort
    approach_arrow_m: float = 0.05  # the arrow drawn along each grasp's approach, ending at its grip point
    point_radius_m: float = 0.004  # grasp and waypoint markers in 3D
    path_radius_m: float = 0.003  # 3D path lines


# ================================================================ what is logged (a stream, contracts and arrays)


def log_demo(rec: Any, frames: np.ndarray, fps: float, hands: WristTrack | None, keyframes: Keyframes | None,
             params: RecordingParams) -> None:
    """The demo on the ``demo_frame`` timeline: its frames, the wrist track, the speed curve and the keyframes."""
    import rerun as rr

    rec.reset_time()  # the stream's time is per thread, and a thread of the pool may have set another timeline
    n = len(frames)
    h, w = frames.shape[1:3]
    kf = {int(i) for i in keyframes.indices} if keyframes is not None else set()
    stride = max(1, math.ceil(n / params.demo_max_images))
    shown = set(range(0, n, stride)) | {i for i in kf if 0 <= i < n}
    wrist: dict[int, list[float]] = {}
    if hands is not None:
        sx, sy = w / hands.width, h / hands.height
        wrist = {f.index: [f.wrist_px[0] * sx, f.wrist_px[1] * sy] for f in hands.frames
                 if f.detected and f.wrist_px is not None}
    if wrist:
        rec.log("demo/video/wrist_track", rr.LineStrips2D([[wrist[i] for i in sorted(wrist)]], colors=[WRIST_COLOR],
                                                          radii=rr.Radius.ui_points(1.5)), static=True)
    for i in range(n):
        rec.set_time(DEMO_TIMELINE, sequence=i)
        if i in shown:
            rec.log("demo/video", rr.Image(np.ascontiguousarray(frames[i][..., :3])).compress(params.jpeg_quality))
        if i in wrist:
            key = i in kf
            rec.log("demo/video/wrist", rr.Points2D([wrist[i]], colors=[KEYFRAME_COLOR if key else WRIST_COLOR],
                                                    radii=rr.Radius.ui_points(6.0 if key else 4.0),
                                                    labels=[f"keyframe {i}"] if key else None))
        elif hands is not None:
            rec.log("demo/video/wrist", rr.Clear(recursive=False))
        if i in kf:
            rec.log("demo/keyframes", rr.TextLog(f"keyframe {i} at {i / fps:.2f} s", level="INFO"))
    if keyframes is not None and keyframes.speed:
        speed = np.asarray(keyframes.speed, dtype=float)
        idx = np.flatnonzero(speed >= 0)  # -1: no hand in the window
        rec.log("demo/wrist_speed", rr.SeriesLines(names="wrist speed (px/frame)", colors=[WRIST_COLOR]), static=True)
        rec.log("demo/epsilon", rr.SeriesLines(names="ε (px/frame)", colors=[KEYFRAME_COLOR]), static=True)
        rec.send_columns("demo/wrist_speed", indexes=[rr.TimeColumn(DEMO_TIMELINE, sequence=idx)],
                         columns=rr.Scalars.columns(scalars=speed[idx]))
        rec.send_columns("demo/epsilon", indexes=[rr.TimeColumn(DEMO_TIMELINE, sequence=np.arange(len(speed)))],
                         columns=rr.Scalars.columns(scalars=np.full(len(speed), keyframes.epsilon_px)))


def log_baseline(rec: Any, baseline: BaselinePlan) -> None:
    import rerun as rr

    rows = [f"| {k} | {s.object.text} | {s.destination.text} | {', '.join(map(str, s.keyframe_refs))} |"
            for k, s in enumerate(baseline.steps)]
    cov = baseline.coverage
    coverage = "" if cov is None else (f"\n\nCoverage of the demo: {'complete' if cov.complete else 'incomplete'} "
                                       f"({len(cov.unexplained)} unexplained change(s))")
    text = "\n".join([f"# Baseline plan ({baseline.source})", "", "| # | object | destination | keyframes |",
                      "| --- | --- | --- | --- |", *rows]) + coverage
    rec.log("plan/baseline", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def log_attempt(rec: Any, ev: AttemptEvidence, params: RecordingParams) -> None:
    """One attempt on its own timeline (see the module's docstring for what lies where)."""
    import rerun as rr

    k = ev.aid.key
    root = f"attempts/{k}"
    world = f"{root}/world"
    rec.reset_time()
    rec.set_time(k, sequence=0)
    end = len(ev.frames) if ev.frames is not None else 1  # T: the observation after the motion
    rec.log(world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the base frame: x forward, y left, z up
    rec.log(f"{root}/summary", rr.TextDocument(attempt_summary(ev), media_type=rr.MediaType.MARKDOWN))
    if ev.before is not None:
        log_observation(rec, world, ev.before, ev.limits, params)
    if ev.frames is not None and ev.before is not None:
        log_imagination(rec, k, world, ev, params)
        rec.set_time(k, sequence=0)

    if ev.trajectory is not None:
        paths = trajectory_paths(ev.trajectory)
        for name, color in (("raw", RAW_COLOR), ("refined", REFINED_COLOR)):
            strips = _strips(paths[name])
            if strips:
                rec.log(f"{world}/paths/{name}", rr.LineStrips3D(strips, colors=[color], radii=params.path_radius_m,
                                                                  labels=[name]),
                        rr.Points3D(np.concatenate(strips), colors=[color], radii=params.point_radius_m))

    if ev.grasps is not None and ev.grasps.candidates:
        pos = np.array([g.position for g in ev.grasps.candidates], dtype=float)
        approach = np.array([g.approach for g in ev.grasps.candidates], dtype=float) * params.approach_arrow_m
        labels = [f"{i}: q {g.quality:.2f}, {g.width * 100:.1f} cm" for i, g in enumerate(ev.grasps.candidates)]
        rec.log(f"{world}/grasps/candidates", rr.Arrows3D(origins=pos - approach, vectors=approach, labels=labels,
                                                           colors=[(200, 200, 200)]),
                rr.Points3D(pos, radii=params.point_radius_m, colors=[(200, 200, 200)]))
        if ev.choice is not None and 0 <= ev.choice.index < len(pos):
            c = ev.choice.index
            rec.log(f"{world}/grasps/chosen", rr.Arrows3D(origins=pos[c:c + 1] - approach[c:c + 1],
                                                          vectors=approach[c:c + 1], colors=[KEYFRAME_COLOR],
                                                          labels=[f"chosen {c}: {ev.choice.reason}"]),
                    rr.Points3D(pos[c:c + 1], radii=2 * params.point_radius_m, colors=[KEYFRAME_COLOR]))

    if ev.command is not None:
        commanded = np.array([ev.command.grasp.position, *ev.command.waypoints], dtype=float)
        rec.log(f"{world}/robot/commanded_waypoints",
                rr.LineStrips3D([commanded], colors=[COMMANDED_COLOR], radii=params.path_radius_m,
                                labels=["commanded: grasp, then the waypoints (not measured)"]),
                rr.Points3D(commanded, colors=[COMMANDED_COLOR], radii=params.point_radius_m,
                            labels=["grasp"] + [f"w{i}" for i in range(1, len(commanded))]))
    if ev.before is not None:
        rec.log(f"{world}/robot/reported_ee", rr.Points3D([ev.before.robot_state.ee_position], labels=["start"],
                                                          colors=[REPORTED_COLOR], radii=params.point_radius_m))

    rec.set_time(k, sequence=end)
    reported, names = [], []
    if ev.execution is not None and ev.execution.release_position is not None:
        reported.append(ev.execution.release_position)
        names.append("release")
    final = (ev.execution.final_state if ev.execution is not None and ev.execution.final_state is not None
             else ev.after.robot_state if ev.after is not None else None)
    if final is not None:
        reported.append(final.ee_position)
        names.append("end")
    if reported:
        rec.log(f"{world}/robot/reported_ee", rr.Points3D(reported, labels=names, colors=[REPORTED_COLOR],
                                                          radii=params.point_radius_m))
    if ev.after is not None:
        log_observation(rec, world, ev.after, ev.limits, params)


def log_observation(rec: Any, world: str, obs: Observation, limits: SafetyLimits | None,
                    params: RecordingParams) -> None:
    """The camera (``T_base_cam`` maps camera points to the base frame; OpenCV axes), its image, and the RGB-D as a
    point cloud in the base frame, at the stream's current time."""
    import rerun as rr

    rgb = codec.blob_image(obs.rgb)[..., :3]
    h, w = rgb.shape[:2]
    T = obs.T_base_cam.as_array()
    rec.log(f"{world}/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.Pinhole(image_from_camera=_intrinsics(obs, w, h), resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF))
    rec.log(f"{world}/camera/rgb", rr.Image(np.ascontiguousarray(rgb)).compress(params.jpeg_quality))
    pts, colors, _ = cloud_points(obs, limits, params.cloud_max_points)
    rec.log(f"{world}/cloud", rr.Points3D(pts.astype(np.float32), colors=colors, radii=rr.Radius.ui_points(2.0)))


def log_imagination(rec: Any, k: str, world: str, ev: AttemptEvidence, params: RecordingParams) -> None:
    """The imagined frames on the attempt's timeline, seen from the observation's camera, with the tracked mask, box
    and centroid (the track's pixels scaled to the frames')."""
    import rerun as rr

    assert ev.frames is not None and ev.before is not None
    frames, track = ev.frames, ev.track
    h, w = frames.shape[1:3]
    cam = f"{world}/imagination"
    T = ev.before.T_base_cam.as_array()
    rec.log(cam, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.Pinhole(image_from_camera=_intrinsics(ev.before, w, h), resolution=[w, h],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.2), static=True)
    rec.log(cam, rr.AnnotationContext([(1, ev.sub.obj or "object", MASK_COLOR)]), static=True)
    by_index = {f.index: f for f in track.frames} if track is not None else {}
    sx, sy = (w / track.width, h / track.height) if track is not None else (1.0, 1.0)
    for i, frame in enumerate(frames):
        rec.set_time(k, sequence=i)
        rec.log(f"{cam}/rgb", rr.Image(np.ascontiguousarray(frame[..., :3])).compress(params.jpeg_quality))
        if track is None:
            continue
        f = by_index.get(i)
        if f is None or f.lost:
            for part in ("mask", "box", "centroid"):
                rec.log(f"{cam}/{part}", rr.Clear(recursive=False))
            continue
        if f.mask is not None:
            mask = codec.rle_to_mask(f.mask)
            if mask.shape != (h, w):
                import cv2

                mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            rec.log(f"{cam}/mask", rr.SegmentationImage(mask.astype(np.uint8), opacity=0.5))
        if f.box is not None:
            x0, y0, x1, y1 = f.box
            rec.log(f"{cam}/box", rr.Boxes2D(array=[[x0 * sx, y0 * sy, x1 * sx, y1 * sy]],
                                              array_format=rr.Box2DFormat.XYXY, colors=[WRIST_COLOR]))
        if f.centroid_px is not None:
            rec.log(f"{cam}/centroid", rr.Points2D([[f.centroid_px[0] * sx, f.centroid_px[1] * sy]],
                                                   colors=[KEYFRAME_COLOR], radii=rr.Radius.ui_points(4.0)))


def log_outcome(rec: Any, status: str, error: JobError | None) -> None:
    import rerun as rr

    text = f"# Job {status}" + (f"\n\n**{error.code}** at stage {error.stage}: {error.message}" if error else "")
    rec.log("job/outcome", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def log_status(rec: Any, manifest: dict[str, Any]) -> None:
    import rerun as rr

    errors = "".join(f"\n- {e}" for e in manifest["errors"])
    text = f"# Recording: {manifest['status']}\n\nLogged: {', '.join(manifest['logged']) or 'nothing yet'}" + (
        f"\n\nNot recorded:{errors}" if errors else "")
    rec.log("recording", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def attempt_summary(ev: AttemptEvidence) -> str:
    s, o = ev.sub, ev.outcome
    lines = [f"# {ev.aid.key}: step {ev.aid.step}, attempt {ev.aid.attempt}", "",
             f"**{s.desc}** ({s.obj or '–'} → {s.loc or '–'})", "", f"guide: “{s.guide}”",
             f"precond: {'; '.join(s.precond) or '–'}", "",
             f"**{'succeeded' if o.success else 'failed'}**: {o.reason}", ""]
    if ev.verdict is not None:
        lines += [f"- {'✔' if c.passed else '✘'} {c.name}{f': {c.detail}' if c.detail else ''}" for c in ev.verdict.checks]
    if ev.execution is not None:
        lines += ["", f"robot: {ev.execution.status} (grasp detected: {ev.execution.grasp_detected}, reached: "
                      f"{ev.execution.reached}) {ev.execution.message}".rstrip()]
    if ev.choice is not None:
        lines += ["", f"grasp {ev.choice.index} chosen: {ev.choice.reason}"]
    lines += ["", "The robot reports no end-effector path: `world/robot/commanded_waypoints` is the motion as "
                  "commanded (grasp point, then the waypoints after the lift), `world/robot/reported_ee` the grip "
                  "points it did report (start, release, end)."]
    if ev.timings:
        lines += ["", "seconds: " + " · ".join(f"{k} {v:.2f}" for k, v in ev.timings.items())]
    return "\n".join(lines)


def blueprint(attempts: list[str]) -> Any:
    """The viewer's default layout: a tab for the demo and one per attempt, the time panel on the newest timeline."""
    import rerun.blueprint as rrb

    demo = rrb.Horizontal(
        rrb.Spatial2DView(origin="/demo/video", name="demo"),
        rrb.Vertical(rrb.TimeSeriesView(origin="/demo", contents=["/demo/wrist_speed", "/demo/epsilon"],
                                        name="wrist speed"),
                     rrb.TextLogView(origin="/demo/keyframes", name="keyframes"),
                     rrb.TextDocumentView(origin="/plan/baseline", name="baseline plan")),
        name="demo")
    tabs = [demo] + [rrb.Horizontal(
        rrb.Spatial3DView(origin=f"/attempts/{k}/world", name=f"{k}: base frame"),
        rrb.Vertical(rrb.Spatial2DView(origin=f"/attempts/{k}/world/imagination", name="imagined, tracked"),
                     rrb.Spatial2DView(origin=f"/attempts/{k}/world/camera", name="observation")),
        rrb.TextDocumentView(origin=f"/attempts/{k}/summary", name="summary"),
        column_shares=[3, 2, 1], name=k) for k in attempts]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=len(tabs) - 1),
                         rrb.TimePanel(timeline=attempts[-1] if attempts else DEMO_TIMELINE), collapse_panels=False)


def _intrinsics(obs: Observation, w: int, h: int) -> np.ndarray:
    """K scaled to an image of w x h (the imagined video or the observation may differ from the calibration's)."""
    from supermimic.geometry.lift import scale_intrinsics

    K = obs.K.matrix()
    return K if (w, h) == (obs.K.width, obs.K.height) else scale_intrinsics(K, w / obs.K.width, h / obs.K.height)


def _strips(points: list[list[float] | None]) -> list[np.ndarray]:
    """A path with missing points (None: not lifted) as the runs of points between them."""
    strips, run = [], []
    for p in points:
        if p is None:
            if run:
                strips.append(np.array(run, dtype=float))
            run = []
        else:
            run.append(p)
    if run:
        strips.append(np.array(run, dtype=float))
    return strips


# ================================================================ the stream and its file


# Rerun's process-wide registry of recordings is entered by creating a stream, sending a blueprint (which makes a
# stream of its own) and cleaning up orphaned streams. Two jobs of one worker process, each on its own event-loop
# thread, once hung for good with one thread in ``new_blueprint`` and the other in
# ``flush_and_cleanup_orphaned_recordings`` (py-spy, tests/coordinator/test_robot_leases.py, two robots). These
# calls hold this lock, one thread at a time; logging into a job's own stream does not take it.
RERUN_REGISTRY = threading.RLock()


class JobRecording:
    """One job's Rerun stream, written to ``<spool>/recording.rrd`` as it is logged. ``previous``: the recording a
    reclaimed job had stored, streamed in first, so the new file holds everything."""

    def __init__(self, job_id: str, spool: Path, previous: bytes | None = None):
        import rerun as rr
        from rerun.chunk import RrdReader

        self.path = spool / RECORDING
        with RERUN_REGISTRY:
            self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=job_id)
        self.stream.save(self.path)
        self.stream.send_recording_name(f"job {job_id}")
        if previous:
            carried = spool / "previous.rrd"
            carried.write_bytes(previous)
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", "RRD file has no footer")  # as expected: it is read whole
                    reader = RrdReader(carried)
                self.stream.send_chunks(reader.stream())
            finally:
                carried.unlink(missing_ok=True)

    def snapshot(self) -> bytes:
        """The file so far: every message logged, without the footer (written when the stream closes)."""
        self.stream.flush()
        return self.path.read_bytes()

    def finish(self) -> bytes:
        """Close the stream (which writes the footer) and return the whole file."""
        self.stream.flush()
        self.stream.disconnect()
        data = self.path.read_bytes()
        self.close()
        return data

    def close(self) -> None:
        """Drop the stream for good (after ``finish``, or to abandon it), with its native threads: see
        ``drop_orphaned_streams``."""
        stream = self.__dict__.pop("stream", None)
        if stream is None:
            return
        with RERUN_REGISTRY:
            stream.disconnect()
            del stream  # the last reference: the recording is orphaned now
            drop_orphaned_streams()


def send_blueprint(stream: Any, layout: Any) -> None:
    """``stream.send_blueprint(layout)`` without its leak. rerun-sdk's ``send_blueprint`` logs the layout into a
    blueprint stream of its own (``rerun.blueprint.api.create_in_memory_blueprint``) that it never disconnects, and
    orphan clean-up does not reach it: every call left two native threads and about a megabyte behind. A worker sends
    one per attempt, so its idle RSS grew ~40 MB per five-step job (the soak's worker records, 300 -> 434 MB over 7
    jobs; flat with recording off). The same steps as the SDK's, with that stream disconnected and cleaned up after.
    (They use the SDK's own helpers, ``RecordingStream._from_native`` and ``Blueprint._log_to_stream``: pinned with
    rerun-sdk in ``requirements.lock``; ``tests/coordinator/test_recording.py`` counts the threads.)"""
    import rerun_bindings
    from rerun.recording_stream import RecordingStream, get_application_id

    with RERUN_REGISTRY:
        holder = RecordingStream._from_native(rerun_bindings.new_blueprint(
            application_id=get_application_id(recording=stream), make_default=False, make_thread_default=False,
            default_enabled=True))
        try:
            _send_layout(holder, layout, stream)
        finally:
            holder.disconnect()
            del holder
            drop_orphaned_streams()


def _send_layout(holder: Any, layout: Any, stream: Any) -> None:
    """Its own frame, so the memory recording it takes from ``holder`` is gone before ``holder`` is cleaned up."""
    import rerun_bindings

    holder.set_time("blueprint", sequence=0)
    layout.to_blueprint()._log_to_stream(holder)
    rerun_bindings.send_blueprint(holder.memory_recording().storage, True, True, recording=stream.to_native())


def drop_orphaned_streams() -> None:
    """Rerun keeps a dropped ``RecordingStream``'s native side (its batcher and sink threads) until it is told to
    clean up orphaned recordings (rerun-io/rerun#2116; ``rr.init`` does it for the recordings it replaces). A worker
    opens one stream per job, so it does it after each one: else every job leaves two threads behind. The caller
    holds ``RERUN_REGISTRY`` (the clean-up enters rerun's registry of recordings, like dropping the stream before
    it)."""
    import rerun_bindings  # the SDK's native module, installed with rerun-sdk

    rerun_bindings.flush_and_cleanup_orphaned_recordings()


class Recorder:
    """The job's recording, as the loop sees it: every method logs one part, and none raises. A part that fails is
    logged as an error, and the recording is marked incomplete; the job goes on."""

    def __init__(self, ctx: JobContext | None, params: RecordingParams | None = None):
        self.ctx, self.params = ctx, params or RecordingParams()
        self.recording: JobRecording | None = None
        self.spool: Path | None = None
        self.logged: list[str] = []
        self.errors: list[str] = []
        self.sdk: str | None = None

    @classmethod
    def off(cls) -> Recorder:
        """A recorder that records nothing (recording switched off, or a context outside a worker's run)."""
        return cls(None)

    @classmethod
    async def open(cls, ctx: JobContext, params: RecordingParams | None = None) -> Recorder:
        """Start the job's recording; a reclaimed job's stored recording and manifest are carried over."""
        self = cls(ctx, params)
        previous: bytes | None = None
        try:
            if MANIFEST in ctx.job.artifacts:
                manifest = json.loads(await asyncio.to_thread(ctx.artifacts.get, ctx.id, MANIFEST))
                self.logged, self.errors = list(manifest.get("logged", [])), list(manifest.get("errors", []))
                if RECORDING in ctx.job.artifacts:
                    previous = await asyncio.to_thread(ctx.artifacts.get, ctx.id, RECORDING)
        except Exception as exc:  # a manifest that cannot be read: record again from what this run logs
            self._failed("the recording stored before the job was reclaimed", exc)
            self.logged, previous = [], None

        def start() -> None:
            import rerun

            self.sdk = rerun.__version__
            # a worker killed on this host left its spool behind: what it stored is carried over above
            for stale in Path(tempfile.gettempdir()).glob(f"{SPOOL_PREFIX}{ctx.id}-*"):
                shutil.rmtree(stale, ignore_errors=True)
            self.spool = Path(tempfile.mkdtemp(prefix=f"{SPOOL_PREFIX}{ctx.id}-"))
            try:
                self.recording = JobRecording(ctx.id, self.spool, previous)
            except Exception as exc:
                if previous is None:
                    raise
                # the stored recording could not be read back: this run's parts only
                self._failed("the recording stored before the job was reclaimed", exc)
                self.logged = []
                self.recording = JobRecording(ctx.id, self.spool)

        try:
            await asyncio.to_thread(start)
        except Exception as exc:
            self._failed("the recording could not start", exc)
            self.recording = None
            await self._store(final=False)
        return self

    # ------------------------------------------------------------ the parts

    async def demo(self, frames: np.ndarray, fps: float, hands: WristTrack | None, keyframes: Keyframes | None) -> None:
        await self._log("demo", lambda rec: log_demo(rec, frames, fps, hands, keyframes, self.params), store=False)

    async def baseline(self, baseline: BaselinePlan) -> None:
        await self._log("baseline", lambda rec: log_baseline(rec, baseline))

    async def attempt(self, ev: AttemptEvidence) -> None:
        def part(rec: Any) -> None:
            log_attempt(rec, ev, self.params)
            send_blueprint(rec, blueprint([*self.attempts(), ev.aid.key]))

        await self._log(ev.aid.key, part)

    async def close(self, status: str, error: JobError | None = None) -> None:
        """The job ended with ``status``: log how, close the file (its footer) and store it a last time."""
        if self.ctx is None:
            return
        if self.recording is not None:
            await self._log("outcome", lambda rec: log_outcome(rec, status, error), store=False)
        await self._store(final=True)
        if self.spool is not None:
            await asyncio.to_thread(shutil.rmtree, self.spool, True)

    def discard(self) -> None:
        """The run stopped without an outcome (the job is reclaimed later): drop the spool and store nothing more, so
        a stale copy never overwrites what the reclaiming worker stores."""
        recording, self.recording, self.ctx = self.recording, None, None
        try:
            if recording is not None:
                recording.close()
        except Exception:
            log.exception("the recording's stream did not close")
        if self.spool is not None:
            shutil.rmtree(self.spool, ignore_errors=True)

    # ------------------------------------------------------------ never raising

    async def _log(self, part: str, fn: Callable[[Any], None], store: bool = True) -> None:
        if self.ctx is None or self.recording is None or part in self.logged:
            return  # off, broken, or recorded before the job was reclaimed
        stream = self.recording.stream
        try:
            await asyncio.to_thread(fn, stream)
            self.logged.append(part)
        except Exception as exc:
            self._failed(part, exc)
        if store:
            await self._store(final=False)

    async def _store(self, final: bool) -> None:
        """``recording.rrd`` (the file so far, or the finished one) and ``recording.json`` through the store."""
        if self.ctx is None:
            return
        ctx = self.ctx
        try:
            files: dict[str, bytes] = {}
            if self.recording is not None:
                manifest = self.manifest(final)

                def read() -> bytes:
                    assert self.recording is not None
                    log_status(self.recording.stream, manifest)
                    return self.recording.finish() if final else self.recording.snapshot()

                files[RECORDING] = await asyncio.to_thread(read)
                if final:
                    self.recording = None
            files[MANIFEST] = json.dumps(self.manifest(final)).encode()
            await ctx.put_artifacts(files)  # the file first: the manifest never names more than it holds
        except Exception as exc:
            self._failed("storing the recording", exc)
            try:
                await ctx.put_artifacts({MANIFEST: json.dumps(self.manifest(final)).encode()})
            except Exception:
                log.exception("the recording's manifest could not be stored", extra={"fields": {"job": ctx.id}})

    def manifest(self, final: bool) -> dict[str, Any]:
        """``recording.json``. ``status``: ``recording`` while the job runs, ``complete`` once it ended with every
        part recorded, ``incomplete`` as soon as a part failed (``errors`` says which and why). ``final``: the job
        ended (and the file, when there is one, has its footer)."""
        status = "incomplete" if self.errors else ("complete" if final else "recording")
        return {"status": status, "final": final, "logged": list(self.logged), "errors": list(self.errors),
                "application_id": APPLICATION_ID, "recording_id": self.ctx.id if self.ctx else None,
                "timelines": [DEMO_TIMELINE] * ("demo" in self.logged) + self.attempts(),
                "rerun_sdk": self.sdk, "updated_at": time.time()}

    def attempts(self) -> list[str]:
        """The attempts recorded so far, in the order they ran."""
        return [k for k in self.logged if ATTEMPT_KEY.fullmatch(k)]

    def _failed(self, part: str, exc: BaseException) -> None:
        log.error("recording failed", exc_info=exc, extra={"fields": {"job": self.ctx.id if self.ctx else None,
                                                                      "part": part}})
        self.errors.append(f"{part}: {type(exc).__name__}: {exc}")
