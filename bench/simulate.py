"""Benchmark: the virtual typist, seconds to generate 10 s of 30 fps video (640x480).

    python bench/simulate.py [--camera top|front] [--noise default] [--seed 0] [--out FILE.npz]

Prints the planning time (schedule, motion, IK for every frame), the rendering time (both hands
and the desk in one render call per frame, the sensor model, raw units) and, with --out, the time
to write the sequence file; then the total. Target: under 20 s on a 2-core machine.
"""
from __future__ import annotations

import argparse
import time


from vkeyboard.sequence import write_sequence
from vkeyboard.simulate import VirtualTypist

# About 10 s at 60 wpm (one second of lead-in, the tail included).
TEXT = "The quick brown fox jumps over the lazy dog, twice."


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camera", default="top", choices=("top", "front"))
    parser.add_argument("--noise", default="default", choices=("none", "default", "high"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--out", default=None, help="also write the sequence file here")
    args = parser.parse_args()

    t0 = time.perf_counter()
    typist = VirtualTypist(text=TEXT, seed=args.seed, camera=args.camera, noise=args.noise)
    t_plan = time.perf_counter() - t0
    n = min(typist.n_frames, int(round(args.seconds * typist.fps)))
    t1 = time.perf_counter()
    if args.out:
        seq = typist.to_sequence()
        write_sequence(args.out, seq)
        n = typist.n_frames
    else:
        for k in range(n):
            typist.depth_raw(k)
    t_frames = time.perf_counter() - t1
    plan_per_frame = t_plan / typist.n_frames
    total_10s = (plan_per_frame + t_frames / n) * args.seconds * typist.fps
    print(f"frames: {n} of {typist.n_frames} planned ({typist.n_frames / typist.fps:.1f} s), "
          f"camera {args.camera}, noise {args.noise}")
    print(f"plan (schedule, motion, IK): {t_plan:.2f} s ({1000 * plan_per_frame:.1f} ms/frame)")
    print(f"{'render + sensor + write' if args.out else 'render + sensor'}: {t_frames:.2f} s "
          f"({1000 * t_frames / n:.1f} ms/frame)")
    print(f"seconds to generate {args.seconds:g} s of {typist.fps:g} fps video: {total_10s:.1f}")


if __name__ == "__main__":
    main()
