from __future__ import annotations

import numpy as np
import pytest
from sm_robot.sim.scripted import scripted_command

pytestmark = pytest.mark.slow


def test_back_projected_table_is_a_plane_at_the_table_height(world):
    rgb, depth = world.render_rgbd()
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    masks = world.segmentation()
    occupied = np.any(np.stack(list(masks.values())), axis=0)
    k, t = world.camera.K, world.camera.T_base_cam
    v, u = np.mgrid[0:k.height, 0:k.width]
    z = depth
    x = (u + 0.5 - k.cx) / k.fx * z
    y = (v + 0.5 - k.cy) / k.fy * z
    pts = np.stack([x, y, z], -1).reshape(-1, 3) @ t[:3, :3].T + t[:3, 3]
    pts = pts.reshape(k.height, k.width, 3)
    table = (~occupied) & (depth > 0) & (pts[..., 0] > 0.25) & (pts[..., 0] < 0.7) & (np.abs(pts[..., 1]) < 0.35)
    assert table.sum() > 20000
    err = np.abs(pts[..., 2][table] - world.table_z)
    assert np.median(err) < 0.001 and np.percentile(err, 99) < 0.003


def test_every_object_and_receptacle_is_in_view(world):
    masks = world.segmentation()
    for name in world.object_names + world.receptacle_names:
        assert masks[name].sum() > 200, name


def test_scripted_pick_and_place_from_true_poses_succeeds(world):
    step = world.task.sequence[0]
    world.reset(1)
    assert not world.in_destination(step.object, step.destination)[0]
    cmd = scripted_command(world, step.object, step.destination)
    rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints)
    world.settle(0.5)
    assert rep.status == "completed" and rep.grasp_detected
    assert rep.reached  # the grasp pose and the release point; the via points between are passed near, not stopped at
    ok, detail = world.in_destination(step.object, step.destination)
    assert ok, detail
    assert world.evaluate()[0].success


def test_reset_restores_the_same_episode_whatever_came_before(world):
    world.reset(4)
    q0 = world.joint_positions()
    poses0 = {n: world.object_pose(n)[0] for n in world.object_names}
    step = world.task.sequence[0]
    cmd = scripted_command(world, step.object, step.destination)
    world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints)
    assert np.abs(world.joint_positions() - q0).max() > 1e-3  # the episode moved the arm
    world.reset(4)
    assert np.allclose(world.joint_positions(), q0, atol=1e-6)
    for n, p in poses0.items():
        assert np.allclose(world.object_pose(n)[0], p, atol=1e-6), n


def test_free_spot_avoids_an_object_already_in_the_destination(world):
    from sm_robot.sim.scripted import free_spot

    world.reset(2)
    centre, _ = world.object_pose("fruit_bowl")
    assert np.allclose(free_spot(world, "red_ball", "fruit_bowl")[:2], centre[:2])
    lemon_z = world.object_pose("lemon")[0][2] - world.table_z + centre[2]
    world.set_object_pose("lemon", [centre[0], centre[1], lemon_z + 0.01])
    world.settle_until_still(1.0)
    spot = free_spot(world, "red_ball", "fruit_bowl")
    assert np.hypot(*(spot[:2] - world.object_pose("lemon")[0][:2])) > 0.06
    assert world.receptacle_volume("fruit_bowl").contains([spot[0], spot[1], centre[2] + 0.02])


def test_home_brings_drifted_joints_back_from_their_limits(world) -> None:
    """OSC's nullspace lets the wrist drift onto a joint limit over several motions; homing must undo it, or the
    safety layer refuses every later command."""
    import numpy as np
    from sm_robot.sim.world import HOME_Q

    q = world.data.qpos[world.physics.arm_qpos].copy()
    q[5], q[6] = -1.68, -2.8
    world.data.qpos[world.physics.arm_qpos] = q
    world.home()
    assert np.abs(world.data.qpos[world.physics.arm_qpos] - HOME_Q).max() < 0.05


