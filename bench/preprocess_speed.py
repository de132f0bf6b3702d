"""Benchmark of preprocessing: milliseconds per frame of `Preprocessor.process`.

For each camera preset ("front", "top") a fixed virtual-typist sequence is simulated (text "the
quick brown fox", seed 10, 60 wpm: two hands in view, 640 x 480 depth frames) and preprocessed
frame after frame with the reference frame, as the pipeline does (`PreprocessConfig` defaults,
`left_is_image_left=False` for the front camera). The whole sequence is run `--repeat` times, each
time with a new Preprocessor (so every repeat sees the same tracks); a frame costs the median of
its repeats. Printed per camera: the median and the 90th percentile over frames, in wall-clock
and in CPU milliseconds (CPU counts OpenCV's worker threads too; it is steadier on a busy machine).

    python bench/preprocess_speed.py [--frames 160] [--repeat 5]

Timing on a shared machine is noisy (+-20 %); compare versions side by side in one process.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

TEXT = "the quick brown fox"
SEED = 10
CAMERAS = ("front", "top")


def load(camera: str, frames: int):
    """(depth frames (n, H, W) float32 metres, background (H, W) float32, K (3, 3)) of the sequence."""
    from vkeyboard.simulate import VirtualTypist

    seq = VirtualTypist(text=TEXT, seed=SEED, camera=camera, wpm=60).to_sequence()
    n = min(frames, len(seq))
    return np.stack([seq.depth_m(i) for i in range(n)]), seq.background_m(), seq.K


def measure(camera: str, depth: np.ndarray, background: np.ndarray, K: np.ndarray, repeat: int):
    """(wall ms, cpu ms) per frame, (n,) each: the median over repeats."""
    from handfit.preprocess import PreprocessConfig, Preprocessor

    cfg = PreprocessConfig(left_is_image_left=(camera != "front"))
    wall = np.zeros((repeat, len(depth)))
    cpu = np.zeros((repeat, len(depth)))
    for r in range(repeat):
        pre = Preprocessor(cfg)
        for i, frame in enumerate(depth):
            w0, c0 = time.perf_counter(), time.process_time()
            pre.process(frame, K, background)
            wall[r, i] = time.perf_counter() - w0
            cpu[r, i] = time.process_time() - c0
    return np.median(wall, axis=0) * 1e3, np.median(cpu, axis=0) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=160, help="frames per sequence (at most its length)")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each sequence")
    args = parser.parse_args()
    if args.frames < 1 or args.repeat < 1:
        parser.error("--frames and --repeat must be >= 1")
    for camera in CAMERAS:
        depth, background, K = load(camera, args.frames)
        wall, cpu = measure(camera, depth, background, K, args.repeat)
        print(f"{camera:5s}: {len(depth)} frames x {args.repeat}: Preprocessor.process "
              f"median {np.median(wall):.2f} ms (p90 {np.percentile(wall, 90):.2f}) wall, "
              f"{np.median(cpu):.2f} ms (p90 {np.percentile(cpu, 90):.2f}) cpu")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
