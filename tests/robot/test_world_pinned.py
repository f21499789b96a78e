"""SimWorld's split into parts (scene, layout, render, control, scoring) changed no behaviour: the layouts, the
settled poses and one scripted pick-and-place of a seed are pinned to what the single-class SimWorld produced (the
motion's duration since changed on purpose: the transit)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from sm_robot.sim.layout import sample_layout
from sm_robot.tasks import load_task

# sha1 of the rounded layout {name: (x, y, yaw)} of the robot scene, recorded before the split
LAYOUTS = {
    ("meal_prep", 1): "1da7917fe651b853", ("meal_prep", 2): "9ce6109a72df44e6",
    ("tidy_up", 1): "b8af6f5f5b60d089", ("tidy_up", 2): "139d9f255ad39d41",
    ("irregular_traversal", 1): "c2848639ff49a391", ("irregular_traversal", 2): "e5abd81455e2b28d",
}


@pytest.mark.parametrize(("task", "seed"), list(LAYOUTS))
def test_a_seed_lays_out_the_scene_as_before(task: str, seed: int) -> None:
    spec = load_task(task)
    layout = sample_layout(spec, spec.scene_seed(seed, "robot"))
    text = json.dumps({k: [round(float(x), 9) for x in v] for k, v in sorted(layout.items())})
    assert hashlib.sha1(text.encode()).hexdigest()[:16] == LAYOUTS[(task, seed)]


@pytest.mark.slow
def test_a_scripted_pick_and_place_moves_as_before() -> None:
    """meal_prep, seed 1: settled poses (base frame, m), then the lemon into the fruit bowl."""
    from sm_robot.sim.scripted import scripted_command
    from sm_robot.sim.world import SimWorld

    world = SimWorld("meal_prep", seed=1, width=160, height=120)
    settled = {"bread": [0.6064, -0.0711, -0.0888], "cereal": [0.5566, 0.0757, -0.0371],
               "fruit_bowl": [0.5007, 0.327, -0.106], "green_ball": [0.3595, -0.0923, -0.0842],
               "lemon": [0.3888, 0.0419, -0.0922], "red_ball": [0.4833, -0.091, -0.0842],
               "snack_bin": [0.4787, -0.2731, -0.106]}
    for name, pos in settled.items():
        assert np.allclose(world.object_pose(name)[0], pos, atol=2e-4), name
    cmd = scripted_command(world, "lemon", "fruit_bowl", "pin:0:1")
    rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints, label="pin:0:1")
    assert (rep.status, rep.reached, rep.grasp_detected) == ("completed", True, True)
    # 10.4 s before the transit (across at home's height, then down to the pre-grasp and up before going home)
    assert rep.sim_time_s == pytest.approx(12.1, abs=0.06)
    assert np.allclose(rep.release_position, [0.5104, 0.3270, -0.0103], atol=2e-3)
    assert np.allclose(world.object_pose("lemon")[0], [0.5029, 0.3199, -0.0863], atol=2e-3)  # [0.5052, 0.3208, -0.0861] before
    assert [e.success for e in world.evaluate()] == [True, False, False, False, False]
    (motion,) = world.motion_evaluations()
    assert (motion.achieved, motion.advanced, motion.moved, motion.displaced) == ([0], True, "lemon", [])
