"""The value that flows out of every depth source (see docs/architecture.md)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthFrame:
    """One depth image from a source.

    depth: (H, W) float32 metres, camera frame z; 0 where the sensor has no measurement.
    K: (3, 3) float64 pinhole intrinsics of the depth image.
    timestamp: seconds, the source's clock (monotonic within one stream).
    index: frame number within the stream (for logs, stats and dropped-frame counts).
    """

    depth: np.ndarray
    K: np.ndarray
    timestamp: float
    index: int = 0
