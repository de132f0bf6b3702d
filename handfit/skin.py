"""The generated skin: a control cage built from the anatomy, one Catmull-Clark step, weights.

The cage is a closed quad mesh laid out like a modeller's box hand:

- the palm is a tube of four cross-section rings of 20 vertices (knuckles, two mid-palm rings,
  wrist), closed at the wrist by a 9 x 3 grid;
- the four fingers grow out of the knuckle ring, each from a 2 x 2 block of it (neighbouring
  fingers share the column between them: the web), as tubes of 8-vertex rings placed at the
  mid-phalanges and the joints, closed by a 2 x 2 patch around an apex at the fingertip;
- the thumb grows the same way out of a 2 x 2 hole in the palm's radial side spanning the mid-palm
  and wrist rings, so its base forms the thenar web.

Every cage vertex carries skinning weights by construction (a ring on a bone belongs to it, a ring
at a joint is shared half and half, the thenar moves partly with the thumb). One Catmull-Clark
step (a linear operator, so it smooths positions and weights alike) gives the skin: about 1170
vertices and 2340 triangles, close to the paper's 1114 / 2224. Because the topology is fixed, any
HandShape regenerates a skin with the same vertex order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import LONG_FINGERS, HandAnatomy
from .mesh import catmull_clark, is_closed_oriented, orient_consistently, quads_to_triangles, signed_volume
from .skeleton import BONE_NAMES, N_BONES

MAX_INFLUENCES = 4
# Ring cross-sections are control polygons; subdivision pulls the surface inside them, so they are
# drawn this much larger than the target skin (measured: widths come out within ~5 %).
_CAGE_INFLATE = 1.16
_RING_ANGLES = np.deg2rad([135, 90, 45, 0, -45, -90, -135, 180])


@dataclass(frozen=True)
class Skin:
    """The rest skin of a right hand, palm frame, metres.

    vertices: (V, 3) float64; triangles: (F, 3) int (outward, counter-clockwise seen from outside);
    bone_index / bone_weight: (V, 4) int / float64, rows of weights sum to 1;
    fingertip_index: (5,) vertex on each fingertip pad, thumb to little;
    region: (V,) int, 0 palm, 1..5 thumb..little (vertices mostly on that finger).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    bone_index: np.ndarray
    bone_weight: np.ndarray
    fingertip_index: np.ndarray
    region: np.ndarray


class _Cage:
    def __init__(self) -> None:
        self.pos: list[np.ndarray] = []
        self.w: list[dict[int, float]] = []
        self.region: list[int] = []
        self.quads: list[tuple[int, int, int, int]] = []

    def add(self, p: np.ndarray, weights: dict[str, float], region: int) -> int:
        self.pos.append(np.asarray(p, float))
        self.w.append({BONE_NAMES.index(k): v for k, v in weights.items()})
        self.region.append(region)
        return len(self.pos) - 1

    def tube(self, a: list[int], b: list[int]) -> None:
        n = len(a)
        for k in range(n):
            self.quads.append((a[k], a[(k + 1) % n], b[(k + 1) % n], b[k]))


def _ring_points(center: np.ndarray, lateral: np.ndarray, dorsal: np.ndarray,
                 half_width: float, up: float, down: float) -> np.ndarray:
    """(8, 3) ring of a rounded cross-section in the _RING_ANGLES order."""
    c, s = np.cos(_RING_ANGLES), np.sin(_RING_ANGLES)
    h = np.where(s > 0, up, down)
    k = _CAGE_INFLATE
    return center + k * (half_width * c)[:, None] * lateral + k * (h * s)[:, None] * dorsal


