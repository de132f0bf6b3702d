"""Pictures a person can look at: coloured depth, 16-bit depth PNGs, overlay drawing helpers.

Images are OpenCV's: (H, W, 3) uint8 BGR; pixel coordinates (u, v) = (column, row), the pixel
centre at integer coordinates (as in handfit.render).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import UserError


@dataclass(frozen=True)
class DepthColoring:
    """How depth becomes colour when near/far are not given.

    near_percentile, far_percentile: of the valid (non-zero) depths, mapped to the ends of the
        colour map (robust to a few stray pixels).
    colormap: an OpenCV colormap id; near is red/warm, far is blue/cool.
    """

    near_percentile: float = 1.0
    far_percentile: float = 99.0
    colormap: int = cv2.COLORMAP_TURBO


def depth_to_color(depth_m: np.ndarray, near: float | None = None, far: float | None = None,
                   coloring: DepthColoring = DepthColoring()) -> np.ndarray:
    """A depth image as colours: near warm, far cool, missing (0) black.

    depth_m: (H, W) float metres, 0 = missing.
    near, far: metres mapped to the two ends of the colour map (depths beyond are clamped);
        None takes them from the valid pixels' percentiles (see DepthColoring).
    Returns (H, W, 3) uint8 BGR.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth_m must be an (H, W) float image in metres, got {depth.dtype} {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    auto = near is None or far is None
    if auto:
        values = depth[valid]
        if len(values):
            lo, hi = np.percentile(values, [coloring.near_percentile, coloring.far_percentile])
        else:
            lo, hi = 0.0, 1.0
        near = float(lo) if near is None else near
        far = float(hi) if far is None else far
    if not (np.isfinite(near) and np.isfinite(far)):
        raise ValueError(f"near and far must be finite metres, got near={near!r}, far={far!r}")
    if far <= near:
        if not auto:
            raise ValueError(f"far ({far}) must be beyond near ({near})")
        far = near + 1e-3  # a flat scene: one colour
    # Near maps to 255 (the warm end of the colour map), far to 0.
    scaled = (far - np.where(valid, depth, far)) * (255.0 / (far - near))
    gray = np.clip(scaled, 0, 255).astype(np.uint8)
    color = cv2.applyColorMap(gray, coloring.colormap)
    color[~valid] = 0
    return color


def write_depth_png_mm(path, depth_m: np.ndarray) -> Path:
    """Write depth as a 16-bit PNG in millimetres (0 = missing), the usual depth-image file.

    path: a file name ending in .png; depth_m: (H, W) float metres, 0 = missing. Depths beyond
    65.535 m (or not finite) are written as 0. Returns the path written.
    Raises UserError naming the path when it cannot be written.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth_m must be an (H, W) float image in metres, got {depth.dtype} {depth.shape}")
    with np.errstate(invalid="ignore"):
        mm = np.round(depth.astype(np.float64) * 1000.0)
        fits = np.isfinite(mm) & (mm > 0) & (mm <= np.iinfo(np.uint16).max)
    return _write_png(Path(path), np.where(fits, mm, 0).astype(np.uint16), "a 16-bit depth image")


def write_png(path, img: np.ndarray) -> Path:
    """Write an 8-bit picture (e.g. from depth_to_color) as PNG.

    path: a file name ending in .png; img: (H, W, 3) uint8 BGR or (H, W) uint8 grey.
    Returns the path written. Raises UserError naming the path when it cannot be written.
    """
    img = np.asarray(img)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"img must be an (H, W, 3) or (H, W) uint8 image, got {img.dtype} {img.shape}")
    return _write_png(Path(path), img, "a PNG image")


def _write_png(path: Path, img: np.ndarray, what: str) -> Path:
    if path.suffix.lower() != ".png":
        raise UserError(f"cannot write {path}: {what} needs a file name ending in .png")
    if not path.parent.is_dir():
        raise UserError(f"cannot write {path}: the folder {path.parent} does not exist")
    try:
        ok = cv2.imwrite(str(path), img)
    except cv2.error as exc:
        raise UserError(f"cannot write {path}: {str(exc).strip().splitlines()[-1]}") from None
    if not ok:
        raise UserError(f"cannot write {path}: check that the folder is writable and the disk not full")
    return path


def draw_points(img: np.ndarray, pts_uv, color, radius: int = 2) -> np.ndarray:
    """Draw filled dots, in place, at pixel coordinates; points that are not finite are skipped.

    img: (H, W, 3) uint8 BGR; pts_uv: (n, 2) float pixels (u, v); color: (b, g, r) 0..255;
    radius: pixels. Returns img.
    """
    pts = _check_uv(pts_uv, "pts_uv")
    _check_image(img)
    for u, v in np.rint(pts[np.all(np.isfinite(pts), axis=1)]).astype(np.int64):
        cv2.circle(img, (int(u), int(v)), int(radius), _bgr(color), thickness=-1, lineType=cv2.LINE_AA)
    return img


def draw_polyline(img: np.ndarray, pts_uv, color, closed: bool = False, thickness: int = 1) -> np.ndarray:
    """Draw a polyline, in place, through pixel coordinates (sub-pixel accurate).

    img: (H, W, 3) uint8 BGR; pts_uv: (n, 2) float pixels (u, v), all finite; color: (b, g, r);
    closed: join the last point to the first. Returns img.
    """
    pts = _check_uv(pts_uv, "pts_uv")
    _check_image(img)
    if not np.all(np.isfinite(pts)):
        raise ValueError("pts_uv must be finite for a polyline")
    if len(pts) >= 2:
        shift = 4  # sub-pixel precision: coordinates in 1/16 pixel
        fixed = np.rint(pts * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [fixed], bool(closed), _bgr(color), int(thickness), cv2.LINE_AA, shift)
    return img


def _check_uv(pts_uv, name: str) -> np.ndarray:
    pts = np.asarray(pts_uv, dtype=np.float64)
    if pts.size == 0:
        return pts.reshape(0, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2) pixel coordinates, got {pts.shape}")
    return pts


def _check_image(img) -> None:
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError("img must be an (H, W, 3) uint8 BGR image")


def _bgr(color) -> tuple[int, int, int]:
    try:
        b, g, r = (int(c) for c in color)
    except (TypeError, ValueError):
        raise ValueError(f"color must be three numbers (b, g, r), got {color!r}") from None
    return b, g, r
