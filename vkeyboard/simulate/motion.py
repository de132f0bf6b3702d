"""Hand motion of the virtual typist: palm paths and per-finger pad trajectories, per frame.

One hand's motion is planned as
- a palm path: the home pose (natural touch-typing posture over the home row) moved by a slow
  wrist drift and by the idle segments' offsets (hovering, resting, leaving and entering the
  view); the IK lets the palm follow a reaching finger as far as a relaxed hand would;
- a pad target per finger: a FREE finger hovers over its home key, carried by the palm (never
  below `free_floor_m`); a STRIKING finger follows a chain of waypoints through its presses
  (lift, travel, strike down until the pad touches the plane at the key-down time, dwell
  until the key-up time, lift, return), interpolated by monotone cubic splines (PCHIP), which
  never overshoot, so a pad never dips below the plane between waypoints;
- neighbouring fingers follow a striking finger a little (tendon coupling).
The IK (ik.py) then turns pad targets and palm poses into joint angles.

Frames: everything is in the desk frame (cameras.py): x right, y away from the typist, z up.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from handfit import HandModel
from ..layout import Key
from .scene import Scene
from .timing import Stroke

FINGERS = ("thumb", "index", "middle", "ring", "little")
HANDS = ("left", "right")


@dataclass(frozen=True)
class MotionSettings:
    """Figures of the hand motion (metres, seconds, degrees).

    hover_height_m: range of a long finger's pad height over its home key (drawn per finger).
    thumb_hover_height_m: the same for the thumbs over the space bar.
    free_floor_m: a pad that is not striking (or resting) stays at least this high.
    lift_height_m: range of the height a finger lifts to on its way to a key.
    min_relift_m: between two strikes of one finger in quick succession (a double letter) it lifts
        at least this high (less time, less lift, but a key is felt as released).
    approach_s, approach_s_per_m, approach_max_s: the strike's duration from leaving the rest
        position to touching the key: base + per metre of travel, capped.
    return_s: from the key-up back to the hover position.
    palm_hold_weight: IK weight per m^2 holding the palm on its planned path (against the
        posture weight per rad^2: how far the palm follows a reaching finger).
    engaged_pad_weight: how much a pad on its way to or from a key pulls the palm, against 1
        for a resting pad; hover_pad_weight: a hovering pad's pull (small: the fingers go where
        the palm takes them, but the palm does not turn so that they cannot).
    drift_amplitude_m: (3,) amplitude of the slow wrist drift along x, y, z.
    drift_angle_deg: amplitude of its rotation about each axis.
    drift_frequency_hz: range of the drift's component frequencies.
    landing_sigma_m: spread of the landing point on a key.
    landing_bias_u: the nominal landing point lies within this many key units of the key's
        centre, on the side of the finger's home key (typists hit a little short).
    landing_edge_probability, landing_edge_inset_m: a press lands this close to a key's edge.
    landing_margin_m: every landing point lies at least this far inside its key.
    home_offset_sigma_m: per-finger offset of the hover point from the home key's centre.
    yaw_deg, roll_deg, pitch_deg: the home palm's orientation: fingers turned inwards, the thumb
        side raised (incomplete pronation), knuckles raised.
    coupling: (f, g, c): finger g follows finger f's excursion by the factor c (both ways).
    thumb_space_y_u: the thumb rests this far (key units) above the space bar's centre line.
    thumb_inward_u: and this far (key units) inwards of its index finger's home key.
    """

    # Over a flat desk there is no key to rest a finger on: typists hover their pads about a
    # centimetre above the keys and lift 1.5-2.5 cm for a stroke.
    hover_height_m: tuple[float, float] = (0.010, 0.016)
    thumb_hover_height_m: tuple[float, float] = (0.011, 0.017)
    free_floor_m: float = 0.008
    lift_height_m: tuple[float, float] = (0.016, 0.026)
    min_relift_m: float = 0.012       # a finger striking twice in a row lifts at least this
    approach_s: float = 0.10
    approach_s_per_m: float = 1.5
    approach_max_s: float = 0.2
    return_s: float = 0.15
    palm_hold_weight: float = 3e-3
    engaged_pad_weight: float = 1.0
    hover_pad_weight: float = 0.05
    drift_amplitude_m: tuple[float, float, float] = (0.003, 0.003, 0.0015)
    drift_angle_deg: float = 1.2
    drift_frequency_hz: tuple[float, float] = (0.05, 0.35)
    landing_sigma_m: float = 0.0022
    landing_bias_u: float = 0.15
    landing_edge_probability: float = 0.1
    landing_edge_inset_m: tuple[float, float] = (0.0015, 0.003)
    landing_margin_m: float = 0.0012
    home_offset_sigma_m: float = 0.0012
    yaw_deg: float = 8.0
    roll_deg: float = 5.0
    pitch_deg: float = 0.0
    coupling: tuple = (("index", "middle", 0.2), ("middle", "ring", 0.3), ("ring", "little", 0.35),
                       ("index", "ring", 0.08), ("middle", "little", 0.1), ("thumb", "index", 0.04))
    thumb_space_y_u: float = 0.15
    thumb_inward_u: float = 0.7


# Preferred (natural) posture of a typing hand, radians: index and middle curled most, the short
# little finger nearly straight (so all four pads reach one key row), DIP ~ 0.65 PIP; the distal
# phalanges meet the desk at roughly 45-60 degrees, so the pad is the lowest point of a finger.
PREFERRED_POSTURE = {
    "index": (0.35, 0.60, 0.39), "middle": (0.35, 0.60, 0.39), "ring": (0.30, 0.50, 0.33),
    "little": (0.15, 0.30, 0.20),
    "thumb": {"thumb_tm_abd": 0.05, "thumb_tm_twist": 0.0, "thumb_mcp_flex": 0.15, "thumb_ip_flex": 0.2},
}


def preferred_pose(model: HandModel) -> np.ndarray:
    """(30,) the natural typing posture (palm DOFs zero)."""
    q = model.rest_pose()
    names = model.dof_names
    for f in ("index", "middle", "ring", "little"):
        for s, v in zip(("mcp_flex", "pip_flex", "dip_flex"), PREFERRED_POSTURE[f]):
            q[names.index(f"{f}_{s}")] = v
    for s, v in PREFERRED_POSTURE["thumb"].items():
        q[names.index(s)] = v
    return q


def _euler(rz: float, ry: float, rx: float) -> np.ndarray:
    """(3, 3) Rz Ry Rx, the palm DOFs' order."""
    T = HandModel.palm_transform(np.array([0, 0, 0, rz, ry, rx, *np.zeros(24)]))
    return T[:3, :3]


