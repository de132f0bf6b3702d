"""`vkeyboard record`: capture the background, then N seconds of depth, into a sequence file.

    vkeyboard record --source openni2|realsense|replay:FILE --seconds N --out FILE.npz
                     [--text PHRASE] [--background-seconds 1] [--fast] [--force]

The file has the simulator's format without ground truth: replay it with
`vkeyboard run --source replay:FILE.npz`, score it with `vkeyboard eval`, attach it to a bug
report. With --text the phrase is shown to type and stored as `text`.
"""
from __future__ import annotations

import argparse
import datetime as dt
import sys

from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .. import __version__
from ..errors import UserError
from ..progress import progress_bar
from ..frames import DepthFrame
from ..sequence import Sequence, write_sequence
from ..sources import open_source
from ..sources.background import capture_background
from ..sources.errors import SourceError

# Used when a source does not say its native unit: 0.1 mm covers 0-6.5 m in uint16.
FALLBACK_DEPTH_UNIT_M = 1e-4


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record", help="record the background and a depth sequence from a camera to a file",
        description="Capture the background (no hands in view), then --seconds of depth frames, and "
                    "write them as a sequence file (the simulator's format, without ground truth).")
    parser.add_argument("--source", required=True, metavar="SPEC",
                        help="openni2, realsense, or replay:FILE.npz (re-record a file)")
    parser.add_argument("--seconds", required=True, type=float, metavar="N",
                        help="how long to record after the background, in seconds")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.npz", help="the file to write")
    parser.add_argument("--text", metavar="PHRASE",
                        help="a phrase to type while recording; shown, and stored as the file's text")
    parser.add_argument("--background-seconds", type=float, default=1.0, metavar="S",
                        help="how long to average the empty scene (default 1)")
    parser.add_argument("--fast", action="store_true",
                        help="with replay:FILE, read frames as fast as possible instead of in real time")
    parser.add_argument("--force", action="store_true", help="replace FILE.npz if it exists")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    # 1. Refuse early, before the user spends time in front of the camera.
    if not args.seconds > 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds:g}")
    if not args.background_seconds > 0:
        raise ValueError(f"--background-seconds must be positive, got {args.background_seconds:g}")
    if out.suffix != ".npz":
        raise ValueError(f"--out must name a .npz file, got {out}")
    if out.exists() and not args.force:
        raise UserError(f"{out} exists; choose another --out or pass --force to replace it")
    if not out.parent.is_dir():
        raise UserError(f"the folder of --out, {out.parent}, does not exist")
    opts = {"realtime": not args.fast} if args.source.strip().startswith("replay:") else {}
    source = open_source(args.source, **opts)
    interactive = sys.stdin.isatty()
    with source:
        frames = iter(source)
        # 2. The empty scene.
        if interactive:
            _say("remove your hands from view, then press Enter")
            input()
        background = capture_background(frames, seconds=args.background_seconds,
                                        progress=_bar("background"))
        # 3. The typing (or whatever the user does), for --seconds of the source's clock.
        if args.text:
            _say(f"type this now: {args.text}")
        _say(f"recording {args.seconds:g} s ...")
        recorded, ended_early = _collect(frames, args.seconds, _bar("recording"))
    if not recorded:
        raise SourceError(f"{source.name}: no frames arrived after the background")
    if ended_early:
        _say(f"warning: the source ended after {recorded[-1].timestamp - recorded[0].timestamp:.2f} s "
             f"of the {args.seconds:g} s asked for; writing what was recorded")
    # 4. Raw units of the device, timestamps from the first recorded frame.
    unit = float(getattr(source, "depth_unit_m", None) or FALLBACK_DEPTH_UNIT_M)
    t0 = recorded[0].timestamp
    seq = Sequence(
        depth_raw=np.stack([to_raw(f.depth, unit) for f in recorded]),
        depth_unit_m=unit,
        K=np.asarray(recorded[0].K, dtype=np.float64),
        timestamps=np.array([f.timestamp - t0 for f in recorded], dtype=np.float64),
        background_raw=to_raw(background, unit),
        text=args.text,
        meta={
            "source": args.source,
            "device": getattr(source, "device_name", None) or source.name,
            "recorded_at": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "vkeyboard_version": __version__,
            "background_seconds": args.background_seconds,
            "clock_offset_s": t0,          # the source clock at the first frame
        },
    )
    # 5. Write (atomically); check again, the file may have appeared while we recorded.
    if out.exists() and not args.force:
        raise UserError(f"{out} appeared while recording; not replacing it (pass --force)")
    write_sequence(out, seq)
    height, width = seq.image_shape
    duration = float(seq.timestamps[-1]) if len(seq) > 1 else 0.0
    print(f"wrote {out}: {len(seq)} frames, {duration:.2f} s, {width}x{height}, "
          f"{unit * 1000:g} mm per unit")
    return 0


def to_raw(depth_m: np.ndarray, unit_m: float) -> np.ndarray:
    """(H, W) float metres -> (H, W) uint16 raw units; 0 stays 0, beyond the range becomes 0."""
    raw = np.rint(np.asarray(depth_m, dtype=np.float64) / unit_m)
    raw[~np.isfinite(raw) | (raw < 0) | (raw > np.iinfo(np.uint16).max)] = 0
    return raw.astype(np.uint16)


def _collect(frames: Iterator[DepthFrame], seconds: float,
             progress: Callable[[float], None]) -> tuple[list[DepthFrame], bool]:
    """Frames covering `seconds` of their clock; (frames, True if the source ended first)."""
    recorded: list[DepthFrame] = []
    for frame in frames:
        recorded.append(frame)
        elapsed = frame.timestamp - recorded[0].timestamp
        period = elapsed / (len(recorded) - 1) if len(recorded) > 1 else 0.0
        done = len(recorded) > 1 and elapsed + period >= seconds * (1 - 1e-9)
        progress(1.0 if done else min(1.0, (elapsed + period) / seconds))
        if done:
            return recorded, False
    return recorded, True


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _bar(label: str) -> Callable[[float], None]:
    """A progress bar on stderr taking the fraction done (see vkeyboard.progress)."""
    bar = progress_bar(label)
    return lambda fraction: bar(int(round(100 * fraction)), 100)
