"""Tracking two hands over frames: warm starts, initialisation, confidence, loss, hand scale.

For each frame the tracker takes the preprocessed hands (points per hand, labelled left/right)
and returns one HandState per hand slot (left, right):

1. a slot with a tracked hand is fitted from its previous pose (the paper's warm start; ours adds
   a constant-velocity prediction of the palm), told which fingertips the last fit did not see
   (where the application knows the desk's normal, TrackerConfig.desk_up, the solver keeps such
   a finger from swinging or curling its tip back under the hand);
2. a slot that sees a new hand, or that lost its hand, initialises from the point cloud alone:
   principal axes of the points give the palm's orientation up to sign, a handful of hypotheses
   (finger direction either way along the long axis, palm facing towards or away from the camera,
   flat or typing fingers) are each fitted rigidly then fully for a few steps, and the best kept;
   where the application knows which way the hands face (TrackerConfig.fingers_forward and
   desk_up), the best of the fits that face that way, and a fit turned round or over is lost;
3. confidence from coverage: the fraction of visible model vertices with a measurement within a
   few millimetres, and the fraction of measurements explained by the model; a hand whose
   confidence stays low for a few frames is declared lost and re-initialised (after a few
   frames' wait if it was lost soon after it was found: a hand the data cannot hold);
   coverage does not tell a fit whose fingers all lie on their neighbours' data (its palm
   turned or shifted) from a good one, its symmetric error does: one that stays well above
   what the hand's fits usually measure is initialised afresh, and replaced if the fresh fit
   explains the data better (a rescue, reported as a new track);
4. the hand's shape, its overall scale, its width (slender or stout) and each finger's length, is
   estimated online over the first second of a track (LM only), then frozen and reported.
"""
from __future__ import annotations

import logging
import math
import mmap
import os
import socket
import subprocess
import sys
import time
from collections import deque
from multiprocessing.connection import Connection
from dataclasses import dataclass, field, replace

import numpy as np

from .fitdata import Background, HandData, Silhouette, pixels_of, visible_vertices
from .lm import LMConfig, LMSolver, ShapePrior, scaled
from .mesh import vertex_normals
from .model import HandModel
from .nearest import VERTEX_CELL_M, PointGrid
from .pmf import PMFConfig, PMFSolver
from .skeleton import DOF_NAMES

HANDS = ("left", "right")
# The directory holding this handfit package: the worker process imports it from there.
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
log = logging.getLogger("handfit.tracker")

