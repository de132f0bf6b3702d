"""`vkeyboard simulate`: write a synthetic typing (or idle) sequence with ground truth.

    vkeyboard simulate --text TEXT --out FILE.npz [--wpm 60] [--seed N] [--camera top|front]
                       [--layout us-qwerty] [--noise none|default|high] [--skin FILE.npz]
                       [--size 480x640]
    vkeyboard simulate --idle SECONDS --out FILE.npz [--seed N] [...]

The same arguments always give the same file, byte for byte.
"""
from __future__ import annotations

import argparse
import sys
import time

from pathlib import Path

from ..errors import UserError
from ..progress import progress_bar
from ..sequence import write_sequence



def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate", help="write a synthetic typing sequence (the virtual typist) with ground truth",
        description="Simulate two hands typing TEXT (or idling) on a keyboard layout lying on a desk, "
                    "seen by a depth camera, and write the depth frames and their ground truth to a "
                    "sequence file.")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--text", metavar="TEXT", help="the text to type")
    what.add_argument("--idle", type=float, metavar="SECONDS",
                      help="hands hovering, resting, leaving and entering, no key presses")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.npz", help="the file to write")
    parser.add_argument("--wpm", type=float, default=60.0, help="typing speed, words per minute (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--camera", choices=("top", "front"), default="top",
                        help="camera preset: top (45 cm above, looking down) or front (on the monitor, "
                             "45 degrees); default top")
    parser.add_argument("--layout", default="us-qwerty", help="layout name or file (default us-qwerty)")
    parser.add_argument("--noise", choices=("none", "default", "high"), default="default",
                        help="sensor noise preset (default default)")
    parser.add_argument("--skin", type=Path, metavar="FILE.npz",
                        help="render this skinned hand (e.g. the MakeHuman hand) instead of our own skin")
    parser.add_argument("--size", default="480x640", metavar="HxW",
                        help="image size in pixels (default 480x640; smaller bins the same camera)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..simulate import VirtualTypist

    out: Path = args.out
    if out.suffix != ".npz":
        raise ValueError(f"--out must name a .npz file, got {out}")
    if not out.parent.is_dir():
        raise UserError(f"the folder of --out, {out.parent}, does not exist")
    if args.idle is not None and not 0 < args.idle <= 3600:
        raise ValueError(f"--idle must be a number of seconds within 0..3600, got {args.idle:g}")
    if args.text is not None and not args.text:
        raise ValueError("--text must not be empty")
    if args.skin is not None and not args.skin.is_file():
        raise UserError(f"--skin {args.skin}: no such file")
    if args.seed < 0:
        raise ValueError(f"--seed must not be negative, got {args.seed}")
    size = _parse_size(args.size)
    started = time.monotonic()
    typist = VirtualTypist(text=args.text, seed=args.seed, camera=args.camera, wpm=args.wpm,
                           noise=args.noise, layout=args.layout, skin=args.skin, idle_s=args.idle,
                           size=size)
    write_sequence(out, typist.to_sequence(progress=progress_bar("rendering")))
    n = typist.n_frames
    print(f"wrote {out}: {n} frames, {n / typist.fps:.1f} s, {len(typist.events)} key presses "
          f"({time.monotonic() - started:.1f} s)", file=sys.stderr)
    return 0


def _parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be HxW in pixels like 480x640, got {text!r}") from None
    if not (8 <= h <= 4096 and 8 <= w <= 4096):
        raise ValueError(f"--size must be between 8x8 and 4096x4096 pixels, got {text!r}")
    return h, w
