"""Accuracy figures: the paper's average fitting error (eq. 11) and fingertip errors.

All distances in metres (convert to millimetres only for reports).
"""
from __future__ import annotations

import numpy as np

from handfit.correspond import KDTreeMatcher, Matcher, check_points


def fitting_error(model_points: np.ndarray, measurements: np.ndarray, matcher: Matcher | None = None) -> float:
    """The average fitting error of eq. 11: the mean over model points of the distance to the
    nearest measurement.

    model_points: (N, 3) float64, camera frame, metres (H in the paper: the model's points).
    measurements: (M, 3) float64, camera frame, metres (M in the paper: the range measurements).
    matcher: a Matcher already built on `measurements` (to reuse it); None = an exact cKDTree.
    Returns metres. The paper reports about 0.002 m after 150 iterations.
    """
    model_points = check_points("model_points", model_points)
    measurements = check_points("measurements", measurements)
    matcher = matcher if matcher is not None else KDTreeMatcher(measurements)
    _, dist = matcher.query(model_points)
    return float(np.mean(dist))


def summary_stats(values: np.ndarray) -> dict[str, float]:
    """mean, median, p95, max and count of the finite values (NaN ignored; NaN figures if none)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": float("nan"), "median": float("nan"), "p95": float("nan"),
                "max": float("nan"), "count": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "count": int(v.size)}


def fingertip_errors(pred: np.ndarray, gt: np.ndarray, plane_normal: np.ndarray | None = None) -> dict:
    """Fingertip errors against ground truth.

    pred, gt: (..., 5, 3) float64, the same frame (e.g. camera), metres; thumb..little. A ground
        truth tip that is NaN (unknown, e.g. out of view) is left out of every figure.
    plane_normal: (3,) the key plane's normal in that frame, or None. When given, the error is
        also split into its lateral part (the component in the key plane: which key) and its
        normal part (the height above the plane: press or not).
    Returns a dict: "err_3d" (..., 5) metres (NaN where gt is NaN) and "stats_3d"
    (summary_stats); with a normal also "err_lateral", "stats_lateral", "err_normal" (absolute),
    "stats_normal".
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim < 2 or pred.shape[-2:] != (5, 3):
        raise ValueError(f"pred must have shape (..., 5, 3), got {pred.shape}")
    if gt.shape != pred.shape:
        raise ValueError(f"gt must have pred's shape {pred.shape}, got {gt.shape}")
    diff = pred - gt
    known = np.isfinite(gt).all(axis=-1)
    err_3d = np.where(known, np.linalg.norm(np.where(known[..., None], diff, 0.0), axis=-1), np.nan)
    out: dict = {"err_3d": err_3d, "stats_3d": summary_stats(err_3d)}
    if plane_normal is not None:
        n = np.asarray(plane_normal, dtype=np.float64)
        if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-12:
            raise ValueError(f"plane_normal must be a finite non-zero (3,) vector, got {plane_normal!r}")
        n = n / np.linalg.norm(n)
        along = diff @ n
        lateral = np.linalg.norm(diff - along[..., None] * n, axis=-1)
        err_lateral = np.where(known, lateral, np.nan)
        err_normal = np.where(known, np.abs(along), np.nan)
        out.update(err_lateral=err_lateral, stats_lateral=summary_stats(err_lateral),
                   err_normal=err_normal, stats_normal=summary_stats(err_normal))
    return out
