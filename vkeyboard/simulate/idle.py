"""Segments without typing: hands hovering, resting on the plane, leaving and entering the view.

Each hand gets its own random sequence of segments (one hand may go to the mouse while the
other rests). A segment starts and ends in the home posture, so segments and typing follow one
another smoothly. The palm's extra motion is a list of keyframes [dx, dy, dz, ax, ay, az]
(desk frame; translations in metres, a rotation vector in radians) and a rest weight (0: the
pads hover, 1: every pad lies on the plane), interpolated by monotone cubic splines.

Kinds:
- "hover": the hand wanders above the keys, raised by at least hover_raise_m[0], so no pad
  comes near the plane.
- "rest": the palm sinks by the pads' hover height and all five pads lie on the plane.
- "away": the hand leaves the view towards the typist (and outwards and up), stays out of the
  scene for a while (absent: not rendered, ground-truth fingertips NaN), and comes back.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

KINDS = ("hover", "rest", "away")


@dataclass(frozen=True)
class IdleSettings:
    """Figures of the idle segments (seconds, metres, radians).

    kind_weights: relative probability of hover, rest, away.
    hover_s, rest_s, absent_s: ranges of the segments' durations (for away: the time out of the
        scene; leaving and entering add transit_s each).
    transit_s: the duration of leaving or entering the view.
    settle_s: time to move into and out of a rest.
    hover_raise_m: range of how high a hovering palm rises over its home height.
    hover_xy_m: how far (uniform, per axis) a hovering palm wanders over the keys.
    hover_angle: rotation amplitude (radians) of a hovering palm.
    hover_step_s: time between a hover's waypoints.
    rest_sink_extra_m: the palm sinks this much more than the pads' hover height (negative:
        less; the fingers then stretch a little down to the plane).
    away_offset_m: where an absent hand is: (outwards, towards the typist, up).
    min_segment_s: shorter remainders are spent hovering in place at home.
    """

    kind_weights: tuple[float, float, float] = (0.45, 0.35, 0.2)
    hover_s: tuple[float, float] = (1.5, 3.5)
    rest_s: tuple[float, float] = (1.5, 3.0)
    absent_s: tuple[float, float] = (0.5, 1.5)
    transit_s: float = 0.8
    settle_s: float = 0.4
    hover_raise_m: tuple[float, float] = (0.015, 0.035)
    hover_xy_m: float = 0.03
    hover_angle: float = 0.07
    hover_step_s: tuple[float, float] = (0.6, 1.0)
    rest_sink_extra_m: float = -0.001
    away_offset_m: tuple[float, float, float] = (0.10, 0.32, 0.12)
    min_segment_s: float = 0.8


@dataclass
class Segment:
    """One idle segment of one hand: kind in KINDS, [t0, t1) seconds."""

    kind: str
    t0: float
    t1: float

    def as_dict(self) -> dict:
        return {"kind": self.kind, "t0": round(self.t0, 6), "t1": round(self.t1, 6)}


@dataclass
class IdlePlan:
    """One hand's idle motion: keyframes of the palm offset and the rest weight, absences."""

    side: str
    segments: list[Segment] = field(default_factory=list)
    key_t: list[float] = field(default_factory=list)
    key_offset: list[np.ndarray] = field(default_factory=list)
    key_rest: list[float] = field(default_factory=list)
    absent: list[tuple[float, float]] = field(default_factory=list)

    def _key(self, t: float, offset, rest: float = 0.0) -> None:
        self.key_t.append(float(t))
        self.key_offset.append(np.asarray(offset, dtype=float))
        self.key_rest.append(float(rest))

    def _splines(self):
        if not self.key_t:
            return None
        t = np.array(self.key_t)
        order = np.argsort(t, kind="stable")
        t = t[order]
        off = np.array(self.key_offset)[order]
        rest = np.array(self.key_rest)[order]
        keep = np.concatenate([[True], np.diff(t) > 1e-6])
        t, off, rest = t[keep], off[keep], rest[keep]
        if len(t) < 2:
            return None
        return t, PchipInterpolator(t, off, axis=0), PchipInterpolator(t, rest)

    def offsets(self, t: np.ndarray) -> np.ndarray:
        """(n, 6) palm offsets at the times t (n,); zero outside the idle segments."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        sp = self._splines()
        out = np.zeros((len(t), 6))
        if sp is None:
            return out
        tk, f_off, _ = sp
        inside = (t >= tk[0]) & (t <= tk[-1])
        out[inside] = f_off(t[inside])
        return out

    def rest(self, t: np.ndarray) -> np.ndarray:
        """(n,) rest weight in [0, 1] at the times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        sp = self._splines()
        out = np.zeros(len(t))
        if sp is None:
            return out
        tk, _, f_rest = sp
        inside = (t >= tk[0]) & (t <= tk[-1])
        out[inside] = np.clip(f_rest(t[inside]), 0.0, 1.0)
        return out

    def present(self, t: np.ndarray) -> np.ndarray:
        """(n,) bool: the hand is in the scene at the times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.ones(len(t), dtype=bool)
        for a, b in self.absent:
            out &= ~((t >= a) & (t < b))
        return out


def plan_idle(side: str, t0: float, t1: float, hover_height: float, rng: np.random.Generator,
              settings: IdleSettings = IdleSettings()) -> IdlePlan:
    """Random idle segments for one hand filling [t0, t1) seconds.

    side: "left" | "right" (a leaving hand goes outwards on its side); hover_height: metres,
    how high the hand's pads hover at home (a resting palm sinks by this much).
    """
    if t1 < t0:
        raise ValueError(f"t1 must not be before t0, got {t0}..{t1}")
    s = settings
    plan = IdlePlan(side)
    zero = np.zeros(6)
    out_x = s.away_offset_m[0] * (1.0 if side == "right" else -1.0)
    away = np.array([out_x, -s.away_offset_m[1], s.away_offset_m[2], 0, 0, 0])
    plan._key(t0, zero)
    t = t0
    p = np.array(s.kind_weights) / np.sum(s.kind_weights)
    while t1 - t >= s.min_segment_s:
        kind = KINDS[int(rng.choice(3, p=p))]
        if kind == "hover":
            dur = min(rng.uniform(*s.hover_s), t1 - t)
            tk = t + rng.uniform(*s.hover_step_s)
            while tk < t + dur - 0.5:
                off = np.concatenate([rng.uniform(-s.hover_xy_m, s.hover_xy_m, 2),
                                      [rng.uniform(*s.hover_raise_m)],
                                      rng.uniform(-s.hover_angle, s.hover_angle, 3)])
                plan._key(tk, off)
                tk += rng.uniform(*s.hover_step_s)
        elif kind == "rest":
            dur = min(rng.uniform(*s.rest_s), t1 - t)
            if dur < 2 * s.settle_s + 0.3:
                kind, dur = "hover", dur
            else:
                down = np.array([0, 0, -(hover_height + s.rest_sink_extra_m), 0, 0, 0])
                plan._key(t + s.settle_s, down, 1.0)
                plan._key(t + dur - s.settle_s, down, 1.0)
        else:
            absent = rng.uniform(*s.absent_s)
            dur = min(2 * s.transit_s + absent, t1 - t)
            if dur < 2 * s.transit_s + 0.2:
                kind = "hover"
            else:
                absent = dur - 2 * s.transit_s
                plan._key(t + s.transit_s, away)
                plan._key(t + s.transit_s + absent, away)
                # Absent while fully out (the transits are seen leaving and entering).
                plan.absent.append((t + s.transit_s, t + s.transit_s + absent))
        plan.segments.append(Segment(kind, t, t + dur))
        t += dur
        plan._key(t, zero)
    if t < t1:
        plan.segments.append(Segment("hover", t, t1))
        plan._key(t1, zero)
    return plan
