"""Fitting a recorded sequence or one real frame, with the accuracy figures of issue 4.

`fit_sequence` runs preprocess -> tracker over every frame of a sequence file and returns the
figures `vkeyboard fit --json` prints; `fit_frame` fits one depth image from its point cloud
alone (`vkeyboard fit-frame`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from handfit.preprocess import PreprocessConfig, Preprocessor
from handfit.tracker import HANDS, WORKER_START_WAIT_S, Tracker, TrackerConfig

# A ground-truth hand counts as "in view" in a frame when at least this many of its fingertips
# are known and the preprocessing found that many measurements of a hand (the lost-frame figure
# asks: a hand was there, did the tracker have it with confidence?).
_IN_VIEW_MIN_TIPS = 3


@dataclass(frozen=True)
class FitFigures:
    """Thresholds of the report."""

    confident: float = 0.35          # a tracked hand below this confidence counts as lost


def full_resolution_error(model, state, hand_obs, depth_filtered: np.ndarray, K: np.ndarray,
                          fitted_points: np.ndarray | None = None) -> float:
    """Eq. 11 against every measured pixel of the hand (the tracker fits a stride subsample).

    The mean over the visible skin vertices at the fitted pose of the distance to the nearest
    measurement, metres. fitted_points: (m, 3) the measurements the tracker fitted the hand to
    (`Tracker.fitted_points`), counted too: they hold the loose parts it gave the hand, which
    preprocessing's hand region lacks. (Two thumbs together over the space bar come out of
    preprocessing as a part of neither hand; measured against the region alone, the tracked
    thumbs were 3-5 cm from "their" data and the front camera's residual 5.7 mm where the
    fingertips were within 2 mm.)
    """
    from scipy.spatial import cKDTree

    from handfit.fitdata import visible_vertices
    from handfit.lm import scaled
    from handfit.preprocess import back_project

    v, u = np.nonzero(hand_obs.mask & (depth_filtered > 0))
    pts = back_project(u, v, depth_filtered[v, u].astype(np.float64), K)
    if fitted_points is not None and len(fitted_points):
        pts = np.concatenate([pts, np.asarray(fitted_points, dtype=np.float64)])
    V1 = model.vertices(state.q)
    V = scaled(V1, state.q, state.scale)
    vis = visible_vertices(V, model.normals(state.q), K, model.faces)
    d, _ = cKDTree(pts).query(V[vis])
    return float(np.mean(d))


def _palm_normal(seq) -> np.ndarray | None:
    if seq.gt_plane is None:
        return None
    n = np.asarray(seq.gt_plane[:3], dtype=float)
    return n / np.linalg.norm(n)


def fit_sequence(seq, solver: str = "lm", *, max_frames: int | None = None, seed: int = 0,
                 progress: Callable[[int, int], None] | None = None,
                 tracker_cfg: TrackerConfig | None = None, figures: FitFigures | None = None) -> dict:
    """Track both hands through `seq` (a vkeyboard.sequence.Sequence). Returns the JSON figures."""
    figures = figures or FitFigures()
    cfg = tracker_cfg or TrackerConfig(solver=solver)
    if cfg.solver != solver:
        raise ValueError(f"solver {solver!r} disagrees with tracker_cfg.solver {cfg.solver!r}")
    pre_cfg = PreprocessConfig()
    if seq.gt_plane is not None and seq.gt_layout2cam is not None and seq.layout:
        # The file knows where the keyboard is, hence on which side of the image the left hand is.
        from .layout import Layout
        from .pipeline import facing_the_keyboard, left_hand_on_image_left
        from .plane import KeyPlane

        kp = KeyPlane.from_ground_truth(seq.gt_plane, seq.gt_layout2cam, Layout.load(seq.layout))
        pre_cfg = PreprocessConfig(left_is_image_left=left_hand_on_image_left(kp, np.asarray(seq.K, float)))
        cfg = facing_the_keyboard(cfg, kp)       # ...and which way the hands face
    pre = Preprocessor(pre_cfg)
    tracker = Tracker(cfg, seed=seed)
    # (the second hand's worker process started and ready first: the frames' times are then the
    # running tracker's, not its start-up's)
    tracker.start_worker(seq.image_shape, wait=WORKER_START_WAIT_S)
    background = seq.background_m()
    K = np.asarray(seq.K, dtype=float)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    normal = _palm_normal(seq)
    residuals, tip_err, tip_lat, ms, track_ms, iters = [], [], [], [], [], []
    lost = 0
    shapes = {h: [] for h in HANDS}
    widths = {h: [] for h in HANDS}
    lengths = {h: [] for h in HANDS}
    for i in range(n):
        depth = seq.depth_m(i)
        t0 = time.perf_counter()
        obs = pre.process(depth, K, background, cut_necks=not tracker.assigns_by_model)
        t1 = time.perf_counter()
        states = tracker.update(obs, background)
        t2 = time.perf_counter()
        ms.append(1000.0 * (t2 - t0))
        track_ms.append(1000.0 * (t2 - t1))
        for k, st in enumerate(states):
            gt = seq.gt_fingertips[i, k] if seq.gt_fingertips is not None else None
            in_view = gt is not None and np.isfinite(gt).all(axis=1).sum() >= _IN_VIEW_MIN_TIPS
            if st.present:
                hand_obs = obs.hand(st.label)
                residuals.append(full_resolution_error(tracker.tracks[st.label].model, st, hand_obs,
                                                       obs.depth_filtered, K,
                                                       tracker.fitted_points.get(st.label))
                                 if hand_obs is not None else st.residual_m)
                iters.append(st.iterations)
                shapes[st.label].append(st.scale)
                widths[st.label].append(st.width)
                lengths[st.label].append(st.finger_length)
            if gt is not None and in_view:
                if not st.present or st.confidence < figures.confident:
                    lost += 1
                    continue
                ok = np.isfinite(gt).all(axis=1)
                d = st.fingertips[ok] - gt[ok]
                tip_err.extend(np.linalg.norm(d, axis=1))
                if normal is not None:
                    lat = d - np.outer(d @ normal, normal)
                    tip_lat.extend(np.linalg.norm(lat, axis=1))
        if progress:
            progress(i + 1, n)
    tracker.close()
    out = {
        "frames": n,
        "solver": solver,
        "residual_mm_mean": _mm(np.mean(residuals)) if residuals else None,
        "ms_per_frame_median": round(float(np.median(ms)), 2) if ms else None,
        # the fitting alone (both hands, the tracker's update), without the preprocessing
        "fit_ms_per_frame_median": round(float(np.median(track_ms)), 2) if track_ms else None,
        "iterations_mean": round(float(np.mean(iters)), 2) if iters else None,
        "lost_frames": int(lost),
    }
    if seq.gt_fingertips is not None:
        out["fingertip_err_mm_mean"] = _mm(np.mean(tip_err)) if tip_err else None
        out["fingertip_err_mm_p95"] = _mm(np.percentile(tip_err, 95)) if tip_err else None
        if tip_lat:
            out["fingertip_lateral_err_mm_mean"] = _mm(np.mean(tip_lat))
    out["hand_scale"] = {h: round(float(np.median(v[-10:])), 4) for h, v in shapes.items() if v}
    out["hand_width"] = {h: round(float(np.median(v[-10:])), 4) for h, v in widths.items() if v}
    # (thumb to little, relative to the hand's scale)
    out["hand_finger_length"] = {h: np.round(np.median(v[-10:], axis=0), 4).tolist() for h, v in lengths.items() if v}
    return out


def _mm(x: float) -> float:
    return round(1000.0 * float(x), 3)


def fit_frame(depth: np.ndarray, K: np.ndarray, side: str = "right", background: np.ndarray | None = None,
              seed: int = 0, tracker_cfg: TrackerConfig | None = None) -> dict:
    """Fit one depth image (float32 metres) from its point cloud alone. Returns the JSON figures
    plus "q", "scale", "model" and "observation" for drawing."""
    if side not in HANDS:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    pre = Preprocessor(PreprocessConfig(max_hands=1) if background is None else PreprocessConfig())
    t0 = time.perf_counter()
    obs = pre.process(depth, K, background)
    if not obs.hands:
        raise ValueError("no hand found in the depth image (is a hand the nearest object, 0.2-1.5 m away?)")
    # One real hand: the caller says which one it is, whatever side of the image it is on.
    hand = max(obs.hands, key=lambda h: len(h.points))
    hand.label = side
    obs.hands = [hand]
    tracker = Tracker(tracker_cfg or TrackerConfig(), seed=seed)
    states = tracker.update(obs, background)
    st = states[HANDS.index(side)]
    ms = 1000.0 * (time.perf_counter() - t0)
    if not st.present:
        raise ValueError(f"too few measurements of the hand ({len(hand.points)} points)")
    track = tracker.tracks[side]
    joints = track.model.joints(st.q)
    s = st.scale
    wrist = st.q[:3]
    return {
        "residual_mm": _mm(full_resolution_error(track.model, st, hand, obs.depth_filtered, K)),
        "fingertips_mm": np.round(1000.0 * st.fingertips, 2).tolist(),
        "joints_mm": {k: np.round(1000.0 * (s * (v - wrist) + wrist), 2).tolist() for k, v in joints.items()},
        "iterations": int(st.iterations),
        "ms": round(ms, 1),
        "confidence": round(float(st.confidence), 3),
        "hand_scale": round(float(s), 4),
        "hand_width": round(float(st.width), 4),
        "hand_finger_length": [round(float(v), 4) for v in st.finger_length],
        "points": int(len(hand.points)),
        "_state": st, "_model": track.model, "_observation": obs,
    }
