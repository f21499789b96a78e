import numpy as np
from scipy.optimize import check_grad
from supermimic.geometry.refine import PathProblem, RefineWeights, densify, refine_path, turning_angles

PHI = 0.04


def box_surface(lo: list[float], hi: list[float], n: int = 4000, seed: int = 0) -> np.ndarray:
    """Points on the faces of a box, as a depth camera would see them (all sides)."""
    rng = np.random.default_rng(seed)
    lo_, hi_ = np.asarray(lo), np.asarray(hi)
    p = rng.uniform(lo_, hi_, size=(n, 3))
    axis = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    p[np.arange(n), axis] = np.where(side == 1, hi_[axis], lo_[axis])
    return p


def test_straight_path_bends_around_a_box_and_keeps_phi() -> None:
    cloud = box_surface([0.35, -0.05, 0.0], [0.45, 0.05, 0.10])
    start, end = np.array([0.1, 0.0, 0.05]), np.array([0.7, 0.0, 0.05])
    ws = ([0.0, -0.5, 0.02], [0.9, 0.5, 0.5])
    before = densify(np.stack([start, end]), 0.005)
    assert np.min(np.linalg.norm(before[:, None] - cloud[None], axis=2)) < 0.01
    r = refine_path(np.stack([start, end]), cloud, RefineWeights(), PHI, ws)
    dense = densify(r.path, 0.002)
    dist = np.min(np.linalg.norm(dense[:, None] - cloud[None], axis=2), axis=1)
    assert dist.min() >= PHI
    assert r.min_clearance >= PHI
    assert np.abs(r.path[:, 2] - 0.05).max() > 0.05  # it bent
    np.testing.assert_array_equal(r.path[0], start)
    np.testing.assert_array_equal(r.path[-1], end)
    assert r.in_workspace


def test_zig_zag_gets_smoother_inside_the_workspace() -> None:
    x = np.linspace(0.1, 0.7, 13)
    zig = np.stack([x, np.where(np.arange(13) % 2 == 0, -0.04, 0.04), np.full(13, 0.2)], axis=1)
    ws = ([0.0, -0.045, 0.1], [1.0, 0.045, 0.3])
    r = refine_path(zig, np.empty((0, 3)), RefineWeights(), PHI, ws)
    before, after = turning_angles(densify(zig, 0.01)).sum(), turning_angles(r.path).sum()
    assert after < 0.5 * before
    assert r.cost_final < r.cost_initial
    assert np.all(r.path >= np.asarray(ws[0]) - 1e-9) and np.all(r.path <= np.asarray(ws[1]) + 1e-9)
    np.testing.assert_array_equal(r.path[[0, -1]], zig[[0, -1]])


def test_free_endpoints_are_held_by_the_endpoint_term() -> None:
    wp = np.array([[0.1, 0.0, 0.2], [0.3, 0.1, 0.25], [0.5, 0.0, 0.2]])
    r = refine_path(wp, np.empty((0, 3)), RefineWeights(), PHI, fixed_endpoints=False)
    np.testing.assert_allclose(r.path[[0, -1]], wp[[0, -1]], atol=0.01)


def test_analytic_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    cloud = rng.uniform([0.3, -0.1, 0.0], [0.5, 0.1, 0.1], size=(2000, 3))
    wp = np.array([[0.1, 0.0, 0.06], [0.4, 0.02, 0.07], [0.7, 0.0, 0.05]])
    for fixed in (True, False):
        pr = PathProblem(wp, cloud, RefineWeights(), PHI, fixed_endpoints=fixed, lift_clear=False)
        x = pr.x0 + rng.normal(0, 0.005, pr.x0.shape)
        err = check_grad(pr.value, lambda v, pr=pr: pr.cost(v)[1], x, epsilon=1e-7)
        assert err < 1e-4 * np.linalg.norm(pr.cost(x)[1])


def test_carried_object_and_gripper_points_are_excluded() -> None:
    cloud = box_surface([0.35, -0.05, 0.0], [0.45, 0.05, 0.10])
    wp = np.array([[0.1, 0.0, 0.05], [0.7, 0.0, 0.05]])
    assert PathProblem(wp, cloud, RefineWeights(), PHI, exclude_mask=np.ones(len(cloud), bool)).tree is None
    pr = PathProblem(wp, cloud, RefineWeights(), PHI, exclude_points=np.array([[0.4, 0.0, 0.05]]), exclude_radius=1.0)
    assert pr.tree is None
    assert PathProblem(wp, cloud, RefineWeights(), PHI).tree is not None
    # with the obstacle excluded the straight path stays straight
    r = refine_path(wp, cloud, RefineWeights(), PHI, exclude_mask=np.ones(len(cloud), bool))
    np.testing.assert_allclose(r.path[:, 1:], np.tile([0.0, 0.05], (len(r.path), 1)), atol=1e-6)