# The pose DOFs of each finger, thumb..little (handfit.skeleton.DOF_NAMES).
_FINGER_DOFS = tuple(np.array([i for i, n in enumerate(DOF_NAMES) if n.startswith(f + "_")])
                     for f in ("thumb", "index", "middle", "ring", "little"))


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds of tracking (metres, seconds, frames)."""

    solver: str = "lm"                 # "lm" (ours) or "pmf" (the paper's)
    lm_iterations: int = 4
    # A frame after one in which a fingertip moved this far (a strike or a lift: 0.12 m/s at
    # 30 fps) is fitted with lm_iterations_moving steps: the fit converges on a moving finger
    # over several frames' steps, and a strike's touch-down would be read frames late.
    moving_tip_m: float = 0.004
    lm_iterations_moving: int = 8
    init_iterations: int = 8           # per hypothesis (the first 3 rigid)
    init_refine_iterations: int = 30
    scale_frames: int = 30             # estimate the scale over the first second at 30 fps
    # How much of each frame's evidence on the shape (LMSolver's shape_information) is kept from
    # frame to frame (see ShapePrior): a frame's pairs are not independent measurements (their
    # errors are correlated along a finger, and consecutive frames see nearly the same pose),
    # so it counts for less than it claims. 0: every frame pulled to the default shape afresh.
    shape_evidence: float = 0.3
    inlier_m: float = 0.008
    confidence_lost: float = 0.35      # below this for `lost_frames` frames: lost
    lost_frames: int = 3
    # A track lost within `young_frames` of its initialisation was a hand the data could not
    # hold (one half out of view, being lifted away): the slot waits this many frames before it
    # initialises again. Each initialisation costs about half a second of fitting; a hand at the
    # edge of the picture was otherwise initialised and lost over and over (30 s of the typist's
    # idle hands: 17 initialisations, a quarter of the processing time).
    young_frames: int = 10
    reinit_wait_frames: int = 5
    min_points: int = 300              # fewer measurements: no hand
    typing_pose: bool = True           # try a typing (curled) hypothesis at initialisation
    init_prior_weight: float = 3.0     # pull towards the hypothesis' fingers while initialising
    predict_gain: float = 0.7          # fraction of the last frame's motion carried forward
    # ...for a finger whose tip the last fit did not see (finger_observed below seen_min): its
    # motion is the fit's guess, and carried forward it becomes a drift (the overhead camera's
    # hidden fingertips curl up frame by frame).
    predict_gain_unseen: float = 0.0
    seen_min: float = 0.5
    # Which way the hands face, when the application knows it (camera frame; None: any way):
    # fingers_forward, the direction the fingers point (for a keyboard: along the desk, away
    # from the typist), and desk_up, the side the back of the hand faces (the desk's normal).
    # A hand's outline is nearly as long one way as the other and nearly as flat on either
    # side, so a hand entering the view was often fitted the wrong way round (its fingers on the
    # wrist's data) or turned over, and tracked so with full confidence: in the typist's idle
    # minutes, a third of one hand's confident frames. With them, initialisation keeps the best
    # of the hypotheses' fits that face these ways, and a fit turned more than max_turn_rad from
    # fingers_forward or max_roll_rad from desk_up is lost at once.
    fingers_forward: tuple[float, float, float] | None = None
    desk_up: tuple[float, float, float] | None = None
    max_turn_rad: float = 1.75         # 100 degrees: its fingers point back at the typist
    max_roll_rad: float = 1.2          # 69 degrees: its back faces the typist or the wall, not up
    retry_every: int = 5               # every so many frames one finger is refitted from neutral
    retry_iterations: int = 4
    retry_gain_m: float = 0.0001       # keep the refit if the symmetric error drops this much
    # Rescue (see HandTrack.rescue): a fit whose symmetric error, measured at each retry, stays
    # more than rescue_margin_m above this hand's usual for rescue_checks retries in a row is
    # initialised afresh from the point cloud, and the fresh fit replaces it if its symmetric
    # error is rescue_gain_m lower; after an attempt the next waits rescue_wait_frames. The
    # usual is the median of the slot's last rescue_history readings (over its tracks, since a
    # fit broken from its first frame has no good readings of its own), once it has
    # rescue_history_min of them: a good fit's symmetric error depends on how far the hand's
    # surface is from the model's mesh, the sensor's noise and the distance (about 5 mm on our
    # own skin, 6.5-7 on the foreign MakeHuman hand), the broken fit's excess does not.
    # A hand initialised while it moved into view (lowered from above the camera's depth band)
    # was now and then fitted with its palm turned 10-20 degrees and its fingers bent sideways
    # to make up for it, every fitted fingertip a key or more from its own, at full confidence
    # (coverage cannot tell), and so tracked for ten seconds and more (the typist's idle minutes,
    # both cameras): 7-8.5 mm of symmetric error where the hand's usual was 5, and a fresh
    # initialisation found it at 5. 0 turns it off.
    rescue_margin_m: float = 0.0015
    rescue_history: int = 200
    rescue_history_min: int = 20
    rescue_checks: int = 2
    rescue_gain_m: float = 0.001
    rescue_wait_frames: int = 60
    # With one hand tracked and the other not (being initialised), the parts preprocessing could
    # not give to either (Observation.loose_points) go to the tracked hand where they lie this
    # close to its fitted skin, and to the other hand elsewhere: a hand coming back into view
    # beside the tracked one keeps its own thumb. With neither tracked they are left out.
    loose_to_tracked_m: float = 0.01
    # After initialisation the palm is also tried turned by these angles (radians) in its own
    # plane and shifted by these distances (metres at scale 1) across it, every combination,
    # each refitted init_turn_iterations steps, and the best kept by the symmetric error:
    # a large hand's principal axis lies several degrees off its middle finger, and fitted from
    # there the palm settles turned, its fingers bent sideways to make up for it; or it settles
    # a finger's width aside, each model finger on its neighbour's data, which no small step
    # undoes (the symmetric error is 2 mm higher there, but every way out of it climbs first).
    init_palm_turns: tuple[float, ...] = (-0.14, 0.14)
    init_palm_shifts: tuple[float, ...] = (-0.012, 0.012)
    init_turn_iterations: int = 12
    # Fit the right hand in a worker process while this one fits the left (a second core);
    # 1 = both hands here. The worker (a plain python process) starts with the first frame (or
    # Tracker.start_worker) and takes the right hand over once it is ready, about a second later.
    workers: int = 2 if (os.cpu_count() or 1) >= 2 else 1


# How long the commands that measure the pipeline's speed (vkeyboard eval, fit, demo) wait for the
# worker to be ready before their first frame (it takes about a second).
WORKER_START_WAIT_S = 30.0


@dataclass
class HandState:
    """One hand slot after a frame.

    label: "left" | "right"; present: a hand is tracked in this slot;
    q: (30,) pose, camera frame (NaN when absent); scale: overall scale of the hand; width: its
    HandShape.width (fingers' and palm's cross-sections); finger_length: (5,) its
    HandShape.finger_length, thumb to little;
    fingertips: (5, 3) camera frame metres, thumb to little (NaN when absent);
    confidence: 0..1; residual_m: eq. 11 over the visible vertices; iterations; lost: this frame
    declared the track lost; initialised: this frame started a new track; ms: fitting time;
    finger_observed: (5,) 0..1, thumb..little: how well the camera sees each fingertip (0: hidden,
    its position is the model's guess; see LMSolver).
    finger_refit: (5,) bool, thumb..little: this frame restarted the finger's fit (see
    HandTrack.retry_finger), so its move since the last frame is the fit's, not the finger's.
    """

    label: str
    present: bool = False
    q: np.ndarray = field(default_factory=lambda: np.full(30, np.nan))
    scale: float = 1.0
    width: float = 1.0
    finger_length: tuple = (1.0, 1.0, 1.0, 1.0, 1.0)
    fingertips: np.ndarray = field(default_factory=lambda: np.full((5, 3), np.nan))
    confidence: float = 0.0
    residual_m: float = float("nan")
    iterations: int = 0
    lost: bool = False
    initialised: bool = False
    age: int = 0                     # frames this track has been followed
    finger_observed: np.ndarray = field(default_factory=lambda: np.zeros(5))
    finger_refit: np.ndarray = field(default_factory=lambda: np.zeros(5, bool))
    ms: float = 0.0


class HandTrack:
    """One hand slot: its model, solver and state between frames."""

    def __init__(self, label: str, model: HandModel, cfg: TrackerConfig, lm_cfg: LMConfig | None,
                 pmf_cfg: PMFConfig | None, rng: np.random.Generator):
        self.label = label
        self.base_model = model           # the shape it was made with; `model`: at the fitted shape
        self.model = model
        self.cfg = cfg
        self.lm = LMSolver(model, lm_cfg)
        self.pmf = PMFSolver(model, pmf_cfg)
        self.rng = rng
        # The symmetric errors the retries measured, over this slot's tracks (see rescue_history).
        self._symmetric_history: deque[float] = deque(maxlen=max(cfg.rescue_history, 1))
        # The natural typing posture each finger restarts from (see retry_finger).
        self._neutral = model.pose_from(**{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                                         for j, v in (("mcp_flex", 0.35), ("pip_flex", 0.6), ("dip_flex", 0.4))},
                                      thumb_tm_abd=0.1, thumb_tm_twist=-0.4, thumb_mcp_flex=0.5, thumb_ip_flex=0.2)
        self.reset()

    @property
    def width(self) -> float:
        """The hand's fitted HandShape.width (`model` is the base model at its fitted shape)."""
        return self.model.shape.width

    @width.setter
    def width(self, value: float) -> None:
        self.model = self.lm.model_at(value, self.model.shape.finger_length)

    @property
    def finger_length(self) -> tuple:
        """The hand's fitted HandShape.finger_length, thumb to little."""
        return self.model.shape.finger_length

    @finger_length.setter
    def finger_length(self, value) -> None:
        self.model = self.lm.model_at(self.model.shape.width, value)

    def reset(self, wait_frames: int = 0) -> None:
        """Forget the hand; wait_frames: frames to wait before initialising again."""
        self._wait = wait_frames
        self._retry_turn = 0
        self._K = None
        self.q: np.ndarray | None = None
        self.q_prev: np.ndarray | None = None
        self.scale = 1.0
        self.model = self.base_model
        self.scale_frozen = False
        self.shape_evidence = np.zeros(7)     # precisions gathered of scale, width, lengths (_fit)
        self.frames = 0
        self.low = 0
        self._observed = np.ones(5)       # per finger, how well the last fit saw its tip
        self._refit = np.zeros(5, bool)   # per finger, restarted by this frame's fit
        self._symmetric: float | None = None   # the symmetric error at the last retry (metres)
        self._suspect = 0                 # retries in a row that found it above the usual
        self._rescue_wait = 0             # frames before another rescue may be tried

    # -- one frame --------------------------------------------------------------------------
    def update(self, data: HandData | None, K: np.ndarray) -> HandState:
        st = HandState(label=self.label)
        self._K = K
        t0 = time.perf_counter()
        if data is None:
            if self.q is not None:
                st.lost = True
            self.reset(max(self._wait - 1, 0))      # (a wait runs on while the hand is away)
            return st
        self._coverage = None
        self._refit = np.zeros(5, bool)
        if self.q is None:
            if self._wait > 0:              # (a hand just lost young: see reinit_wait_frames)
                self._wait -= 1
                return st
            q, it = self.initialise(data, K)
            st.initialised = True
        else:
            q0 = self.q.copy()
            n_it = None       # the usual steps, unless a fingertip moved fast in the last frame
            if self.q_prev is not None:
                # Constant-velocity prediction: a striking finger covers 2 cm in a frame or two,
                # more than a few damped steps can follow from a standing start.
                q0 = self.model.clamp(q0 + self._predict_gains() * (self.q - self.q_prev))
                if self.cfg.lm_iterations_moving > self.cfg.lm_iterations:
                    tips = self.model.fingertips(self.q) - self.model.fingertips(self.q_prev)
                    if float(np.max(np.einsum("ij,ij->i", tips, tips))) > (self.cfg.moving_tip_m / self.scale) ** 2:
                        n_it = self.cfg.lm_iterations_moving
            q, it = self._fit(data, q0, K, self.q, iterations=n_it)
            if self._rescue_wait > 0:
                self._rescue_wait -= 1
            if self.cfg.solver == "lm" and self.cfg.retry_every > 0 and self.frames % self.cfg.retry_every == 0:
                q = self.retry_finger(data, q, K)
                rescued = self._rescue_if_broken(data, q, K)
                if rescued is not None:
                    q, it_rescue = rescued
                    it += it_rescue
                    st.initialised = True     # (the application restarts this hand: a new fit)
        cover = getattr(self, "_coverage", None)
        conf = self._confidence_from(*cover) if cover is not None else self.confidence(q, data, K)

        # (a rescued fit jumped: its last motion is no motion of the hand's to carry forward)
        self.q_prev, self.q = (None if st.initialised else self.q), q
        self.frames += 1
        if self.frames >= self.cfg.scale_frames:
            self.scale_frozen = True
        self.low = self.low + 1 if conf < self.cfg.confidence_lost else 0
        st.present = True
        st.q = q.copy()
        st.scale = self.scale
        st.width = self.width
        st.finger_length = self.finger_length
        st.fingertips = scaled(self.model.fingertips(q), q, self.scale)
        st.confidence = conf
        st.age = self.frames
        st.finger_observed = np.array(self._observed, dtype=float)
        st.finger_refit = self._refit.copy()
        st.residual_m = self._residual
        st.iterations = it
        turned = self.turned_away(q) or self.shape_at_limit()
        if turned:
            st.confidence = 0.0
        if self.low >= self.cfg.lost_frames or turned:
            st.lost = True
            self.reset(self.cfg.reinit_wait_frames if self.frames <= self.cfg.young_frames else 0)
        st.ms = 1000.0 * (time.perf_counter() - t0)
        return st

    def _predict_gains(self) -> np.ndarray:
        """(30,) the fraction of each DOF's last motion carried into the next frame's start."""
        gains = np.full(30, self.cfg.predict_gain)
        for f, dofs in enumerate(_FINGER_DOFS):
            if not self._observed[f] >= self.cfg.seen_min:
                gains[dofs] = self.cfg.predict_gain_unseen
        return gains

    def retry_finger(self, data: HandData, q: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Give one finger (in turn) a fresh start from its natural typing posture.

        A finger the fit has curled under the hand (or straightened past its data) sits in a
        local minimum that small steps never leave, and it explains too little data to make the
        hand's confidence drop. Refitting from the neutral posture and keeping whichever pose
        explains the data better (the symmetric error) repairs it within a few frames.
        """
        m = self.model
        f_idx = self._retry_turn % 5
        finger = ("thumb", "index", "middle", "ring", "little")[f_idx]
        self._retry_turn += 1
        q_alt = q.copy()
        for i, name in enumerate(m.dof_names):
            if name.startswith(finger + "_"):
                q_alt[i] = self._neutral[i]
        r = self.lm.solve(data, q_alt, K, self.rng, q_prev=None, scale=self.scale, width=self.width,
                          finger_length=self.finger_length,
                          iterations=self.cfg.retry_iterations, final_pairs=False)
        seed = int(self.rng.integers(1 << 30))
        # (both scores on the same sample of the data, drawn once)
        sample = self._chamfer_sample(data, seed)
        before = self.chamfer(q, self.scale, data, K, sample=sample)
        after = self.chamfer(r.q, self.scale, data, K, sample=sample)
        if after < before - self.cfg.retry_gain_m:
            self._coverage = (r.m2d_inliers, r.d2m_inliers)
            self._observed = r.finger_observed
            self._refit[f_idx] = True
            self._symmetric = after
            return r.q
        self._symmetric = before
        return q

    def _rescue_if_broken(self, data: HandData, q: np.ndarray, K: np.ndarray):
        """After a retry: `rescue` when the symmetric error has stayed high (TrackerConfig's
        rescue_*); (q, iterations) of the fresh fit if it replaced q, else None."""
        c = self.cfg
        if c.rescue_margin_m <= 0 or self._symmetric is None:
            return None
        history = self._symmetric_history
        usual = float(np.median(history)) if len(history) >= max(c.rescue_history_min, 1) else math.inf
        history.append(self._symmetric)
        self._suspect = self._suspect + 1 if self._symmetric > usual + c.rescue_margin_m else 0
        if self._suspect < c.rescue_checks or self._rescue_wait > 0:
            return None
        self._suspect = 0
        self._rescue_wait = c.rescue_wait_frames
        return self.rescue(data, q, K)

    def rescue(self, data: HandData, q: np.ndarray, K: np.ndarray):
        """Initialise afresh from this frame's points and keep the fresh fit if it explains the
        data better than q (the symmetric error, rescue_gain_m lower, both on one sample).

        Small steps repair a finger (retry_finger), not a palm settled turned or shifted with
        every finger bent to make up for it: each finger alone is then best where it is. A
        settled shape is held (the fresh fit is of the pose only); a young track's is estimated
        afresh, as at its first frame. Returns (q, iterations) of the fresh fit, or None (the
        track is left as it was).
        """
        sample = self._chamfer_sample(data, int(self.rng.integers(1 << 30)))
        before = self.chamfer(q, self.scale, data, K, sample=sample)
        saved = (self.scale, self.model, self.shape_evidence, self._residual, self._observed,
                 self._coverage, self._refit.copy(), self._symmetric)
        q_new, it = self.initialise(data, K, hold_shape=self.scale_frozen)
        after = self.chamfer(q_new, self.scale, data, K, sample=sample)
        if after < before - self.cfg.rescue_gain_m:
            log.debug("%s hand rescued: symmetric error %.1f -> %.1f mm", self.label, 1000 * before, 1000 * after)
            self._coverage = None         # (the confidence is measured afresh)
            self._refit[:] = True
            self._symmetric = after
            return q_new, it
        (self.scale, self.model, self.shape_evidence, self._residual, self._observed,
         self._coverage, self._refit, self._symmetric) = saved
        return None

    def _fit(self, data: HandData, q0: np.ndarray, K: np.ndarray, q_prev: np.ndarray | None,
             iterations: int | None = None, rigid_first: int = 0):
        if self.cfg.solver == "pmf":
            r = self.pmf.solve(data, q0, K, self.rng, scale=self.scale, iterations=iterations)
        else:
            est = not self.scale_frozen
            r = self.lm.solve(data, q0, K, self.rng, q_prev=q_prev, scale=self.scale, width=self.width,
                              finger_length=self.finger_length, shape_prior=self._shape_prior() if est else None,
                              estimate_scale=est,
                              iterations=self.cfg.lm_iterations if iterations is None else iterations,
                              rigid_first=rigid_first, final_pairs=False,
                              hidden_tips=~(np.asarray(self._observed) >= self.cfg.seen_min),
                              desk_up=self.cfg.desk_up)
            self.scale, self.model = r.scale, self.lm.model_at(r.width, r.finger_length)
            if est:
                self.shape_evidence = self.shape_evidence + self.cfg.shape_evidence * r.shape_information
        self._residual = r.residual_m
        # The LM's last pairing measured both coverages already (PMF: measure them afresh).
        self._coverage = (r.m2d_inliers, r.d2m_inliers) if self.cfg.solver == "lm" else None
        self._observed = r.finger_observed if self.cfg.solver == "lm" else np.ones(5)
        return r.q, r.iterations

    def _shape_prior(self) -> ShapePrior | None:
        """The shape the frames so far point to, as sure as their evidence makes it: the
        default prior's precision plus what the frames gathered (recursive least squares)."""
        if self.cfg.shape_evidence <= 0:
            return None
        c = self.lm.cfg
        sig = np.r_[c.scale_sigma, c.width_sigma, np.full(5, c.finger_length_sigma)]
        p0 = 1.0 / np.maximum(sig, 1e-9) ** 2        # (a sigma of 0: that part is not estimated)
        return ShapePrior(scale=self.scale, width=self.width, finger_length=self.finger_length,
                          precision=p0 + self.shape_evidence)

    @staticmethod
    def _confidence_from(model_covered: float, data_covered: float) -> float:
        return float(np.clip((min(model_covered, data_covered) - 0.5) / 0.4, 0.0, 1.0))

    def confidence(self, q: np.ndarray, data: HandData, K: np.ndarray) -> float:
        """min(model coverage, data coverage) mapped to 0..1 (see the module docstring)."""
        m = self.model
        V1 = m.vertices(q)
        V = scaled(V1, q, self.scale)
        vis = visible_vertices(V, vertex_normals(V1, m.faces), K, m.faces)
        if len(vis) < 20:
            return 0.0
        # (only which pairs lie within inlier_m counts: the searches stop there)
        d1, _ = data.grid.query(V[vis], self.cfg.inlier_m)
        sample = self.rng.choice(len(data.points), min(600, len(data.points)), replace=False)
        d2, _ = PointGrid(V[vis], cell_m=VERTEX_CELL_M).query(data.points[sample], self.cfg.inlier_m)
        return self._confidence_from(np.mean(d1 < self.cfg.inlier_m), np.mean(d2 < self.cfg.inlier_m))

    # -- initialisation from the point cloud ------------------------------------------------------
    def hypotheses(self, data: HandData) -> list[np.ndarray]:
        """Initial poses from the points' principal axes (see the module docstring)."""
        m = self.model
        P = data.points
        c = P.mean(axis=0)
        _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
        long_axis, _, normal = Vt
        towards_cam = -c / np.linalg.norm(c)
        if np.dot(normal, towards_cam) < 0:
            normal = -normal
        finger_poses = [m.rest_pose()]
        if self.cfg.typing_pose:
            finger_poses.append(m.pose_from(**{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                                              for j, v in (("mcp_flex", 0.5), ("pip_flex", 0.7), ("dip_flex", 0.4))},
                                           thumb_tm_abd=0.1, thumb_tm_twist=-0.4, thumb_mcp_flex=0.5))
        rotations = []
        for y in (long_axis, -long_axis):
            for z in (normal, -normal):         # back of the hand towards / away from the camera
                rotations.append(np.stack([np.cross(y, z), y, z], axis=1))
        out = []
        for R in rotations:
            for qf in finger_poses:
                T = np.eye(4)
                T[:3, :3] = R
                q = m.with_palm_transform(qf, T)
                out.append(self._centre_on(q, data, c))
        return out

    def turned_away(self, q: np.ndarray) -> bool:
        """Whether pose q faces a way a hand here does not: its fingers (the palm's y axis,
        wrist to knuckles) more than max_turn_rad from fingers_forward, or the back of the hand
        (the palm's z axis) more than max_roll_rad from desk_up (False where they are None)."""
        c = self.cfg                      # (its directions unit vectors: see Tracker)
        if c.fingers_forward is None and c.desk_up is None:
            return False
        palm2cam = self.model.palm_transform(q)
        return bool((c.fingers_forward is not None and float(palm2cam[:3, 1] @ c.fingers_forward) < np.cos(c.max_turn_rad))
                    or (c.desk_up is not None and float(palm2cam[:3, 2] @ c.desk_up) < np.cos(c.max_roll_rad)))

    def shape_at_limit(self) -> bool:
        """Whether the shape settled on (after scale_frames) has its scale or width at the end
        of its range (LMConfig.scale_range, width_range): no hand is shaped so, but a fit gone
        wrong can make up for its misplaced fingers there (a hand initialised half in view,
        entering at the image's edge, settled on width 1.3 and was tracked so, 2-7 cm off, with
        full confidence for the rest of the minute). Such a fit is lost, like one turned away.
        Not before the shape has settled: an initialisation often ends at a limit and comes
        back from it over the next frames.
        A finger's length at the end of its range is no verdict: a hand's proportions can lie
        beyond it (the MakeHuman hand's little finger fits at 0.88), and a hand lost for it is
        lost again a second after every initialisation."""
        if self.cfg.solver != "lm" or not self.scale_frozen:
            return False
        c, eps = self.lm.cfg, 1e-6
        return bool(not c.scale_range[0] + eps < self.scale < c.scale_range[1] - eps
                    or not c.width_range[0] + eps < self.width < c.width_range[1] - eps)

    def _centre_on(self, q: np.ndarray, data: HandData, centroid: np.ndarray) -> np.ndarray:
        """Shift q so that the skin the camera can see (inside the image) is centred on the data.

        The whole skin's centre would be wrong for a hand the image cuts off at the wrist.
        """
        m = self.model
        for _ in range(2):
            V = scaled(m.vertices(q), q, self.scale)
            inside = data.in_image(V, self._K) if self._K is not None else np.ones(len(V), bool)
            sel = V[inside] if inside.sum() > 50 else V
            q = q.copy()
            q[:3] += centroid - sel.mean(axis=0)
        return q

    def chamfer(self, q: np.ndarray, scale: float, data: HandData, K: np.ndarray, seed: int | None = None,
                sample: np.ndarray | None = None, width: float | None = None,
                finger_length=None) -> float:
        """Symmetric fitting error (metres): visible model -> data plus data -> visible model.

        Eq. 11 alone looks only from the model, so a hand fitted the wrong way round (fingers
        where the wrist is) can score well by covering part of the data; the data side catches it.
        The data side is a sample of the measurements: `sample` (points (k, 3), from
        `_chamfer_sample`), else drawn with seed (None: the track's generator). width: the hand's
        (None: the track's).
        """
        m = self.model if width is None else self.lm.model_at(
            width, self.finger_length if finger_length is None else finger_length)
        V1 = m._skin(m._posed(q))           # the model's cached skin: read only
        V = scaled(V1, q, scale)
        vis = visible_vertices(V, vertex_normals(V1, m.faces), K, m.faces)
        if len(vis) < 20:
            return float("inf")
        Vv = V.take(vis, axis=0)
        d1, _ = data.nearest(Vv)
        if sample is None:
            sample = self._chamfer_sample(data, seed)
        d2, _ = PointGrid(Vv, cell_m=VERTEX_CELL_M).query(sample)
        return float(np.mean(d1) + np.mean(d2))

    def _chamfer_sample(self, data: HandData, seed: int | None = None) -> np.ndarray:
        """(k, 3) the measurements `chamfer` scores the data side on: a sample drawn with seed
        (None: the track's generator)."""
        rng = self.rng if seed is None else np.random.default_rng(seed)
        return data.points[rng.choice(len(data.points), min(800, len(data.points)), replace=False)]

    def _turned_palms(self, data: HandData, r, K: np.ndarray, estimate_scale: bool = True):
        """Of the fit r and its palm moved in its own plane by every combination of a turn in
        (0, *cfg.init_palm_turns) (about the palm's normal through the points' centroid) and a
        shift in (0, *cfg.init_palm_shifts) (along the palm's x axis, across the fingers), each
        refitted, the best by the symmetric error (an LM FitResult)."""
        turns = (0.0, *self.cfg.init_palm_turns)
        shifts = (0.0, *self.cfg.init_palm_shifts)
        m = self.model
        centroid = data.points.mean(axis=0)
        sample = self._chamfer_sample(data, int(self.rng.integers(1 << 30)))
        best, best_score = r, self.chamfer(r.q, r.scale, data, K, sample=sample, width=r.width,
                                           finger_length=r.finger_length)
        palm2cam = m.palm_transform(r.q)
        for angle in turns:
            for shift in shifts:
                if angle == 0.0 and shift == 0.0:
                    continue                       # (the fit itself)
                # 1. turn the palm frame about its own z axis (its normal), around the centroid,
                #    then move it along its own x axis (the turned one).
                turn = _rotation_about(palm2cam[:3, 2], angle)
                T = np.eye(4)
                T[:3, :3] = turn @ palm2cam[:3, :3]
                T[:3, 3] = turn @ (palm2cam[:3, 3] - centroid) + centroid + T[:3, 0] * shift * r.scale
                # 2. refit from there, the scale free as in the refinement (unless held).
                rt = self.lm.solve(data, m.with_palm_transform(r.q, T), K, self.rng, scale=r.scale,
                                   width=r.width, finger_length=r.finger_length, estimate_scale=estimate_scale,
                                   estimate_lengths=False,
                                   iterations=self.cfg.init_turn_iterations)
                score = self.chamfer(rt.q, rt.scale, data, K, sample=sample, width=rt.width,
                                     finger_length=rt.finger_length)
                if score < best_score:
                    best, best_score = rt, score
        return best

    def _palm_alternatives(self) -> int:
        """How many moved palms _turned_palms refits."""
        return (1 + len(self.cfg.init_palm_turns)) * (1 + len(self.cfg.init_palm_shifts)) - 1

    def initialise(self, data: HandData, K: np.ndarray, hold_shape: bool = False):
        """Fit every hypothesis briefly, keep the best by the symmetric error (of the fits that
        face the way the hands do, where TrackerConfig says which), refine it. hold_shape: at
        the track's scale, width and finger lengths (a rescue's settled shape), else the scale
        and width are refined too."""
        best, best_key = None, None
        hyps = self.hypotheses(data)
        for q0 in hyps:
            r = self.lm.solve(data, q0, K, self.rng, scale=self.scale, width=self.width,
                              finger_length=self.finger_length, q_prev=q0,
                              iterations=self.cfg.init_iterations, rigid_first=3,
                              prior_weight=self.cfg.init_prior_weight)
            score = self.chamfer(r.q, self.scale, data, K)
            # A fit facing a way the hands do not comes last (all hypotheses are still fitted:
            # one started the wrong way may turn into the right fit, and the tracks of typing
            # hands stay what they were without the directions).
            key = (self.turned_away(r.q), score)
            if best is None or key < best_key:
                best, best_key = r, key
        if self.cfg.solver == "pmf":
            return self._fit(data, best.q, K, None)
        # (The fingers' lengths are left to the tracking frames: from one frame, started from a
        # hypothesis, a finger's length is not told from its flexion, and the fit can run
        # several fingers to the end of their range.)
        r = self.lm.solve(data, best.q, K, self.rng, scale=self.scale, width=self.width,
                          finger_length=self.finger_length, estimate_scale=not hold_shape, estimate_lengths=False,
                          iterations=self.cfg.init_refine_iterations)
        turned = self._turned_palms(data, r, K, estimate_scale=not hold_shape)
        self.scale, self.model = turned.scale, self.lm.model_at(turned.width, turned.finger_length)
        if not hold_shape:
            self.shape_evidence = self.cfg.shape_evidence * turned.shape_information
        self._residual = turned.residual_m
        self._observed = turned.finger_observed
        q = turned.q
        for _ in range(5):                   # every finger once from its neutral posture
            q = self.retry_finger(data, q, K)
        return q, (best.iterations * len(hyps) + r.iterations + self._palm_alternatives() * self.cfg.init_turn_iterations
                   + 5 * self.cfg.retry_iterations)


def _check_direction(name: str, direction) -> tuple[float, float, float] | None:
    """A TrackerConfig direction validated and made a unit vector: None, or three finite
    numbers, not all 0."""
    if direction is None:
        return None
    f = np.asarray(direction, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)) or np.linalg.norm(f) < 1e-9:
        raise ValueError(f"{name} must be None or a direction (x, y, z) in the camera frame, got {direction!r}")
    return tuple(float(v) for v in f / np.linalg.norm(f))


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by angle (radians) about the unit vector axis (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * (Kx @ Kx)


class Tracker:
    """Two hand slots (left, right) fed by the preprocessed observation of each frame.

    models: {"left": HandModel, "right": HandModel} (default: the default hands).
    """

    def __init__(self, cfg: TrackerConfig | None = None, models: dict[str, HandModel] | None = None,
                 lm_cfg: LMConfig | None = None, pmf_cfg: PMFConfig | None = None, seed: int = 0):
        self.cfg = cfg or TrackerConfig()
        if self.cfg.solver not in ("lm", "pmf"):
            raise ValueError(f"solver must be 'lm' or 'pmf', got {self.cfg.solver!r}")
        # (unit vectors from here on: the tracks compare them with the palm's axes every frame)
        self.cfg = replace(self.cfg, fingers_forward=_check_direction("fingers_forward", self.cfg.fingers_forward),
                           desk_up=_check_direction("desk_up", self.cfg.desk_up))
        models = models or {h: HandModel.load(h) for h in HANDS}
        self._lm_cfg, self._pmf_cfg, self._seed = lm_cfg, pmf_cfg, seed
        self.tracks = {h: HandTrack(h, models[h], self.cfg, lm_cfg, pmf_cfg, np.random.default_rng([seed, k]))
                       for k, h in enumerate(HANDS)}
        if self.cfg.solver == "lm" and (lm_cfg or LMConfig()).finger_length_sigma > 0:
            for t in self.tracks.values():      # (built now, not in the middle of a frame: ~0.3 s)
                t.base_model.length_directions
        self._remote: _RemoteTrack | None = None
        self._worker: _WorkerProcess | None = None     # started, not yet given its hand
        # label -> (n, 3) camera frame: the measurements each hand was fitted to in the last
        # update, after loose parts were given out (a thumb cut off from its hand included)
        self.fitted_points: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        for t in self.tracks.values():
            t.reset()
        if self._remote is not None:
            self._remote.reset()

    def set_directions(self, fingers_forward, desk_up) -> None:
        """Set TrackerConfig.fingers_forward and desk_up ((3,) camera frame, or None) from now
        on, in the worker process too (the application learns them when it places the keyboard)."""
        self.cfg = replace(self.cfg, fingers_forward=_check_direction("fingers_forward", fingers_forward),
                           desk_up=_check_direction("desk_up", desk_up))
        for t in self.tracks.values():
            t.cfg = self.cfg
        if self._remote is not None:
            try:
                self._remote.configure(self.cfg)
            except (OSError, EOFError, RuntimeError) as exc:
                self._drop_worker(exc)

    def close(self) -> None:
        """Stop the worker process, if any (also done when the tracker is collected)."""
        if self._remote is not None:
            self._remote.close()
            self._remote = None
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def start_worker(self, image_shape: tuple[int, int] = (480, 640), wait: float = 0.0) -> bool:
        """Start the right hand's worker process now (TrackerConfig.workers >= 2), rather than
        with the first frame, and wait up to `wait` seconds for it to be ready. Returns whether
        it is ready. image_shape: (H, W) of the depth frames (it sizes the shared frame buffer)."""
        if self.cfg.workers < 2 or self._remote is not None:
            return self._remote is not None
        try:
            if self._worker is None:
                self._worker = _WorkerProcess(tuple(image_shape))
            return self._worker.poll_ready(wait)
        except (OSError, EOFError, ValueError, RuntimeError) as exc:
            self._drop_worker(exc)
            return False

    def _hand_over(self, image_shape: tuple[int, int], two_hands: bool) -> "_RemoteTrack | None":
        """The remote track once the worker is ready and there are two hands (else None: both
        hands are fitted here this frame); starts the worker if it has not been."""
        if not self.start_worker(image_shape) or not two_hands:
            return None
        try:
            self._remote = _RemoteTrack(self.tracks["right"], self.cfg, self._lm_cfg, self._pmf_cfg,
                                        [self._seed, 1], self._worker)
        except (OSError, ValueError) as exc:
            return self._drop_worker(exc)
        self._worker = None
        return self._remote

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    @property
    def assigns_by_model(self) -> bool:
        """Whether the next update gives each measurement near both hands to the hand whose
        fitted skin is nearer (both hands are tracked): preprocessing need not decide it
        (handfit.preprocess.Preprocessor.process's cut_necks)."""
        return all(self.tracks[h].q is not None for h in HANDS)

    def _fitted_skin(self, label: str) -> np.ndarray:
        """(V, 3) camera frame: the skin of the hand `label` at its last fitted pose and scale."""
        t = self.tracks[label]
        return scaled(t.model.vertices(t.q), t.q, t.scale)

    def _assign_by_model(self, hands: dict, loose: tuple[np.ndarray, np.ndarray]) -> dict:
        """Give each measurement to the hand whose last fitted skin is nearer.

        Two hands that touch (thumbs together over the space bar) come out of preprocessing as
        one region split by position, which hands a thumb to the wrong side; the fitted models
        know better. Loose parts (a thumb cut off from both hands by its outline, near both:
        Observation.loose_points) are decided the same way, and dropped when within reach of
        neither skin. hands: {"left": (points (n, 3), pixels (n, 2)), "right": ...}; loose:
        (points (m, 3), pixels (m, 2)), possibly empty.
        """
        P = np.concatenate([hands[h][0] for h in HANDS] + [loose[0]])
        U = np.concatenate([hands[h][1] for h in HANDS] + [loose[1]])
        n_left, n_right = len(hands["left"][0]), len(hands["right"][0])
        to_right = np.concatenate([np.zeros(n_left, bool), np.ones(n_right, bool), np.zeros(len(loose[0]), bool)])
        skins = [self._fitted_skin(h) for h in HANDS]
        # Only points within reach of both skins (their boxes, grown by 2 cm) are in question.
        margin = 0.02
        x, y, z = P.T
        inside = []
        for V in skins:
            lo, hi = V.min(axis=0) - margin, V.max(axis=0) + margin
            # (per coordinate: the same test as np.all((P >= lo) & (P <= hi), axis=1), quicker)
            inside.append((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2]))
        to_right[inside[1] & ~inside[0]] = True
        to_right[inside[0] & ~inside[1]] = False
        both = np.flatnonzero(inside[0] & inside[1])
        if len(both):
            # One grid of both skins: whose vertex is nearest decides (an exact tie between the
            # two skins, which floating point hardly ever produces, goes to the left).
            _, nearest = PointGrid(np.concatenate(skins), cell_m=VERTEX_CELL_M).query(P.take(both, axis=0))
            to_right[both] = nearest >= len(skins[0])
        keep = np.ones(len(P), bool)
        keep[n_left + n_right:] = inside[0][n_left + n_right:] | inside[1][n_left + n_right:]
        left, right = keep & ~to_right, keep & to_right
        # (np.compress: the same rows as boolean indexing, quicker)
        return {h: (P.compress(sel, axis=0), U.compress(sel, axis=0)) for h, sel in (("left", left), ("right", right))}

    def _give_loose(self, hands: dict, loose: tuple[np.ndarray, np.ndarray]) -> dict:
        """With one hand tracked: the loose parts within TrackerConfig.loose_to_tracked_m of its
        fitted skin to it, the rest to the other hand; with neither: hands as they were (the
        loose parts left out). hands, loose: as `_assign_by_model`'s."""
        tracked = [h for h in HANDS if self.tracks[h].q is not None]
        if len(tracked) != 1:
            return hands
        mine = tracked[0]
        other = "right" if mine == "left" else "left"
        bound = self.cfg.loose_to_tracked_m
        d, _ = PointGrid(self._fitted_skin(mine), cell_m=VERTEX_CELL_M).query(loose[0], distance_upper_bound=bound)
        near = d <= bound
        out = dict(hands)
        for h, sel in ((mine, near), (other, ~near)):
            if sel.any():
                out[h] = (np.concatenate([hands[h][0], loose[0][sel]]), np.concatenate([hands[h][1], loose[1][sel]]))
        return out

    def update(self, observation, background: np.ndarray | None = None,
               background_threshold_m: float | None = None) -> list[HandState]:
        """observation: handfit.preprocess.Observation; background: (H, W) float32 metres, the
        static reference frame the observation was subtracted from (None: none);
        background_threshold_m: how near the background skin may have been cut away with it
        (None: the observation's background_band_m). Returns [left state, right state]."""
        if background_threshold_m is None:
            background_threshold_m = observation.background_band_m
        bg = None
        if background is not None:
            # The reference frame is static: prepare it (hole filling) once, not every frame.
            key = (id(background), background_threshold_m)
            if getattr(self, "_bg_key", None) != key:
                self._bg_key = key
                self._bg = Background(np.asarray(background, np.float32), background_threshold_m)
            bg = self._bg
        per_label = {h: None for h in HANDS}
        hands = {h.label: (h.points, h.pixels) for h in observation.hands if h.label in per_label}
        remote = self._remote
        # A running worker gets the frame's depth first: it builds the silhouette (the same for
        # both hands) while this process splits the hands, and sends it back for the left hand.
        framed = False
        if remote is not None:
            try:
                framed = remote.submit_frame(observation.depth_filtered, observation.K, background,
                                             background_threshold_m)
            except (OSError, EOFError, ValueError) as exc:
                remote = self._drop_worker(exc)
        if len(hands) == 2:
            loose = (observation.loose_points, observation.loose_pixels)
            if self.assigns_by_model:
                hands = self._assign_by_model(hands, loose)
            elif len(loose[0]):
                hands = self._give_loose(hands, loose)
        hands = {k: v for k, v in hands.items() if len(v[0]) >= self.cfg.min_points}
        self.fitted_points = {k: v[0] for k, v in hands.items()}
        if remote is None and self.cfg.workers >= 2:
            remote = self._hand_over(observation.depth_filtered.shape, len(hands) == 2)
        if remote is not None:
            # The right hand goes to the worker first, the left is fitted here meanwhile.
            try:
                if framed:
                    remote.submit_hand(hands.get("right"))
                else:
                    remote.submit(hands.get("right"), observation.depth_filtered, observation.K, background,
                                  background_threshold_m)
            except (OSError, EOFError, ValueError) as exc:
                remote = self._drop_worker(exc)
        # This process's hands' data first (their silhouette is added below): while the worker
        # is still building the silhouette, this process has its own work to do.
        for label, (points, pixels) in hands.items():
            if remote is not None and label == "right":
                continue
            per_label[label] = HandData.from_depth(points, pixels, observation.depth_filtered,
                                                   observation.K, None, bg)
        have_sil = False
        if remote is not None and framed:
            try:
                sil, have_sil = remote.silhouette(), True
            except (OSError, EOFError, RuntimeError) as exc:
                remote = self._drop_worker(exc)
        if not have_sil:
            # (after the worker has its frame: it builds its own silhouette meanwhile)
            fg = observation.depth_filtered > 0
            sil = Silhouette.from_mask(fg) if fg.any() else None
        for data in per_label.values():
            if data is not None:
                data.silhouette = sil
        left = self.tracks["left"].update(per_label["left"], observation.K)
        right = None
        if remote is not None:
            try:
                right = remote.result()
            except (OSError, EOFError, RuntimeError) as exc:
                self._drop_worker(exc)
        if right is None:
            if "right" in hands and per_label["right"] is None:
                points, pixels = hands["right"]
                per_label["right"] = HandData.from_depth(points, pixels, observation.depth_filtered,
                                                         observation.K, sil, bg)
            right = self.tracks["right"].update(per_label["right"], observation.K)
        return [left, right]

    def _drop_worker(self, exc: BaseException) -> None:
        """The worker process failed: say so once and fit both hands here from now on."""
        log.warning("the right-hand worker process failed (%s); fitting both hands in this process", exc)
        worker = self._remote.worker if self._remote is not None else self._worker
        if worker is not None:
            worker.kill()
        self._remote = self._worker = None
        self.cfg = replace(self.cfg, workers=1)
        return None


