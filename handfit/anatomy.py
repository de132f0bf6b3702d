"""The parametric anatomical description of a right hand, and the shape parameters that vary it.

Everything here is in the palm frame of a right hand at the rest pose (flat, fingers straight):
origin at the centre of the wrist, x towards the little finger (ulnar), y towards the fingers
(distal), z = x cross y out of the back of the hand (dorsal). Metres.

Proportions: segment lengths as fractions of hand length follow the anthropometry of
Buchholz, Armstrong & Goldstein (1992, "Anthropometric data for describing the kinematics of the
human hand"), for a hand length (wrist crease to middle fingertip) of 185 mm; widths and
thicknesses are typical adult values (finger breadth at the PIP joint about 17-20 mm) and agree
with the MakeHuman hand in ../shared/data to within a few millimetres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FINGERS = ("thumb", "index", "middle", "ring", "little")
LONG_FINGERS = ("index", "middle", "ring", "little")


@dataclass(frozen=True)
class HandShape:
    """Shape parameters: they regenerate skeleton and skin together.

    scale: overall size factor (1.0 = the default 185 mm hand).
    finger_length: (5,) length factors of the three phalanges of each finger, thumb to little.
    width: factor on finger and palm widths and thicknesses (not on lengths).
    """

    scale: float = 1.0
    finger_length: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    width: float = 1.0

    def __post_init__(self) -> None:
        if not 0.5 <= float(self.scale) <= 2.0:
            raise ValueError(f"shape.scale must be within 0.5..2.0, got {self.scale}")
        fl = tuple(float(v) for v in self.finger_length)
        if len(fl) != 5 or not all(0.5 <= v <= 2.0 for v in fl):
            raise ValueError(f"shape.finger_length must be 5 factors within 0.5..2.0, got {self.finger_length}")
        object.__setattr__(self, "finger_length", fl)
        if not 0.5 <= float(self.width) <= 2.0:
            raise ValueError(f"shape.width must be within 0.5..2.0, got {self.width}")

    def as_dict(self) -> dict:
        return {"scale": float(self.scale), "finger_length": list(self.finger_length), "width": float(self.width)}


@dataclass(frozen=True)
class FingerAnatomy:
    """One long finger at rest. Points in the palm frame, metres; radii are half sizes."""

    cmc: np.ndarray          # (3,) base of the metacarpal (carpometacarpal joint)
    mcp: np.ndarray          # (3,) metacarpophalangeal joint centre
    direction: np.ndarray    # (3,) unit, direction of the straight finger at rest
    lengths: np.ndarray      # (3,) proximal, middle, distal phalanx (distal to the skin tip)
    half_width: np.ndarray   # (5,) at MCP, mid-proximal, PIP, DIP, near the tip
    dorsal: np.ndarray       # (5,) skin height above the bone axis at the same stations
    palmar: np.ndarray       # (5,) skin depth below the bone axis at the same stations


@dataclass(frozen=True)
class ThumbAnatomy:
    tm: np.ndarray           # (3,) trapeziometacarpal joint centre
    direction: np.ndarray    # (3,) unit, thumb metacarpal direction at rest
    pad_normal: np.ndarray   # (3,) unit, direction the thumb pad faces at rest (perpendicular to direction)
    lengths: np.ndarray      # (3,) metacarpal, proximal, distal (distal to the skin tip)
    half_width: np.ndarray   # (5,) at mid-metacarpal, MCP, mid-proximal, IP, near the tip
    dorsal: np.ndarray       # (5,)
    palmar: np.ndarray       # (5,)


@dataclass(frozen=True)
class PalmAnatomy:
    knuckle_y: np.ndarray    # (9,) y of the dorsal knuckle-line columns, radial to ulnar
    knuckle_x: np.ndarray    # (9,) x of those columns
    wrist_half_width: float
    half_thickness_dorsal: float   # skin above the palm's mid-plane at the knuckles
    half_thickness_palmar: float   # skin below it
    wrist_thickness: float         # dorsal-to-palmar at the wrist
    thenar_bulge: float            # how far the thenar pad stands out palmar
    hypothenar_bulge: float


@dataclass(frozen=True)
class HandAnatomy:
    fingers: dict[str, FingerAnatomy]
    thumb: ThumbAnatomy
    palm: PalmAnatomy
    shape: HandShape = field(default_factory=HandShape)


# Default right hand: hand length 185 mm. Buchholz et al. fractions of hand length:
#   thumb  metacarpal .251 proximal .196 distal .158
#   index  .463 .245 .143 .097 ; middle .446 .266 .170 .108
#   ring   .421 .244 .165 .107 ; little .414 .204 .117 .093
# (metacarpal fractions are from the carpal joint; the skin tip adds about 4 mm beyond the
# distal segment.)
_HAND_LENGTH = 0.185
_PHALANX_FRACTIONS = {
    "index": (0.245, 0.143, 0.097),
    "middle": (0.266, 0.170, 0.108),
    "ring": (0.244, 0.165, 0.107),
    "little": (0.204, 0.117, 0.093),
}
_TIP_PAD = 0.004
# MCP joint centres (x, y): the knuckle arc, middle finger furthest.
_MCP_XY = {
    "index": (-0.026, 0.094),
    "middle": (-0.005, 0.098),
    "ring": (0.015, 0.093),
    "little": (0.033, 0.084),
}
_CMC_XY = {
    "index": (-0.012, 0.022),
    "middle": (-0.002, 0.022),
    "ring": (0.008, 0.020),
    "little": (0.017, 0.018),
}
# Rest direction of each straight finger, degrees from +y towards the thumb (radial).
_SPLAY_DEG = {"index": 6.0, "middle": 0.0, "ring": -5.0, "little": -11.0}
# Finger half widths (m) at MCP, mid-proximal, PIP, DIP, near tip.
_HALF_WIDTH = {
    "index": (0.0098, 0.0094, 0.0096, 0.0084, 0.0076),
    "middle": (0.0100, 0.0096, 0.0098, 0.0086, 0.0078),
    "ring": (0.0094, 0.0090, 0.0092, 0.0080, 0.0072),
    "little": (0.0084, 0.0080, 0.0082, 0.0072, 0.0064),
}


def default_anatomy(shape: HandShape | None = None) -> HandAnatomy:
    """The right hand for the given shape parameters (default 185 mm hand when None)."""
    shape = shape or HandShape()
    s = float(shape.scale)
    wf = float(shape.width)
    fingers = {}
    for k, name in enumerate(LONG_FINGERS, start=1):
        lf = shape.finger_length[k]
        fr = np.array(_PHALANX_FRACTIONS[name]) * _HAND_LENGTH
        fr[2] += _TIP_PAD
        ang = np.deg2rad(_SPLAY_DEG[name])
        direction = np.array([-np.sin(ang), np.cos(ang), 0.0])
        hw = np.array(_HALF_WIDTH[name]) * wf * s
        # Fingers are a little flatter than wide; the bone runs nearer the back of the finger.
        dorsal = hw * np.array([0.95, 0.78, 0.86, 0.78, 0.72])
        palmar = hw * np.array([1.05, 0.98, 0.92, 0.88, 0.86])
        fingers[name] = FingerAnatomy(
            cmc=np.array([*_CMC_XY[name], 0.0]) * s,
            mcp=np.array([*_MCP_XY[name], 0.0]) * s,
            direction=direction,
            lengths=fr * s * lf,
            half_width=hw,
            dorsal=dorsal,
            palmar=palmar,
        )
    lt = shape.finger_length[0]
    t_dir = np.array([-0.60, 0.74, -0.30])
    t_dir /= np.linalg.norm(t_dir)
    pad = np.array([0.55, 0.15, -0.80])
    pad -= np.dot(pad, t_dir) * t_dir
    pad /= np.linalg.norm(pad)
    thumb_len = np.array([0.251, 0.196, 0.158]) * _HAND_LENGTH
    thumb_len[2] += _TIP_PAD
    thw = np.array([0.0125, 0.0112, 0.0108, 0.0105, 0.0092]) * wf * s
    thumb = ThumbAnatomy(
        tm=np.array([-0.020, 0.020, -0.012]) * s,
        direction=t_dir,
        pad_normal=pad,
        lengths=thumb_len * s * lt,
        half_width=thw,
        dorsal=thw * np.array([0.95, 0.85, 0.80, 0.78, 0.72]),
        palmar=thw * np.array([1.10, 0.95, 0.92, 0.90, 0.86]),
    )
    # Knuckle-line columns: finger f spans columns 2f..2f+2; odd columns sit on the finger axis,
    # even columns between fingers (shared by neighbours) and at the two borders.
    xs, ys = [], []
    names = list(LONG_FINGERS)
    for f, name in enumerate(names):
        x, y = _MCP_XY[name]
        hw = _HALF_WIDTH[name][0]
        if f == 0:
            xs.append(x - hw * 1.05)
            ys.append(y - 0.004)
        xs.append(x)
        ys.append(y)
        if f < 3:
            xn, yn = _MCP_XY[names[f + 1]]
            xs.append(0.5 * (x + xn))
            ys.append(0.5 * (y + yn) - 0.002)
        else:
            xs.append(x + hw * 1.05)
            ys.append(y - 0.006)
    palm = PalmAnatomy(
        knuckle_y=np.array(ys) * s,
        knuckle_x=(np.array(xs) - np.mean(xs)) * s * wf + np.mean(xs) * s,
        wrist_half_width=0.028 * s * wf,
        half_thickness_dorsal=0.010 * s * wf,
        half_thickness_palmar=0.013 * s * wf,
        wrist_thickness=0.034 * s * wf,
        thenar_bulge=0.009 * s * wf,
        hypothenar_bulge=0.005 * s * wf,
    )
    return HandAnatomy(fingers=fingers, thumb=thumb, palm=palm, shape=shape)
