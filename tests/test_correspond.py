"""Point pairs: the paper's grid hash against the exact cKDTree."""
from __future__ import annotations

import numpy as np
import pytest

from handfit.correspond import GridHash, GridHashConfig, KDTreeMatcher, Matcher, make_matcher


def dense_cloud(f: float = 650.0, z: float = 0.45) -> np.ndarray:
    """A palm and two fingers (ellipsoids) seen from one side: one point per pixel.

    Returns (n, 3) float64, camera frame, metres (about 18,000 points, ~0.7 mm apart).
    """
    parts = [((0.0, 0.0, z), (0.042, 0.048, 0.014)),
             ((-0.015, -0.085, z + 0.004), (0.009, 0.042, 0.008)),
             ((0.015, -0.085, z + 0.004), (0.009, 0.042, 0.008))]
    half = int(0.14 * f / z)
    u, v = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1))
    rays = np.stack([u / f, v / f, np.ones(u.shape)], axis=-1).reshape(-1, 3)
    depth = np.full(rays.shape[0], np.inf)
    for centre, radii in parts:
        d = rays / radii
        o = -np.array(centre) / radii
        a, b, c = (d * d).sum(1), 2 * d @ o, o @ o - 1
        disc = b * b - 4 * a * c
        t = np.where(disc >= 0, (-b - np.sqrt(np.abs(disc))) / (2 * a), np.inf)
        depth = np.minimum(depth, t)
    seen = np.isfinite(depth)
    return rays[seen] * depth[seen, None]


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    return dense_cloud()


def near_surface(points, m, noise, rng):
    return points[rng.choice(points.shape[0], m, replace=False)] + rng.normal(0, noise, (m, 3))


def test_cells_hold_30_to_50_measurements(cloud):
    grid = GridHash(cloud)
    assert 30 <= grid.mean_per_cell <= 50
    assert 12000 < cloud.shape[0] < 25000


def test_grid_hash_agrees_with_kdtree_on_most_pairs(cloud, rng):
    # Samples on the surface (0.3 mm noise): the paper's same-cell rule misses the exact
    # neighbour only where it lies across a cell border. Measured: 92.0 % identical.
    samples = near_surface(cloud, 500, 0.0003, rng)
    kd_idx, kd_dist = KDTreeMatcher(cloud).query(samples)
    grid = GridHash(cloud)
    idx, dist = grid.query(samples)
    same = np.isclose(dist, kd_dist, rtol=0, atol=1e-9)
    assert same.mean() >= 0.90, same.mean()
    assert (idx[same] == kd_idx[same]).mean() > 0.99
    # Where it differs, the neighbour it found is still close: a fraction of a millimetre on
    # average, never more than a cell side.
    assert (dist >= kd_dist - 1e-12).all()
    assert (dist - kd_dist)[~same].mean() < 0.0005
    assert (dist - kd_dist).max() < grid.cell_size


def test_grid_hash_with_neighbours_is_exact_inside_the_region(cloud, rng):
    samples = near_surface(cloud, 500, 0.001, rng)
    grid = GridHash(cloud, GridHashConfig(neighbours=True))
    _, kd_dist = KDTreeMatcher(cloud).query(samples)
    _, dist = grid.query(samples)
    # Exact where the sample's cell is occupied and the neighbour is within a cell side.
    guaranteed = grid.in_region(samples) & (kd_dist <= grid.cell_size)
    assert guaranteed.mean() > 0.9
    np.testing.assert_allclose(dist[guaranteed], kd_dist[guaranteed], rtol=0, atol=1e-9)
    # The paper's rule is not exact on the same samples.
    _, same_cell = GridHash(cloud).query(samples)
    assert (same_cell[guaranteed] > kd_dist[guaranteed] + 1e-9).any()


def test_samples_outside_the_region_are_matched_in_the_nearest_boundary_cell(cloud):
    grid = GridHash(cloud)
    # Samples 2 cm to the right of the palm's rightmost point, in x-y outside the hand.
    right = cloud[:, 0].max()
    ys = np.linspace(-0.02, 0.02, 9)
    samples = np.column_stack([np.full(9, right + 0.02), ys, np.full(9, 0.45)])
    assert not grid.in_region(samples).any()
    idx, dist = grid.query(samples)
    matched = cloud[idx]
    # The match lies on the region's right rim, in the boundary cell nearest to the sample: near
    # the exact neighbour, and nearly as close.
    kd_idx, kd_dist = KDTreeMatcher(cloud).query(samples)
    assert (np.linalg.norm(matched[:, :2] - cloud[kd_idx, :2], axis=1) < 1.5 * grid.cell_size).all()
    assert (dist - kd_dist).max() < 0.5 * grid.cell_size
    np.testing.assert_allclose(dist, np.linalg.norm(matched - samples, axis=1))
    # Padded candidate slots never win, even for a sample at the grid's own corner.
    corner = np.array([[cloud[:, 0].min(), cloud[:, 1].min(), cloud[:, 2].min()]])
    batch = np.vstack([corner, near_surface(cloud, 50, 0.001, np.random.default_rng(3))])
    b_idx, b_dist = grid.query(batch)
    np.testing.assert_allclose(b_dist, np.linalg.norm(cloud[b_idx] - batch, axis=1))
    assert b_dist[0] > 0.005
    # Far outside the grid altogether: still a finite answer on the rim.
    far_idx, far_dist = grid.query(np.array([[1.0, 1.0, 0.45]]))
    assert np.isfinite(far_dist).all() and 0 <= far_idx[0] < cloud.shape[0]


def test_kdtree_matcher_is_exact():
    rng = np.random.default_rng(7)
    points = rng.normal(0, 0.05, (300, 3))
    samples = rng.normal(0, 0.05, (40, 3))
    idx, dist = KDTreeMatcher(points).query(samples)
    brute = np.linalg.norm(samples[:, None] - points[None], axis=2)
    np.testing.assert_array_equal(idx, brute.argmin(axis=1))
    np.testing.assert_allclose(dist, brute.min(axis=1))


def test_make_matcher_and_protocol(cloud):
    for kind, cls in (("grid", GridHash), ("kdtree", KDTreeMatcher)):
        matcher = make_matcher(cloud, kind)
        assert isinstance(matcher, cls) and isinstance(matcher, Matcher)
        idx, dist = matcher.query(cloud[:5])
        assert idx.dtype == np.int64 and dist.shape == (5,)
        np.testing.assert_allclose(dist, 0, atol=1e-12)
        empty_idx, empty_dist = matcher.query(np.zeros((0, 3)))
        assert empty_idx.shape == (0,) and empty_dist.shape == (0,)
    fixed = make_matcher(cloud, "grid", GridHashConfig(cell_size_m=0.01))
    assert fixed.cell_size == 0.01


def test_bad_inputs_name_the_argument(cloud):
    with pytest.raises(ValueError, match="points"):
        GridHash(cloud[:, :2])
    with pytest.raises(ValueError, match="points"):
        KDTreeMatcher(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="samples"):
        GridHash(cloud).query(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="samples"):
        KDTreeMatcher(cloud).query(np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="kind"):
        make_matcher(cloud, "octree")
    with pytest.raises(ValueError, match="target_per_cell"):
        GridHashConfig(target_per_cell=0)
    with pytest.raises(ValueError, match="cell_size_m"):
        GridHashConfig(cell_size_m=-1.0)