def test_a_step_that_a_later_step_supersedes_is_scored_when_it_was_achieved():
    """Irregular Traversal moves red_cube to white_plate, later to cyan_plate: the first step cannot hold at the end,
    so the scorer credits it from the record of where the cube rested after each motion, in the sequence's order."""
    from sm_robot.sim.world import SimWorld

    w = SimWorld("irregular_traversal", seed=2)

    def put(obj: str, rec: str) -> None:
        c, _ = w.object_pose(rec)
        w.set_object_pose(obj, [c[0], c[1], c[2] + 0.04])
        w.settle(0.6)
        w.record_placements()  # what pick_and_place does at the end of every motion

    verdicts = lambda: [e.success for e in w.evaluate()]  # noqa: E731
    assert verdicts() == [False] * 8
    put("red_cube", "cyan_plate")  # out of order: red_cube's later step first
    put("red_cube", "white_plate")
    ev = w.evaluate()
    assert not ev[2].success  # its last step is judged now, and it is not in cyan_plate now
    assert not ev[0].success, ev[0].detail  # white_plate came after cyan_plate: no credit for the earlier step
    w.reset(2)
    put("red_cube", "white_plate")
    put("blue_cube", "black_plate")
    put("blue_cube", "black_plate")  # resting in the same place again is not a new placement
    put("red_cube", "cyan_plate")
    ev = w.evaluate()
    assert [e.success for e in ev[:3]] == [True, True, True], [e.detail for e in ev[:3]]
    assert "after motion 1" in ev[0].detail
    assert not any(e.success for e in ev[3:])
    put("blue_cube", "white_plate")
    assert verdicts()[1] and verdicts()[5]
    w.reset(2)
    assert verdicts() == [False] * 8  # reset clears the record


def test_the_scorer_records_each_motion_what_it_achieved_and_what_it_knocked_about(world):
    """Per motion: the task steps that hold after it, whether it advanced the task, the object held, and the other
    objects it displaced by more than 3 cm, with what touched them in which phase. The robot's report carries its proprioception."""
    world.reset(1)
    first, second = world.task.sequence[:2]
    cmd = scripted_command(world, first.object, first.destination)
    rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints, label="j:0:1")
    assert rep.status == "completed"
    assert rep.grip_width_closed > 0.01 and rep.grip_width_min_carry > 0.01  # an object between the fingers
    assert np.linalg.norm(np.subtract(rep.release_position[:2], cmd.waypoints[-1][:2])) < 0.02
    (m1,) = world.motion_evaluations()
    assert (m1.command_id, m1.achieved, m1.advanced, m1.moved, m1.displaced) == ("j:0:1", [0], True, first.object, [])
    assert m1.displaced_by == {}
    assert world.off_table() == []
    # the next carry sweeps through a third object at grasp height: it is knocked about, and recorded so
    victim = next(o for o in world.object_names if o not in (first.object, second.object))
    vp = world.object_pose(victim)[0]
    cmd2 = scripted_command(world, second.object, second.destination)
    sweep = [[vp[0], vp[1], cmd2.grasp.position[2] + 0.01], *cmd2.waypoints]
    world.pick_and_place(cmd2.grasp.position, cmd2.grasp.quat, sweep, label="j:1:1")
    m2 = world.motion_evaluations()[1]
    assert m2.moved == second.object and victim in m2.displaced and first.object not in m2.displaced
    # and what knocked it: something (a finger, a link or the held object) during the carry, not before the grasp
    hits = m2.displaced_by[victim]
    assert any(h.startswith("carry: ") for h in hits), hits
    assert not any(h.split(":")[0] in ("approach", "descend") for h in hits), hits
    assert set(world.off_table()) <= {victim}  # a ball swept hard enough rolls off the table: counted too


def test_a_step_onto_another_object_is_scored_as_stacking():
    """A task whose destination is an object (stacking): the scorer judges the space on top of it, not a
    receptacle, even when the support stands in a receptacle whose volume reaches over it; an object set down
    beside the support is not on it."""
    from pathlib import Path

    from sm_robot.sim.world import SimWorld

    task = Path(__file__).resolve().parents[1] / "tasks" / "stack_and_sort.yaml"
    world = SimWorld(task, seed=3, width=320, height=240)
    spot, _ = world.object_pose("black_spot")
    z = world.object_pose("blue_base")[0][2] + float(world.task.receptacle("black_spot").size[2])
    world.set_object_pose("blue_base", [spot[0], spot[1], z + 0.002])  # the support on the spot, as the task has it
    world.settle(0.6)
    assert world.placement("blue_base") == "black_spot"
    base, _ = world.object_pose("blue_base")
    top = float(world.collision_corners("blue_base")[:, 2].max())
    assert not world.in_destination("yellow_cube", "blue_base")[0]
    half = float(world.collision_corners("yellow_cube")[:, 2].max()) - world.object_pose("yellow_cube")[0][2]
    world.set_object_pose("yellow_cube", [base[0], base[1], top + half + 0.002])
    world.settle(0.6)
    ok, detail = world.in_destination("yellow_cube", "blue_base")
    assert ok, detail
    assert world.placement("yellow_cube") == "blue_base"
    step = next(i for i, s in enumerate(world.task.sequence) if s.destination == "blue_base")
    assert world.evaluate()[step].success
    beside = [base[0], base[1] + 0.09, world.object_pose("yellow_cube")[0][2] - (top - world.table_z)]
    world.set_object_pose("yellow_cube", beside)
    world.settle(0.6)
    ok, detail = world.in_destination("yellow_cube", "blue_base")
    assert not ok, detail
    assert world.placement("yellow_cube") != "blue_base"


