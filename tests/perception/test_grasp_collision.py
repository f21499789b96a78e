"""Grasp candidates avoid a neighbour: the fingers arrive fully open and sweep the descent and the closing, so a
cube 2 cm beside the target along one axis makes the sampler close along the other."""

import numpy as np
from sm_perception.algorithms.grasps import GripperGeometry, sample_antipodal_grasps
from supermimic.geometry.collision import CollisionModel, GripperModel, clearances

TABLE_Z = 0.0
VIEW = np.array([1.0, 0.0, 0.6])  # the camera, base frame: it sees the tops and the +x faces
# no extent: only the grip point (what a model-free check amounts to)
NO_MODEL = CollisionModel(GripperModel(open_width=0.0, finger_half_x=0.0, finger_thickness=0.0, fingertip_below=0.0,
                                       finger_top=0.0, knuckle_half=(0.0, 0.0), knuckle_z=(0.0, 0.0),
                                       palm_half=(0.0, 0.0), palm_z=(0.0, 0.0)), margin=0.0, include_arm=False)


def seen_cube(centre_xy: tuple[float, float], size: float = 0.04, step: float = 0.002) -> np.ndarray:
    """The top and the +x face of a cube on the table, as one elevated camera on the +x side sees them."""
    cx, cy = centre_xy
    h = size / 2
    a = np.arange(-h, h + 1e-9, step)
    u, v = np.meshgrid(a, a)
    top = np.stack([cx + u.ravel(), cy + v.ravel(), np.full(u.size, size)], axis=1)
    zz = np.arange(0.0, size + 1e-9, step)
    v2, z2 = np.meshgrid(a, zz)
    side = np.stack([np.full(v2.size, cx + h), cy + v2.ravel(), z2.ravel()], axis=1)
    return np.concatenate([top, side])


TARGET = seen_cube((0.40, 0.0))
NEIGHBOUR = seen_cube((0.46, 0.0))  # its face 2 cm from the target's +x face


def sweeps_into(grasp, points: np.ndarray, g: GripperGeometry) -> bool:  # type: ignore[no-untyped-def]
    """The full model's verdict: the descent with open fingers, or the closing, meets ``points``."""
    found = clearances(points, grasp.position, grasp.rotation, grasp.width, CollisionModel(),
                       closing_from=g.approach_opening, sweep_back=g.approach_height)
    return min(d for _, d, _ in found) < 0


def test_the_chosen_grasp_closes_away_from_a_neighbour() -> None:
    g = GripperGeometry()
    grasps = sample_antipodal_grasps(TARGET, NEIGHBOUR, TABLE_Z, VIEW, g)
    top = grasps[0]
    assert top.collision_free
    closing = top.rotation[:, 1]
    assert abs(closing[0]) < 0.5, closing  # across the gap, not into it
    assert not sweeps_into(top, NEIGHBOUR, g)
    # the candidates that close towards the neighbour are all marked colliding
    towards = [c for c in grasps if abs(c.rotation[0, 1]) > 0.9]
    assert towards and not any(c.collision_free for c in towards)


def test_alone_the_target_may_be_closed_along_either_axis() -> None:
    g = GripperGeometry()
    grasps = sample_antipodal_grasps(TARGET, np.zeros((0, 3)), TABLE_Z, VIEW, g)
    free = [c for c in grasps if c.collision_free]
    assert any(abs(c.rotation[0, 1]) > 0.9 for c in free) and any(abs(c.rotation[1, 1]) > 0.9 for c in free)


def test_without_the_gripper_model_grasps_into_the_neighbour_pass_as_collision_free() -> None:
    bare = GripperGeometry(collision=NO_MODEL)
    grasps = sample_antipodal_grasps(TARGET, NEIGHBOUR, TABLE_Z, VIEW, bare, max_candidates=200)
    towards = [c for c in grasps if abs(c.rotation[0, 1]) > 0.9]
    assert towards and all(c.collision_free for c in towards)
    assert all(sweeps_into(c, NEIGHBOUR, GripperGeometry()) for c in towards)


def test_stray_mask_points_across_a_depth_jump_do_not_stretch_the_object() -> None:
    from sm_perception.algorithms.grasps import GraspParams

    # single pixels of taller objects around the target, inside the target's mask (as a bottle's two pixels were in
    # an eraser's, tidy_up robot seed 2014)
    stray = np.array([[x, y, 0.15] for x in (0.28, 0.52) for y in (-0.12, 0.12)])
    obj = np.concatenate([TARGET, stray])
    grasps = sample_antipodal_grasps(obj, np.zeros((0, 3)), TABLE_Z, VIEW, GripperGeometry())
    assert grasps and grasps[0].collision_free
    assert np.linalg.norm(grasps[0].position[:2] - [0.40, 0.0]) < 0.015
    unfiltered = sample_antipodal_grasps(obj, np.zeros((0, 3)), TABLE_Z, VIEW, GripperGeometry(),
                                         GraspParams(cluster_radius=0.0))
    assert unfiltered == []  # the stretched hull is wider than the opening every way
