"""The hand and the arm's links along the carry (``supermimic.geometry.collision``): a carry beside a tall post is
raised until the gripper and the wrist clear it, which the object's own clearance (φ) never asks for."""

import numpy as np
import pytest
from supermimic.geometry import TrajectoryParams, trajectory_from_imagination
from supermimic.geometry.collision import (
    CollisionChecker,
    CollisionModel,
    GripperModel,
    clearances,
    segment_points,
)
from supermimic.geometry.pipeline import carry_poses

from .scene import Box, Scene, grasp_for, limits, subtask

# beside the carry (x = 0.40, y from -0.20 to 0.22), 3 cm from the cube's centre line: the carried cube's centroid
# is pushed φ = 4 cm clear of it, the wrist (5.5 cm radius) then is not
POST = Box("post", np.array([0.43, -0.03, 0.0]), np.array([0.47, 0.03, 0.32]), (60, 200, 60))
# a model with no extent: only the grip point itself (what the carry was checked with before the hand's model)
NO_MODEL = CollisionModel(GripperModel(open_width=0.0, finger_half_x=0.0, finger_thickness=0.0, fingertip_below=0.0,
                                       finger_top=0.0, knuckle_half=(0.0, 0.0), knuckle_z=(0.0, 0.0),
                                       palm_half=(0.0, 0.0), palm_z=(0.0, 0.0)), margin=0.0, include_arm=False)


def box_surface(b: Box, step: float = 0.004) -> np.ndarray:
    """Points on the six faces of a box (the ground truth the test measures against, not a camera's view)."""
    axes = [np.arange(lo, hi + 1e-9, step) for lo, hi in zip(b.lo, b.hi, strict=True)]
    pts = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        u, v = np.meshgrid(axes[i], axes[j])
        for side in (b.lo[k], b.hi[k]):
            p = np.zeros((u.size, 3))
            p[:, i], p[:, j], p[:, k] = u.ravel(), v.ravel(), side
            pts.append(p)
    return np.concatenate(pts)


@pytest.fixture(scope="module")
def post_scene() -> dict:
    sc = Scene(obstacles=[POST])
    obs, objects = sc.observation()
    track, depth, _ = sc.imagine(sc.carry_path(height=0.10))
    return {"sc": sc, "obs": obs, "objects": objects, "track": track, "depth": depth}


def plan_with(s: dict, model: CollisionModel):  # type: ignore[no-untyped-def]
    return trajectory_from_imagination(s["track"], s["depth"], None, s["obs"], s["objects"], subtask(),
                                       grasp_for(s["sc"].target), command_id="c", limits=limits(),
                                       params=TrajectoryParams(collision=model))


