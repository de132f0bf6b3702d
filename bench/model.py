"""Benchmark of the hand model and the renderer.

Prints milliseconds (median of repeated runs) for:
- skinning + analytic Jacobian of 500 sampled skin points at a random pose;
- one 640x480 depth render of two hands and a desk (the typist's top view).

    python bench/model.py [--repeat 50]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from handfit import HandModel
from handfit.render import render


def median_ms(fn, repeat: int) -> float:
    fn()  # warm caches
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    right, left = HandModel.load("right"), HandModel.load("left")
    lim = right.limits.copy()
    lim[:3] = [-0.05, 0.05]
    lim[3:6] = [-0.5, 0.5]
    poses = rng.uniform(lim[:, 0], lim[:, 1], size=(args.repeat + 1, 30))
    idx = rng.choice(len(right.rest_vertices), 500, replace=False)
    k = iter(range(10**9))

    def skin_and_jacobian():
        q = poses[next(k) % len(poses)]     # a new pose each run: no cached kinematics
        right.points(q, idx)
        right.jacobian(q, idx)

    ms_model = median_ms(skin_and_jacobian, args.repeat)

    # Two hands palm-down 45 cm under a camera looking at the desk.
    K = np.array([[475.0, 0, 319.5], [0, 475.0, 239.5], [0, 0, 1.0]])
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])   # palm z (back of hand) towards the camera (-z_cam)
    meshes = []
    for model, x in ((right, 0.07), (left, -0.07)):
        T = down.copy()
        T[:3, 3] = [x, 0.08, 0.40]
        q = model.with_palm_transform(model.pose_from(index_mcp_flex=0.5, middle_mcp_flex=0.5), T)
        meshes.append((model.vertices(q), model.faces))
    desk = [(np.array([0.0, 0.0, -1.0]), 0.45)]      # z = 0.45 m, normal towards the camera
    ms_render = median_ms(lambda: render(meshes, K, np.eye(4), size=(480, 640), planes=desk), args.repeat)
    print(f"skinning + Jacobian, 500 points: {ms_model:.2f} ms (median of {args.repeat})")
    print(f"render 640x480, two hands ({len(right.faces)} triangles each) + desk: {ms_render:.2f} ms (median of {args.repeat})")


if __name__ == "__main__":
    main()
