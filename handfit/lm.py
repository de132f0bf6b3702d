"""Our solver (`solver="lm"`): Levenberg-Marquardt on point-to-plane pairs in both directions.

Per iteration, at the current pose q (and hand scale s):
1. skin the whole hand, its normals, and the vertices the camera sees (`visible_vertices`);
2. model-to-data pairs: visible model samples -> nearest measurement, residual along the
   measurement's normal (point-to-plane converges in a few steps where point-to-point slides);
3. data-to-model pairs: measurement samples -> nearest visible model vertex, residual along the
   normal of the facet around it that the measurement lies on (pulls in fingers the model has not
   yet reached);
4. priors, as residuals: a temporal prior towards the previous frame, the small finger twists
   towards zero, the DIP following the PIP, fingers that must not interpenetrate (neighbouring
   joint centres at least a finger's width apart) and, when the shape is estimated, the scale
   towards 1 and the width towards the model's; joint limits by clamping every pose tried; for a
   finger whose tip the last frame did not see, seen from above (the caller gives the desk's
   normal), its tip not drawn back towards its knuckle along the desk and its middle phalanx
   not pointing back under the hand (`LMConfig.hidden_tip_sigma_m`, `hidden_curl_sigma_m`);
5. robust (Huber) weights, the damped normal equations (J^T W J + mu diag) dq = -J^T W r, the step
   accepted if it lowers the cost on the same pairs (mu shrinks) or rejected (mu grows).

The hand's overall scale s multiplies the hand about its wrist (exactly what HandShape.scale does
to the generated hand), so it enters as one extra column: dx/ds = x_1 - t, with x_1 the point at
scale 1 and t the wrist. Its width w (HandShape.width: the fingers' and palm's cross-sections,
not their lengths) moves each rest vertex along a fixed direction (the skin is affine in it),
which the skinning carries along: one more column, s sum_k w_k R_k d_v.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kernels
from .fitdata import HandData, pixels_of, visible_vertices
from .mesh import incident_faces, nearest_facets, vertex_normals
from .model import HandModel
from .nearest import VERTEX_CELL_M, PointGrid

# Neighbouring fingers: their PIP, DIP and tip centres must stay a finger's width apart.
_COLLISION_PAIRS = [(a, b, j) for a, b in (("index", "middle"), ("middle", "ring"), ("ring", "little"))
                    for j in ("pip", "dip", "tip")]
# Stand-ins for a frame with no silhouette or no background (the compiled loop's argument types)
_NO_IMAGE = np.zeros((1, 1), dtype=np.float32)
_NO_FLAT = np.zeros(1)
_COLLISION_NAMES = sorted({f"{f}_{j}" for a, b, j in _COLLISION_PAIRS for f in (a, b)})


@dataclass(frozen=True)
class LMConfig:
    """Every tolerance of the LM solver (metres, radians)."""

    iterations: int = 4
    # Pairs per step: clearly visible vertices paired with data (model -> data), and
    # measurements paired with the model (data -> model). Seen from above, a finger's length and
    # curl lie along the surface: the point-to-plane model->data pairs hardly see them, and it is
    # the few measurements at the fingertip's end, among a sample of the whole hand, that pull
    # the fingertip out to where the data ends. 500 measurements and 300 vertices left the
    # overhead camera's fingertip 3.9 +- 6.3 mm off along the keyboard's depth at touch-down;
    # 1000 and 200 (the vertices pay for the measurements) 2.1 +- 4.7 mm, and its typing errors
    # halved (9 sentences at 60 wpm: CER 0.23 -> 0.12; the front camera's 0.023 -> 0.030, within
    # the runs' spread). Both the data side's larger share and its smaller sampling noise count:
    # doubling its weight at 500 gave about half of that. The cost: on bench/fit.py's foreign
    # skin the fingertips came out 0.2-0.4 mm further off, and 1000 with 300 vertices did not,
    # but took 25-45 % longer per solve.
    model_samples: int = 200
    data_samples: int = 1000
    sigma_m: float = 0.002            # a residual of this size costs 1
    huber_m: float = 0.004            # beyond this a pair's weight falls off as 1/|r|
    tangent_weight: float = 0.5       # weight of a pair's offset along the surface (normal: 1)
    d2m_tangent_weight: float = 0.05  # the same for data->model pairs (see the step)...
    d2m_plane_max_m: float = 0.006    # ...within this distance; beyond it point-to-point
    # ...and while the hand's shape is estimated (a track's first second): none. A pair's
    # tangential pull is towards its nearest vertex, which near the outline lies always inwards:
    # it shrank the fitted hand. On the held-out typist runs the settled scale came out 1.6 %
    # (overhead) and 2.1 % (front) small, the width 0.7 and 1.7 % large, the index finger 4-5 %
    # short, and from overhead striking fingertips stopped 4-6 mm above the desk; without the
    # pull while the shape is estimated, scale within 0.3 and 0.6 %, width within 0.6 %. While
    # tracking it stays: without it everywhere the overhead CER rose from 0.074 to 0.096.
    d2m_tangent_weight_shape: float = 0.0
    max_pair_m: float = 0.03          # pairs further apart are not the same surface
    rigid_above_m: float = 0.004      # starting this far off: the first steps move the palm only
    rigid_steps: int = 2
    normal_agreement: float = 0.3     # pairs whose normals disagree more (cosine) are not either
    min_facing: float = 0.15          # model->data pairs only where n . view > this (not grazing)
    inlier_m: float = 0.008           # for the coverage figures that make the confidence
    damping: float = 1e-3
    check_steps: bool = True          # accept a step only if it lowers the cost (else damp more)
    # A step larger than these costs as much as a pair off by sigma_m: a trust region with units,
    # which keeps DOFs the data hardly sees from taking wild steps.
    step_sigma_palm_t: float = 0.02
    step_sigma_palm_r: float = 0.2
    step_sigma_finger: float = 0.06
    step_sigma_scale: float = 0.02
    temporal_sigma_palm_t: float = 0.03
    temporal_sigma_palm_r: float = 0.25
    temporal_sigma_finger: float = 0.8
    twist_sigma: float = 0.1
    dip_pip_ratio: float = 0.67        # the DIP follows the PIP (one tendon drives both)
    dip_coupling_sigma: float = 0.35
    # The trust region of a DIP: what costs is its step's departure from dip_pip_ratio times its
    # PIP's step, not the step itself. A strike straightens PIP and DIP together (one tendon),
    # 24 and 16 degrees in the two frames before touch-down; with a trust region of its own the
    # DIP, which the data see least (overhead, end-on), hardly moved while the PIP followed:
    # overhead it lagged 9 degrees at touch-down (on the true hand shape), the fingertip 4 mm
    # short of its key, a row towards the typist, and as far the other way on the lift.
    dip_step_follows_pip: bool = True
    silhouette_samples: int = 300
    silhouette_weight: float = 1.0
    desk_tolerance_m: float = 0.003     # skin may sink this far into the desk (soft pad, noise)
    collision_min_m: float = 0.015
    collision_sigma_m: float = 0.002
    scale_sigma: float = 0.08
    scale_fit_below_m: float = 0.006    # estimate the shape only while the fit is this good
    scale_range: tuple[float, float] = (0.8, 1.25)
    # With the scale, the width of fingers and palm (HandShape.width): hands differ in how
    # slender they are, and with the scale alone a slender hand is fitted as a small one, its
    # fingers too short. 0 turns it off (the scale alone).
    width_sigma: float = 0.06           # the pull towards the model's own width (hands vary ~6 %)
    step_sigma_width: float = 0.03
    width_range: tuple[float, float] = (0.7, 1.3)
    # With the width, each finger's length (HandShape.finger_length, thumb to little): fingers
    # differ from the hand's proportions by several per cent, and a finger fitted too long
    # curls to fit its data, its tip short of where it is. 0 turns it off (needs the width on).
    finger_length_sigma: float = 0.05   # the pull towards the model's own lengths
    step_sigma_finger_length: float = 0.02
    finger_length_range: tuple[float, float] = (0.88, 1.12)
    # The four long fingers' lengths are proportions: their mean is held to the prior's (this
    # sigma), the hand's size is the scale's. Free, a smaller palm with longer fingers fitted a
    # foreign (MakeHuman) hand as well as the right ones and ran to the end of the range.
    finger_length_mean_sigma: float = 0.01
    # The thumb's length is left alone: seen from either camera its base, deep in the palm, is
    # hidden, and estimated it ran to the end of its range on the MakeHuman hand.
    thumb_length: bool = False
    # A fingertip counts as seen when this fraction of its last phalanx's vertices is visible with
    # a measurement within inlier_m (about a third of them face the camera at best).
    observed_fraction: float = 0.12
    # A fingertip the camera did not see in the last frame (`FitResult.finger_observed` below
    # the tracker's seen_min; the caller says which, and which way the desk's normal points) is
    # not drawn back towards its knuckle (MCP) along the desk: the offset's shortening costs as a
    # pair off by sigma_m would at this many metres. Such a tip's position is the fit's guess
    # from the finger's visible base: overhead, a curled finger's last two phalanges lie under
    # its first (37 % of the held-out typists' strikes came down so; their knuckles were fitted
    # within 1 mm along the desk, their tips 3.3 mm off at the median and 12.8 at the 90th
    # percentile). When the base flexed to strike, the fit swung the hidden tip back under the
    # palm, turning the whole finger about its knuckle (8.6 mm in the last frame, median, where
    # the strike went wrong; the typist's own tip moved 1.8 mm along the desk: a strike comes
    # down on its key). One-sided, since a finger reaching for the top row straightens as it
    # goes: held both ways (at 3 mm) it typed the home row for the top row, and the overhead
    # CER went from 0.067 to 0.2. Its cost: a reach back to the bottom row made with the tip
    # hidden is held back too (seed 203 typed D and F for C three times). 0 turns it off.
    hidden_tip_sigma_m: float = 0.008
    # ...and its middle phalanx does not point back under the hand: its far end (the DIP) lies
    # no further behind its PIP along the desk (the hand's forward direction) than about this.
    # The PIP's angle of such a finger is unseen from above: at the strikes with a hidden tip,
    # the typists' DIPs lay ahead of their PIPs (5th percentile 0.2 mm), the fit's behind them
    # in 25 of 133, and those tips were 13.7 mm off (median). 0 turns it off.
    hidden_curl_sigma_m: float = 0.002
    # Both only where the camera looks at the finger from above or behind (see
    # `LMSolver._hidden_fingers`): the cosine of the view ray to the knuckle with the hand's
    # forward direction along the desk above this. Overhead it is about -0.1 (the typist's
    # hands: -0.17 to -0.10); a camera on the monitor, 45 degrees up and facing the typist,
    # about -0.8. There a hidden fingertip is hidden by another finger, and a curled finger's
    # DIP lies behind its PIP as often as not (reaching for the bottom row): the curl term made
    # the front camera type D for C, and its CER rose from 0.003 to 0.014.
    hidden_view_min: float = -0.5


@dataclass
class FitResult:
    """q: (30,) pose; scale: overall scale factor; width: the HandShape.width fitted with;
    residual_m: eq. 11 over the visible vertices; iterations: steps taken; history: residual_m
    before each step and after the last;
    m2d_inliers / d2m_inliers: fractions of pairs within LMConfig.inlier_m;
    finger_observed: (5,) thumb..little, 0..1: how much of each finger's last phalanx the camera
        sees with a measurement on it (LMConfig.observed_fraction of its vertices counts as 1);
    finger_length: the HandShape.finger_length fitted with (thumb to little);
    shape_information: (7,) what this frame's data say of scale, width and the five finger
        lengths, as precisions (1 / variance) of each with the pose and the others free (the
        Schur complement of the last shape-estimating step's normal equations, without the
        shape prior; zeros where not estimated). See ShapePrior."""

    q: np.ndarray
    scale: float
    residual_m: float
    iterations: int
    history: list[float] = field(default_factory=list)
    m2d_inliers: float = 0.0
    d2m_inliers: float = 0.0
    accepted: int = 0
    finger_observed: np.ndarray = field(default_factory=lambda: np.ones(5))
    width: float = 1.0
    finger_length: tuple = (1.0, 1.0, 1.0, 1.0, 1.0)
    shape_information: np.ndarray = field(default_factory=lambda: np.zeros(7))


@dataclass(frozen=True)
class ShapePrior:
    """What is believed of the hand's shape before a frame is fitted: scale, width and finger
    lengths (5,), and how sure (precisions, 1 / sigma^2; (7,) in that order). None: LMConfig's
    (scale 1, the model's own width and lengths, at scale_sigma, width_sigma and
    finger_length_sigma). A tracker fitting frame after frame passes its last estimate with the
    precision gathered so far (the default's plus each frame's FitResult.shape_information):
    a recursive least-squares estimate, in which the frames' evidence adds up. Pulled back to
    the default shape afresh in every frame, a finger's length (which one frame hardly tells
    from its flexion) settles only part of the way from the default to the data's."""

    scale: float = 1.0
    width: float | None = None
    finger_length: tuple | None = None
    precision: np.ndarray | None = None