def worst_true_clearance(plan, grasp) -> float:  # type: ignore[no-untyped-def]
    """The full model's clearance to the post's true surface over every pose of the commanded carry."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(grasp.quat).as_matrix()
    surface = box_surface(POST)
    poses = carry_poses(plan.command, 0.005)
    return min(min(d for _, d, _ in clearances(surface, q, R, grasp.width, CollisionModel())) for q in poses)


def test_carry_beside_a_post_is_raised_until_the_hand_and_wrist_clear_it(post_scene: dict) -> None:
    plan = plan_with(post_scene, CollisionModel())
    hand = plan.artifacts["hand_collision"]
    assert hand["rounds"] > 0 and hand["colliding_poses"] == 0
    assert hand["contact"]["clearance"] >= 0
    grasp = grasp_for(post_scene["sc"].target)
    assert worst_true_clearance(plan, grasp) > 0.0
    # raised, not detoured: beside the post the hand rides higher than the same carry planned without the model
    low = plan_with(post_scene, NO_MODEL)

    def beside(c):  # type: ignore[no-untyped-def]
        w = segment_points(np.asarray(c.command.waypoints), 0.005)
        return w[np.abs(w[:, 1] - POST.centre[1]) < 0.03, 2]

    assert beside(plan).min() > beside(low).max()


def test_without_the_hand_model_the_same_carry_brings_the_hand_inside_the_posts_margin(post_scene: dict) -> None:
    plan = plan_with(post_scene, NO_MODEL)
    assert plan.artifacts["hand_collision"]["rounds"] == 0
    assert worst_true_clearance(plan, grasp_for(post_scene["sc"].target)) < 0.0


def test_parts_and_signed_distances() -> None:
    model = CollisionModel(margin=0.0)
    R = np.diag([1.0, -1.0, -1.0])  # top-down: z = base -z, y = base -y
    p = np.array([0.4, 0.0, 0.05])
    # a point 2 cm beside the grip point along the closing line lies between open fingers, not in them
    (name, d, _), = [c for c in clearances(np.array([[0.4, 0.02, 0.05]]), p, R, 0.085, model)
                     if c[0] == "finger_left"]
    assert name == "finger_left" and d > 0
    # closing from fully open onto a 3 cm object sweeps through it
    swept = clearances(np.array([[0.4, 0.03, 0.05]]), p, R, 0.03, model, closing_from=0.085)
    assert min(d for n, d, _ in swept if n.startswith("finger")) < 0
    # 20 cm above the grip point is the wrist
    above = dict((n, d) for n, d, _ in clearances(np.array([[0.4, 0.0, 0.27]]), p, R, 0.04, model))
    assert above["wrist"] < 0 and above["palm"] > 0
    # the checker finds the same through its KD-tree, and ignores excluded points
    chk = CollisionChecker(np.array([[0.4, 0.0, 0.27], [2.0, 2.0, 2.0]]), model)
    c = chk.clearance(p, R, 0.04)
    assert c is not None and c.part == "wrist" and c.clearance < 0
    assert chk.clearance(p, R, 0.04, exclude=np.array([True, False])) is None


def test_the_robots_own_body_is_not_an_obstacle() -> None:
    from supermimic.geometry.collision import RobotBody

    body = RobotBody()
    ee = (0.45, 0.0, 0.38)
    pts = np.array([[0.05, 0.1, 0.1],     # the mount, beside the base's axis
                    [0.33, 0.0, 0.36],    # a link between the shoulder and the end-effector
                    [0.40, 0.0, -0.08],   # an object on the table in the workspace
                    [0.40, 0.25, 0.05]])  # a tall thing beside the arm's line, well away from it
    np.testing.assert_array_equal(body.mask(pts, ee), [True, True, False, False])
    np.testing.assert_array_equal(body.mask(pts, None), [True, False, False, False])


def test_a_carry_inside_the_margin_runs_and_one_that_reaches_an_obstacle_is_refused() -> None:
    """The margin is the clearance the carry is raised to keep: a carry left 1 mm inside it (4 mm of a 5 mm margin
    still clear) runs and says so; a part that would reach the obstacle itself refuses the attempt."""
    from supermimic.geometry.pipeline import carry_refusal

    def record(clearance: float | None) -> dict:
        contact = None if clearance is None else {"part": "knuckles", "clearance": clearance}
        return {"rounds": 25, "margin": 0.005, "contact": contact}

    for clearance in (None, 0.002):
        r = record(clearance)
        assert carry_refusal(r) is None and r["within_margin"] is False
    r = record(-0.001)
    assert carry_refusal(r) is None and r["within_margin"] is True
    why = carry_refusal(record(-0.015))
    assert why is not None and "knuckles would reach an obstacle 10 mm deep" in why


def test_the_release_rises_when_the_hand_meets_a_tall_thing_beside_it() -> None:
    """A box standing beside the only spot in a small bin: the fingers clear it, the knuckles and palm above them do
    not (held-out meal_prep 2408 and 2409: the palm 14-15 mm into the cereal box standing in the bin, refused after
    raising the carry 25 times). The carry's interior rising does not help there; the release itself rises, by at
    most ``release_rise_max``, until the hand clears the box's top. Without that budget the carry is refused."""
    from supermimic.contracts import GraspCandidate
    from supermimic.geometry import TrajectoryParams
    from supermimic.geometry.pick_place import plan_pick_and_place
    from supermimic.geometry.pipeline import carry_refusal, clear_the_hand

    grasp = GraspCandidate(position=[0.3, 0.0, 0.0], quat=[1.0, 0.0, 0.0, 0.0], width=0.05, quality=1.0,
                           approach=[0.0, 0.0, -1.0], collision_free=True)
    path = np.array([[0.3, 0.0, 0.0], [0.4, 0.0, 0.12], [0.5, 0.0, 0.0]])  # the object's centre; the grip is there
    # the box: its near face 6 cm from the release along the closing line, its top 7 cm above the release
    xs, ys, zs = np.meshgrid(np.arange(0.47, 0.531, 0.01), np.arange(0.06, 0.101, 0.01), np.arange(-0.10, 0.071, 0.01))
    cloud = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)

    def command_for(p: np.ndarray):  # as the pipeline makes it: the path ends at the release
        return plan_pick_and_place(grasp, p, p[-1], 0.10, 0.12, command_id="c", object_point=path[0])

    def carry(params: TrajectoryParams):
        command, carried, record = clear_the_hand(command_for, path, cloud, grasp, 0.4, params)
        return command, carried, record, carry_refusal(record)

    _, _, record, refused = carry(TrajectoryParams(release_rise_max=0.0))
    assert refused is not None and record["release_raised_m"] == 0.0
    assert record["contact"]["part"] in ("knuckles", "palm")
    command, carried, record, refused = carry(TrajectoryParams())
    assert refused is None, refused
    assert 0.0 < record["release_raised_m"] <= TrajectoryParams().release_rise_max + 1e-9, record
    np.testing.assert_allclose(carried[-1], path[-1] + [0.0, 0.0, record["release_raised_m"]])
    np.testing.assert_allclose(command.waypoints[-1], carried[-1])  # the robot releases there
    np.testing.assert_allclose(carried[0], path[0])  # the object's rest does not move


