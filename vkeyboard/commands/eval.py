"""`vkeyboard eval SEQ.npz`: the whole keyboard on a sequence, scored against its ground truth."""
from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="run the whole pipeline over a sequence and score the typed text",
                       description="Run depth -> fitter -> key plane -> press detection over a sequence file "
                                   "and print the typed text, character error rate, press precision and "
                                   "recall, latency and speed.")
    p.add_argument("sequence", help="sequence file (.npz)")
    p.add_argument("--from-gt", action="store_true",
                   help="use the ground-truth fingertips instead of the fitter (detector errors alone)")
    p.add_argument("--layout", default=None, help="layout name or file (default: the file's own, else us-qwerty)")
    p.add_argument("--placement", choices=["gt", "auto"], default="gt",
                   help="gt: the keyboard where the file says (a calibrated setup); auto: placed by the "
                        "pipeline from the desk and the resting hands")
    p.add_argument("--solver", choices=["lm", "pmf"], default="lm")
    p.add_argument("--frames", type=int, default=None, help="only the first N frames")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from handfit.tracker import TrackerConfig

    from ..evaluation import evaluate_sequence
    from ..layout import Layout
    from ..progress import progress_bar
    from ..sequence import read_sequence

    seq = read_sequence(args.sequence, mmap=True)
    try:
        layout = Layout.load(args.layout or seq.layout or "us-qwerty")
        res = evaluate_sequence(seq, layout, from_gt=args.from_gt, placement=args.placement,
                                tracker_cfg=TrackerConfig(solver=args.solver), max_frames=args.frames,
                                progress=None if args.json else progress_bar("eval"))
    finally:
        seq.close()
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"typed: {res['typed_text']!r}")
    print(f"CER {res['cer']:.3f}; presses: precision {res['press_precision']:.3f}, recall {res['press_recall']:.3f} "
          f"({res['false_presses']} false, {res['missed_presses']} missed)")
    print(f"latency {res['latency_ms_median']} ms median, {res['latency_ms_p95']} ms p95; {res['fps']} fps "
          f"({res['source']}, placement {res['placement']})")
    return 0