def _rotvec(a: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations of small rotation vectors a (n, 3) (Rodrigues)."""
    a = np.atleast_2d(a)
    theta = np.linalg.norm(a, axis=1)
    k = a / np.where(theta > 0, theta, 1.0)[:, None]
    Kx = np.zeros((len(a), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * Kx + (1 - c) * Kx @ Kx


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk ramp 0 -> 1 on x in [0, 1] (clamped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


@dataclass
class HomePose:
    """A hand's home posture over the home row.

    palm2world: (4, 4) desk frame. q: (30,) the solved pose (world frame). q_pref: (30,) the
    preferred posture. hover_world: (5, 3) the pads' hover targets (desk frame, thumb..little).
    hover_local: (5, 3) the same in the palm frame (they move with the palm).
    pivot_world: (3,) the point the palm's drift rotates about (the long fingers' pads).
    home_xy: (5, 2) layout-frame xy of each finger's home spot.
    """

    palm2world: np.ndarray
    q: np.ndarray
    q_pref: np.ndarray
    hover_world: np.ndarray
    hover_local: np.ndarray
    pivot_world: np.ndarray
    home_xy: np.ndarray
    hover_height: np.ndarray


def solve_home(model: HandModel, side: str, scene: Scene, rng: np.random.Generator, ik,
               settings: MotionSettings = MotionSettings()) -> HomePose:
    """The home posture of one hand: pads hovering over A S D F / J K L ; and the space bar.

    1. The palm's orientation from the settings (mirrored for the left hand).
    2. Its position: the preferred posture's long-finger pads centred on their hover targets.
    3. The thumb's hover target: where its preferred posture puts it, moved onto the space bar.
    4. IK for the exact finger angles.
    """
    layout = scene.layout
    home = layout.home_keys(side)
    sign = 1.0 if side == "right" else -1.0
    s = settings
    heights = np.array([rng.uniform(*s.thumb_hover_height_m)] + [rng.uniform(*s.hover_height_m) for _ in range(4)])
    home_xy = np.zeros((5, 2))
    for i, f in enumerate(FINGERS[1:], start=1):
        home_xy[i] = np.array(home[f].center) + rng.normal(0.0, s.home_offset_sigma_m, 2)
    targets = np.zeros((5, 3))
    targets[1:, :2] = scene.layout_to_world(home_xy[1:])[:, :2]
    targets[:, 2] = heights
    # 1-2. palm orientation and position.
    R = _euler(sign * np.deg2rad(s.yaw_deg), sign * np.deg2rad(s.roll_deg), np.deg2rad(s.pitch_deg))
    q_pref = preferred_pose(model)
    pads_local = model.fingertips(q_pref)           # palm frame (q_pref's palm DOFs are zero)
    t = targets[1:].mean(axis=0) - (R @ pads_local[1:].T).T.mean(axis=0)
    palm2world = np.eye(4)
    palm2world[:3, :3], palm2world[:3, 3] = R, t
    # 3. the palm's exact position for the long fingers (IK with the palm free to translate);
    # then the thumb's hover target: where that posture puts it, moved onto the space bar.
    q0 = HandModel.with_palm_transform(q_pref, palm2world)
    q, _ = ik.solve(q0, targets, np.array([0.0, 1, 1, 1, 1]), q_pref, iterations=60, free_palm=True)
    thumb_nat = model.fingertips(q)[0]
    space = home.get("thumb")
    if space is not None:
        # Each thumb rests on the space bar a little inside of its index finger.
        inward = -sign * s.thumb_inward_u * layout.unit_m
        m = 0.6 * layout.unit_m
        x = float(np.clip(home_xy[1, 0] + inward, space.x + m, space.x + space.w - m))
        y = space.center[1] - s.thumb_space_y_u * layout.unit_m
        home_xy[0] = (x, y)
        targets[0, :2] = scene.layout_to_world(home_xy[0:1])[0, :2]
    else:
        home_xy[0] = scene.world_to_layout(thumb_nat[None])[0]
        targets[0] = thumb_nat
    # 4. all five pads, the palm still free.
    q, _ = ik.solve(q, targets, np.ones(5), q_pref, iterations=60, free_palm=True)
    palm2world = HandModel.palm_transform(q)
    inv = np.linalg.inv(palm2world)
    hover_local = (inv[:3, :3] @ targets.T).T + inv[:3, 3]
    return HomePose(palm2world=palm2world, q=q, q_pref=q_pref, hover_world=targets,
                    hover_local=hover_local, pivot_world=targets[1:].mean(axis=0), home_xy=home_xy,
                    hover_height=heights)


def landing_point(key: Key, home_xy: np.ndarray, rng: np.random.Generator, unit_m: float,
                  settings: MotionSettings = MotionSettings()) -> np.ndarray:
    """(2,) layout-frame xy where a press of `key` lands.

    1. Nominal: the point of a small box around the key's centre nearest the finger's home
       spot (typists hit a little short, towards where the finger came from); on a wide key
       (space, shift) the spot on the key nearest the finger.
    2. Spread: Gaussian, and now and then a press near one of the key's edges.
    3. Always inside the key by landing_margin_m.
    """
    s = settings
    cx, cy = key.center
    bx = max(0.5 * key.w - (0.5 - s.landing_bias_u) * unit_m, s.landing_bias_u * unit_m)
    by = max(0.5 * key.h - (0.5 - s.landing_bias_u) * unit_m, s.landing_bias_u * unit_m)
    p = np.array([np.clip(home_xy[0], cx - bx, cx + bx), np.clip(home_xy[1], cy - by, cy + by)])
    p = p + rng.normal(0.0, s.landing_sigma_m, 2)
    if rng.random() < s.landing_edge_probability:
        # Near an edge: of a normal key, any edge; of a wide key (space, shift), a long edge.
        axis = int(rng.integers(2)) if key.w <= 1.25 * unit_m else 1
        side = rng.choice([-1.0, 1.0])
        half = (key.w if axis == 0 else key.h) / 2
        p[axis] = (cx, cy)[axis] + side * (half - rng.uniform(*s.landing_edge_inset_m))
    m = s.landing_margin_m
    p[0] = np.clip(p[0], key.x + m, key.x + key.w - m)
    p[1] = np.clip(p[1], key.y + m, key.y + key.h - m)
    return p


class PalmPath:
    """The palm's planned pose over time: home ⊕ drift ⊕ idle offsets (the IK then lets the palm
    follow a reaching finger as far as a relaxed hand would).

    palm2world(t) = T(pivot + d(t)) R(a(t)) T(-pivot) home.palm2world, with d (3,) and the
    rotation vector a (3,) in the desk frame.
    """

    def __init__(self, home: HomePose, rng: np.random.Generator, settings: MotionSettings):
        s = settings
        self.home = home
        # Drift: three sinusoids per translation/rotation axis, random frequencies and phases.
        self._freq = rng.uniform(*s.drift_frequency_hz, (6, 3))
        self._phase = rng.uniform(0, 2 * np.pi, (6, 3))
        amp = np.array([*s.drift_amplitude_m, *([np.deg2rad(s.drift_angle_deg)] * 3)])
        self._amp = amp[:, None] * rng.uniform(0.5, 1.0, (6, 3)) / np.sqrt(3)
        self._idle = None           # a callable t -> (n, 6) offsets, or None

    def set_idle(self, offsets) -> None:
        """offsets: a callable t (n,) -> (n, 6) extra [dx, dy, dz, ax, ay, az] (desk frame)."""
        self._idle = offsets

    def offsets(self, t: np.ndarray) -> np.ndarray:
        """(n, 6) [dx, dy, dz, ax, ay, az] at the times t (n,) seconds."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        # 1. drift
        out = np.einsum("kj,kjn->nk", self._amp, np.sin(2 * np.pi * self._freq[:, :, None] * t[None, None]
                                                      + self._phase[:, :, None]))
        # 2. idle segments.
        if self._idle is not None:
            out += self._idle(t)
        return out

    def transforms(self, t: np.ndarray) -> np.ndarray:
        """(n, 4, 4) palm2world at the times t (n,)."""
        off = self.offsets(t)
        R = _rotvec(off[:, 3:])
        p = self.home.pivot_world
        H = self.home.palm2world
        T = np.zeros((len(off), 4, 4))
        T[:, :3, :3] = R @ H[:3, :3]
        T[:, :3, 3] = np.einsum("nij,j->ni", R, H[:3, 3] - p) + p + off[:, :3]
        T[:, 3, 3] = 1.0
        return T


