"""The virtual typist: a text, a seed and a camera in; depth frames and their ground truth out.

    typist = VirtualTypist(text="Hello world.", seed=0, camera="top")
    typist.n_frames, typist.timestamps          # (T,) seconds, k / fps
    typist.depth_raw(k)                         # (H, W) uint16, frame k with sensor noise
    typist.to_sequence()                        # a vkeyboard.sequence.Sequence (frames rendered lazily)

Steps:
1. Random streams, all derived from the seed (one per concern, so changing one concern's draws
   leaves the others' alone): hand shapes, camera placement, schedule, motion, idle, noise.
2. The scene (desk, layout, camera), the hands' shapes and home postures.
3. The schedule of presses (timing.py) and the idle segments (idle.py).
4. Per hand: palm path and pad targets at every frame time (motion.py), then fingertip IK
   (ik.py) frame by frame, warm-started, iterated to 0.05 mm on frames where a pad touches.
5. Frames are rendered on demand: both hands and the desk in one render call, then the sensor
   model with the frame's own random stream (so frame k is the same whatever order frames
   are made in), then raw units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from handfit import HandModel, HandShape
from handfit.render import render
from handfit.sensor import SensorNoise, apply_sensor, to_raw

from ..layout import Layout
from ..sequence import Sequence
from .cameras import CameraSettings, make_camera
from .idle import IdleSettings, plan_idle
from .ik import FingertipIK, IKSettings
from .motion import HANDS, HandTrack, MotionSettings, plan_hand, solve_home
from .scene import Scene, main_block_center
from .timing import TimingSettings, schedule

DEFAULT_TEXT = "The quick brown fox jumps over the lazy dog."

# Random stream ids (SeedSequence entropy [seed, id]): one per concern.
_STREAM_SHAPE, _STREAM_CAMERA, _STREAM_TIMING, _STREAM_MOTION, _STREAM_IDLE = 1, 2, 3, 4, 5
_STREAM_NOISE, _STREAM_BACKGROUND = 6, 7


@dataclass(frozen=True)
class TypistSettings:
    """Sequence-level figures.

    fps, size: frame rate and (H, W) image size. depth_unit_m: metres per raw unit (the
    SR305's 0.125 mm). lead_in_s: hands hover at home before the first press (a tracker
    initialises there); tail_s: after the last release.
    scale_range: the person's overall hand scale (uniform); hand_scale_spread: left and right
    differ by up to this factor; finger_length_range: per finger, per hand.
    """

    fps: float = 30.0
    size: tuple[int, int] = (480, 640)
    depth_unit_m: float = 0.000125
    lead_in_s: float = 1.0
    tail_s: float = 0.6
    scale_range: tuple[float, float] = (0.9, 1.1)
    hand_scale_spread: float = 0.01
    finger_length_range: tuple[float, float] = (0.95, 1.05)
    timing: TimingSettings = field(default_factory=TimingSettings)
    motion: MotionSettings = field(default_factory=MotionSettings)
    idle: IdleSettings = field(default_factory=IdleSettings)
    ik: IKSettings = field(default_factory=IKSettings)
    camera: CameraSettings = field(default_factory=CameraSettings)


NOISE_PRESETS = ("none", "default", "high")


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), stream]))


class _Surface:
    """What is rendered of one hand: our skin, or a foreign skin on our skeleton.

    pad_index: (5,) vertices of the rendered mesh that are the fingertip pads.
    """

    def __init__(self, model: HandModel, skin_path=None):
        self.model = model
        self.skin = None
        if skin_path is None:
            self.faces = model.faces
            self.pad_index = np.asarray(model.fingertip_index)
            self.closed = True
        else:
            from handfit.retarget import RetargetedSkin
            self.skin = RetargetedSkin.from_npz(skin_path, model)
            self.faces = self.skin.faces
            self.closed = False
            # The foreign pad: its vertex nearest our pad at the rest pose, among those carried
            # mostly by the same distal bone.
            q0 = model.rest_pose()
            ours = model.fingertips(q0)
            V = self.skin.vertices(q0)
            distal = [model.bone_names.index(n) for n in
                      ("thumb_distal", "index_distal", "middle_distal", "ring_distal", "little_distal")]
            pads = []
            for f in range(5):
                cand = np.flatnonzero(self.skin.bone_index[:, 0] == distal[f])
                if len(cand) == 0:
                    cand = np.arange(len(V))
                pads.append(int(cand[np.argmin(np.linalg.norm(V[cand] - ours[f], axis=1))]))
            self.pad_index = np.array(pads)

    def vertices(self, q: np.ndarray) -> np.ndarray:
        return self.model.vertices(q) if self.skin is None else self.skin.vertices(q)

    def pads(self, q: np.ndarray) -> np.ndarray:
        """(5, 3) the rendered pads, world frame."""
        if self.skin is None:
            return self.model.fingertips(q)
        return self.skin.vertices(q)[self.pad_index]


class VirtualTypist:
    """A simulated typing (or idle) sequence. See the module docstring.

    text: the phrase typed (None with idle_s: an idle sequence; None without: DEFAULT_TEXT).
    seed: int, every random choice. camera: "top" | "front". wpm: words per minute.
    noise: "none" | "default" | "high" (handfit.sensor presets). layout: a layout name or file.
    skin: path of a skinned hand .npz to render instead of our own skin (handfit.retarget).
    idle_s: seconds of idle segments (hovering, resting, leaving/entering) before the typing.
    size: (H, W) to override the image size (the intrinsics are scaled).
    """

    def __init__(self, text: str | None = None, seed: int = 0, camera: str = "top", wpm: float = 60,
                 noise: str = "default", layout: str | Layout = "us-qwerty", skin=None,
                 idle_s: float | None = None, size: tuple[int, int] | None = None,
                 settings: TypistSettings = TypistSettings()):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if noise not in NOISE_PRESETS:
            raise ValueError(f"noise must be one of {', '.join(NOISE_PRESETS)}, got {noise!r}")
        if idle_s is not None and (not isinstance(idle_s, (int, float)) or not 0 <= idle_s <= 3600):
            raise ValueError(f"idle_s must be a number of seconds within 0..3600, got {idle_s!r}")
        if text is None and idle_s is None:
            text = DEFAULT_TEXT
        self.settings = st = settings
        self.seed = int(seed)
        self.text = text
        self.wpm = float(wpm)
        self.noise_name = noise
        self.noise = SensorNoise.preset(noise)
        self.idle_s = None if idle_s is None else float(idle_s)
        self.skin_path = None if skin is None else str(skin)
        self.fps = st.fps
        size = tuple(size) if size is not None else st.size
        # 2. Scene and hands.
        self.layout = layout if isinstance(layout, Layout) else Layout.load(layout)
        cam = make_camera(camera, main_block_center(self.layout), _rng(seed, _STREAM_CAMERA),
                          size=size, fps=st.fps, settings=st.camera)
        self.scene = Scene(self.layout, cam)
        self.K = cam.K.copy()
        self.size = cam.size
        self.shapes = self._draw_shapes(_rng(seed, _STREAM_SHAPE))
        self.models = {h: HandModel.load(h, self.shapes[h]) for h in HANDS}
        self.surfaces = {h: _Surface(self.models[h], self.skin_path) for h in HANDS}
        self.iks = {h: FingertipIK(self.models[h], st.ik) for h in HANDS}
        motion_rng = _rng(seed, _STREAM_MOTION)
        self.has_hand = {h: bool(self.layout.home_keys(h)) for h in HANDS}
        self.homes = {h: solve_home(self.models[h], h, self.scene, motion_rng, self.iks[h], st.motion)
                      for h in HANDS if self.has_hand[h]}
        # 3. Schedule and idle segments.
        t_type = st.lead_in_s + (self.idle_s or 0.0)
        if text is not None:
            self.strokes = schedule(text, self.layout, wpm, _rng(seed, _STREAM_TIMING), t_type,
                                    st.fps, st.timing)
            for s_ in self.strokes:
                if not self.has_hand[s_.hand]:
                    raise ValueError(f"text: layout {self.layout.name!r} has no home position for "
                                     f"the {s_.hand} hand, which would type {s_.key.code}")
            duration = max(s_.up_t for s_ in self.strokes) + st.tail_s
        else:
            self.strokes = []
            duration = t_type
        self.n_frames = max(1, int(math.ceil(duration * st.fps - 1e-9)))
        self.timestamps = np.arange(self.n_frames) / st.fps
        idle_rng = _rng(seed, _STREAM_IDLE)
        self.idle_plans = {}
        if self.idle_s:
            for h in HANDS:
                if self.has_hand[h]:
                    self.idle_plans[h] = plan_idle(h, st.lead_in_s, t_type, float(self.homes[h].hover_height[1:].mean()),
                                                   idle_rng, st.idle)
        # 4. Motion and IK.
        self.tracks: dict[str, HandTrack] = {}
        for h in HANDS:
            if self.has_hand[h]:
                mine = [s_ for s_ in self.strokes if s_.hand == h]
                self.tracks[h] = plan_hand(h, self.homes[h], mine, self.timestamps, self.scene, motion_rng,
                                           self.idle_plans.get(h), st.motion)
        self._solve_poses()
        self._background_raw = None

    # -- construction helpers -------------------------------------------------------------------
    def _draw_shapes(self, rng: np.random.Generator) -> dict[str, HandShape]:
        st = self.settings
        scale = rng.uniform(*st.scale_range)
        shapes = {}
        for h in HANDS:
            s = float(np.clip(scale * (1 + rng.uniform(-st.hand_scale_spread, st.hand_scale_spread)),
                              *st.scale_range))
            fl = tuple(float(v) for v in rng.uniform(*st.finger_length_range, 5))
            shapes[h] = HandShape(scale=s, finger_length=fl)
        return shapes

    def _solve_poses(self) -> None:
        """World-frame poses (T, 2, 30), rendered pads (T, 2, 5, 3) and IK errors (T, 2, 5)."""
        T = self.n_frames
        self.q_world = np.zeros((T, 2, 30))
        self.pads_world = np.full((T, 2, 5, 3), np.nan)
        self.pad_error = np.zeros((T, 2, 5))
        self.present = np.zeros((T, 2), dtype=bool)
        tol = self.settings.ik.contact_tolerance_m
        ms = self.settings.motion
        for hi, h in enumerate(HANDS):
            if h not in self.tracks:
                continue
            tr, ik, surf = self.tracks[h], self.iks[h], self.surfaces[h]
            self.present[:, hi] = tr.present
            q = HandModel.with_palm_transform(self.homes[h].q, tr.palm_plan[0])
            palm_prev = tr.palm_plan[0]
            for k in range(T):
                # 1. Start from the last frame's solution moved by the plan's palm motion; hold
                # the palm near the plan (it follows a reaching finger part of the way).
                step = tr.palm_plan[k] @ np.linalg.inv(tr.palm_plan[k - 1]) if k else np.eye(4)
                palm_guess = step @ palm_prev
                q = HandModel.with_palm_transform(q, palm_guess)
                prior = HandModel.with_palm_transform(q, tr.palm_plan[k])
                # 2. Pad targets (hovering pads ride on the palm) and the palm's pull weights.
                contact = bool(tr.contact[k].any())
                # The palm is placed for the pads that touch or travel to a key (weights that
                # change smoothly with the strike's progress, so the palm moves smoothly), held
                # near the plan; hovering pads ride along and pull it only a little.
                palm_weights = np.maximum(np.maximum(tr.rest[k], ms.engaged_pad_weight * tr.engaged[k]),
                                          ms.hover_pad_weight)
                n_iter = self.settings.ik.contact_iterations if (contact or k == 0) else None
                weights_sets = [palm_weights]
                if contact:
                    # Should two pads pull the palm different ways (a held shift and a far key),
                    # the touching pads win: a second placement for them alone.
                    weights_sets.append(tr.contact[k].astype(float))
                for palm_w in weights_sets:
                    q, target = self._place(ik, surf, tr, k, q, palm_guess, palm_w, prior, n_iter, tol)
                    err = np.linalg.norm(surf.pads(q) - target, axis=1)
                    if not contact or np.all(err[tr.contact[k]] <= 2 * tol):
                        break
                palm_prev = HandModel.palm_transform(q)
                self.q_world[k, hi] = q
                pads = surf.pads(q)
                self.pad_error[k, hi] = np.linalg.norm(pads - target, axis=1)
                if tr.present[k]:
                    self.pads_world[k, hi] = pads

    def _place(self, ik, surf, tr, k, q, palm_guess, palm_weights, prior, n_iter, tol):
        """Place the palm (free, held to `prior`) for the pads weighted by palm_weights (5,),
        then every finger for its own pad with the palm fixed (hovering pads' targets ride on
        the palm as placed). Returns (q (30,), the pad targets (5, 3) desk frame)."""
        ms = self.settings.motion
        model = surf.model

        def aim_for(q, target):
            # A foreign skin's pad sits a little off ours: aim ours so that theirs lands.
            return target if surf.skin is None else target - (surf.pads(q) - model.fingertips(q))

        if np.any(palm_weights > 0):
            target = tr.targets(k, palm_guess)
            q, _ = ik.solve(q, aim_for(q, target), palm_weights, tr.q_pref, n_iter, tol, free_palm=True,
                            palm_translation_weight=ms.palm_hold_weight, palm_prior=prior)
        else:
            q = HandModel.with_palm_transform(q, tr.palm_plan[k])
        target = tr.targets(k, HandModel.palm_transform(q))
        for _ in range(2 if surf.skin is not None else 1):
            q, _ = ik.solve(q, aim_for(q, target), np.ones(5), tr.q_pref, n_iter, tol)
        return q, target

    # -- ground truth -----------------------------------------------------------------------------
    @property
    def events(self) -> list[dict]:
        """gt_events: every press, sorted by down_t."""
        return [s_.event() for s_ in sorted(self.strokes, key=lambda s_: (s_.down_t, s_.char_index))]

    @property
    def gt_pose(self) -> np.ndarray:
        """(T, 2, 30) float64 hand parameters in the CAMERA frame (palm DOFs composed with world2cam)."""
        w2c = self.scene.world2cam
        out = self.q_world.copy()
        for k in range(self.n_frames):
            for hi in range(2):
                out[k, hi] = HandModel.with_palm_transform(
                    self.q_world[k, hi], w2c @ HandModel.palm_transform(self.q_world[k, hi]))
        return out

    @property
    def gt_fingertips(self) -> np.ndarray:
        """(T, 2, 5, 3) float64 pads in the camera frame, metres; NaN while a hand is absent."""
        w2c = self.scene.world2cam
        return self.pads_world @ w2c[:3, :3].T + w2c[:3, 3]

    @property
    def meta(self) -> dict:
        """The file's meta object (no wall-clock values: the same seed gives the same bytes)."""
        cam = self.scene.camera
        return {
            "generator": "vkeyboard simulate",
            "seed": self.seed, "camera": cam.name, "camera_view": cam.view, "noise": self.noise_name,
            "wpm": self.wpm, "fps": self.fps, "layout": self.layout.name,
            "skin": None if self.skin_path is None else self.skin_path.rsplit("/", 1)[-1],
            "hand_shape": {h: self.shapes[h].as_dict() for h in HANDS},
            "idle_s": self.idle_s,
            "idle_segments": {h: [s_.as_dict() for s_ in p.segments] for h, p in self.idle_plans.items()},
            "hands_present": {h: bool(self.has_hand[h]) for h in HANDS},
            "typing_starts_s": round(self.settings.lead_in_s + (self.idle_s or 0.0), 6),
        }

    # -- frames -----------------------------------------------------------------------------------
    def _meshes(self, k: int) -> list:
        out = []
        for hi, h in enumerate(HANDS):
            if h in self.tracks and self.present[k, hi]:
                out.append((self.surfaces[h].vertices(self.q_world[k, hi]), self.surfaces[h].faces))
        return out

    def render_clean(self, k: int, with_hands: bool = True):
        """The noise-free RenderResult of frame k (hands and desk in one render call)."""
        if not 0 <= k < self.n_frames:
            raise ValueError(f"k must be a frame index in [0, {self.n_frames}), got {k}")
        meshes = self._meshes(k) if with_hands else []
        cull = all(self.surfaces[h].closed for h in HANDS)
        n, d = self.scene.desk_plane_world
        return render(meshes, self.K, self.scene.world2cam, self.size, planes=[(n, d)], cull_backfaces=cull)

    def depth_raw(self, k: int) -> np.ndarray:
        """(H, W) uint16 frame k as the sensor reports it (raw units of depth_unit_m)."""
        clean = self.render_clean(k).depth
        noisy = apply_sensor(clean, self.K, self.noise,
                             np.random.default_rng(np.random.SeedSequence([self.seed, _STREAM_NOISE, int(k)])))
        return to_raw(noisy, self.settings.depth_unit_m)

    def depth_m(self, k: int) -> np.ndarray:
        """(H, W) float32 metres of frame k (the raw frame times the unit: what a replay gives)."""
        return self.depth_raw(k).astype(np.float32) * np.float32(self.settings.depth_unit_m)

    @property
    def background_raw(self) -> np.ndarray:
        """(H, W) uint16: the desk alone, with the same sensor noise model."""
        if self._background_raw is None:
            clean = self.render_clean(0, with_hands=False).depth
            noisy = apply_sensor(clean, self.K, self.noise, _rng(self.seed, _STREAM_BACKGROUND))
            self._background_raw = to_raw(noisy, self.settings.depth_unit_m)
        return self._background_raw

    def to_sequence(self, progress=None) -> Sequence:
        """The sequence file's content; frames are rendered when the depth stack is read.

        progress: optional callable(done, total) called as frames are rendered.
        """
        return Sequence(
            depth_raw=_LazyDepth(self, progress), depth_unit_m=self.settings.depth_unit_m, K=self.K,
            timestamps=self.timestamps, background_raw=self.background_raw, gt_pose=self.gt_pose,
            gt_fingertips=self.gt_fingertips, gt_plane=self.scene.plane_cam,
            gt_layout2cam=self.scene.layout2cam, gt_events=self.events, text=self.text,
            layout=self.layout.name, meta=self.meta)


class _LazyDepth:
    """A (T, H, W) uint16 stack whose frames are rendered when indexed (the sequence writer
    streams frames in order, so a long sequence never sits in memory)."""

    ndim = 3
    dtype = np.dtype(np.uint16)

    def __init__(self, typist: VirtualTypist, progress=None):
        self.typist = typist
        self.shape = (typist.n_frames, *typist.size)
        self.progress = progress

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, k) -> np.ndarray:
        if not isinstance(k, (int, np.integer)):
            raise TypeError("frames are indexed one at a time")
        k = int(k) + self.shape[0] if k < 0 else int(k)
        frame = self.typist.depth_raw(k)
        if self.progress is not None:
            self.progress(k + 1, self.shape[0])
        return frame

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = np.stack([self[k] for k in range(self.shape[0])])
        return out if dtype is None else out.astype(dtype)
