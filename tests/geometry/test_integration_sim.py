"""End to end in simulation: reference-imagined video of the sim scene -> track -> depth -> lift -> refine -> command,
executed by the simulated xArm7, which carries the object into its destination.

Ground truth is used only to pick which segmented objects the subtask names (the planner's job, not under test here)
and to score the result."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def stack(tmp_path_factory):  # type: ignore[no-untyped-def]
    pytest.importorskip("sm_robot.backends.sim")
    pytest.importorskip("sm_perception.backends.reference")
    pytest.importorskip("sm_videogen.backends.reference")
    from sm_robot.backends import safety_limits
    from sm_robot.backends.sim import SimRobot
    from sm_robot.robot import CommandFence, SafetyLayer
    from sm_robot.settings import Settings as RobotSettings

    s = RobotSettings(task="meal_prep", seed=1, fence_path=str(tmp_path_factory.mktemp("fence") / "f.sqlite"))
    inner = SimRobot(s.task, s.seed, s.scene, s.width, s.height, s.gl)
    robot = SafetyLayer(inner, safety_limits(s, inner.table_z), CommandFence(s.fence_path))
    yield inner, robot
    robot.fence.close()


def _nearest(objects, p: np.ndarray):  # type: ignore[no-untyped-def]
    return min(objects, key=lambda o: float(np.linalg.norm(np.asarray(o.centroid[:2]) - p[:2])))


def test_imagined_path_carries_the_object_into_the_destination(stack) -> None:  # type: ignore[no-untyped-def]
    from sm_perception.backends.reference import AntipodalGrasps, ScaleCueDepth, TabletopObjects, TemplateFlowTracker
    from sm_perception.settings import Settings as PerceptionSettings
    from sm_videogen.backends import GenerationParams, ImagineHints
    from sm_videogen.backends.reference import KinematicImaginer
    from supermimic.codec import blob_depth, blob_image, rle_to_mask
    from supermimic.contracts import Subtask
    from supermimic.geometry import trajectory_from_imagination

    inner, robot = stack
    world = inner.world
    step = world.task.sequence[0]
    obs = robot.observe()
    rgb, depth = blob_image(obs.rgb), blob_depth(obs.depth)
    K, T = obs.K.matrix(), obs.T_base_cam.as_array()
    ps = PerceptionSettings()
    objects = TabletopObjects(ps).objects(rgb, depth, K, T, None).objects
    obj = _nearest(objects, world.object_pose(step.object)[0])
    dest = _nearest(objects, world.object_pose(step.destination)[0])
    assert obj.id != dest.id
    subtask = Subtask(index=0, desc=f"put the {step.object} in the {step.destination}", obj=obj.id, loc=dest.id,
                      guide="a robot moves the object into the container")

    mask = rle_to_mask(obj.mask)
    cam = lambda p: float((np.linalg.inv(T) @ np.append(p, 1.0))[2])  # noqa: E731
    h, w = depth.shape
    hints = ImagineHints(object_mask=mask, destination_box=tuple(dest.box), object_depth=cam(obj.centroid),
                         destination_depth=cam(dest.centroid), K=K, T_base_cam=T)
    frames = KinematicImaginer().imagine(rgb, subtask.guide, GenerationParams(num_frames=33, fps=16.0, height=h,
                                                                               width=w), hints, lambda *a: None)
    track = TemplateFlowTracker(ps).track(frames, 16.0, mask, None, None)
    dv = ScaleCueDepth().depth(frames, K, depth, track, list(range(len(frames))))
    cands = AntipodalGrasps(ps).grasps(rgb, depth, K, T, mask, 16).candidates
    grasp = max(cands, key=lambda g: (g.collision_free, g.quality))

    plan = trajectory_from_imagination(track, dv.depth, dv.indices, obs, objects, subtask, grasp,
                                       command_id="geometry-it-1", limits=robot.limits())
    assert len(plan.artifacts["rdp"]["frame_indices"]) >= 3
    result = robot.execute(plan.command)
    world.settle(0.5)
    assert result.status == "completed", result.message
    ok, detail = world.in_destination(step.object, step.destination)
    assert ok, detail
