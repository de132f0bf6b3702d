"""`vkeyboard demo`: the main job on its embedded default.

The virtual typist types a sentence in front of a simulated structured-light camera; the whole
pipeline (preprocessing, the hand-model fitter, the key plane, press detection) turns the depth
frames back into text, printed as it comes; then the scores. No sensor, no /dev/uinput, no root.
"""
from __future__ import annotations

import argparse
import sys

DEFAULT_TEXT = "the quick brown fox jumps over the lazy dog"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the virtual typist types a sentence; the pipeline reads it back from depth",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--text", default=DEFAULT_TEXT, help=f"what the typist types (default: {DEFAULT_TEXT!r})")
    p.add_argument("--camera", choices=["top", "front"], default="front",
                   help="front: a sensor on the monitor looking down at the keyboard (default); top: overhead")
    p.add_argument("--wpm", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", choices=["none", "default", "high"], default="default")
    p.add_argument("--solver", choices=["lm", "pmf"], default="lm")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from handfit.tracker import WORKER_START_WAIT_S, TrackerConfig

    from ..evaluation import score
    from ..layout import Layout
    from ..pipeline import Pipeline
    from ..plane import KeyPlane
    from ..simulate import SyntheticSource
    from ..sinks.stdout import StdoutSink

    layout = Layout.load("us-qwerty")
    source = SyntheticSource(text=args.text, seed=args.seed, camera=args.camera, wpm=args.wpm,
                             noise=args.noise, realtime=False)
    gt = source.ground_truth
    # The simulated desk is calibrated (as the wizard would leave a real one).
    keyplane = KeyPlane.from_ground_truth(gt.plane, gt.layout2cam, layout)
    pipe = Pipeline(layout, source.K, background=source.background_m, keyplane=keyplane,
                    tracker_cfg=TrackerConfig(solver=args.solver), seed=args.seed)
    # (the second hand's worker process started first, so the summary's fps is the running
    # pipeline's, not its start-up's)
    pipe.tracker.start_worker(source.background_m.shape, wait=WORKER_START_WAIT_S)
    print(f"virtual typist: {args.text!r} at {args.wpm:g} wpm, {args.camera} camera, "
          f"{len(source)} frames at {source.fps:g} fps", file=sys.stderr)
    print("typed: ", end="", flush=True)
    events, ev_ms, total_ms = [], [], 0.0
    last_t = 0.0
    with StdoutSink(layout) as sink:
        try:
            for frame in source:
                out = pipe.process(frame)
                total_ms += out.ms
                last_t = frame.timestamp
                for e in out.events:
                    sink.emit(e)
                    events.append(e)
                    ev_ms.append(out.ms)
        finally:
            for e in pipe.release_all(last_t):
                sink.emit(e)
                events.append(e)
                ev_ms.append(0.0)
            sink.release_all(last_t)
    print()
    res = score(events, ev_ms, gt.events, gt.text or "", layout, len(source), total_ms)
    print(f"intended: {gt.text!r}")
    print(f"CER {res['cer']:.3f} | press precision {res['press_precision']:.3f}, recall {res['press_recall']:.3f} "
          f"({res['false_presses']} false, {res['missed_presses']} missed) | latency {res['latency_ms_median']} ms "
          f"median, {res['latency_ms_p95']} ms p95 | {res['fps']} fps")
    return 0
