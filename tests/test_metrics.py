"""Metrics: the paper's average fitting error (eq. 11), fingertip errors, summary figures."""
from __future__ import annotations

import numpy as np
import pytest

from handfit.correspond import GridHash
from handfit.metrics import fingertip_errors, fitting_error, summary_stats


def plane_grid(spacing=0.001, half=0.05, z=0.5):
    """(n, 3) points of the plane z = const on a square grid, camera frame, metres."""
    g = np.arange(-half, half + 1e-12, spacing)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


def test_fitting_error_of_points_2mm_off_a_plane_is_2mm(rng):
    measurements = plane_grid()
    model = measurements[rng.choice(measurements.shape[0], 500, replace=False)].copy()
    model[:, 2] -= 0.002  # 2 mm in front of the measured surface
    assert fitting_error(model, measurements) == pytest.approx(0.002, abs=1e-9)
    # The same through the grid hash (the exact neighbour is straight below, in the same cell).
    assert fitting_error(model, measurements, GridHash(measurements)) == pytest.approx(0.002, abs=1e-9)
    # Points on the surface but between the grid points: at most half a diagonal away.
    jitter = model + np.array([0.0005, 0.0005, 0.002])
    assert fitting_error(jitter, measurements) == pytest.approx(np.sqrt(2) * 0.0005, rel=1e-6)


def test_fitting_error_is_model_to_data_not_symmetric():
    measurements = plane_grid()
    # The model covers a small part of the data: the error is still 0 (eq. 11 averages over the
    # model's points only).
    assert fitting_error(measurements[:10], measurements) == 0.0
    with pytest.raises(ValueError, match="model_points"):
        fitting_error(np.zeros((3, 2)), measurements)
    with pytest.raises(ValueError, match="measurements"):
        fitting_error(measurements[:3], np.zeros((0, 3)))


def test_fingertip_errors_3d_lateral_and_height():
    gt = np.zeros((4, 5, 3))
    pred = gt.copy()
    pred[..., :] = [0.003, 0.004, 0.012]  # 13 mm in 3D: 5 mm in the plane z = 0, 12 mm above it
    gt[1, 2] = np.nan                     # a tip without ground truth
    out = fingertip_errors(pred, gt, plane_normal=np.array([0.0, 0.0, 2.0]))
    assert out["err_3d"].shape == (4, 5)
    assert np.isnan(out["err_3d"][1, 2]) and np.isnan(out["err_lateral"][1, 2])
    assert out["stats_3d"]["count"] == 19
    assert out["stats_3d"]["mean"] == pytest.approx(0.013)
    assert out["stats_lateral"]["mean"] == pytest.approx(0.005)
    assert out["stats_normal"]["max"] == pytest.approx(0.012)
    plain = fingertip_errors(pred[0], gt[0])
    assert "err_lateral" not in plain and plain["err_3d"].shape == (5,)


def test_fingertip_errors_reject_bad_shapes():
    with pytest.raises(ValueError, match="pred"):
        fingertip_errors(np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="gt"):
        fingertip_errors(np.zeros((2, 5, 3)), np.zeros((3, 5, 3)))
    with pytest.raises(ValueError, match="plane_normal"):
        fingertip_errors(np.zeros((5, 3)), np.zeros((5, 3)), plane_normal=np.zeros(3))


def test_summary_stats():
    s = summary_stats([1.0, 2.0, 3.0, 4.0, 100.0, np.nan])
    assert s["mean"] == pytest.approx(22.0) and s["median"] == 3.0 and s["max"] == 100.0
    assert s["p95"] == pytest.approx(np.percentile([1, 2, 3, 4, 100], 95)) and s["count"] == 5
    empty = summary_stats([])
    assert empty["count"] == 0 and np.isnan(empty["mean"])