@dataclass
class HandTrack:
    """One hand's plan sampled at the frame times (T frames).

    present: (T,) bool, the hand is in the scene. palm_plan: (T, 4, 4) the planned palm
    (desk frame); the IK holds the palm near it. chain: (T, 5, 3) the striking pads' world
    targets where engaged > 0. engaged: (T, 5) in [0, 1], how much each pad follows its strike
    chain (1 from the lift to the lift-off after its last press) rather than hovering with the
    palm. coupling: (5, 5) how much pad g follows pad f's excursion, [g, f]. rest: (T,) in
    [0, 1], the hand rests (free pads on the plane). contact: (T, 5) bool, the pad must touch
    the plane (a key is down or the hand rests). q_pref: (30,) the preferred posture.
    """

    present: np.ndarray
    palm_plan: np.ndarray
    chain: np.ndarray
    engaged: np.ndarray
    coupling: np.ndarray
    rest: np.ndarray
    contact: np.ndarray
    q_pref: np.ndarray
    home: HomePose
    floor_m: float
    strokes: list = field(default_factory=list)

    def targets(self, k: int, palm2world: np.ndarray) -> np.ndarray:
        """(5, 3) desk-frame pad targets of frame k for a palm at palm2world (4, 4).

        A free pad hovers where the palm carries it (so the fingers move with a hand that
        follows a reach), plus its coupling share, never below the floor unless the hand
        rests; an engaged pad follows its chain; in between they blend.
        """
        free = (palm2world[:3, :3] @ self.home.hover_local.T).T + palm2world[:3, 3]
        # Coupling: a share of each engaged neighbour's excursion from where it would hover.
        e = self.engaged[k][:, None]
        free = free + self.coupling @ (e * (self.chain[k] - free))
        r = self.rest[k]
        free[:, 2] = (1 - r) * np.maximum(free[:, 2], self.floor_m)
        return e * self.chain[k] + (1 - e) * free


