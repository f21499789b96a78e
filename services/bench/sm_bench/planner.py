"""Planner benchmark: keyframes, sequence recovery, endpoint latency and VLM request sizes.

    .venv/bin/python -m sm_bench.planner [--tasks meal_prep tidy_up irregular_traversal] [--seeds 3]
        [--cache-dir .cache/demos] [--hands sidecar|mediapipe] [--json out.json]

Per (task, seed): the demo renderer's video (``sm_robot.demo.render.cached_demo``), the wrist track (the sidecar's
ground-truth wrist, standing in for an ideal hand tracker, or MediaPipe through ``sm_perception``), keyframes,
the reference parser's baseline plan, and a plan over the robot scene (``SimWorld(scene="robot")``, another layout)
segmented by perception's tabletop segmentation. The scorer maps scene ids to true names by mask overlap with the
simulator's segmentation (ground truth, scorer only). Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Any

import numpy as np
from supermimic.codec import decode_video, depth_blob, image_blob, rle_to_mask
from supermimic.contracts import HandFrame, SceneObject
from supermimic.stack import DEMO_CACHE

from sm_bench import mask_iou

TASKS = ("meal_prep", "tidy_up", "irregular_traversal")
TOLERANCE = 5  # frames


def keyframe_scores(keys: list[int], truth: list[int]) -> tuple[int, int, int]:
    """(true events with a keyframe within ±TOLERANCE, keyframes near some true event, keyframes)."""
    hit = sum(any(abs(k - t) <= TOLERANCE for k in keys) for t in truth)
    good = sum(any(abs(k - t) <= TOLERANCE for t in truth) for k in keys)
    return hit, good, len(keys)


def parse_exact(plan, subtasks) -> bool:
    """The parse alone against the demo's truth, with no robot scene: as many steps as the demo has, and the plan's
    demo identities a consistent one-to-one renaming of the true names (the same object picked again has the same
    ref, one receptacle keeps one ref), with a step onto an object (stacking) exactly where the truth's destination
    is one of the objects. (Keyframes are scored on their own, above.)"""
    if len(plan.steps) != len(subtasks):
        return False
    objects = {t.object for t in subtasks}
    fwd: dict[str, str] = {}
    back: dict[str, str] = {}
    for i, (step, t) in enumerate(zip(plan.steps, subtasks, strict=True)):
        for name, ref in zip((t.object, t.destination), plan.refs(i), strict=True):
            if fwd.setdefault(name, ref) != ref or back.setdefault(ref, name) != name:
                return False
        if (step.destination.is_receptacle is False) != (t.destination in objects):
            return False
    return True


def name_of(obj: SceneObject, truth_masks: dict[str, np.ndarray]) -> str:
    m = rle_to_mask(obj.mask)
    best, best_iou = "?", 0.0
    for name, t in truth_masks.items():
        if name == "robot":
            continue
        iou = mask_iou(m, t)
        if iou > best_iou:
            best, best_iou = name, iou
    return best


def mediapipe_detections(video: bytes, video_path: str, frames: np.ndarray) -> list:
    """MediaPipe's raw detections per frame of ``video`` (the bytes of ``video_path``, decoded into ``frames``), kept
    beside it (``<video>.mediapipe-<version>.json``, keyed by the video's SHA-256): the detector is deterministic and
    takes most of a parse's time, so a second run over the same demos re-runs only the linker and the parse."""
    import hashlib
    from pathlib import Path

    import mediapipe
    from sm_perception.algorithms.hands import Detection, MediaPipeHands

    digest = hashlib.sha256(video).hexdigest()
    path = Path(f"{video_path}.mediapipe-{mediapipe.__version__}.json")
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("sha256") == digest:
            return [[Detection(np.asarray(d["landmarks"], dtype=float), d["handedness"], d["score"]) for d in per]
                    for per in saved["frames"]]
    dets = MediaPipeHands().detect(frames)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"sha256": digest, "frames": [[{"landmarks": d.landmarks.tolist(),
                                                              "handedness": d.handedness, "score": float(d.score)}
                                                             for d in per] for per in dets]}))
    tmp.replace(path)
    return dets


