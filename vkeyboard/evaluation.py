"""Scoring typed key events against what the typist meant (vkeyboard eval, demo, bench/typing.py).

- `match_presses`: pairs each emitted key-down with a ground-truth press of the same key whose
  contact it falls in (a little slack either side), in time order, at most once each;
- `character_error_rate`: Levenshtein distance between typed and intended text over the intended
  length (for an idle sequence, with nothing to type, every typed character counts);
- `evaluate_sequence`: runs the pipeline over a sequence file (or its ground-truth fingertips)
  and returns the JSON figures of `vkeyboard eval`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .events import KeyEvent
from .frames import DepthFrame


@dataclass(frozen=True)
class MatchTolerance:
    """How far an emitted key-down may lie from the ground-truth contact and still be that press."""

    early_s: float = 0.05
    late_s: float = 0.15


def levenshtein(a: str, b: str) -> int:
    """Edit distance (insertions, deletions, substitutions), O(len(a) * len(b))."""
    if len(a) < len(b):
        a, b = b, a
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, start=1):
        cur = [i]
        for j, cb in enumerate(b, start=1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def character_error_rate(typed: str, intended: str) -> float:
    return levenshtein(typed, intended) / max(len(intended), 1)


def match_presses(downs: list[KeyEvent], gt_events: list[dict], tol: MatchTolerance | None = None):
    """Returns (pairs [(emitted index, gt index)], unmatched emitted, unmatched gt)."""
    tol = tol or MatchTolerance()
    used = set()
    pairs = []
    for i, ev in enumerate(downs):
        best = None
        for j, g in enumerate(gt_events):
            if j in used or g["key"] != ev.code:
                continue
            if g["down_t"] - tol.early_s <= ev.timestamp <= g["up_t"] + tol.late_s:
                if best is None or abs(ev.timestamp - g["down_t"]) < abs(ev.timestamp - gt_events[best]["down_t"]):
                    best = j
        if best is not None:
            used.add(best)
            pairs.append((i, best))
    matched_e = {i for i, _ in pairs}
    return pairs, [i for i in range(len(downs)) if i not in matched_e], [j for j in range(len(gt_events)) if j not in used]


def score(events: list[KeyEvent], ms_of_event: list[float], gt_events: list[dict] | None,
          intended: str, layout, frames: int, total_ms: float) -> dict:
    """The figures of `vkeyboard eval` from the emitted events of a run."""
    typed = layout.text_for_events([(e.code, e.down) for e in events])
    downs = [e for e in events if e.down]
    down_ms = [m for e, m in zip(events, ms_of_event) if e.down]
    out = {"typed_text": typed, "cer": round(character_error_rate(typed, intended or ""), 4)}
    gt = gt_events or []
    pairs, false_idx, missed_idx = match_presses(downs, gt)
    out["press_precision"] = round(len(pairs) / len(downs), 4) if downs else 1.0
    out["press_recall"] = round(len(pairs) / len(gt), 4) if gt else 1.0
    out["false_presses"] = len(false_idx)
    out["missed_presses"] = len(missed_idx)
    lat = [1000.0 * (downs[i].timestamp - gt[j]["down_t"]) + down_ms[i] for i, j in pairs]
    out["latency_ms_median"] = round(float(np.median(lat)), 1) if lat else None
    out["latency_ms_p95"] = round(float(np.percentile(lat, 95)), 1) if lat else None
    out["fps"] = round(1000.0 * frames / total_ms, 1) if total_ms > 0 else None
    return out


def evaluate_sequence(seq, layout, *, from_gt: bool = False, tracker_cfg=None, press_cfg=None,
                      placement: str = "gt", max_frames: int | None = None,
                      progress: Callable[[int, int], None] | None = None,
                      on_event: Callable[[KeyEvent], None] | None = None) -> dict:
    """Run the keyboard over a sequence and score it.

    from_gt: use the ground-truth fingertips instead of tracking (detector errors alone).
    placement: "gt" puts the layout where the file says it is (a calibrated keyboard, when the
        file has gt_plane and gt_layout2cam); "auto" lets the pipeline place it from the
        background and the resting hands, as it does without a calibration.
    """
    from handfit.tracker import WORKER_START_WAIT_S

    from .pipeline import Pipeline
    from .plane import KeyPlane
    from .press import PressDetector

    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    keyplane = None
    if placement == "gt" and seq.gt_plane is not None and seq.gt_layout2cam is not None:
        keyplane = KeyPlane.from_ground_truth(seq.gt_plane, seq.gt_layout2cam, layout)
    elif placement not in ("gt", "auto"):
        raise ValueError(f"placement must be 'gt' or 'auto', got {placement!r}")
    events: list[KeyEvent] = []
    ev_ms: list[float] = []
    total_ms = 0.0
    if from_gt:
        if seq.gt_fingertips is None or keyplane is None:
            raise ValueError(f"{seq.path}: --from-gt needs gt_fingertips, gt_plane and gt_layout2cam in the file")
        detector = PressDetector(layout, press_cfg)

        def step(i: int):
            """The detector alone, on the true fingertips (confident wherever they are known)."""
            t0 = time.perf_counter()
            tips = seq.gt_fingertips[i]
            touch = keyplane.touches(tips)
            conf = np.where(np.isfinite(tips).all(axis=(1, 2)), 1.0, 0.0)
            new = detector.update(float(seq.timestamps[i]), touch.height, touch.key_index, conf)
            return new, 1000.0 * (time.perf_counter() - t0)

        release = detector.release_all
    else:
        pipe = Pipeline(layout, seq.K, background=seq.background_m(), keyplane=keyplane,
                        tracker_cfg=tracker_cfg, press_cfg=press_cfg)
        # The second hand's worker process started and ready first (about a second): the frames'
        # times are then the running pipeline's, not its start-up's.
        pipe.tracker.start_worker(seq.image_shape, wait=WORKER_START_WAIT_S)

        K = np.asarray(seq.K, dtype=float)

        def step(i: int):
            frame = DepthFrame(depth=seq.depth_m(i), K=K, timestamp=float(seq.timestamps[i]), index=i)
            out = pipe.process(frame)
            return out.events, out.ms

        release = pipe.release_all
    for i in range(n):
        new, ms = step(i)
        total_ms += ms
        for e in new:
            events.append(e)
            ev_ms.append(ms)
            if on_event:
                on_event(e)
        if progress:
            progress(i + 1, n)
    for e in release(float(seq.timestamps[n - 1]) if n else 0.0):
        events.append(e)
        ev_ms.append(0.0)
    gt_events = seq.gt_events
    if gt_events is not None and n < len(seq):
        t_end = float(seq.timestamps[n - 1])
        gt_events = [g for g in gt_events if g["down_t"] <= t_end]
    intended = seq.text or ""
    if n < len(seq) and gt_events is not None:
        # Only part of the file was run: score against what the typist typed until then.
        transitions = sorted([(g["down_t"], g["key"], True) for g in gt_events]
                             + [(g["up_t"], g["key"], False) for g in gt_events])
        intended = layout.text_for_events([(code, down) for _, code, down in transitions])
    out = score(events, ev_ms, gt_events, intended, layout, n, total_ms)
    out["frames"] = n
    out["source"] = "ground-truth fingertips" if from_gt else "depth"
    out["placement"] = "gt" if keyplane is not None else "auto"
    return out