def scaled(V: np.ndarray, q: np.ndarray, s: float) -> np.ndarray:
    """Points of a hand of scale s: s (x - t) + t about the wrist t = q[:3]. V: (n, 3) metres."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    out = np.empty_like(V)
    kernels.scale_about(V, float(q[0]), float(q[1]), float(q[2]), float(s), out)
    return out


def _huber(r: np.ndarray, h: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= h, 1.0, h / np.maximum(a, 1e-12))


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) a_i . b_i of rows (n, 3)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _hold(H: np.ndarray, g: np.ndarray, rows: slice) -> None:
    """Normal equations H (n, n), g (n,) changed in place so that the step leaves the parameters
    `rows` where they are (their rows and columns the identity's, their gradient zero)."""
    H[rows, :] = 0.0
    H[:, rows] = 0.0
    k = rows.stop - rows.start
    H[rows, rows] = np.eye(k)
    g[rows] = 0.0


def _unique_small(values: np.ndarray, n: int):
    """np.unique(values, return_inverse=True) for values (k,) int in 0..n-1, by a mask of n:
    (sorted unique values, index of each value among them)."""
    present = np.zeros(n, dtype=bool)
    present[values] = True
    rank = np.cumsum(present) - 1
    return np.flatnonzero(present), rank[values]


class LMSolver:
    """Levenberg-Marquardt fitting of one HandModel to one hand's data (see the module doc)."""

    def __init__(self, model: HandModel, cfg: LMConfig | None = None):
        self.model = model
        self.cfg = cfg or LMConfig()
        c = self.cfg
        lim = model.limits
        self._lo, self._hi = lim[:, 0], lim[:, 1]
        sig = np.full(30, c.temporal_sigma_finger)
        sig[:3] = c.temporal_sigma_palm_t
        sig[3:6] = c.temporal_sigma_palm_r
        self._temporal_w = 1.0 / sig
        step = np.full(37, c.step_sigma_finger)
        step[:3], step[3:6], step[30] = c.step_sigma_palm_t, c.step_sigma_palm_r, c.step_sigma_scale
        step[31] = c.step_sigma_width
        step[32:37] = c.step_sigma_finger_length
        self._step_w = 1.0 / step ** 2
        names = model.dof_names
        self._twist = np.array([i for i, n in enumerate(names) if n.endswith("tm_twist") and not n.startswith("thumb")])
        fingers = ("index", "middle", "ring", "little")
        self._dip = np.array([names.index(f"{f}_dip_flex") for f in fingers])
        self._pip = np.array([names.index(f"{f}_pip_flex") for f in fingers])
        self._incident = incident_faces(len(model.rest_vertices), model.faces)
        self._diag30 = (np.arange(30), np.arange(30))
        self._prior_weight = 1.0
        self._shape_prior: tuple | None = None     # (centres (7,), sigmas (7,)) of the solve under way
        self._prior_H: dict = {}      # (n, temporal, prior weight) -> the pose priors' Hessian
        # The model at the shapes last fitted with, (width, finger lengths) -> HandModel: a track's
        # shape stays put once it has settled, and making the model afresh in every solve and
        # every step (a copy, a skeleton's inverse) cost about a millisecond per hand and frame.
        self._shaped: dict = {}
        self._collision_idx = np.array([model.joint_index(nm) for nm in _COLLISION_NAMES])
        pos = {nm: i for i, nm in enumerate(_COLLISION_NAMES)}
        self._coll_a = np.array([pos[f"{a}_{j}"] for a, b, j in _COLLISION_PAIRS])
        self._coll_b = np.array([pos[f"{b}_{j}"] for a, b, j in _COLLISION_PAIRS])
        # Each finger's last phalanx: the vertices whose strongest bone it is.
        dominant = model.bone_index[np.arange(len(model.bone_index)), model.bone_weight.argmax(axis=1)]
        self._tip_group = np.full(len(dominant), -1)
        for f, finger in enumerate(model.fingers):
            self._tip_group[dominant == model.bone_names.index(f"{finger}_distal")] = f
        self._tip_group_size = np.bincount(self._tip_group[self._tip_group >= 0], minlength=5)

    def solve(self, data: HandData, q0: np.ndarray, K: np.ndarray, rng: np.random.Generator, *,
              q_prev: np.ndarray | None = None, scale: float = 1.0, width: float | None = None,
              finger_length=None, shape_prior: ShapePrior | None = None, estimate_lengths: bool = True,
              estimate_scale: bool = False,
              iterations: int | None = None, rigid_first: int = 0,
              prior_weight: float = 1.0, final_pairs: bool = True,
              hidden_tips: np.ndarray | None = None, desk_up: np.ndarray | None = None) -> FitResult:
        """Fit from q0. rigid_first: the first so many steps move the palm only (initialisation);
        prior_weight multiplies the pull towards q_prev (initialisation from a hypothesis pulls
        harder towards the hypothesis' natural finger pose than tracking pulls towards the last
        frame). final_pairs: pair up once more after the last step, so that residual_m and the
        coverages describe the returned pose (False: they describe the pose before the last
        step, and the solve is one pairing cheaper, as the tracker uses it).
        scale, width, finger_length: the hand's shape to fit with (width: HandShape.width,
        finger_length: (5,) its finger_length; None: the model's);
        estimate_scale: fit them too (the width unless LMConfig.width_sigma is 0, the finger
        lengths unless finger_length_sigma or width_sigma is 0 or estimate_lengths is False),
        pulled towards shape_prior.
        hidden_tips: (5,) bool, thumb..little, the fingers whose tip the last frame did not see,
        and desk_up: (3,) the desk's normal, camera frame: each such long finger the camera sees
        from above (LMConfig.hidden_view_min) keeps its tip from being drawn back towards its
        knuckle along the desk (with q_prev; hidden_tip_sigma_m) and its DIP from lying behind
        its PIP (hidden_curl_sigma_m). Either None: no such terms."""
        self._prior_weight = float(prior_weight)
        c = self.cfg
        base = self.model
        w = base.shape.width if width is None else float(width)
        fl = np.array(base.shape.finger_length if finger_length is None else finger_length, dtype=float)
        m = self.model_at(w, fl)       # (the model itself at its own shape)
        q = m.clamp(np.asarray(q0, dtype=float))
        s = float(scale)
        sp = shape_prior or ShapePrior()
        # The shape prior: centres (7,) and sigmas (7,) of scale, width and the finger lengths.
        centre = np.r_[sp.scale, base.shape.width if sp.width is None else sp.width,
                       base.shape.finger_length if sp.finger_length is None else sp.finger_length]
        sigma = np.r_[c.scale_sigma, c.width_sigma, np.full(5, c.finger_length_sigma)]
        if sp.precision is not None:
            sigma = 1.0 / np.sqrt(np.asarray(sp.precision, dtype=float))
        self._shape_prior = (centre, sigma)
        shape_info = np.zeros(7)
        fit_width = estimate_scale and c.width_sigma > 0
        fit_lengths = fit_width and c.finger_length_sigma > 0 and estimate_lengths
        # The parameters: the 30 DOF, then the scale (31) and the width (32) when estimated.
        # (then the five finger lengths (32..36), when estimated: only with the width)
        n_par = 37 if fit_lengths else 32 if fit_width else 31 if estimate_scale else 30
        mu = c.damping
        history: list[float] = []
        n_iter = c.iterations if iterations is None else iterations
        stats = (0.0, 0.0)
        observed = np.zeros(5)
        accepted = 0
        steps = 0

        def optimise_fingers(it: int) -> bool:
            # From far away, rigid steps first: otherwise the fingers bend to explain a misplaced
            # palm and stay bent. "Far" is asked for, or seen in the first step's error.
            far = history and history[0] > c.rigid_above_m
            return it >= max(rigid_first, c.rigid_steps if far else 0)

        hidden = self._hidden_fingers(m, q, hidden_tips, desk_up)
        # (not while the shape is estimated: the anchor's rows have no columns for the finger
        # lengths, so a step that lengthens a finger paid its cost without its gradient; on
        # bench/fit.py's MakeHuman hand, mostly shape-estimating frames, it cost one seed's
        # fingertips 3.5 mm)
        anchor = None if estimate_scale else self._hidden_tip_anchor(m, q_prev, s, hidden)
        curl = self._hidden_curl(hidden)
        V_next = None     # the skin of an accepted step's pose, scaled, from its cost check
        for it in range(n_iter + (1 if final_pairs else 0)):
            # 1. the posed hand and what the camera sees of it.
            posed = m._posed(q)
            V1 = m._skin(posed)             # the model's cached skin: read only
            V = scaled(V1, q, s) if V_next is None else V_next
            V_next = None
            N = vertex_normals(V1, m.faces)
            # vis: not hidden, facing the camera at least a little (grazing included): every
            # measurement has its partner among these. The model->data pairs use the subset that
            # faces the camera clearly (`strict`), since a sensor loses grazing surface.
            vis, nx, dist = visible_vertices(V, N, K, m.faces, min_facing=-0.05, with_facing=True)
            # (np.take / compress: the same rows as fancy indexing, several times quicker)
            Vv = V.take(vis, axis=0)
            uv = pixels_of(Vv, K)
            if data.background is not None:     # a fingertip on the desk was cut away with it
                keep = data.background.observable(Vv, K, uv=uv)
                vis, Vv, uv = vis[keep], Vv.compress(keep, axis=0), uv.compress(keep, axis=0)
            keep = data.in_image(Vv, K, uv=uv)
            vis, Vv = vis[keep], Vv.compress(keep, axis=0)
            if len(vis) < 20:
                break
            Nv = N.take(vis, axis=0)
            facing = -nx[vis] / dist[vis]
            strict = np.flatnonzero(facing > c.min_facing)
            if len(strict) > c.model_samples:
                strict = np.sort(rng.choice(strict, c.model_samples, replace=False))
            # 2. model -> data: every clearly visible vertex.
            d1, j1 = data.nearest(Vv.take(strict, axis=0), c.max_pair_m)
            history.append(float(np.mean(d1)))
            ok1 = d1 < c.max_pair_m
            if c.normal_agreement > -1.0:       # a partner on another finger faces another way
                ok1 &= np.einsum("ij,ij->i", Nv.take(strict, axis=0), data.normals.take(j1, axis=0)) > c.normal_agreement
            if data.boundary is not None:        # an outline point is nobody's true partner
                ok1 &= ~data.boundary[j1]
            # 3. data -> model.
            ds = rng.choice(len(data.points), min(c.data_samples, len(data.points)), replace=False)
            # (beyond max_pair_m a measurement has no partner, so the search stops there)
            d2, k2 = PointGrid(Vv, cell_m=VERTEX_CELL_M).query(data.points.take(ds, axis=0), c.max_pair_m)
            ok2 = d2 < c.max_pair_m
            k2[~ok2] = 0       # (a valid row; these pairs are dropped)
            if c.normal_agreement > -1.0:
                ok2 &= np.einsum("ij,ij->i", Nv.take(k2, axis=0), data.normals.take(ds, axis=0)) > c.normal_agreement
            stats = (float(np.mean(d1 < c.inlier_m)), float(np.mean(d2 < c.inlier_m)))
            if it == n_iter or (it == n_iter - 1 and not final_pairs):
                observed = self._finger_observed(data, V, vis)
            if it == n_iter:
                break
            steps += 1
            rows = np.concatenate([strict[ok1], k2[ok2]])      # into vis
            # The Jacobian of the paired vertices only (each once), not of all visible ones, and
            # of the silhouette's sample in the same call.
            paired, row_of = _unique_small(rows, len(vis))
            vp = vis[paired]
            sil = self._silhouette_sample(data, V, K, rng)
            # The size of the hand is only judged once the pose fits: far off, a smaller or larger
            # hand is the cheapest way to cover the data and the pose never recovers. (Held, its
            # columns are zeros, not computed: the lengths' are the Jacobian's dearest.)
            scale_free = estimate_scale and it >= n_iter // 2 and history[-1] < c.scale_fit_below_m
            J_all = self._jacobian(m, posed, q, s, V1, vp if sil is None else np.concatenate([vp, sil[0]]), n_par,
                                   shape_columns=scale_free or not estimate_scale)
            Jv = J_all[:len(vp)]
            if not optimise_fingers(it):
                Jv[:, :, 6:30] = 0.0
            A_sil = r_sil = sil_idx = None
            if sil is not None:
                A_sil, r_sil, sil_idx = self._silhouette_rows(sil, J_all[len(vp):])
                if not optimise_fingers(it):
                    A_sil[:, 6:30] = 0.0
            pj, pd = j1[ok1], ds[ok2]
            P_d = data.points.take(pd, axis=0)
            target = np.concatenate([data.points.take(pj, axis=0), P_d])
            idx = vis[rows]
            # Residual metric: the full offset, with its component along the surface normal
            # weighted 1 and the tangential part `tangent_weight`. Pure point-to-plane lets a
            # point slide along its plane: a model too small (or a finger too short) is then not
            # pulled out to the edge of the data, while the silhouette keeps pushing it in.
            # Normals from the model, not the data: depth noise makes data normals unreliable.
            nrm = N.take(idx, axis=0)
            # Data->model pairs are point-to-plane only: a measurement's nearest vertex is a few
            # millimetres off along the surface by the mesh's sampling alone, and near the outline
            # always inwards, which would shrink the hand.
            # But a measurement far from the visible surface (a fingertip the model has curled
            # out of sight) must pull along the surface too, or nothing brings the finger back.
            # A measurement lies on the surface between vertices: measured against its vertex's
            # tangent plane it would always look a little inside a convex surface (a finger's
            # sagitta between two vertices, ~0.2 mm), which shrinks the fitted hand by a few
            # per cent. Against the plane of the facet it lies on there is no such bias.
            # "Far" is far from the surface, not from the vertex: a measurement in the middle of
            # a large facet (the back of the hand) lies several millimetres from every vertex.
            n1 = int(ok1.sum())
            d_surf = d2[ok2]
            if len(pd):
                _, nrm[n1:], d_surf = nearest_facets(P_d, idx[n1:], V, m.faces, self._incident)
            d2m_tw = np.where(d_surf < c.d2m_plane_max_m,
                              c.d2m_tangent_weight_shape if estimate_scale else c.d2m_tangent_weight, 1.0)
            # A pair's residual is M d / sigma_m, d = model point - measurement, with
            # M = sqrt(t) I + (1 - sqrt(t)) n n^T (t: its tangent weight, n: its unit normal), so
            # |M d|^2 = t |d|^2 + (1 - t) (n . d)^2 and M^T M = t I + (1 - t) n n^T. The normal
            # equations are assembled from these directly, never forming M or M J:
            #   J^T W J = sum_p w_p (t_p J^T J + (1 - t_p) (n^T J)^T (n^T J)),
            #   J^T W r = sum_p w_p (t_p J^T d + (1 - t_p) (n . d) (n^T J)^T)   (over sigma_m^2),
            # once per paired vertex with its pairs' 3x3 weights summed, and only over the
            # columns that move it (`kernels.normal_equations`).
            tp = np.concatenate([np.full(n1, c.tangent_weight), d2m_tw])                # (p,)
            dp = (Vv.take(rows, axis=0) - target) / c.sigma_m                           # (p, 3)
            dn = _rowdot(nrm, dp)
            e2 = tp * _rowdot(dp, dp) + (1.0 - tp) * dn * dn                            # |M d|^2 / sigma^2
            wp = _huber(np.sqrt(e2), c.huber_m / c.sigma_m)
            cost = 0.5 * np.sum(wp * e2)
            a_p, b_p = wp * tp, wp * (1.0 - tp)
            H, g = np.empty((n_par, n_par)), np.empty(n_par)
            kernels.normal_equations(Jv, row_of, nrm, a_p, b_p, dp, dn, H, g)
            H /= c.sigma_m ** 2
            g /= c.sigma_m
            if A_sil is not None:
                H += A_sil.T @ A_sil
                g += A_sil.T @ r_sil
                cost += 0.5 * r_sil @ r_sil
            # 4. priors.
            Hp, gp, cp = self._priors(q, s, w, q_prev, n_par, posed=posed, fl=fl)
            H += Hp
            g += gp
            cost += cp
            if anchor is not None and optimise_fingers(it):
                A_t, r_t = self._anchor_rows(m, q, s, anchor)
                H[:30, :30] += A_t.T @ A_t
                g[:30] += A_t.T @ r_t
                cost += 0.5 * float(r_t @ r_t)
            if curl is not None and optimise_fingers(it):
                A_t, r_t = self._curl_rows(m, q, s, curl)
                H[:30, :30] += A_t.T @ A_t
                g[:30] += A_t.T @ r_t
                cost += 0.5 * float(r_t @ r_t)
            if scale_free:
                shape_info = self._shape_information(H, n_par)
            if fit_lengths and not c.thumb_length:      # (see LMConfig.thumb_length)
                _hold(H, g, slice(32, 33))
            if estimate_scale and not scale_free:
                # The shape is held in this step: its data columns are zero, and its prior alone
                # would step it towards the shape prior's centre, a step the cost check then
                # throws away together with the pose's.
                _hold(H, g, slice(30, n_par))
            # 5. damped step, accepted if it lowers the cost on these pairs.
            diag = np.diag(H).copy()
            step, L = np.empty(n_par), np.empty((n_par, n_par))
            Hs, step_w = H, self._step_w[:n_par]
            if c.dip_step_follows_pip:
                # w (d_dip - r d_pip)^2: r^2 w on the PIP's diagonal, -r w off it (H's copy).
                Hs, step_w = H.copy(), step_w.copy()
                wd, r = self._step_w[self._dip], c.dip_pip_ratio
                step_w[self._pip] += r * r * wd
                Hs[self._pip, self._dip] -= r * wd
                Hs[self._dip, self._pip] -= r * wd
            for _ in range(3):
                damp = mu * diag + step_w
                if not kernels.damped_solve(Hs, damp, g, L, step):
                    step = np.linalg.solve(Hs + np.diag(damp), -g)
                q_new = np.clip(q + step[:30], self._lo, self._hi)
                s_new = float(np.clip(s + step[30], *c.scale_range)) if estimate_scale else s
                w_new = float(np.clip(w + step[31], *c.width_range)) if fit_width else w
                fl_new = np.clip(fl + step[32:37], *c.finger_length_range) if fit_lengths else fl
                m_new = self.model_at(w_new, fl_new)
                if not c.check_steps:
                    # Tracking: the trust region (step_sigma_*) keeps steps small enough to take
                    # them unchecked, which saves re-skinning and re-scoring every trial.
                    accepted += 1
                    q, s, w, fl, m = q_new, s_new, w_new, fl_new, m_new
                    break
                # The whole skin at the trial pose: its paired and silhouette points are rows of
                # it, and when the step is taken the next pairing starts from it.
                posed_new = m_new._posed(q_new)
                V_new = scaled(m_new._skin(posed_new), q_new, s_new)
                cost_new = (kernels.pair_cost(V_new, idx, target, nrm, tp, wp, 1.0 / c.sigma_m)
                            + self._priors(q_new, s_new, w_new, q_prev, n_par, cost_only=True, posed=posed_new, fl=fl_new)
                            + (0.0 if sil_idx is None else
                               self._outside_terms(data, V_new.take(sil_idx, axis=0), K, rows=False)[1]))
                if anchor is not None and optimise_fingers(it):
                    r_t = self._anchor_rows(m_new, q_new, s_new, anchor, rows=False)
                    cost_new += 0.5 * float(r_t @ r_t)
                if curl is not None and optimise_fingers(it):
                    r_t = self._curl_rows(m_new, q_new, s_new, curl, rows=False)
                    cost_new += 0.5 * float(r_t @ r_t)
                if cost_new <= cost:
                    accepted += 1
                    q, s, w, fl, m = q_new, s_new, w_new, fl_new, m_new
                    V_next = V_new
                    mu = max(mu / 3.0, 1e-7)
                    break
                mu *= 5.0
        residual = history[-1] if history else float("inf")
        return FitResult(q=q, scale=s, width=w, residual_m=residual, iterations=steps,
                         history=history, m2d_inliers=stats[0], d2m_inliers=stats[1], accepted=accepted,
                         finger_observed=observed, finger_length=tuple(float(v) for v in fl),
                         shape_information=shape_info)

    def _hidden_fingers(self, m, q, hidden_tips, desk_up):
        """The long fingers the hidden-finger terms hold (LMConfig.hidden_tip_sigma_m and
        hidden_curl_sigma_m): those whose tip the last frame did not see (hidden_tips (5,)
        bool) and which the camera looks at from above or behind, not from in front (the view
        ray to the knuckle, along the hand's forward direction u, above LMConfig.hidden_view_min).
        From above, a curled finger's last phalanges hide under its first and their pose is the
        fit's guess; a camera facing the fingertips sees a curled finger's tip turn towards it,
        and hidden ones are hidden by another finger. Returns (fingers, n (3,) the desk's unit
        normal, u (3,) the unit forward direction along the desk, camera frame), or None."""
        if hidden_tips is None or desk_up is None:
            return None
        hidden_tips = np.asarray(hidden_tips)
        n = np.asarray(desk_up, dtype=float)
        if hidden_tips.shape != (5,):
            raise ValueError(f"hidden_tips must be 5 flags (thumb..little), got shape {hidden_tips.shape}")
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError(f"desk_up must be a finite non-zero (3,) direction, got {desk_up!r}")
        n = n / np.linalg.norm(n)
        y = HandModel.palm_transform(q)[:3, 1]          # wrist -> knuckles
        u = y - (y @ n) * n
        if np.linalg.norm(u) < 0.3:                     # (fingers pointing at or off the desk)
            return None
        u /= np.linalg.norm(u)
        hidden = [f for f, h in zip(m.fingers, hidden_tips.astype(bool)) if h and f != "thumb"]
        if not hidden:
            return None
        P = m.joint_positions(q, [m.joint_index(f"{f}_mcp") for f in hidden])
        view = P @ u / np.linalg.norm(P, axis=1)        # (the camera at the origin)
        fingers = [f for f, v in zip(hidden, view) if v > self.cfg.hidden_view_min]
        return (fingers, n, u) if fingers else None

    def _hidden_tip_anchor(self, m, q_prev, s, hidden):
        """The hidden tips' anchor (see LMConfig.hidden_tip_sigma_m; hidden: `_hidden_fingers`'):
        (joint names (2k,), tips then knuckles, and their `joint_index`es; B (2, 3) two unit
        axes along the desk, camera frame; targets (k, 2), metres: each tip's offset from its
        knuckle at q_prev along B), or None."""
        if self.cfg.hidden_tip_sigma_m <= 0 or q_prev is None or hidden is None:
            return None
        fingers, n, _ = hidden
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        B = np.stack([a, np.cross(n, a)])
        names = [f"{f}_tip" for f in fingers] + [f"{f}_mcp" for f in fingers]
        idx = [m.joint_index(x) for x in names]
        # (the skeleton's forward kinematics directly: the model's posed cache holds q, which
        # the solve's first step poses next, and q_prev would evict it)
        P = m.skeleton.forward(np.asarray(q_prev, dtype=float)).point_array[idx]
        k = len(fingers)
        return names, idx, B, s * (P[:k] - P[k:]) @ B.T

    def _anchor_rows(self, m, q, s, anchor, rows: bool = True):
        """The hidden tips' residuals at (q, s), over LMConfig.hidden_tip_sigma_m: (A (k, 30),
        r (k,)), or r alone (rows=False). One-sided: only a tip drawn back towards its knuckle
        (along the offset's own direction at q_prev) costs. A tip minus its knuckle moves with
        the finger's DOFs only (the palm's translation cancels) and with the scale s."""
        names, idx, B, target = anchor
        k = len(target)
        sig = self.cfg.hidden_tip_sigma_m
        u = target / np.maximum(np.linalg.norm(target, axis=1, keepdims=True), 1e-9)     # (k, 2)
        if not rows:
            P = m.joint_positions(q, idx)
            d = np.einsum("ki,ki->k", s * (P[:k] - P[k:]) @ B.T - target, u)
            return np.minimum(d, 0.0) / sig
        P, J = m.joint_jacobian(q, names)
        d = np.einsum("ki,ki->k", s * (P[:k] - P[k:]) @ B.T - target, u)
        back = d < 0
        r = np.where(back, d, 0.0) / sig
        dirs = u @ B                                          # (k, 3) camera frame
        A = (s / sig) * np.einsum("kj,kjl->kl", dirs, J[:k] - J[k:]) * back[:, None]
        return A, r

    def _hidden_curl(self, hidden):
        """The hidden fingers' curl term (see LMConfig.hidden_curl_sigma_m; hidden:
        `_hidden_fingers`'): (joint names (2k,), PIPs then DIPs; u (3,) the hand's forward
        direction along the desk, camera frame), or None."""
        if self.cfg.hidden_curl_sigma_m <= 0 or hidden is None:
            return None
        fingers, _, u = hidden
        return [f"{f}_pip" for f in fingers] + [f"{f}_dip" for f in fingers], u

    def _curl_rows(self, m, q, s, curl, rows: bool = True):
        """The curl term's residuals at (q, s), over LMConfig.hidden_curl_sigma_m: (A (k, 30),
        r (k,)), or r alone (rows=False): a DIP behind its PIP along u costs its distance."""
        names, u = curl
        k = len(names) // 2
        sig = self.cfg.hidden_curl_sigma_m
        if not rows:
            P = m.joint_positions(q, [m.joint_index(x) for x in names])
            return np.minimum(s * (P[k:] - P[:k]) @ u, 0.0) / sig
        P, J = m.joint_jacobian(q, names)
        d = s * (P[k:] - P[:k]) @ u
        behind = d < 0
        r = np.where(behind, d, 0.0) / sig
        A = (s / sig) * np.einsum("j,kjl->kl", u, J[k:] - J[:k]) * behind[:, None]
        return A, r

    def model_at(self, width: float, finger_length) -> HandModel:
        """The solver's model with this width and these (5,) finger lengths, kept for the next
        solves (the last few shapes: within a solve the shape moves only while it is estimated),
        and for the tracker's own use of its hand at the shape it fits with."""
        key = (float(width), tuple(float(v) for v in finger_length))
        m = self._shaped.get(key)
        if m is None:
            m = self.model.with_width(key[0]).with_finger_length(key[1])
            if len(self._shaped) >= 8:
                self._shaped.pop(next(iter(self._shaped)))
            self._shaped[key] = m
        return m

    def _shape_information(self, H: np.ndarray, n: int) -> np.ndarray:
        """(7,) the precisions of scale, width and finger lengths that the normal equations H
        (n, n) hold beyond the shape prior, each with the 30 DOF and the other shape parameters
        free (1 / the diagonal of the inverse Schur complement): how sharply this frame's pairs,
        with the pose free to make up for a change, tell each."""
        Hd = H.copy()
        k = n - 30
        Hd[30:n, 30:n][np.diag_indices(k)] -= 1.0 / self._shape_prior[1][:k] ** 2
        A = Hd[:30, :30] + np.eye(30) * (1e-9 * np.trace(Hd[:30, :30]) + 1e-12)
        B = Hd[:30, 30:n]
        S = Hd[30:n, 30:n] - B.T @ np.linalg.solve(A, B)
        out = np.zeros(7)
        try:
            cov = np.linalg.inv(S + np.eye(k) * 1e-9)
            out[:k] = 1.0 / np.maximum(np.diag(cov), 1e-12)
        except np.linalg.LinAlgError:
            pass
        return np.maximum(out, 0.0)

    def _finger_observed(self, data: HandData, V: np.ndarray, vis: np.ndarray) -> np.ndarray:
        """(5,) 0..1 per finger: its last phalanx's visible vertices with a measurement near
        them, over LMConfig.observed_fraction of its vertices. A fingertip hidden behind the
        hand, or fitted where the camera sees none, scores 0: its height is a guess."""
        groups = self._tip_group[vis]
        tips = vis[groups >= 0]
        if not len(tips):
            return np.zeros(5)
        d, _ = data.grid.query(V[tips], self.cfg.inlier_m)
        seen = np.bincount(self._tip_group[tips][np.isfinite(d)], minlength=5)
        return np.clip(seen / (self.cfg.observed_fraction * self._tip_group_size), 0.0, 1.0)

    def _jacobian(self, m, posed, q, s, V1, idx, n_par, shape_columns: bool = True):
        """(n, 3, n_par) dx/d(q, scale, width) of the scaled hand at the vertices idx (m: the
        model at the current width, posed at q): the model Jacobian with every column but the
        translation's times s; for n_par >= 31 the scale's column x_1 - t (V1: the unscaled skin
        at q); for n_par = 32 the width's, s times the skinned `HandModel.width_direction` (the
        skin is affine in the width); for n_par = 37 the five finger lengths'.
        shape_columns False: the columns past the 30 DOF are zeros (the shape held)."""
        J = np.empty((len(idx), 3, n_par))
        m._fill_jacobian(posed, idx, J[:, :, :30], scale=s)
        if not shape_columns:
            J[:, :, 30:] = 0.0
            return J
        if n_par >= 31:
            J[:, :, 30] = V1.take(idx, axis=0) - q[:3]
        if n_par >= 32:
            d = np.empty((len(idx), 3))
            kernels.skin_directions(posed.G34, m.bone_index, m.bone_weight, self.model.width_direction,
                                    np.asarray(idx, dtype=np.int64), d)
            J[:, :, 31] = s * d
        if n_par == 37:
            # (the skin at fixed joint angles is affine in each finger's length factor)
            J[:, :, 32:37] = s * m.finger_length_derivatives(q, idx)
        return J

    def _silhouette_sample(self, data, V, K, rng):
        """The skin points of the silhouette and desk terms (a sample of the skin, seen or
        hidden, and the fingertips): (idx (k,), dirs (k, 3), r (k,)) of those with a residual
        (see `_outside_terms`), or None."""
        c = self.cfg
        if c.silhouette_samples <= 0 or (data.silhouette is None and data.background is None):
            return None
        m = self.model
        idx = rng.choice(len(V), min(c.silhouette_samples, len(V)), replace=False)
        mask = np.zeros(len(V), dtype=bool)
        mask[idx] = True
        mask[m.fingertip_index] = True
        idx = np.flatnonzero(mask)          # np.union1d(idx, fingertips), quicker
        rows, _ = self._outside_terms(data, V.take(idx, axis=0), K)
        if rows is None:
            return None
        keep, dirs, r = rows
        return idx[keep], dirs, r

    def _silhouette_rows(self, sample, J):
        """Silhouette and desk terms on a sample of skin points, seen or hidden.

        - silhouette: a point that projects off the hands' pixels (and is not so near the desk
          that preprocessing would have cut it away with the background) costs its image
          distance to the nearest hand pixel, in metres at its depth: a finger can not hide
          where the camera sees desk;
        - desk: a point behind the background surface (inside the desk) costs its depth beyond it.
        Linearised through the projection (Gauss-Newton): dr/dq = grad(dist) . d(u, v)/dx . L.
        sample: `_silhouette_sample`'s; J: (k, 3, n_par) `_jacobian` at its points.
        Returns (A (k, n_par), r (k,), idx (k,)), weighted.
        """
        c = self.cfg
        idx, dirs, r = sample
        A = np.einsum("ni,nij->nj", dirs, J) / c.sigma_m
        r = r / c.sigma_m
        w = np.sqrt(_huber(r, c.huber_m / c.sigma_m) * c.silhouette_weight)
        return A * w[:, None], r * w, idx

    def _outside_terms(self, data, X, K, rows=True):
        """Residuals (metres) of the silhouette and desk terms for points X (n, 3).

        Returns ((keep (k,) indices into X, dirs (k, 3) dr/dx, r (k,)), cost) or (None, 0.0);
        rows=False: (None, cost), the cost alone.
        """
        c = self.cfg
        sil, bg = data.silhouette, data.background
        X = np.ascontiguousarray(X, dtype=np.float64)
        n = len(X)
        keep = np.empty(2 * n if rows else 0, dtype=np.int64)
        dirs = np.empty((2 * n if rows else 0, 3))
        r = np.empty(2 * n if rows else 0)
        s_args = ((sil.dist, sil.gu, sil.gv, sil.u0, sil.v0, *sil.image_size) if sil is not None
                  else (_NO_IMAGE, _NO_IMAGE, _NO_IMAGE, 0, 0, 0, 0))
        b_args = ((bg._flat, *bg.depth.shape, bg.threshold_m) if bg is not None else (_NO_FLAT, 0, 0, 0.0))
        k, cost = kernels.outside_terms(X, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                                        sil is not None, *s_args, bg is not None, *b_args, c.desk_tolerance_m,
                                        c.sigma_m, c.huber_m / c.sigma_m, c.silhouette_weight, rows, keep, dirs, r)
        if k == 0:
            return None, 0.0
        if not rows:
            return None, cost
        return (keep[:k], dirs[:k], r[:k]), cost

    def _priors(self, q, s, w, q_prev, n, cost_only=False, posed=None, fl=None):
        """Prior residuals as (H, g, cost) additions over n parameters (30 DOF, then the scale s
        and the width w when estimated), or the cost alone (`kernels.prior_terms`): a temporal
        prior towards q_prev, the small finger twists towards zero, the DIP following the PIP
        (where the distal phalanx is seen end-on its angle is unobservable), neighbouring fingers
        kept apart, and the shape towards the shape prior's (`ShapePrior`). (Joint limits need no term: every q
        the solver tries is clamped into them.) posed: the model's posed cache entry at q, when
        the caller has it. fl: (5,) the finger lengths (estimated for n = 37)."""
        c = self.cfg
        centre, sigma = self._shape_prior
        if posed is None:
            P = self.model.joint_positions(q, self._collision_idx)
        else:
            P = posed.pose.point_array.take(self._collision_idx, axis=0)
        g = np.zeros(n)
        D = np.empty((len(self._coll_a), 3))
        dist = np.empty(len(self._coll_a))
        has_prev = q_prev is not None
        cost = kernels.prior_terms(
            q, q_prev if has_prev else q, has_prev, self._temporal_w * self._prior_weight, self._twist,
            c.twist_sigma, self._dip, self._pip, c.dip_pip_ratio, c.dip_coupling_sigma, P, self._coll_a,
            self._coll_b, c.collision_min_m, c.collision_sigma_m, s, centre[0], sigma[0], w, centre[1],
            sigma[1], n, g, D, dist)
        if n == 37:
            r = (np.asarray(fl) - centre[2:]) / sigma[2:]
            cost += 0.5 * float(r @ r)
            g[32:37] += r / sigma[2:]
            if c.finger_length_mean_sigma > 0:
                rm = (float(np.mean(fl[1:])) - float(np.mean(centre[3:]))) / c.finger_length_mean_sigma
                cost += 0.5 * rm * rm
                g[33:37] += rm / (4.0 * c.finger_length_mean_sigma)
        if cost_only:
            return cost
        # The priors' Hessian is constant but for the collisions: made once per kind of solve.
        H = self._prior_hessian(n, has_prev)
        gaps = c.collision_min_m * s - dist
        close = np.flatnonzero(gaps > 0)
        if len(close):
            Jp = self.model.joint_jacobian(q, _COLLISION_NAMES)[1]
            for i in close:
                ia, ib = self._coll_a[i], self._coll_b[i]
                r = gaps[i] / c.collision_sigma_m
                u = D[i] / max(dist[i], 1e-9)
                row = -(u @ (Jp[ia] - Jp[ib])) * np.r_[np.ones(3), np.full(27, s)] / c.collision_sigma_m
                H[:30, :30] += np.outer(row, row)
                g[:30] += row * r
        return H, g, cost

    def _prior_hessian(self, n: int, temporal: bool) -> np.ndarray:
        """(n, n) a fresh copy of the priors' constant Hessian (all but the collisions): the
        temporal prior (when there is a previous pose), the twists, the DIP-PIP coupling and, for
        n >= 31, the shape prior (scale, width, finger lengths and their mean: added to the copy,
        since a tracker's shape precision changes every frame). Every entry is the same sum, in
        the same order, as added term by term."""
        key = (n, temporal, self._prior_weight)
        H = self._prior_H.get(key)
        if H is None:
            c = self.cfg
            H = np.zeros((n, n))
            if temporal:
                H[self._diag30] += (self._temporal_w * self._prior_weight) ** 2
            H[self._twist, self._twist] += 1.0 / c.twist_sigma ** 2
            # each DIP-PIP pair's residual row is k at the DIP, -ratio k at the PIP: its outer
            # product written out (the pairs share no DOF)
            k = 1.0 / c.dip_coupling_sigma
            kp = -c.dip_pip_ratio * k
            dip, pip = self._dip, self._pip
            H[dip, dip] += k * k
            H[dip, pip] += k * kp
            H[pip, dip] += kp * k
            H[pip, pip] += kp * kp
            self._prior_H[key] = H
        H = H.copy()
        if n >= 31:
            H[30:n, 30:n][np.diag_indices(n - 30)] += 1.0 / self._shape_prior[1][:n - 30] ** 2
        if n == 37 and self.cfg.finger_length_mean_sigma > 0:
            H[33:37, 33:37] += 1.0 / (16.0 * self.cfg.finger_length_mean_sigma ** 2)
        return H
