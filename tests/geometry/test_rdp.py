import numpy as np
import pytest
from rdp import rdp as rdp_package
from supermimic.geometry import rdp


@pytest.mark.parametrize("dim", [2, 3])
def test_matches_the_rdp_package_on_random_polylines(dim: int) -> None:
    rng = np.random.default_rng(dim)
    for _ in range(25):
        pts = np.cumsum(rng.normal(size=(int(rng.integers(3, 120)), dim)), axis=0)
        eps = float(rng.uniform(0.0, 4.0))
        simplified, kept = rdp(pts, eps)
        mask = rdp_package(pts, eps, return_mask=True)
        np.testing.assert_array_equal(kept, np.flatnonzero(mask))
        np.testing.assert_array_equal(simplified, rdp_package(pts, eps))


def test_keeps_endpoints_and_drops_collinear_points() -> None:
    pts = np.array([[0, 0], [1, 1], [2, 2], [3, 3.0]])
    simplified, kept = rdp(pts, 0.0)
    assert kept.tolist() == [0, 3]
    np.testing.assert_array_equal(simplified, pts[[0, 3]])


def test_keeps_the_corner_of_an_l() -> None:
    pts = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [2, 2.0]])
    assert rdp(pts, 0.1)[1].tolist() == [0, 2, 4]
    assert rdp(pts, 5.0)[1].tolist() == [0, 4]


def test_duplicate_endpoints_use_point_distance() -> None:
    pts = np.array([[0, 0], [3, 4], [0, 0.0]])
    assert rdp(pts, 4.9)[1].tolist() == [0, 1, 2]
    assert rdp(pts, 5.1)[1].tolist() == [0, 2]


def test_short_inputs_and_bad_arguments() -> None:
    assert rdp(np.zeros((1, 2)), 1.0)[1].tolist() == [0]
    assert rdp(np.zeros((2, 3)), 1.0)[1].tolist() == [0, 1]
    with pytest.raises(ValueError, match="shape"):
        rdp(np.zeros((5, 4)), 1.0)
    with pytest.raises(ValueError, match="epsilon"):
        rdp(np.zeros((5, 2)), -1.0)