def test_a_tall_held_object_raises_the_carry_over_a_can_the_hand_clears() -> None:
    """The object's centre keeps the refinement's phi from the obstacles and the hand clears a short can beside the
    carry, but the held carton reaches 8 cm below its centre and would sweep through the can (tidy_up 1011 and
    1012: the milk carton touched the can, the can the bottle). The held object's box raises the carry over it; it
    never refuses the carry."""
    from supermimic.contracts import GraspCandidate
    from supermimic.geometry import TrajectoryParams
    from supermimic.geometry.collision import CollisionChecker, CollisionModel
    from supermimic.geometry.pick_place import plan_pick_and_place
    from supermimic.geometry.pipeline import carry_poses, carry_refusal, clear_the_hand

    grasp = GraspCandidate(position=[0.3, 0.0, 0.13], quat=[1.0, 0.0, 0.0, 0.0], width=0.05, quality=1.0,
                           approach=[0.0, 0.0, -1.0], collision_free=True)
    half = np.array([0.03, 0.03, 0.08])  # the carton: its centre 13 cm up, its grip at its top's height
    path = np.array([[0.3, 0.0, 0.08], [0.4, 0.0, 0.16], [0.5, 0.0, 0.08]])
    # the can: 10 cm tall, under the middle of the carry
    xs, ys, zs = np.meshgrid(np.arange(0.38, 0.421, 0.01), np.arange(-0.02, 0.021, 0.01), np.arange(0.0, 0.101, 0.01))
    cloud = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    offset = np.asarray(grasp.position) - path[0]

    def command_for(p: np.ndarray):
        return plan_pick_and_place(grasp, p, p[-1] + offset, 0.10, 0.12, command_id="c", object_point=path[0])

    checker = CollisionChecker(cloud, CollisionModel())
    assert checker.box_clearance(path[1], half).clearance < 0  # the carton, where it passes the can
    params = TrajectoryParams()
    _, carried, record = clear_the_hand(command_for, path, cloud, grasp, 0.4, params)
    assert record["rounds"] == 0 and record["held_contact"] is None  # without the box: the hand alone is clear
    command, carried, record = clear_the_hand(command_for, path, cloud, grasp, 0.4, params, half)
    assert carry_refusal(record) is None
    assert record["rounds"] > 0 and record["held_contact"]["clearance"] >= 0, record
    for q in carry_poses(command, 0.01):
        c = checker.box_clearance(q - offset, half)
        assert c is None or c.clearance >= 0
    np.testing.assert_allclose(carried[0], path[0])
    np.testing.assert_allclose(carried[-1], path[-1])
    # a carton wedged against a taller box at its rest cannot clear it: the carry goes on, it is not refused
    wall = cloud + [-0.08 - 0.02, 0.0, 0.0]  # the can moved against the carton's rest, and made 20 cm tall
    wall = np.vstack([wall, wall + [0.0, 0.0, 0.1]])
    _, _, record = clear_the_hand(command_for, path, wall, grasp, 0.4, params, half)
    assert carry_refusal(record) is None and record["held_contact"]["clearance"] < 0
