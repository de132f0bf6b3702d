"""`vkeyboard preview`: PNG frames of a sequence file that a person can look at.

    vkeyboard preview FILE.npz --out DIR [--every N]

Each picture: the desk in grey, everything nearer than the desk (the hands) in colour by depth
(near warm, far cool), missing pixels black; and, where the file has ground truth, the keyboard
outline (keys held down filled), the fingertips (left hand green, right hand magenta; a ring
where the pad touches the plane) and the time.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import UserError
from ..layout import Layout
from ..preview import depth_to_color, draw_points, draw_polyline
from ..sequence import read_sequence


@dataclass(frozen=True)
class PreviewStyle:
    """Drawing choices (BGR colours, metres, pixels).

    foreground_m, foreground_per_m2: a pixel more than foreground_m + foreground_per_m2 * z^2
        nearer than the background (at depth z) is a hand (coloured): sensor noise grows with z^2.
    touch_m: a fingertip this close to the plane is drawn touching.
    """

    foreground_m: float = 0.006
    foreground_per_m2: float = 0.03
    touch_m: float = 0.0015
    key_color: tuple = (200, 200, 200)
    key_down_color: tuple = (0, 220, 255)
    hand_colors: tuple = ((80, 220, 80), (220, 80, 220))
    tip_radius_px: int = 3


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "preview", help="write PNG pictures of a sequence file's frames, ground truth drawn on top",
        description="Write every N-th frame of a sequence file as a PNG: depth in colour, the "
                    "keyboard outline and the ground-truth fingertips on top (where known).")
    parser.add_argument("file", type=Path, metavar="FILE.npz", help="the sequence file")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the PNGs (created)")
    parser.add_argument("--every", type=int, default=1, metavar="N", help="every N-th frame (default 1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.every < 1:
        raise ValueError(f"--every must be at least 1, got {args.every}")
    seq = read_sequence(args.file, mmap=True)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create the folder {args.out}: {exc.strerror}") from None
    layout = None
    if seq.layout is not None and seq.gt_layout2cam is not None:
        try:
            layout = Layout.load(seq.layout)
        except (UserError, ValueError) as exc:
            print(f"vkeyboard preview: warning: no keyboard outline ({exc})", file=sys.stderr)
    frames = range(0, len(seq), args.every)
    try:
        for n, k in enumerate(frames):
            img = render_preview(seq, k, layout)
            path = args.out / f"frame_{k:05d}.png"
            if not cv2.imwrite(str(path), img):
                raise UserError(f"cannot write {path}: check that the folder is writable and the disk not full")
            sys.stderr.write(f"\rpreview {n + 1}/{len(frames)}")
        sys.stderr.write("\n")
    finally:
        seq.close() if hasattr(seq, "close") else None
    print(f"wrote {len(frames)} PNG frames to {args.out}", file=sys.stderr)
    return 0


def _project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 3) camera frame -> (n, 2) pixels (NaN behind the camera)."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * points_cam[:, 0] / z + K[0, 1] * points_cam[:, 1] / z + K[0, 2]
        v = K[1, 1] * points_cam[:, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=1)
    uv[~(z > 0)] = np.nan
    return uv


def render_preview(seq, k: int, layout: Layout | None, style: PreviewStyle = PreviewStyle()) -> np.ndarray:
    """(H, W, 3) uint8 BGR picture of frame k of the sequence `seq` (see the module docstring)."""
    depth = seq.depth_m(k)
    bg = seq.background_m() if seq.background_raw is not None else None
    valid = depth > 0
    # 1. Desk grey, hands coloured by depth.
    if bg is not None:
        margin = style.foreground_m + style.foreground_per_m2 * bg * bg
        fg = valid & ((bg <= 0) | (depth < bg - margin))
    else:
        fg = valid
    img = np.zeros((*depth.shape, 3), np.uint8)
    if np.any(valid & ~fg):
        d = depth[valid & ~fg]
        lo, hi = np.percentile(d, [1, 99])
        grey = 60 + 120 * np.clip((hi - depth) / max(hi - lo, 1e-3), 0, 1)
        img[valid & ~fg] = grey[valid & ~fg, None].astype(np.uint8)
    if np.any(fg):
        color = depth_to_color(np.where(fg, depth, 0).astype(np.float32))
        img[fg] = color[fg]
    t = float(seq.timestamps[k])
    # 2. The keyboard outline, keys held down filled.
    if layout is not None:
        T = seq.gt_layout2cam
        down = set()
        for e in seq.gt_events or []:
            if e["down_t"] - 1e-6 <= t <= e["up_t"] + 1e-6:
                down.add(e["key"])
        for key in layout.keys:
            x0, y0, x1, y1 = key.bounds
            corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
            uv = _project(corners @ T[:3, :3].T + T[:3, 3], seq.K)
            if not np.all(np.isfinite(uv)):
                continue
            if key.code in down:
                overlay = img.copy()
                cv2.fillPoly(overlay, [np.rint(uv).astype(np.int32)], style.key_down_color)
                img = cv2.addWeighted(overlay, 0.45, img, 0.55, 0)
            draw_polyline(img, uv, style.key_color, closed=True)
    # 3. Fingertips, a ring where the pad touches the plane.
    if seq.gt_fingertips is not None:
        tips = seq.gt_fingertips[k]                                    # (2, 5, 3)
        for h in range(2):
            pts = tips[h]
            ok = np.all(np.isfinite(pts), axis=1)
            if not np.any(ok):
                continue
            uv = _project(pts[ok], seq.K)
            draw_points(img, uv, style.hand_colors[h], radius=style.tip_radius_px)
            if seq.gt_plane is not None:
                n, d = seq.gt_plane[:3], seq.gt_plane[3]
                touching = np.abs(pts[ok] @ n + d) < style.touch_m
                for u, v in np.rint(uv[touching & np.all(np.isfinite(uv), axis=1)]).astype(int):
                    cv2.circle(img, (int(u), int(v)), style.tip_radius_px + 4, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, f"{k:5d}  {t:6.3f} s", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img