def plan_hand(side: str, home: HomePose, strokes: list[Stroke], times: np.ndarray, scene: Scene,
              rng: np.random.Generator, idle=None, settings: MotionSettings = MotionSettings()) -> HandTrack:
    """Sample one hand's planned palm path and pad targets at the frame times.

    side: "left" | "right"; home: its home posture; strokes: its presses (landing points are
    drawn here); times: (T,) frame times, seconds; idle: an IdlePlan for this hand (idle.py) or
    None. Returns the HandTrack.
    """
    s = settings
    unit = scene.layout.unit_m
    fidx = {f: i for i, f in enumerate(FINGERS)}
    path = PalmPath(home, rng, s)
    lift = {f: rng.uniform(*s.lift_height_m) for f in FINGERS}
    # 1. Landing points.
    plans = []
    for st in strokes:
        f = fidx[st.finger]
        st.landing_xy = landing_point(st.key, home.home_xy[f], rng, unit, s)
        land = scene.layout_to_world(st.landing_xy)[0]
        dist = float(np.linalg.norm(land[:2] - home.hover_world[f, :2]))
        t_a = min(s.approach_s + s.approach_s_per_m * dist, s.approach_max_s)
        plans.append((st, f, land, t_a))
    if idle is not None:
        path.set_idle(idle.offsets)
    n = len(times)
    rest = idle.rest(times) if idle is not None else np.zeros(n)
    present = idle.present(times) if idle is not None else np.ones(n, bool)
    palm = path.transforms(times)                                   # (T, 4, 4)

    def free_targets(t: np.ndarray) -> np.ndarray:
        """(n, 5, 3) pads carried by the planned palm at the times t, above the floor."""
        P = path.transforms(t)
        x = np.einsum("nij,fj->nfi", P[:, :3, :3], home.hover_local) + P[:, None, :3, 3]
        x[..., 2] = np.maximum(x[..., 2], s.free_floor_m)
        return x

    free = free_targets(times)                                      # (T, 5, 3)
    chain_t = free.copy()
    engaged = np.zeros((n, 5))
    contact = np.repeat(rest[:, None] > 0.999, 5, axis=1)

    # 2. Per finger: chains of waypoints through its presses.
    for f in range(5):
        mine = [p for p in plans if p[1] == f]
        if not mine:
            continue
        h = lift[FINGERS[f]]
        chains: list[list[tuple[float, np.ndarray]]] = []
        prev = None
        for st, _, land, t_a in mine:
            if prev is not None and st.down_t - t_a < prev[0].up_t + s.return_s:
                # Continue the chain: lift off the previous key and go straight to this one.
                pst, pland = prev
                g = st.down_t - pst.up_t
                hg = max(h * min(1.0, g / 0.2), s.min_relift_m)
                chain = chains[-1]
                chain.append((pst.up_t + 0.3 * g, pland + [0, 0, hg]))
                mid = pland + 0.85 * (land - pland)
                chain.append((st.down_t - 0.35 * g, np.array([mid[0], mid[1], hg])))
                chain.append((st.down_t - 0.12 * g, land + [0, 0, 0.25 * hg]))
            else:
                if prev is not None:
                    _close_chain(chains[-1], prev, s, h, free_targets, f)
                t0 = st.down_t - t_a
                p0 = free_targets(np.array([t0]))[0, f]
                mid = p0 + 0.75 * (land - p0)
                chains.append([(t0, p0), (st.down_t - 0.5 * t_a, np.array([mid[0], mid[1], h])),
                               (st.down_t - 0.18 * t_a, land + [0, 0, 0.3 * h])])
            chains[-1].append((st.down_t, land.copy()))
            chains[-1].append((st.up_t, land.copy()))
            in_hold = (times >= st.down_t - 1e-9) & (times <= st.up_t + 1e-9)
            contact[in_hold, f] = True
            prev = (st, land)
        _close_chain(chains[-1], prev, s, h, free_targets, f)
        for chain in chains:
            tw = np.array([c[0] for c in chain])
            pw = np.array([c[1] for c in chain])
            order = np.argsort(tw, kind="stable")
            tw, pw = tw[order], pw[order]
            keep = np.concatenate([[True], np.diff(tw) > 1e-6])
            tw, pw = tw[keep], pw[keep]
            sel = (times >= tw[0]) & (times <= tw[-1])
            if not np.any(sel):
                continue
            chain_t[sel, f] = PchipInterpolator(tw, pw, axis=0)(times[sel])
            # Engaged from the chain's start to its first lift waypoint, disengaged over its
            # last leg back to the hover position.
            ramp_in = smoothstep((times[sel] - tw[0]) / max(tw[1] - tw[0], 1e-6))
            ramp_out = 1 - smoothstep((times[sel] - tw[-2]) / max(tw[-1] - tw[-2], 1e-6))
            engaged[sel, f] = np.maximum(engaged[sel, f], np.minimum(ramp_in, ramp_out))

    # 3. Coupling: free fingers follow their striking neighbours' excursions a little (5, 5).
    coupling = np.zeros((5, 5))
    for a, b, c in s.coupling:
        coupling[fidx[b], fidx[a]] = coupling[fidx[a], fidx[b]] = c
    return HandTrack(present=present, palm_plan=palm, chain=chain_t, engaged=engaged, coupling=coupling,
                     rest=rest, contact=contact, q_pref=home.q_pref, home=home, floor_m=s.free_floor_m,
                     strokes=list(strokes))


def _close_chain(chain, prev, s: MotionSettings, h: float, free_targets, f: int) -> None:
    """End a chain after its last press: lift, then back to the hover position."""
    st, land = prev
    chain.append((st.up_t + 0.35 * s.return_s, land + [0, 0, 0.8 * h]))
    t_end = st.up_t + s.return_s
    chain.append((t_end, free_targets(np.array([t_end]))[0, f]))
