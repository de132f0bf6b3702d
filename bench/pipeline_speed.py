"""Benchmark of the whole pipeline: frames per second and milliseconds per stage.

For each camera preset ("front", "top") a fixed virtual-typist sequence is simulated (text "the
quick brown fox jumps over the lazy dog", seed 10, 60 wpm: two hands at 640 x 480) and run
through `vkeyboard.pipeline.Pipeline` exactly as `vkeyboard.evaluation.evaluate_sequence` runs it
(the ground-truth key plane, default configs, the right hand in the worker process). The frames
are rendered once beforehand (and cached under --cache), so only the pipeline is timed.

Printed per camera: fps as `evaluate_sequence` reports it (frames over the summed
`PipelineOutput.ms`), and the mean milliseconds per frame of each stage, measured by wrapping:
  preprocess  Preprocessor.process
  track       Tracker.update, of which
    assign      Tracker._assign_by_model (split touching hands by the fitted skins)
    data        HandData.from_depth + Silhouette.from_mask in this process
    submit      sending the right hand's frame to the worker (the depth, then the hand)
    left        the left hand's HandTrack.update (the LM fit, its retry, confidence)
    wait        waiting for the worker's silhouette of the frame and for its result
  rest        key plane, press detection, bookkeeping
(wall clock and CPU time of this thread: on a busy machine the wall clock of a stage includes
the time other processes ran), and the CPU milliseconds per frame of this process and of the
worker.

    python bench/pipeline_speed.py [--camera front|top|both] [--frames N] [--save out.npz]
    python bench/pipeline_speed.py --compare /path/to/other/checkout [--repeat 3]

--save writes the run's fingertips (T, 2, 5, 3), confidences and typed text, for checking that
a change leaves the results bit-identical (`--check a.npz b.npz`). --compare runs this benchmark
alternately on this checkout and another one (each in a fresh python with PYTHONPATH set to the
checkout), --repeat times, and prints the median of each side by side: on a shared machine
timing is noisy (+-20 %), so compare versions in one sitting.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

TEXT = "the quick brown fox jumps over the lazy dog"
SEED = 10
WPM = 60
STAGES = ("preprocess", "track", "assign", "data", "submit", "left", "wait", "rest")


def load_sequence(camera: str, cache: Path):
    """The fixed sequence with its depth frames in memory ((T, H, W) uint16), cached on disk."""
    from vkeyboard.simulate import VirtualTypist

    seq = VirtualTypist(text=TEXT, seed=SEED, camera=camera, wpm=WPM).to_sequence()
    path = cache / f"pipeline_speed_{camera}_{SEED}_{WPM}_{zlib.crc32(TEXT.encode()):08x}.npy"
    if path.exists():
        raw = np.load(path)
    else:
        raw = np.asarray(seq.depth_raw)
        cache.mkdir(parents=True, exist_ok=True)
        np.save(path, raw)
    seq.depth_raw = raw
    return seq


class Timers:
    """Accumulated wall seconds per stage, by wrapping methods for the duration of a run."""

    def __init__(self):
        self.total = dict.fromkeys(STAGES, 0.0)
        self.cpu = dict.fromkeys(STAGES, 0.0)
        self._undo = []

    def wrap(self, owner, name: str, stage: str, only=None) -> None:
        original = getattr(owner, name)
        total, cpu = self.total, self.cpu

        def timed(*args, **kw):
            if only is not None and not only(*args):
                return original(*args, **kw)
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return original(*args, **kw)
            finally:
                total[stage] += time.perf_counter() - t0
                cpu[stage] += time.thread_time() - c0

        setattr(owner, name, timed)
        self._undo.append((owner, name, original))

    def restore(self) -> None:
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)
        self._undo.clear()


def run(camera: str, frames: int | None, cache: Path) -> dict:
    """One run over the sequence: fps, per-stage mean ms, CPU per frame, and the results."""
    from handfit import fitdata, tracker as trk
    from handfit.preprocess import Preprocessor
    from vkeyboard.frames import DepthFrame
    from vkeyboard.layout import Layout
    from vkeyboard.pipeline import Pipeline
    from vkeyboard.plane import KeyPlane

    seq = load_sequence(camera, cache)
    layout = Layout.load("us-qwerty")
    n = len(seq) if frames is None else min(frames, len(seq))
    keyplane = KeyPlane.from_ground_truth(seq.gt_plane, seq.gt_layout2cam, layout)
    pipe = Pipeline(layout, seq.K, background=seq.background_m(), keyplane=keyplane)
    K = np.asarray(seq.K, dtype=float)
    depth = [seq.depth_m(i) for i in range(n)]

    timers = Timers()
    timers.wrap(Preprocessor, "process", "preprocess")
    timers.wrap(trk.Tracker, "update", "track")
    timers.wrap(trk.Tracker, "_assign_by_model", "assign")
    # (each where the checkout has it: --compare runs this file on another checkout's code)
    for name, stage in (("submit", "submit"), ("submit_frame", "submit"), ("submit_hand", "submit"),
                        ("result", "wait"), ("silhouette", "wait")):
        if hasattr(trk._RemoteTrack, name):
            timers.wrap(trk._RemoteTrack, name, stage)
    # The left hand's update in this process (the worker's own update is not seen here).
    timers.wrap(trk.HandTrack, "update", "left", only=lambda self, *a: self.label == "left")
    data_total = [0.0, 0.0]
    from_depth = fitdata.HandData.__dict__["from_depth"].__func__
    from_mask = fitdata.Silhouette.__dict__["from_mask"].__func__

    def timed(method):
        """The classmethod's function, its wall and CPU time added to data_total."""
        def wrapper(cls, *a, **k):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return method(cls, *a, **k)
            finally:
                data_total[0] += time.perf_counter() - t0
                data_total[1] += time.thread_time() - c0
        return classmethod(wrapper)

    fitdata.HandData.from_depth = timed(from_depth)
    fitdata.Silhouette.from_mask = timed(from_mask)

    tips = np.full((n, 2, 5, 3), np.nan)
    conf = np.zeros((n, 2))
    events = []
    total_ms = 0.0
    worker_cpu0 = None
    try:
        c0 = time.process_time()
        for i in range(n):
            out = pipe.process(DepthFrame(depth=depth[i], K=K, timestamp=float(seq.timestamps[i]), index=i))
            total_ms += out.ms
            tips[i], conf[i] = out.fingertips, out.confidence
            events.extend(out.events)
            remote = pipe.tracker._remote
            if worker_cpu0 is None and remote is not None:
                worker_cpu0 = (i, _proc_cpu(remote.proc.pid))
        cpu_main = time.process_time() - c0
        remote = pipe.tracker._remote
        cpu_worker = None
        if remote is not None and worker_cpu0 is not None:
            i0, w0 = worker_cpu0
            cpu_worker = (_proc_cpu(remote.proc.pid) - w0) / max(n - i0 - 1, 1)
    finally:
        timers.restore()
        fitdata.HandData.from_depth = classmethod(from_depth)
        fitdata.Silhouette.from_mask = classmethod(from_mask)
        pipe.tracker.close()
    for e in pipe.release_all(float(seq.timestamps[n - 1])):
        events.append(e)
    ms = {k: 1000.0 * v / n for k, v in timers.total.items()}
    ms["data"] = 1000.0 * data_total[0] / n
    ms["rest"] = total_ms / n - ms["preprocess"] - ms["track"]
    cpu_ms = {k: 1000.0 * v / n for k, v in timers.cpu.items()}
    cpu_ms["data"] = 1000.0 * data_total[1] / n
    cpu_ms["rest"] = 1000.0 * cpu_main / n - cpu_ms["preprocess"] - cpu_ms["track"]
    typed = layout.text_for_events([(e.code, e.down) for e in events])
    return dict(camera=camera, frames=n, fps=1000.0 * n / total_ms, ms=ms, cpu=cpu_ms, cpu_main_ms=1000.0 * cpu_main / n,
                cpu_worker_ms=None if cpu_worker is None else 1000.0 * cpu_worker,
                typed=typed, tips=tips, conf=conf)


