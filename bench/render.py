"""Benchmark: handfit.render and handfit.sensor at 640x480.

The scene is the one the simulator renders: two hand-sized closed meshes of 1152 vertices and
2280 triangles each at about 0.4-0.45 m from the camera (each a ~115x195 pixel box, ~14k pixels)
above a desk plane. The hands are stand-ins built here (a flattened palm ellipsoid with five
finger ellipsoids), so the benchmark does not depend on the hand model; bench/model.py renders the
real HandModel.

    python bench/render.py [--runs 50]

Prints the median (and 10th/90th percentile) milliseconds per render, with and without back-face
culling, and per sensor-model frame (preset "default").
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from handfit.render import render
from handfit.sensor import SensorNoise, apply_sensor

# SR305-like intrinsics (see ../shared/data/README.md).
K = np.array([[476.007, 0.0, 313.683], [0.0, 476.007, 242.755], [0.0, 0.0, 1.0]])


def ellipsoid(center, radii, n_lon: int, n_lat: int):
    """A closed latitude-longitude ellipsoid with outward (counter-clockwise) faces.

    Returns vertices (n_lon*(n_lat-1)+2, 3) float64 metres and faces (2*n_lon*(n_lat-1), 3) int64.
    """
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]              # polar angles of the rings
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (len(theta), n_lon))], -1)
    unit = np.concatenate([[[0, 0, 1]], ring.reshape(-1, 3), [[0, 0, -1]]])
    verts = unit * np.asarray(radii) + np.asarray(center)
    faces = []
    top, bottom = 0, len(unit) - 1

    def idx(r, c):  # vertex of ring r, meridian c
        return 1 + r * n_lon + (c % n_lon)

    for c in range(n_lon):
        faces.append((top, idx(0, c), idx(0, c + 1)))
        faces.append((bottom, idx(n_lat - 2, c + 1), idx(n_lat - 2, c)))
    for r in range(n_lat - 2):
        for c in range(n_lon):
            a, b, d, e = idx(r, c), idx(r, c + 1), idx(r + 1, c), idx(r + 1, c + 1)
            faces.append((a, d, e))
            faces.append((a, e, b))
    return verts, np.array(faces, dtype=np.int64)


def hand_proxy(center):
    """A hand-sized closed mesh: palm ellipsoid plus five finger ellipsoids (world frame, metres).

    The palm lies in the world x-y plane (the desk is z = 0), fingers pointing along +y.
    Returns vertices (~1100, 3) float64 and faces (~2200, 3) int64.
    """
    parts = [ellipsoid(center, (0.045, 0.05, 0.015), 24, 16)]
    for dx, length in [(-0.05, 0.03), (-0.027, 0.04), (-0.009, 0.045), (0.009, 0.042), (0.027, 0.034)]:
        finger_center = np.asarray(center) + (dx, 0.05 + length * 0.8, 0.0)
        parts.append(ellipsoid(finger_center, (0.008, length, 0.008), 12, 14))
    verts, faces, offset = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def scene():
    """Two hand proxies 2 cm above the desk plane z = 0, camera 0.47 m above looking down."""
    left = hand_proxy((-0.07, 0.0, 0.035))
    right = hand_proxy((0.07, 0.0, 0.035))
    # Camera above the desk, tilted slightly: its z axis points down (-z world), towards the hands.
    angle = np.deg2rad(15.0)
    cam_z = np.array([0.0, np.sin(angle), -np.cos(angle)])
    cam_x = np.array([1.0, 0.0, 0.0])
    cam_y = np.cross(cam_z, cam_x)
    R = np.stack([cam_x, cam_y, cam_z])                     # rows: camera axes in world
    cam_pos = np.array([0.0, 0.02, 0.0]) - 0.45 * cam_z
    world2cam = np.eye(4)
    world2cam[:3, :3] = R
    world2cam[:3, 3] = -R @ cam_pos
    desk = (np.array([0.0, 0.0, 1.0]), 0.0)
    return [left, right], world2cam, [desk]


def timed(fn, runs: int) -> np.ndarray:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return np.array(times) * 1e3


def report(name: str, ms: np.ndarray) -> None:
    p10, p50, p90 = np.percentile(ms, [10, 50, 90])
    print(f"{name:<52s} median {p50:6.2f} ms   (p10 {p10:.2f}, p90 {p90:.2f}, n={len(ms)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50, help="timed repetitions (default 50)")
    args = parser.parse_args()

    meshes, world2cam, planes = scene()
    size = (480, 640)
    nv = [len(v) for v, _ in meshes]
    nf = [len(f) for _, f in meshes]
    result = render(meshes, K, world2cam, size, planes)
    for i in range(len(meshes)):
        ys, xs = np.nonzero(result.mesh_id == i)
        print(f"hand {i}: {nv[i]} vertices, {nf[i]} triangles, {len(ys)} pixels, "
              f"box {np.ptp(xs) + 1}x{np.ptp(ys) + 1} px, depth {result.depth[ys, xs].min():.3f}"
              f"..{result.depth[ys, xs].max():.3f} m")

    report("render 2 hands + desk, 640x480",
           timed(lambda: render(meshes, K, world2cam, size, planes), args.runs))
    report("render 2 hands + desk, 640x480, cull_backfaces=True",
           timed(lambda: render(meshes, K, world2cam, size, planes, cull_backfaces=True), args.runs))
    depth = result.depth
    noise = SensorNoise.preset("default")
    rng = np.random.default_rng(0)
    report('apply_sensor preset "default", 640x480',
           timed(lambda: apply_sensor(depth, K, noise, rng), args.runs))


if __name__ == "__main__":
    main()