def hands_for(info, video: bytes, frames: np.ndarray, mode: str) -> list[HandFrame]:
    if mode == "mediapipe":
        from sm_perception.algorithms.hands import pick_demonstrating_hand

        picked = pick_demonstrating_hand(mediapipe_detections(video, info.video_path, frames))
        return [HandFrame(index=i, detected=d is not None, wrist_px=d.landmarks[0].tolist() if d else None,
                          landmarks_px=d.landmarks.tolist() if d else None) for i, d in enumerate(picked)]
    return [HandFrame(index=i, detected=p is not None, wrist_px=p) for i, p in enumerate(info.wrist_px)]


def robot_scene(task: str, seed: int):
    from sm_perception.backends.reference import TabletopObjects
    from sm_perception.settings import Settings as PerceptionSettings
    from sm_robot.sim.world import SimWorld

    world = SimWorld(task, seed=seed, scene="robot")
    rgb, depth = world.render_rgbd()
    cam = world.camera
    objects = TabletopObjects(PerceptionSettings()).objects(rgb, depth, cam.K.matrix(), cam.T_base_cam, None).objects
    return world, rgb, depth, objects, world.segmentation()


def run_demo(task: str, seed: int, cache_dir: str, hands_mode: str, settings) -> dict[str, Any]:
    from sm_planner.abstraction import DemoImage, baseline_plan, find_events, plan_coverage
    from sm_planner.keyframes import track_keyframes
    from sm_planner.planning import PlanningError, plan_subtasks
    from sm_robot.demo.render import cached_demo

    info = cached_demo(task, seed, cache_dir)
    with open(info.video_path, "rb") as fh:
        video = fh.read()
    frames, fps = decode_video(video)
    hands = hands_for(info, video, frames, hands_mode)
    t0 = time.perf_counter()
    kf = track_keyframes(hands, fps, info.width, info.height, settings.keyframe_params())  # as the route
    truth = sorted([s.grasp for s in info.subtasks] + [s.release for s in info.subtasks])
    t1 = time.perf_counter()
    demo = [DemoImage(i, f, h) for i, (f, h) in enumerate(zip(frames, hands, strict=True))]
    events = find_events(demo, kf.indices)
    plan = baseline_plan(events, coverage=plan_coverage(demo, kf.indices, events))
    t2 = time.perf_counter()
    world, rgb, _, objects, masks = robot_scene(task, seed)
    try:
        subtasks = plan_subtasks(plan, rgb, objects, [])
        got = [(name_of(next(o for o in objects if o.id == s.obj), masks),
                name_of(next(o for o in objects if o.id == s.loc), masks)) for s in subtasks]
        error = None
    except PlanningError as exc:
        got, error = [], exc.code
    t3 = time.perf_counter()
    want = [tuple(x) for x in info.sequence]
    return {
        "task": task, "seed": seed, "keyframes": kf.indices, "truth": truth,
        "kf": keyframe_scores(kf.indices, truth), "events": len(events), "sequence": got, "want": want,
        "exact": got == want, "parse_exact": parse_exact(plan, info.subtasks), "steps_right": sum(a == b for a, b in zip(got, want, strict=False)),
        "error": error, "objects": len(objects),
        "flagged": not plan.coverage.complete, "unexplained": plan.coverage.unexplained,
        "time": {"keyframes": t1 - t0, "abstract": t2 - t1, "plan": t3 - t2},
    }


