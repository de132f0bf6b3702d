"""Benchmark of the LM tracker's solve: milliseconds per hand per frame.

For each camera preset ("front", "top") a fixed virtual-typist sequence is simulated (text "the
quick brown fox", seed 10, 60 wpm) and tracked by `handfit.tracker.Tracker` (one process,
seed 0), exactly as the tracker runs. Every `LMSolver.solve` call of the tracking frames (not the
frames a hand is initialised in) is recorded with its random generator's state, then replayed
`--repeat` times; a hand's frame costs the sum of its calls (the fit: 4 iterations, 8 after a
frame in which a fingertip moved fast; plus the finger retry on the frames that have one). Printed
per camera: the median over hand-frames of the per-hand-frame median over repeats, in wall-clock
and in CPU milliseconds (the CPU figure is steadier on a busy machine), and the tracker's own
median per-hand time (`HandState.ms`: the solves plus what the tracker does around them, e.g. the
retry's chamfer scores).

    python bench/lm_speed.py [--frames 60] [--repeat 5]
    python bench/lm_speed.py --compare /path/to/other/checkout [--rounds 4] [--repeat 2]

Timing on a shared machine is noisy (+-20 %, and 2x within an hour on this one): compare
versions side by side. --compare runs this benchmark on this checkout's code and on the other's
(this file, the other's `handfit`), alternating, each run in a fresh python, and prints the
medians over the rounds side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

TEXT = "the quick brown fox"
SEED = 10
CAMERAS = ("front", "top")
HANDS = ("left", "right")


def record(camera: str, frames: int):
    """Track the fixed sequence; returns (solve calls of the tracking frames, tracker ms per hand)."""
    from vkeyboard.simulate import VirtualTypist

    from handfit.lm import LMSolver
    from handfit.preprocess import PreprocessConfig, Preprocessor
    from handfit.tracker import Tracker, TrackerConfig

    seq = VirtualTypist(text=TEXT, seed=SEED, camera=camera, wpm=60).to_sequence()
    n = min(frames, len(seq))
    K, bg = seq.K, seq.background_m()
    pre = Preprocessor(PreprocessConfig(left_is_image_left=(camera != "front")))
    tracker = Tracker(TrackerConfig(workers=1), seed=0)
    calls, frame = [], [0]
    solve = LMSolver.solve

    def recording_solve(self, data, q0, K, rng, **kw):
        state = rng.bit_generator.state
        out = solve(self, data, q0, K, rng, **kw)
        calls.append(dict(frame=frame[0], solver=self, data=data, q0=np.array(q0), K=K, state=state, kw=kw))
        return out

    LMSolver.solve = recording_solve
    skip, track_ms = set(), []
    try:
        for i in range(n):
            frame[0] = i
            obs = pre.process(seq.depth_m(i), K, bg, cut_necks=not tracker.assigns_by_model)
            states = tracker.update(obs, bg)
            for st in states:
                if st.initialised or not st.present:
                    skip.add((i, st.label))
                else:
                    track_ms.append(st.ms)
    finally:
        LMSolver.solve = solve
        tracker.close()
    keep = [c for c in calls if (c["frame"], c["solver"].model.side) not in skip]
    return keep, track_ms


def replay(calls, repeat: int):
    """(wall ms, cpu ms) per hand-frame: medians over repeats, then over hand-frames."""
    keys = [(c["frame"], c["solver"].model.side) for c in calls]
    frames = sorted(set(keys))
    wall = np.zeros((repeat, len(frames)))
    cpu = np.zeros((repeat, len(frames)))
    col = {k: j for j, k in enumerate(frames)}
    for r in range(repeat):
        for c, k in zip(calls, keys):
            rng = np.random.default_rng()
            rng.bit_generator.state = c["state"]
            t0, c0 = time.perf_counter(), time.process_time()
            c["solver"].solve(c["data"], c["q0"], c["K"], rng, **c["kw"])
            wall[r, col[k]] += time.perf_counter() - t0
            cpu[r, col[k]] += time.process_time() - c0
    per = lambda x: 1000.0 * float(np.median(np.median(x, axis=0)))
    return per(wall), per(cpu), len(frames)


def compare(other: str, frames: int, repeat: int, rounds: int) -> None:
    """Alternate runs on this checkout's code and `other`'s, each in a fresh python (the order
    swapped every round); the medians over the rounds side by side."""
    trees = {"this": str(Path(__file__).resolve().parents[1]), "other": str(Path(other).resolve())}
    if not (Path(trees["other"]) / "handfit").is_dir():
        raise SystemExit(f"--compare {other}: no handfit package there (give a checkout of this project)")
    runs = {t: [] for t in trees}
    for r in range(rounds):
        for t, root in (trees.items() if r % 2 == 0 else reversed(list(trees.items()))):
            cmd = [sys.executable, __file__, "--json", "--frames", str(frames), "--repeat", str(repeat)]
            out = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=root), cwd=root, capture_output=True,
                                 text=True, check=True).stdout.splitlines()[-1]
            runs[t].append(json.loads(out))
    print(f"LM solve per hand per frame, ms wall: median of {rounds} runs each, alternating "
          f"({frames} frames, {repeat} replays per run)")
    for camera in CAMERAS:
        med = {t: float(np.median([x[camera]["wall"] for x in runs[t]])) for t in trees}
        for t in trees:
            print(f"  {camera:5s} {t:5s} ({trees[t]}): {med[t]:6.2f} ms   [runs: "
                  + ", ".join(f"{x[camera]['wall']:.2f}" for x in runs[t]) + "]")
        print(f"  {camera:5s} this / other: {med['this'] / med['other']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames of each sequence (default 60)")
    ap.add_argument("--repeat", type=int, default=5, help="replays of the recorded solves (default 5)")
    ap.add_argument("--compare", metavar="CHECKOUT", help="another checkout to time side by side")
    ap.add_argument("--rounds", type=int, default=4, help="runs of each checkout with --compare (default 4)")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.frames < 2 or args.repeat < 1 or args.rounds < 1:
        raise SystemExit("--frames must be >= 2, --repeat and --rounds >= 1")
    if args.compare:
        compare(args.compare, args.frames, args.repeat, args.rounds)
        return
    if not args.json:
        print(f"LM solve per hand per frame (tracking frames; {args.frames} frames, {args.repeat} replays)")
    out = {}
    for camera in CAMERAS:
        calls, track_ms = record(camera, args.frames)
        wall, cpu, n = replay(calls, args.repeat)
        out[camera] = {"wall": wall, "cpu": cpu, "track": float(np.median(track_ms))}
        if not args.json:
            print(f"  {camera:5s}: {wall:6.2f} ms wall, {cpu:6.2f} ms CPU  ({n} hand-frames, {len(calls)} solves); "
                  f"tracker per hand {float(np.median(track_ms)):.2f} ms")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
