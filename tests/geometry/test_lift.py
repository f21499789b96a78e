import numpy as np
import pytest
from supermimic.contracts import CameraIntrinsics
from supermimic.geometry.lift import (
    backproject,
    depth_to_points,
    lift_to_3d,
    project,
    read_depth,
    scale_intrinsics,
    transform_points,
)

from .scene import look_at

K = np.array([[100.0, 0.0, 80.0], [0.0, 100.0, 60.0], [0.0, 0.0, 1.0]])


def test_backproject_inverts_project() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.3, -0.2, 0.4], [0.3, 0.2, 1.5], size=(50, 3))
    np.testing.assert_allclose(backproject(project(pts, K), pts[:, 2], K), pts, atol=1e-12)


def test_pixel_centre_convention() -> None:
    # with cx = W/2 the optical axis passes between pixels 79 and 80; integer pixel 80's centre is 80.5
    p = backproject(np.array([[80.5, 60.0]]), np.array([1.0]), CameraIntrinsics(fx=100, fy=100, cx=80, cy=60,
                                                                               width=160, height=120))
    np.testing.assert_allclose(p, [[0.005, 0.0, 1.0]])
    pts, pix = depth_to_points(np.ones((120, 160)), K)
    assert pix[0] == 0
    np.testing.assert_allclose(pts[0], [(0.5 - 80) / 100, (0.5 - 60) / 100, 1.0])


def test_scale_intrinsics_maps_edges_to_edges() -> None:
    k2 = scale_intrinsics(K, 4.0, 4.0)
    pts = np.array([[0.1, -0.05, 1.0]])
    np.testing.assert_allclose(project(pts, k2), 4.0 * project(pts, K))


def test_read_depth_ignores_invalid_pixels_and_prefers_the_mask() -> None:
    d = np.full((20, 20), 2.0, np.float32)
    d[8:12, 8:12] = [[0, np.nan, 1.0, 1.0]] * 4
    assert read_depth(d, np.array([10.5, 10.5]), window=1) == 1.0
    mask = np.zeros_like(d, dtype=bool)
    mask[0:3, 0:3] = True
    assert read_depth(d, np.array([10.5, 10.5]), mask) == 2.0
    assert np.isnan(read_depth(np.zeros((20, 20)), np.array([5.0, 5.0])))
    assert np.isnan(read_depth(d, np.array([500.0, 5.0])))


def test_lift_to_3d_recovers_points_on_a_plane_in_the_base_frame() -> None:
    T = look_at(np.array([0.8, 0.0, 0.6]), np.array([0.3, 0.0, 0.0]))
    truth = np.array([[0.3, 0.0, 0.0], [0.35, 0.05, 0.0], [0.25, -0.05, 0.0]])
    cam = transform_points(np.linalg.inv(T), truth)
    uv = project(cam, K)
    # a depth video of the plane z_base = 0
    u, v = np.meshgrid(np.arange(160) + 0.5, np.arange(120) + 0.5)
    rays = np.stack([(u - 80) / 100, (v - 60) / 100, np.ones_like(u)], -1) @ T[:3, :3].T
    plane = (-T[2, 3] / rays[..., 2]).astype(np.float32)
    video = np.stack([plane] * 3)
    got = lift_to_3d(uv, [0, 5, 9], video, K, T, depth_indices=[0, 5, 10], window=0)
    np.testing.assert_allclose(got, truth, atol=0.01)
    # the surface-to-centroid offset: anchoring the first point moves all of them rigidly
    anchored = lift_to_3d(uv, [0, 5, 9], video, K, T, depth_indices=[0, 5, 10], window=0,
                          reference_point=truth[0] + [0, 0, 0.02])
    np.testing.assert_allclose(anchored - got, np.tile([0, 0, 0.02], (3, 1)) + (truth[0] - got[0]), atol=1e-9)


def test_lift_to_3d_marks_invalid_depth_and_checks_shapes() -> None:
    T = np.eye(4)
    video = np.zeros((2, 120, 160), np.float32)
    video[1] = 1.0
    got = lift_to_3d(np.array([[10.0, 10.0], [20.0, 20.0]]), [0, 1], video, K, T)
    assert np.isnan(got[0]).all() and np.isfinite(got[1]).all()
    with pytest.raises(ValueError, match="frame indices"):
        lift_to_3d(np.zeros((2, 2)), [0], video, K, T)
    with pytest.raises(ValueError, match="depth indices"):
        lift_to_3d(np.zeros((1, 2)), [0], video, K, T, depth_indices=[0])