def _align(base: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Order of `ring` (8 points) that best follows `base` (8 points): cyclic shift and direction."""
    best, best_cost = None, np.inf
    cb, cr = base.mean(0), ring.mean(0)
    for direction in (1, -1):
        for shift in range(8):
            order = [(shift + direction * k) % 8 for k in range(8)]
            a = base - cb
            b = ring[order] - cr
            a /= np.linalg.norm(a, axis=1, keepdims=True)
            b /= np.linalg.norm(b, axis=1, keepdims=True)
            cost = -np.sum(a * b)
            if cost < best_cost:
                best, best_cost = order, cost
    return np.array(best)


def build_skin(an: HandAnatomy) -> Skin:
    """Generate the rest skin (right hand, palm frame) for an anatomy."""
    cage = _Cage()
    pal = an.palm
    s = an.shape.scale
    wf = an.shape.width
    td, tp = pal.half_thickness_dorsal, pal.half_thickness_palmar

    # 1. palm rings: 0 knuckles, 1 and 2 mid-palm, 3 wrist. Per ring: D0..D8 radial->ulnar on the
    #    back, the ulnar side, P8..P0 on the palm side, the radial side.
    col = np.arange(9)
    ring_ys = [None, 0.066 * s, 0.036 * s, 0.004 * s]
    ring_x = [pal.knuckle_x,
              np.linspace(-0.038, 0.042, 9) * s * wf,
              np.linspace(-0.035, 0.038, 9) * s * wf,
              np.linspace(-0.029, 0.028, 9) * s * wf]
    dome = 1.0 + 0.25 * np.cos((col - 4) / 8.0 * np.pi)  # the back of the hand is arched
    finger_of_col = np.clip((col - 1) // 2, 0, 3)
    rings = []
    for r in range(4):
        xs = ring_x[r]
        ys = pal.knuckle_y if r == 0 else np.full(9, ring_ys[r])
        ids_d, ids_p = [], []
        for c in range(9):
            fname = LONG_FINGERS[finger_of_col[c]]
            if r == 0:
                bump = 1.18 if c % 2 == 1 else 0.92          # knuckles stand out
                up = td * bump * dome[c] * 0.95
                down = tp
                wts = {f"{fname}_metacarpal": 0.55, f"{fname}_proximal": 0.45}
                if c % 2 == 0 and 0 < c < 8:                  # shared column between two fingers
                    other = LONG_FINGERS[c // 2 - 1] if finger_of_col[c] == c // 2 else LONG_FINGERS[c // 2]
                    wts = {f"{fname}_metacarpal": 0.3, f"{fname}_proximal": 0.2,
                           f"{other}_metacarpal": 0.3, f"{other}_proximal": 0.2}
                yd, yp = ys[c], ys[c] + 0.006 * s
            else:
                up = (td + 0.002 * s * (r - 0.5)) * dome[c]
                down = tp + 0.0015 * s * r
                # Thenar pad (radial, palm side, proximal) and hypothenar (ulnar).
                thenar = pal.thenar_bulge * max(0.0, 1.0 - c / 3.5) * (1.0 if r >= 2 else 0.55)
                hyp = pal.hypothenar_bulge * max(0.0, (c - 5.5) / 2.5) * (1.0 if r >= 1 else 0.0)
                down = down + thenar + hyp
                wts = {"palm": 1.0}
                if r == 1:
                    wts = {"palm": 0.65, f"{fname}_metacarpal": 0.35}
                if thenar > 0 and r >= 1:
                    share = min(0.4, thenar / pal.thenar_bulge * 0.4)
                    wts = {k: v * (1 - share) for k, v in wts.items()}
                    wts["thumb_metacarpal"] = wts.get("thumb_metacarpal", 0.0) + share
                if r == 3:
                    up = pal.wrist_thickness * 0.45 * dome[c] / dome.max() * 1.1
                    down = pal.wrist_thickness * 0.55 + 0.3 * thenar
                yd = yp = ys[c]
            ids_d.append(cage.add([xs[c], yd, up], wts, 0))
            ids_p.append(cage.add([xs[c], yp, -down], wts, 0))
        zmid_u = 0.5 * (cage.pos[ids_d[8]][2] + cage.pos[ids_p[8]][2])
        zmid_r = 0.5 * (cage.pos[ids_d[0]][2] + cage.pos[ids_p[0]][2])
        side_w = {"palm": 1.0} if r else {"little_metacarpal": 0.55, "little_proximal": 0.45}
        side_wr = {"palm": 1.0} if r else {"index_metacarpal": 0.55, "index_proximal": 0.45}
        su = cage.add([xs[8] + 0.004 * s, ys[8] + (0.002 * s if r == 0 else 0), zmid_u], side_w, 0)
        sr = cage.add([xs[0] - 0.004 * s, ys[0] + (0.002 * s if r == 0 else 0), zmid_r], side_wr, 0)
        rings.append({"D": ids_d, "P": ids_p, "Su": su, "Sr": sr})

    def ring_loop(r: int) -> list[int]:
        R = rings[r]
        return R["D"] + [R["Su"]] + R["P"][::-1] + [R["Sr"]]

    # Palm tube quads, except the 2 x 2 thumb hole around ring 2's radial side.
    hole_sides = {(1, 18), (1, 19), (2, 18), (2, 19)}  # (segment r..r+1, loop position k..k+1)
    for r in range(3):
        a, b = ring_loop(r), ring_loop(r + 1)
        for k in range(20):
            if (r, k) in hole_sides:
                continue
            cage.quads.append((a[k], a[(k + 1) % 20], b[(k + 1) % 20], b[k]))
    # Wrist cap: 9 x 3 grid whose middle row is new.
    R3 = rings[3]
    mid = [R3["Sr"]]
    for c in range(1, 8):
        p = 0.5 * (cage.pos[R3["D"][c]] + cage.pos[R3["P"][c]])
        p = p * np.array([0.9, 1.0, 1.0]) + np.array([0.0, -0.008 * s, 0.0])
        mid.append(cage.add(p, {"palm": 1.0}, 0))
    mid.append(R3["Su"])
    grid = [R3["D"], mid, R3["P"]]
    for rr in range(2):
        for c in range(8):
            cage.quads.append((grid[rr][c], grid[rr][c + 1], grid[rr + 1][c + 1], grid[rr + 1][c]))

    # 2. fingers out of the knuckle ring.
    R0 = rings[0]
    webs = {}
    for c in (2, 4, 6):
        left, right = LONG_FINGERS[c // 2 - 1], LONG_FINGERS[c // 2]
        pd, pp = cage.pos[R0["D"][c]], cage.pos[R0["P"][c]]
        p = 0.5 * (pd + pp) + np.array([0.0, 0.012 * s, -0.002 * s])
        webs[c] = cage.add(p, {f"{left}_proximal": 0.3, f"{right}_proximal": 0.3,
                               f"{left}_metacarpal": 0.2, f"{right}_metacarpal": 0.2}, 0)
    side = {0: R0["Sr"], 8: R0["Su"], **webs}
    tip_index = []
    for f, name in enumerate(LONG_FINGERS):
        fa = an.fingers[name]
        c0 = 2 * f
        base = [R0["D"][c0], R0["D"][c0 + 1], R0["D"][c0 + 2], side[c0 + 2],
                R0["P"][c0 + 2], R0["P"][c0 + 1], R0["P"][c0], side[c0]]
        u = fa.direction
        n = np.array([0.0, 0.0, 1.0])
        lat = np.cross(u, n)
        Lp, Lm, Ld = fa.lengths
        # stations: (distance from MCP, anatomy station index, weights)
        px, mi, di = f"{name}_proximal", f"{name}_middle", f"{name}_distal"
        stations = [
            (0.50 * Lp, 1, {px: 1.0}),
            (Lp, 2, {px: 0.5, mi: 0.5}),
            (Lp + 0.5 * Lm, None, {mi: 1.0}),
            (Lp + Lm, 3, {mi: 0.5, di: 0.5}),
            (Lp + Lm + 0.62 * Ld, 4, {di: 1.0}),
        ]
        prev = base
        for dist, st, wts in stations:
            if st is None:
                hw = 0.5 * (fa.half_width[2] + fa.half_width[3]) * 0.96
                up = 0.5 * (fa.dorsal[2] + fa.dorsal[3]) * 0.92
                dn = 0.5 * (fa.palmar[2] + fa.palmar[3]) * 0.98
            else:
                hw, up, dn = fa.half_width[st], fa.dorsal[st], fa.palmar[st]
            pts = _ring_points(fa.mcp + dist * u, lat, n, hw, up, dn)
            order = _align(np.array([cage.pos[i] for i in prev]), pts)
            ids = [cage.add(pts[k], wts, f + 2) for k in order]
            cage.tube(prev, ids)
            prev = ids
        # Fingertip: apex a little beyond the tip (the limit surface sits inside the cage) and
        # slightly towards the pad, the way a fingertip is rounded.
        apex = fa.mcp + (Lp + Lm + Ld + 0.0015 * s) * u - 0.0015 * s * n
        ap = cage.add(apex, {di: 1.0}, f + 2)
        for k in (0, 2, 4, 6):
            cage.quads.append((prev[k], prev[k + 1], prev[(k + 2) % 8], ap))
        tip_index.append((f + 1, fa.mcp + (Lp + Lm + 0.72 * Ld) * u - fa.palmar[4] * n))

    # 3. the thumb out of the radial side: hole corners D0(1), Sr(1), P0(1), P0(2), P0(3), Sr(3), D0(3), D0(2).
    th = an.thumb
    base = [rings[1]["D"][0], rings[1]["Sr"], rings[1]["P"][0], rings[2]["P"][0],
            rings[3]["P"][0], rings[3]["Sr"], rings[3]["D"][0], rings[2]["D"][0]]
    e = th.direction
    nd = -th.pad_normal
    lat = np.cross(e, nd)
    L0, L1, L2 = th.lengths
    stations = [
        (0.62 * L0, 0, {"thumb_metacarpal": 0.85, "palm": 0.15}),
        (L0, 1, {"thumb_metacarpal": 0.5, "thumb_proximal": 0.5}),
        (L0 + 0.5 * L1, 2, {"thumb_proximal": 1.0}),
        (L0 + L1, 3, {"thumb_proximal": 0.5, "thumb_distal": 0.5}),
        (L0 + L1 + 0.62 * L2, 4, {"thumb_distal": 1.0}),
    ]
    prev = base
    for dist, st, wts in stations:
        pts = _ring_points(th.tm + dist * e, lat, nd, th.half_width[st], th.dorsal[st], th.palmar[st])
        order = _align(np.array([cage.pos[i] for i in prev]), pts)
        ids = [cage.add(pts[k], wts, 1) for k in order]
        cage.tube(prev, ids)
        prev = ids
    apex = th.tm + (L0 + L1 + L2 + 0.0015 * s) * e + 0.0015 * s * th.pad_normal
    ap = cage.add(apex, {"thumb_distal": 1.0}, 1)
    for k in (0, 2, 4, 6):
        cage.quads.append((prev[k], prev[k + 1], prev[(k + 2) % 8], ap))
    tip_index.insert(0, (0, th.tm + (L0 + L1 + 0.72 * L2) * e + th.palmar[4] * th.pad_normal))

    # 4. orient, subdivide positions and weights together, triangulate.
    quads = np.array(cage.quads, dtype=np.int64)
    # The radial side vertex of ring 2 is the thumb hole's centre: built with its ring, never used.
    used = np.zeros(len(cage.pos), dtype=bool)
    used[quads.ravel()] = True
    remap = np.cumsum(used) - 1
    quads = orient_consistently(remap[quads])
    keep = np.flatnonzero(used)
    P = np.array(cage.pos)[keep]
    cage.w = [cage.w[i] for i in keep]
    cage.region = [cage.region[i] for i in keep]
    W = np.zeros((len(P), N_BONES))
    for i, wd in enumerate(cage.w):
        for b, v in wd.items():
            W[i, b] += v
    W /= W.sum(axis=1, keepdims=True)
    region = np.array(cage.region)
    S, fine_quads = catmull_clark(quads, len(P))
    V = S @ P
    Wf = S @ W
    tris = quads_to_triangles(fine_quads, V)
    if signed_volume(V, tris) < 0:
        tris = tris[:, ::-1].copy()
    if not is_closed_oriented(tris):
        raise RuntimeError("generated skin is not a closed, consistently oriented surface")
    # Regions follow the cage vertex with the largest subdivision weight.
    fine_region = region[np.asarray(S.argmax(axis=1)).ravel()]
    # 5. keep the four largest influences per vertex, renormalised.
    idx = np.argsort(-Wf, axis=1)[:, :MAX_INFLUENCES]
    wts = np.take_along_axis(Wf, idx, axis=1)
    wts = np.clip(wts, 0.0, None)
    wts /= wts.sum(axis=1, keepdims=True)
    # 6. fingertip pads: the skin vertex nearest the pad point of each distal phalanx.
    tips = np.zeros(5, dtype=np.int64)
    for f, p in tip_index:
        cand = np.flatnonzero(fine_region == f + 1)
        tips[f] = cand[np.argmin(np.linalg.norm(V[cand] - p, axis=1))]
    return Skin(vertices=V, triangles=tris.astype(np.int64), bone_index=idx.astype(np.int64),
                bone_weight=wts, fingertip_index=tips, region=fine_region)
