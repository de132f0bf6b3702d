"""handfit.nearest.PointGrid: exact nearest neighbours, checked against scipy's cKDTree."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from handfit.fitdata import HandData
from handfit.nearest import PointGrid


def _shell(rng, n):
    """(n, 3) points on a thin curved sheet, like one side of a hand seen by a depth camera."""
    u, v = rng.uniform(-0.05, 0.05, n), rng.uniform(-0.04, 0.04, n)
    return np.stack([u, v, 0.4 + 3.0 * (u * u + v * v) + rng.normal(0, 0.0005, n)], axis=1)


@pytest.mark.parametrize("cell", [0.002, 0.005, 0.02])
def test_grid_finds_the_same_neighbours_as_the_kdtree(cell):
    rng = np.random.default_rng(3)
    P = _shell(rng, 3000)
    near = P[rng.integers(0, len(P), 400)] + rng.normal(0, 0.003, (400, 3))
    far = rng.normal(0, 0.3, (100, 3)) + [0, 0, 0.4]     # inside, around and far outside the grid
    X = np.concatenate([near, far])
    d, i = PointGrid(P, cell).query(X)
    d_ref, i_ref = cKDTree(P).query(X)
    np.testing.assert_array_equal(d, d_ref)
    np.testing.assert_array_equal(i, i_ref)


def test_upper_bound_reports_no_neighbour_as_the_kdtree_does():
    rng = np.random.default_rng(4)
    P = _shell(rng, 500)
    X = np.concatenate([P[:50] + 0.001, P[:50] + [0.0, 0.0, 0.05]])
    d, i = PointGrid(P).query(X, 0.01)
    d_ref, i_ref = cKDTree(P).query(X, distance_upper_bound=0.01)
    np.testing.assert_array_equal(d, d_ref)
    np.testing.assert_array_equal(i, i_ref)
    assert np.isinf(d[50:]).all() and (i[50:] == len(P)).all()


def test_spread_out_points_get_larger_cells_not_a_huge_grid():
    P = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [50.0, 1.0, 2.0]])
    g = PointGrid(P, 0.001)
    assert max(g.dims) <= PointGrid.max_cells
    d, i = g.query(np.array([[49.0, 1.0, 2.0], [-5.0, 0.0, 0.0]]))
    np.testing.assert_array_equal(i, [2, 0])
    np.testing.assert_allclose(d, [1.0, 5.0])


def test_equally_near_points_go_to_the_lower_index():
    P = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0]])
    _, i = PointGrid(P, 0.3).query(np.zeros((1, 3)))
    assert i[0] == 0


def test_hand_data_nearest_is_exact_near_and_far():
    rng = np.random.default_rng(5)
    data = HandData.from_points(_shell(rng, 2000))
    X = np.concatenate([data.points[:100] + 0.002, data.points[:20] + [0.0, 0.0, 0.2]])
    d, i = data.nearest(X, search_m=0.03)
    d_ref, i_ref = cKDTree(data.points).query(X)
    np.testing.assert_array_equal(d, d_ref)
    np.testing.assert_array_equal(i, i_ref)


@pytest.mark.parametrize("points, cell, message", [
    (np.zeros((0, 3)), 0.005, r"points must be \(n, 3\) with n >= 1"),
    (np.zeros((4, 2)), 0.005, r"points must be \(n, 3\)"),
    (np.array([[0.0, np.nan, 0.0]]), 0.005, "points must be finite"),
    (np.zeros((4, 3)), 0.0, "cell_m must be > 0"),
])
def test_bad_points_or_cell_are_refused(points, cell, message):
    with pytest.raises(ValueError, match=message):
        PointGrid(points, cell)


def test_bad_queries_are_refused():
    with pytest.raises(ValueError, match=r"X must be \(m, 3\)"):
        PointGrid(np.zeros((4, 3))).query(np.zeros((3, 2)))