def _proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) of process pid so far, from /proc (Linux)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def fmt(r: dict) -> str:
    ms = r["ms"]
    w = "n/a" if r["cpu_worker_ms"] is None else f"{r['cpu_worker_ms']:.1f}"
    cpu = r["cpu"]
    return (f"{r['fps']:5.1f} fps | ms wall/cpu: " + "  ".join(f"{k} {ms[k]:.1f}/{cpu[k]:.1f}" for k in STAGES)
            + f" | cpu per frame: main {r['cpu_main_ms']:.1f} worker {w} ms")


def compare(other: str, cameras, frames, repeat: int, cache: Path) -> None:
    """Alternate runs of this checkout and `other`, each in a fresh python; medians side by side."""
    here = str(Path(__file__).resolve().parents[1])
    trees = {"this": here, "other": str(Path(other).resolve())}
    results = {(t, c): [] for t in trees for c in cameras}
    for r in range(repeat):
        for c in cameras:
            for t, root in (trees.items() if r % 2 == 0 else reversed(list(trees.items()))):
                cmd = [sys.executable, __file__, "--camera", c, "--json", "--cache", str(cache)]
                if frames:
                    cmd += ["--frames", str(frames)]
                env = dict(os.environ, PYTHONPATH=root)
                line = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True, check=True).stdout.splitlines()[-1]
                results[(t, c)].append(json.loads(line))
    for c in cameras:
        for t in trees:
            rows = results[(t, c)]
            med = dict(fps=float(np.median([x["fps"] for x in rows])),
                       ms={k: float(np.median([x["ms"][k] for x in rows])) for k in STAGES},
                       cpu={k: float(np.median([x["cpu"][k] for x in rows])) for k in STAGES},
                       cpu_main_ms=float(np.median([x["cpu_main_ms"] for x in rows])),
                       cpu_worker_ms=(None if rows[0]["cpu_worker_ms"] is None
                                      else float(np.median([x["cpu_worker_ms"] for x in rows]))))
            print(f"{c:5s} {t:5s} ({trees[t]}): {fmt(med)}   [fps runs: "
                  + ", ".join(f"{x['fps']:.1f}" for x in rows) + "]")
        same = all(x["typed"] == results[("this", c)][0]["typed"] for t in trees for x in results[(t, c)])
        print(f"{c:5s} typed text the same in every run: {same}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--camera", choices=("front", "top", "both"), default="both")
    ap.add_argument("--frames", type=int, default=None, help="at most this many frames (default: all)")
    ap.add_argument("--save", help="write fingertips, confidences and typed text of the run (.npz)")
    ap.add_argument("--check", nargs=2, metavar=("A", "B"), help="compare two --save files and exit")
    ap.add_argument("--compare", metavar="CHECKOUT", help="another checkout to time side by side")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each checkout with --compare")
    ap.add_argument("--cache", default="/tmp/vkeyboard-bench", help="where rendered frames are kept")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    cameras = ("front", "top") if args.camera == "both" else (args.camera,)
    cache = Path(args.cache)
    if args.check:
        a, b = (np.load(p) for p in args.check)
        same = True
        for k in sorted(set(a.files) | set(b.files)):
            eq = k in a.files and k in b.files and np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")
            same &= eq
            print(f"{k}: {'identical' if eq else 'DIFFERENT'}")
        return 0 if same else 1
    if args.compare:
        compare(args.compare, cameras, args.frames, args.repeat, cache)
        return 0
    saved = {}
    for c in cameras:
        r = run(c, args.frames, cache)
        if args.json:
            print(json.dumps({k: v for k, v in r.items() if k not in ("tips", "conf")}))
        else:
            print(f"{c:5s} ({r['frames']} frames): {fmt(r)}")
            print(f"      typed {r['typed']!r}")
        saved.update({f"{c}_tips": r["tips"], f"{c}_conf": r["conf"], f"{c}_typed": np.array(r["typed"])})
    if args.save:
        np.savez(args.save, **saved)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
