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

    q = world.data.qpos[world._arm_qpos].copy()
    q[5], q[6] = -1.68, -2.8
    world.data.qpos[world._arm_qpos] = q
    world.home()
    assert np.abs(world.data.qpos[world._arm_qpos] - HOME_Q).max() < 0.05
