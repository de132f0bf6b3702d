"""Benchmark of the whole keyboard: typing figures at 40, 60 and 80 words per minute.

A fixed set of sentences is typed by the virtual typist (default noise, the typist's varied hand
shapes) in both camera presets; the pipeline turns the depth back into key events. Printed per
camera and speed: CER, press precision and recall, false and missed presses, median and p95
latency (ground-truth touch-down to emitted key-down, plus the frame's processing time), and the
pipeline's frames per second; the same from the ground-truth fingertips (the detector alone);
and the false presses of 60 s of idle hands.

    python bench/typing.py [--quick]      # --quick: one sentence, 60 wpm, 20 s idle
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

SENTENCES = [
    "the quick brown fox jumps over the lazy dog",
    "pack my box with five dozen liquor jugs",
    "how vexingly quick daft zebras jump",
]


def evaluate(text: str | None, camera: str, wpm: float, seed: int, idle_s: float | None = None, from_gt=False):
    from vkeyboard.evaluation import evaluate_sequence
    from vkeyboard.layout import Layout
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text=text, seed=seed, camera=camera, wpm=wpm, idle_s=idle_s)
    seq = typist.to_sequence()
    return evaluate_sequence(seq, Layout.load("us-qwerty"), from_gt=from_gt)


def summarise(rows: list[dict]) -> dict:
    keys = ("cer", "press_precision", "press_recall", "latency_ms_median", "latency_ms_p95", "fps")
    out = {k: float(np.mean([r[k] for r in rows if r[k] is not None])) if any(r[k] is not None for r in rows) else None
           for k in keys}
    out["false_presses"] = int(sum(r["false_presses"] for r in rows))
    out["missed_presses"] = int(sum(r["missed_presses"] for r in rows))
    return out


def fmt(s: dict) -> str:
    lat = "n/a" if s["latency_ms_median"] is None else f"{s['latency_ms_median']:.0f}/{s['latency_ms_p95']:.0f} ms"
    return (f"CER {s['cer']:.3f}  precision {s['press_precision']:.3f}  recall {s['press_recall']:.3f}  "
            f"false {s['false_presses']}  missed {s['missed_presses']}  latency {lat}  {s['fps']:.1f} fps")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sentences = SENTENCES[:1] if args.quick else SENTENCES
    speeds = (60,) if args.quick else (40, 60, 80)
    t0 = time.perf_counter()
    for camera in ("front", "top"):
        for wpm in speeds:
            rows = [evaluate(s, camera, wpm, seed=10 + i) for i, s in enumerate(sentences)]
            gt_rows = [evaluate(s, camera, wpm, seed=10 + i, from_gt=True) for i, s in enumerate(sentences)]
            print(f"{camera:5s} {wpm:3d} wpm  depth: {fmt(summarise(rows))}")
            print(f"{camera:5s} {wpm:3d} wpm  ground-truth tips: {fmt(summarise(gt_rows))}")
            for s, r in zip(sentences, rows):
                print(f"      typed {r['typed_text']!r} for {s!r}")
        idle_s = 20.0 if args.quick else 60.0
        idle = evaluate(None, camera, 60, seed=99, idle_s=idle_s)
        idle_gt = evaluate(None, camera, 60, seed=99, idle_s=idle_s, from_gt=True)
        print(f"{camera:5s} idle {idle_s:.0f} s: false presses {idle['false_presses']} from depth "
              f"({idle['fps']:.1f} fps), {idle_gt['false_presses']} from ground-truth tips")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    sys.exit(main())
