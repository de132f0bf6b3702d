"""Benchmark: the paper's grid hash (section 4.2) against scipy's cKDTree.

A hand-like scene (a palm and five fingers as ellipsoids, seen from one side by a pinhole camera,
~20,000 measured points) and 500 model samples near its surface, some outside the hand region.
Prints build and query milliseconds of both matchers and how often the grid hash returns the
kd-tree's (exact) neighbour, for the paper's same-cell rule and with the 8 neighbouring cells.

    python bench/correspond.py [--points 20000] [--samples 500] [--repeat 200] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from handfit.correspond import GridHash, GridHashConfig, KDTreeMatcher


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def hand_like_cloud(n_target: int = 20000, z: float = 0.45) -> np.ndarray:
    """The camera-facing surface of a palm and five fingers (ellipsoids) as measured points.

    Returns (n, 3) float64, camera frame, metres: one point per pixel of a pinhole depth image whose
    focal length is chosen so that about n_target pixels see the hand.
    """
    # (centre, radii, rotation about z) of each ellipsoid, hand frame = camera frame shifted to z.
    parts = [((0.0, 0.0, 0.0), (0.042, 0.048, 0.014), 0.0)]                       # palm
    for k, x in enumerate((-0.030, -0.010, 0.010, 0.029)):                         # four fingers
        parts.append(((x, -0.085 + 0.006 * abs(k - 1.5), 0.004), (0.0085, 0.042, 0.008), 0.06 * (k - 1.5)))
    parts.append(((-0.058, 0.010, 0.004), (0.010, 0.035, 0.009), 0.7))             # thumb
    area = 0.0115  # m^2 the hand covers in the image, roughly
    f = z * np.sqrt(n_target / area)
    half = int(0.14 * f / z)
    u, v = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1))
    rays = np.stack([u / f, v / f, np.ones_like(u, dtype=np.float64)], axis=-1).reshape(-1, 3)
    depth = np.full(rays.shape[0], np.inf)
    for centre, radii, angle in parts:
        # Ray p = t * ray against ((R^T (p - c)) / r)^2 = 1: a quadratic in t; the nearer root.
        R = _rotation_z(angle)
        c = np.array(centre) + np.array([0.0, 0.0, z])
        d = (rays @ R) / radii
        o = (-c @ R) / np.array(radii)
        a = np.einsum("ij,ij->i", d, d)
        b = 2.0 * d @ o
        cc = o @ o - 1.0
        disc = b * b - 4 * a * cc
        hit = disc >= 0
        t = np.where(hit, (-b - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a), np.inf)
        depth = np.minimum(depth, t)
    seen = np.isfinite(depth)
    return rays[seen] * depth[seen, None]


def model_samples(points: np.ndarray, m: int, rng: np.random.Generator, outside_fraction: float = 0.1) -> np.ndarray:
    """(m, 3) samples near the surface (3 mm noise), a fraction pushed 1-3 cm sideways (many
    then fall outside the hand region in x-y)."""
    samples = points[rng.choice(points.shape[0], m, replace=False)] + rng.normal(0, 0.003, (m, 3))
    k = int(round(outside_fraction * m))
    angle = rng.uniform(0, 2 * np.pi, k)
    shift = rng.uniform(0.01, 0.03, k)
    samples[:k, 0] += shift * np.cos(angle)
    samples[:k, 1] += shift * np.sin(angle)
    return samples


def _ms(fn, repeat: int) -> float:
    """The median wall time of fn() in milliseconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20000)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--repeat", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    points = hand_like_cloud(args.points)
    samples = model_samples(points, args.samples, rng)

    kd = KDTreeMatcher(points)
    kd_idx, kd_dist = kd.query(samples)
    print(f"{points.shape[0]} measurements, {samples.shape[0]} samples (10% pushed 1-3 cm sideways)")
    print(f"kdtree      build {_ms(lambda: KDTreeMatcher(points), args.repeat):6.3f} ms   "
          f"query {_ms(lambda: kd.query(samples), args.repeat):6.3f} ms")
    # The same measurements, samples on the surface (0.3 mm noise, none pushed outside): the
    # share of misses that the same-cell rule itself causes.
    on_surface = points[rng.choice(points.shape[0], args.samples, replace=False)]
    on_surface = on_surface + rng.normal(0, 0.0003, on_surface.shape)
    _, kd_on = kd.query(on_surface)
    for name, cfg in (("grid", GridHashConfig()), ("grid+8nbrs", GridHashConfig(neighbours=True))):
        grid = GridHash(points, cfg)
        idx, dist = grid.query(samples)
        same = np.isclose(dist, kd_dist, rtol=0, atol=1e-12)
        extra = (dist - kd_dist)[~same]
        same_on = np.isclose(grid.query(on_surface)[1], kd_on, rtol=0, atol=1e-12).mean()
        print(f"{name:<11} build {_ms(lambda: GridHash(points, cfg), args.repeat):6.3f} ms   "
              f"query {_ms(lambda: grid.query(samples), args.repeat):6.3f} ms   "
              f"cell {1e3 * grid.cell_size:.2f} mm, {grid.mean_per_cell:.1f} pts/cell   "
              f"same neighbour {100 * same.mean():5.1f} % "
              f"(on-surface samples {100 * same_on:5.1f} %)   "
              f"extra distance where not: mean {1e3 * extra.mean() if extra.size else 0:.3f} mm, "
              f"max {1e3 * extra.max() if extra.size else 0:.3f} mm")


if __name__ == "__main__":
    main()