def _worker_main(fd: int, shared_fd: int = -1, shared_bytes: int = 0, sil_start: int = 0) -> None:
    """Entry point of the worker process: on the socket it was given, the track's set-up, then
    work; shared_fd: the frame buffer's memory file (-1: none, every frame comes by the socket);
    sil_start: where in it the worker writes its silhouette."""
    conn = Connection(fd)
    _warm_up()
    try:
        conn.send(("ready",))
        msg = conn.recv()
    except (EOFError, OSError):
        return
    if msg[0] == "stop":                    # closed before it was given a hand
        return
    label, side, shape, cfg, lm_cfg, pmf_cfg, seed, state = msg
    shared = _SharedFrame(shared_bytes, fd=shared_fd) if shared_fd >= 0 else None
    if shared is not None:
        shared.sil_start = sil_start
    _track_worker(conn, label, side, shape, cfg, lm_cfg, pmf_cfg, seed, state, shared)


def _warm_up() -> None:
    """Run the fitter once on a made-up hand, so that its compiled loops are loaded (from numba's
    cache) before the first real frame: a worker is ready when it can fit at full speed."""
    model = HandModel.load("right")
    K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    # the flat hand 40 cm in front of the camera, its palm towards it
    q = model.with_palm_transform(model.rest_pose(), np.array(
        [[1.0, 0, 0, 0], [0, -1.0, 0, 0.05], [0, 0, -1.0, 0.4], [0, 0, 0, 1.0]]))
    V = model.vertices(q)
    seen = visible_vertices(V, vertex_normals(V, model.faces), K, model.faces)
    data = HandData.from_points(V[seen])
    uv = np.rint(pixels_of(data.points, K)).astype(int)
    mask = np.zeros((480, 640), bool)
    mask[np.clip(uv[:, 1], 0, 479), np.clip(uv[:, 0], 0, 639)] = True
    data.silhouette = Silhouette.from_mask(mask)
    data.background = Background(np.full((480, 640), 0.6, np.float32), 0.007)
    q0 = q.copy()
    q0[:3] += 0.003
    LMSolver(model).solve(data, q0, K, np.random.default_rng(0), q_prev=q, estimate_scale=True, iterations=2)