def test_the_gripper_goes_down_and_up_only_above_the_grasp_and_the_release(world):
    """Transit: from home the gripper crosses at home's height, turns its wrist up there, and goes down to the
    pre-grasp vertically (the column the grasp check clears); after the release it goes up before crossing back. The
    straight diagonal it used to take swept a finger, still turning, through a tall carton beside the target
    (tidy_up 1005: the milk, knocked on the way to the marker; no check saw that path)."""
    from sm_robot.sim.rotations import quat_to_mat, rotation_error

    world.reset(4)
    step = world.task.sequence[0]
    cmd = scripted_command(world, step.object, step.destination)
    ctl = world.control
    home, _ = ctl.ee_pose()
    grasp_rot = quat_to_mat(cmd.grasp.quat)
    pre = np.asarray(cmd.grasp.position) + [0, 0, 0.10]
    seen: list[tuple[str, np.ndarray, np.ndarray]] = []
    real_step = ctl._control_step

    def record(target_p, target_r):
        real_step(target_p, target_r)
        p, r = ctl.ee_pose()
        seen.append((ctl.phase, p, r))

    ctl._control_step = record
    try:
        rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints, label="transit:0:1")
    finally:
        del ctl._control_step
    assert rep.status == "completed"
    approach = [(p, r) for ph, p, r in seen if ph == "approach"]
    low = [(p, r) for p, r in approach if p[2] < home[2] - 0.10]  # well below the crossing height
    assert low and len(low) < len(approach)
    for p, r in low:  # only above the pre-grasp, and with the wrist turned
        assert np.linalg.norm(p[:2] - pre[:2]) < 0.02, p
        assert np.linalg.norm(rotation_error(grasp_rot, r)) < 0.1
    release = np.asarray(rep.release_position)
    back = [p for ph, p, _ in seen if ph == "home"]
    assert back and all(np.linalg.norm(p[:2] - release[:2]) < 0.03 for p in back if p[2] < home[2] - 0.10)


def test_an_arm_that_loses_its_carry_sets_the_object_back_instead_of_dropping_it(world):
    """Held-out tidy_up 2414: the controller drifted 35 cm off the carry towards the base and the fingers opened there;
    the eraser fell off the table. The fingers now open only within ``RELEASE_TOL_M`` of the release point: a carry
    that does not get there (here, its last leg pushed 6 cm aside, as a drifting controller would) ends
    ``not_reached``, with the object set back down where it was picked up, on the table."""
    from sm_robot.sim.control import RELEASE_TOL_M

    world.reset(5)
    step = next(s for s in world.task.sequence if s.object == "bread")  # a box: the fingers hold it on flat faces
    cmd = scripted_command(world, step.object, step.destination)
    start, _ = world.object_pose(step.object)
    ctl = world.control
    release = np.asarray(cmd.waypoints[-1], float)
    real_move = ctl.move_to

    def drifting(goal, *a, **k):  # every move towards the release point ends 6 cm beside it
        goal = np.asarray(goal, float)
        if ctl.phase == "carry" and np.linalg.norm(goal - release) < 1e-9:
            goal = goal + [0.0, -0.06, 0.0]
        return real_move(goal, *a, **k)

    ctl.move_to = drifting
    try:
        rep = world.pick_and_place(cmd.grasp.position, cmd.grasp.quat, cmd.waypoints, label="drift:0:1")
    finally:
        del ctl.move_to
    assert rep.status == "not_reached" and not rep.reached, rep
    assert rep.release_position is None  # never let go at the release
    end, _ = world.object_pose(step.object)
    assert np.linalg.norm(end[:2] - start[:2]) < 0.05, (start, end)  # set back where it was
    assert step.object not in world.off_table()
    assert 0.06 > RELEASE_TOL_M