def latency(settings, reps: int = 5) -> dict[str, float]:
    """Mean latency per endpoint (reference backend, in-process HTTP) on a small synthetic scene."""
    from fastapi.testclient import TestClient
    from sm_planner.app import create_app
    from supermimic.codec import mask_to_rle, video_message
    from supermimic.contracts import CameraIntrinsics, Observation, RobotState, Transform, WristTrack
    from supermimic.contracts import HandFrame as HF

    rng = np.random.default_rng(0)
    h, w = 240, 320
    table = np.full((h, w, 3), (150, 160, 140), np.uint8)
    frames, hands = [], []
    rest, src, dst = np.array([160.0, 200.0]), np.array([60.0, 60.0]), np.array([250.0, 150.0])
    legs = [(rest, rest, 20), (rest, src, 30), (src, src, 20), (src, dst, 45), (dst, dst, 20), (dst, rest, 30),
            (rest, rest, 15)]
    path = np.concatenate([np.linspace(a, b, n) for a, b, n in legs])
    grasp, release = 50 + 10, 50 + 20 + 45 + 10
    for i, p in enumerate(path):
        img = table.copy()
        img[130:190, 210:290] = (240, 240, 240)
        obj = src if i < grasp else (dst if i >= release else p)
        img[int(obj[1]) - 7:int(obj[1]) + 7, int(obj[0]) - 7:int(obj[0]) + 7] = (210, 30, 30)
        lm = p + rng.normal(0, 6, (21, 2)) + [0, -10]
        lm[0] = p + [0, 25]
        pts = lm.astype(np.int32)
        import cv2

        cv2.fillConvexPoly(img, cv2.convexHull(pts), (224, 172, 140))
        frames.append(img)
        hands.append(HF(index=i, detected=True, wrist_px=lm[0].tolist(), landmarks_px=lm.tolist()))
    track = WristTrack(fps=30, width=w, height=h, frames=hands)
    mask = np.zeros((h, w), bool)
    mask[50:70, 50:70] = True
    plate = np.zeros((h, w), bool)
    plate[130:190, 210:290] = True
    from supermimic.appearance import describe_region

    def so(i, m, rec):
        return SceneObject(id=f"obj_{i}", mask=mask_to_rle(m), box=[0, 0, 1, 1], centroid=[0.4, 0.1 * i, 0.02],
                           extent=[0.05, 0.05, 0.05], appearance=describe_region(frames[0], m), is_receptacle=rec,
                           opening={"min": [0.3, 0.05, 0], "max": [0.5, 0.15, 0.1]} if rec else None)

    objs = [so(0, mask, False), so(1, plate, True)]
    obs = Observation(rgb=image_blob(frames[0]), depth=depth_blob(np.ones((h, w), np.float32)),
                      K=CameraIntrinsics(fx=300, fy=300, cx=160, cy=120, width=w, height=h),
                      T_base_cam=Transform.from_array(np.eye(4)),
                      robot_state=RobotState(joint_positions=[0] * 7, ee_position=[0, 0, 0], ee_quat=[0, 0, 0, 1],
                                             gripper_width=0.08), timestamp=0)
    out: dict[str, list[float]] = {}
    with TestClient(create_app(settings.model_copy(update={"log_level": "WARNING"}))) as c:
        for _ in range(100):
            if c.get("/readyz").status_code == 200:
                break
            time.sleep(0.05)

        def hit(name, path, body):
            t = time.perf_counter()
            r = c.post(path, json=body)
            out.setdefault(name, []).append(time.perf_counter() - t)
            return r

        for _ in range(reps):
            kf = hit("keyframes", "/v1/keyframes", {"track": track.model_dump(mode="json")}).json()
            ab = hit("abstract", "/v1/abstract", {
                "frames": [{"index": k, "image": image_blob(frames[k]).model_dump(mode="json")} for k in kf["indices"]],
                "keyframe_indices": kf["indices"], "video": video_message(frames, 30).model_dump(mode="json"),
                "track": track.model_dump(mode="json")})
            if ab.status_code != 200:
                raise RuntimeError(f"abstract failed in the latency scene: {ab.text}")
            plan = hit("plan", "/v1/plan", {"baseline": ab.json(), "observation": obs.model_dump(mode="json"),
                                            "objects": [o.model_dump(mode="json") for o in objs]}).json()
            st = plan["subtasks"][0]
            hit("verify", "/v1/verify", {"before": obs.model_dump(mode="json"), "after": obs.model_dump(mode="json"),
                                         "objects_before": [o.model_dump(mode="json") for o in objs],
                                         "objects_after": [o.model_dump(mode="json") for o in objs], "subtask": st})
            cands = [{"position": [0.4, 0, 0.02], "quat": [0, 0, 0, 1], "width": 0.04, "quality": q,
                      "approach": [0, 0, -1]} for q in rng.random(16)]
            hit("select-grasp", "/v1/select-grasp", {"observation": obs.model_dump(mode="json"), "candidates": cands})
    return {k: statistics.mean(v) for k, v in out.items()}