class _SharedFrame:
    """A buffer of memory both processes map (a Linux memory file): the frame's arrays cross to
    the worker without being pickled and sent. Pickling a frame costs little, but a message
    larger than the socket's buffer blocks the sender until the worker has been scheduled to
    read it: milliseconds on a busy machine.

    Protocol: the tracker writes the arrays of frame t, then sends their layout; it writes frame
    t + 1 only after the worker's result of frame t, and the worker reads them only in between.
    Behind them (from sil_start) the worker writes its silhouette of frame t, which the tracker
    reads until the end of frame t; the worker writes the next one only when frame t + 1 comes.
    """

    ALIGN = 64

    def __init__(self, nbytes: int, fd: int | None = None):
        self.nbytes = int(nbytes)
        self.sil_start = self.nbytes      # where the worker's silhouette goes (the tracker sets it)
        self.owner = fd is None
        # (close-on-exec: only the worker, given it by pass_fds, inherits it)
        self.fd = os.memfd_create("handfit-frame") if fd is None else fd
        if self.owner:
            os.ftruncate(self.fd, self.nbytes)       # pages are allocated when first written
        self.buf = mmap.mmap(self.fd, self.nbytes)

    @classmethod
    def create(cls, nbytes: int) -> "_SharedFrame | None":
        """A new buffer, or None where there are no memory files (not Linux)."""
        try:
            return cls(nbytes)
        except (AttributeError, OSError):
            return None

    def write(self, arrays: list[np.ndarray], start: int = 0, end: int | None = None) -> list | None:
        """Copy the arrays in, from offset start on and below end (default: the buffer's end);
        returns their layout [(offset, shape, dtype str)], or None when they do not fit (the
        caller sends them by the socket instead)."""
        layout, offset = [], start
        end = self.nbytes if end is None else end
        for a in arrays:
            offset = -(-offset // self.ALIGN) * self.ALIGN
            if offset + a.nbytes > end:
                return None
            layout.append((offset, a.shape, a.dtype.str))
            offset += a.nbytes
        for a, (off, shape, dtype) in zip(arrays, layout):
            np.ndarray(shape, dtype, buffer=self.buf, offset=off)[...] = a
        return layout

    @staticmethod
    def end_of(layout: list) -> int:
        """The offset just after the arrays of a layout."""
        off, shape, dtype = layout[-1]
        return off + int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize

    def read(self, layout: list) -> list[np.ndarray]:
        """Views of the arrays written with `write` (valid until the next frame is written)."""
        return [np.ndarray(shape, dtype, buffer=self.buf, offset=off) for off, shape, dtype in layout]

    def close(self) -> None:
        try:
            self.buf.close()
        except BufferError:        # a view still alive: the mapping goes with the process
            pass
        os.close(self.fd)


def _track_worker(conn, label: str, side: str, shape: dict, cfg: TrackerConfig, lm_cfg, pmf_cfg, seed,
                  state: dict, shared: _SharedFrame | None = None) -> None:
    """The worker's loop: one HandTrack, driven over the connection (and the shared frame
    buffer, when there is one)."""
    from .anatomy import HandShape

    track = HandTrack(label, HandModel.load(side, HandShape(**shape)), cfg, lm_cfg, pmf_cfg,
                      np.random.default_rng(seed))
    track.rng.bit_generator.state = state.pop("rng_state")
    for k, v in state.items():            # continue where the in-process track left off
        setattr(track, k, v)
    bg_key, bg = None, None
    frame = None                          # ("frame" then "hand"): (depth, K, silhouette)
    while True:
        try:
            cmd, payload = conn.recv()
        except (EOFError, OSError):
            return
        if cmd == "stop":
            return
        if cmd == "reset":
            track.reset()
            conn.send(None)
            continue
        if cmd == "config":                 # a TrackerConfig from now on (set_directions)
            track.cfg = payload
            conn.send(None)
            continue
        if cmd == "frame":                  # the depth is in the shared buffer, the hand follows
            layout, K, background, threshold, key = payload
            try:
                depth = shared.read(layout)[0]
                if key is None:
                    bg_key, bg = None, None
                elif key != bg_key:
                    bg_key, bg = key, Background(np.asarray(background, np.float32), threshold)
                fg = depth > 0
                sil = Silhouette.from_mask(fg) if fg.any() else None
                frame = (depth, K, sil)
                reply = None
                if sil is not None:
                    # (it always fits: its window is at most the image)
                    sil_layout = shared.write([sil.dist, sil.gu, sil.gv], start=shared.sil_start)
                    reply = (sil_layout, sil.u0, sil.v0, sil.image_size)
                conn.send(("sil", reply))
            except Exception as exc:      # reported to the caller, who decides
                frame = None
                conn.send(("error", repr(exc)))
            continue
        if cmd == "hand":                   # the right hand of the frame just sent
            has_hand, layout = payload
            try:
                depth, K, sil = frame
                frame = None
                hand = None
                if has_hand:
                    arrays = shared.read(layout)
                    # (copies: the points outlive this frame's buffer in the solver's data)
                    hand = (arrays[0].copy(), arrays[1].copy())
                data = None if hand is None else HandData.from_depth(hand[0], hand[1], depth, K, sil, bg)
                conn.send(("ok", track.update(data, K), (track.q, track.scale, track.width, track.finger_length)))
            except Exception as exc:      # reported to the caller, who decides
                conn.send(("error", repr(exc), None))
            continue
        hand, depth, K, background, threshold, key = payload
        if cmd == "update_shared":          # the arrays are in the shared buffer
            arrays = shared.read(depth)
            depth = arrays[0]
            # (copies: the points outlive this frame's buffer in the solver's data)
            hand = (arrays[1].copy(), arrays[2].copy()) if hand else None
        if key is None:
            bg_key, bg = None, None
        elif key != bg_key:
            bg_key, bg = key, Background(np.asarray(background, np.float32), threshold)
        data = None
        if hand is not None:
            fg = depth > 0
            sil = Silhouette.from_mask(fg) if fg.any() else None
            data = HandData.from_depth(hand[0], hand[1], depth, K, sil, bg)
        try:
            conn.send(("ok", track.update(data, K), (track.q, track.scale, track.width, track.finger_length)))
        except Exception as exc:          # reported to the caller, who decides
            conn.send(("error", repr(exc), None))


class _RemoteTrack:
    """A HandTrack living in a worker process: the second core fits the second hand.

    The local HandTrack object is kept in step (its q, scale and width) so that the tracker can still
    split touching hands by the fitted skins.
    """

    def __init__(self, local: HandTrack, cfg: TrackerConfig, lm_cfg, pmf_cfg, seed, worker: "_WorkerProcess"):
        """Hand the track over to a started worker (`_WorkerProcess`): its set-up and the state
        the in-process track has reached."""
        self.local = local
        self.worker = worker
        self._hand_start = None           # after submit_frame: where the hand's arrays go
        # Where the in-process track has got to, its random generator included: the worker goes
        # on exactly as this process would have.
        state = {k: getattr(local, k)
                 for k in ("q", "q_prev", "scale", "width", "finger_length", "shape_evidence", "scale_frozen",
                           "frames", "low",
                           "_retry_turn", "_observed", "_symmetric", "_suspect", "_rescue_wait",
                           "_symmetric_history")}
        state["rng_state"] = local.rng.bit_generator.state
        # (the base model's shape: the width fitted so far is in the state)
        self.conn.send((local.label, local.model.side, local.base_model.shape.as_dict(), cfg, lm_cfg, pmf_cfg,
                        seed, state))
        self._bg_sent = None

    # The worker's process, socket and frame buffer (None once closed, or without memory files).
    @property
    def proc(self) -> subprocess.Popen:
        return self.worker.proc

    @property
    def conn(self) -> Connection:
        return self.worker.conn

    @property
    def shared(self) -> "_SharedFrame | None":
        return self.worker.shared

    def submit(self, hand, depth, K, background, threshold) -> None:
        # The reference frame crosses the pipe only when it changes.
        key = (id(background), threshold) if background is not None else None
        payload_bg = background if key is not None and key != self._bg_sent else None
        self._bg_sent = key
        layout = None
        if self.shared is not None:
            layout = self.shared.write([depth] + ([] if hand is None else [hand[0], hand[1]]))
        if layout is not None:
            self.conn.send(("update_shared", (hand is not None, layout, K, payload_bg, threshold, key)))
        else:
            self.conn.send(("update", (hand, depth, K, payload_bg, threshold, key)))

    def submit_frame(self, depth, K, background, threshold) -> bool:
        """The first half of a frame: its depth, from which the worker builds the silhouette
        (`silhouette`); the right hand follows by `submit_hand`. False: not sent (no shared
        buffer, or the depth does not fit it): send the whole frame by `submit` instead."""
        if self.shared is None:
            return False
        layout = self.shared.write([depth], end=self.shared.sil_start)
        if layout is None:
            return False
        key = (id(background), threshold) if background is not None else None
        payload_bg = background if key is not None and key != self._bg_sent else None
        self._bg_sent = key
        self.conn.send(("frame", (layout, K, payload_bg, threshold, key)))
        self._hand_start = _SharedFrame.end_of(layout)
        return True

    def submit_hand(self, hand) -> None:
        """The second half of a frame: the right hand (points, pixels), or None."""
        layout = None
        if hand is not None:
            layout = self.shared.write([hand[0], hand[1]], start=self._hand_start, end=self.shared.sil_start)
            if layout is None:
                raise ValueError("the hand's points do not fit the shared frame buffer")
        self.conn.send(("hand", (hand is not None, layout)))

    def silhouette(self) -> Silhouette | None:
        """The worker's silhouette of the frame sent by `submit_frame` (views of the shared
        buffer, valid until the next frame is sent): the same as Silhouette.from_mask here."""
        msg = self.conn.recv()
        if msg[0] != "sil":
            raise RuntimeError(f"hand worker failed: {msg[1]}")
        if msg[1] is None:
            return None
        layout, u0, v0, image_size = msg[1]
        dist, gu, gv = self.shared.read(layout)
        return Silhouette(dist=dist, gu=gu, gv=gv, u0=u0, v0=v0, image_size=image_size)

    def result(self) -> HandState:
        status, st, qs = self.conn.recv()
        if status != "ok":
            raise RuntimeError(f"hand worker failed: {st}")
        self.local.q, self.local.scale, self.local.width, self.local.finger_length = qs
        return st

    def reset(self) -> None:
        self.conn.send(("reset", None))
        self.conn.recv()
        self.local.reset()

    def configure(self, cfg: TrackerConfig) -> None:
        self.conn.send(("config", cfg))
        self.conn.recv()
        self.local.cfg = cfg

    def close(self) -> None:
        self.worker.close()


class _WorkerProcess:
    """The process the right hand is fitted in, started before it is needed.

    A plain `python -c` child that imports handfit only: multiprocessing's spawn would re-import
    the caller's main module (running a user's script a second time), and fork is unsafe in the
    daemon, which has threads. Starting one takes about a second (the imports, the model, the
    compiled loops loaded from numba's cache): it starts with the tracker's first frame and says
    when it is ready (`poll_ready`); until then both hands are fitted here, so a second hand that
    appears does not stall the frame it appears in. Then a `_RemoteTrack` gives it its hand.
    """

    def __init__(self, image_shape: tuple[int, int] = (480, 640)):
        parent, child = socket.socketpair()
        # The frame buffer holds a depth image and a hand's points and pixels (at most one per
        # pixel); its pages are only allocated as they are written.
        # Behind them, the worker's silhouette of the frame (three float32 images at most).
        h, w = image_shape
        sil_start = h * w * (4 + 24 + 16) + 4 * _SharedFrame.ALIGN
        self.shared = _SharedFrame.create(sil_start + h * w * 12 + 4 * _SharedFrame.ALIGN)
        if self.shared is not None:
            self.shared.sil_start = sil_start
        code = ("import sys; from handfit.tracker import _worker_main; "
                "_worker_main(*(int(a) for a in sys.argv[1:]))")
        env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
        args, fds = [str(child.fileno())], [child.fileno()]
        if self.shared is not None:
            args += [str(self.shared.fd), str(self.shared.nbytes), str(self.shared.sil_start)]
            fds.append(self.shared.fd)
        try:
            # (run from the directory this handfit was imported from: `python -c` looks in its
            # working directory first, and one with another handfit in it would be used instead)
            self.proc = subprocess.Popen([sys.executable, "-c", code, *args], env=env, cwd=_PACKAGE_ROOT,
                                         stdin=subprocess.DEVNULL, pass_fds=fds)
        except OSError:
            parent.close()
            if self.shared is not None:
                self.shared.close()
            raise
        finally:
            child.close()
        self.conn = Connection(parent.detach())
        self.ready = False

    def poll_ready(self, timeout: float = 0.0) -> bool:
        """Whether the worker has said it is ready, waiting up to timeout seconds for it.
        Raises EOFError / OSError when it died before."""
        if not self.ready and self.conn.poll(timeout):
            msg = self.conn.recv()
            if msg != ("ready",):
                raise RuntimeError(f"hand worker failed while starting: {msg!r}")
            self.ready = True
        return self.ready

    def close(self) -> None:
        """Ask the worker to stop (killed if it has not within 2 s), and let go of its socket and
        frame buffer."""
        try:
            self.conn.send(("stop", None))
        except (OSError, ValueError):
            pass
        self._end(graceful=True)

    def kill(self) -> None:
        """The worker failed: kill it, and let go of its socket and frame buffer."""
        self._end(graceful=False)

    def _end(self, graceful: bool) -> None:
        try:
            if graceful:
                self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            pass
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass
        try:
            self.conn.close()
        except OSError:
            pass
        if self.shared is not None:
            self.shared.close()
            self.shared = None
