"""The static reference frame: the scene with no hands in view, from about a second of frames."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ..frames import DepthFrame
from .errors import SourceError


@dataclass(frozen=True)
class BackgroundSettings:
    """min_valid_fraction: a pixel measured in fewer than this share of the frames (flicker at
    depth edges, specular spots) is left at 0 = no measurement rather than trusted."""

    min_valid_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.min_valid_fraction <= 1.0:
            raise ValueError("BackgroundSettings.min_valid_fraction must be in (0, 1], "
                             f"got {self.min_valid_fraction}")


def capture_background(frames: Iterator[DepthFrame], seconds: float = 1.0,
                       progress: Callable[[float], None] | None = None,
                       settings: BackgroundSettings = BackgroundSettings()) -> np.ndarray:
    """Per-pixel median depth over `seconds` of frames (by their timestamps), ignoring zeros.

    frames: an iterator of DepthFrame (depth (H, W) float32 metres, 0 = none); consumed only
        as far as needed, so the caller can go on reading the same iterator afterwards.
    seconds: length of the capture on the frames' clock (so a fast replay takes no wall time).
    progress: called with the fraction done in [0, 1] after each frame.
    Returns (H, W) float32 metres, 0 where fewer than settings.min_valid_fraction of the
    frames measured the pixel. Raises SourceError if the source gives no frame.
    """
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    stack: list[np.ndarray] = []
    t0 = None
    for frame in frames:
        depth = np.asarray(frame.depth, dtype=np.float32)
        if stack and depth.shape != stack[0].shape:
            raise SourceError(f"background capture: frame size changed from {stack[0].shape} "
                              f"to {depth.shape}")
        if t0 is None:
            t0 = frame.timestamp
        stack.append(depth)
        elapsed = frame.timestamp - t0
        # 1. Stop once the next frame would start after `seconds` (period from the frames so far).
        period = elapsed / (len(stack) - 1) if len(stack) > 1 else 0.0
        done = len(stack) > 1 and elapsed + period >= seconds * (1 - 1e-9)
        if progress is not None:
            progress(1.0 if done else min(1.0, (elapsed + period) / seconds))
        if done:
            break
    if not stack:
        raise SourceError("background capture: the source gave no frames")
    return _median_ignoring_zeros(np.stack(stack), settings.min_valid_fraction)


def _median_ignoring_zeros(stack: np.ndarray, min_valid_fraction: float) -> np.ndarray:
    """stack: (n, H, W) float32 metres, 0 = none -> (H, W) float32 median of the nonzero samples."""
    n = stack.shape[0]
    # 1. Missing samples sort to the end as +inf, so the first `valid` entries are the measured ones.
    ordered = np.sort(np.where(stack > 0, stack, np.inf), axis=0)
    valid = np.count_nonzero(stack > 0, axis=0)
    # 2. Median of the first `valid` sorted samples: the mean of the two middle ones.
    lo = np.clip((valid - 1) // 2, 0, n - 1)
    hi = np.clip(valid // 2, 0, n - 1)
    rows, cols = np.indices(valid.shape)
    median = 0.5 * (ordered[lo, rows, cols] + ordered[hi, rows, cols])
    # 3. Pixels measured too rarely carry no trustworthy background.
    keep = valid >= max(1, int(np.ceil(min_valid_fraction * n)))
    return np.where(keep, median, 0.0).astype(np.float32)