class DryRunChat:
    """A transport that records what the VLM backend would send and answers with a minimal valid JSON, to size the
    requests (tokens) without a model. Image tokens follow Qwen2.5-VL: one token per 28x28 pixels."""

    def __init__(self, answers: dict[str, str]):
        self.answers, self.log = answers, []

    def complete(self, messages, schema, schema_name, max_tokens):
        import base64

        from sm_planner.backends.foundation import ChatAnswer
        from supermimic.codec import decode_png

        text_chars, image_tokens, images = 0, 0, 0
        for m in messages:
            parts = m["content"] if isinstance(m["content"], list) else [{"type": "text", "text": m["content"]}]
            for p in parts:
                if p["type"] == "text":
                    text_chars += len(p["text"])
                else:
                    img = decode_png(base64.b64decode(p["image_url"]["url"].split(",", 1)[1]))
                    image_tokens += int(np.ceil(img.shape[0] / 28) * np.ceil(img.shape[1] / 28))
                    images += 1
        text_chars += len(json.dumps(schema))
        answer = self.answers[schema_name]
        self.log.append({"schema": schema_name, "images": images, "text_tokens": text_chars // 4,
                         "image_tokens": image_tokens, "completion_tokens": len(answer) // 4})
        return ChatAnswer(answer, text_chars // 4 + image_tokens, len(answer) // 4, "stop")


def vlm_sizes(result: dict[str, Any] | None, settings) -> list[dict[str, Any]]:
    """Request sizes of the VLM backend for one real robot scene (or a blank one)."""
    from sm_planner.backends.foundation import VLMPlanner
    from supermimic.contracts import (
        AbstractRequest,
        DemoFrame,
        GraspCandidate,
        Observation,
        PlanRequest,
        RobotState,
        SelectGraspRequest,
        Transform,
        VerifyRequest,
    )

    world, rgb, depth, objects, _ = robot_scene("meal_prep", 0)
    ids = [o.id for o in objects]
    answers = {
        "AbstractAnswer": json.dumps({"steps": [{"object": "yellow lemon", "destination": "white bowl",
                                                 "keyframes": [0, 1]}] * 5}),
        "PlanAnswer": json.dumps({"subtasks": [{"step": i, "desc": "put the yellow lemon in the white bowl",
                                                "obj": ids[0], "loc": ids[-1], "guide": "a robot arm picks up the "
                                                "yellow lemon and places it in the white bowl", "precond": []}
                                               for i in range(5)]}),
        "VerifyAnswer": json.dumps({"success": True, "reason": "the lemon rests in the bowl",
                                    "object_id_after": ids[0]}),
        "GraspAnswer": json.dumps({"index": 0, "reason": "centred on the body"}),
    }
    chat = DryRunChat(answers)
    p = VLMPlanner(settings.model_copy(update={"backend": "foundation"}), transport=chat)
    cam = world.camera
    K = cam.K
    obs = Observation(rgb=image_blob(rgb), depth=depth_blob(depth), K=K, T_base_cam=Transform.from_array(
        np.asarray(cam.T_base_cam)), robot_state=RobotState(joint_positions=[0] * 7, ee_position=[0.3, 0, 0.3],
                                                            ee_quat=[0, 0, 0, 1], gripper_width=0.08), timestamp=0)
    frames = [DemoFrame(index=i, image=image_blob(rgb)) for i in range(10)]
    rows = []
    bp = p.abstract(AbstractRequest(frames=frames, keyframe_indices=list(range(10))))
    rows.append(("abstract (10 keyframes)", chat.log[-1]))
    for setting, instr in (("video", None), ("video_constraints", "put everything in the bowl"),
                           ("skill_generalization", None), ("short_language", "put the fruit in the bowl")):
        p.plan(PlanRequest(baseline=bp, observation=obs, objects=objects, setting=setting, instruction=instr))
        rows.append((f"plan ({setting})", chat.log[-1]))
    from supermimic.contracts import Subtask

    st = Subtask(index=0, desc="put the lemon in the bowl", obj=ids[0], loc=ids[-1], guide="g")
    p.verify(VerifyRequest(before=obs, after=obs, objects_before=objects, objects_after=objects, subtask=st))
    rows.append(("verify", chat.log[-1]))
    cands = [GraspCandidate(position=list(objects[0].centroid), quat=[0, 0, 0, 1], width=0.05, quality=0.5,
                            approach=[0, 0, -1]) for _ in range(16)]
    p.select_grasp(SelectGraspRequest(observation=obs, candidates=cands, subtask=st))
    rows.append(("select-grasp (16 candidates)", chat.log[-1]))
    return [{"request": name, **row} for name, row in rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cache-dir", default=str(DEMO_CACHE))  # the checkout's one demo cache (SUPERMIMIC_DEMO_CACHE)
    ap.add_argument("--hands", choices=["sidecar", "mediapipe"], default="sidecar")
    ap.add_argument("--skip-demos", action="store_true", help="only latency and VLM request sizes")
    ap.add_argument("--json", default=None)
    ap.add_argument("--skip-latency", action="store_true", help="only the demo tables")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

    from sm_planner.settings import Settings

    settings = Settings()
    results = []
    if not args.skip_demos:
        for task in args.tasks:
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                r = run_demo(task, seed, args.cache_dir, args.hands, settings)
                results.append(r)
                print(f"<!-- {task} seed {seed}: parse_exact={r['parse_exact']} exact={r['exact']} kf={r['kf']} "
                      f"flagged={r['flagged']} unexplained={r['unexplained']} got={r['sequence']} "
                      f"error={r['error']} -->", flush=True)
        print(f"\n### Keyframes (±{TOLERANCE} frames, hands: {args.hands})\n")
        print("| task | demos | recall | precision | extra keyframes |")
        print("| --- | --- | --- | --- | --- |")
        for task in args.tasks:
            rs = [r for r in results if r["task"] == task]
            hit = sum(r["kf"][0] for r in rs)
            n_true = sum(len(r["truth"]) for r in rs)
            good = sum(r["kf"][1] for r in rs)
            n_keys = sum(r["kf"][2] for r in rs)
            print(f"| {task} | {len(rs)} | {hit / max(n_true, 1):.1%} | {good / max(n_keys, 1):.1%} | "
                  f"{(n_keys - good) / max(n_true, 1):.1%} |")
        print("\n### Sequence recovery (reference planner; the parse alone against the demo's truth, and mapped "
              "onto the robot scene segmented by perception)\n")
        print("| task | demos | parse exact | mapped exact | mapped steps right | mean abstract s | mean plan s |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for task in args.tasks:
            rs = [r for r in results if r["task"] == task]
            steps = sum(r["steps_right"] for r in rs) / max(sum(len(r["want"]) for r in rs), 1)
            print(f"| {task} | {len(rs)} | {sum(r['parse_exact'] for r in rs) / max(len(rs), 1):.0%} | "
                  f"{sum(r['exact'] for r in rs) / max(len(rs), 1):.0%} | {steps:.0%} | "
                  f"{statistics.mean(r['time']['abstract'] for r in rs):.2f} | "
                  f"{statistics.mean(r['time']['plan'] for r in rs):.2f} |")
        print("\n### Plan coverage: the parse checked against the demo's start and end scenes\n")
        print("| task | demos | parse short (events < steps) | short and flagged | flagged but not short |")
        print("| --- | --- | --- | --- | --- |")
        for task in args.tasks:
            rs = [r for r in results if r["task"] == task]
            short = [r for r in rs if r["events"] < len(r["want"])]
            print(f"| {task} | {len(rs)} | {len(short)} | {sum(r['flagged'] for r in short)} | "
                  f"{sum(r['flagged'] for r in rs if r not in short)} |")
    if args.skip_latency:
        if args.json:
            with open(args.json, "w") as fh:
                json.dump({"results": results}, fh, indent=1, default=str)
        return
    print("\n### Mean latency per endpoint (reference backend, in-process HTTP, 320x240 scene)\n")
    print("| endpoint | mean ms |")
    print("| --- | --- |")
    lat = latency(settings)
    for k, v in lat.items():
        print(f"| {k} | {1000 * v:.1f} |")
    print("\n### VLM backend request sizes (dry run, Qwen2.5-VL image tokens = 28x28 px patches)\n")
    print("| request | images | prompt text tokens (est.) | image tokens | completion tokens (est.) |")
    print("| --- | --- | --- | --- | --- |")
    sizes = vlm_sizes(None, settings)
    for row in sizes:
        print(f"| {row['request']} | {row['images']} | {row['text_tokens']} | {row['image_tokens']} | "
              f"{row['completion_tokens']} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"results": results, "latency": lat, "vlm": sizes}, fh, indent=1, default=str)


if __name__ == "__main__":
    main()
