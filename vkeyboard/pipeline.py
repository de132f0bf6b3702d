"""One frame through the whole keyboard: preprocess -> track -> key plane -> press detection.

    pipeline = Pipeline(layout, K, background=background_m, keyplane=None)
    out = pipeline.process(frame)          # PipelineOutput: events, tracking, confidence, ...

Without a key plane (no calibration) the pipeline places the keyboard itself: the desk plane is
fitted to the background frame, and the layout is put on it with the home row under the
fingertips of both hands once they have rested, tracked with confidence, for `placement_s`
(the keyboard's default placement). Until then it types nothing.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from handfit.preprocess import PreprocessConfig, Preprocessor
from handfit.tracker import Tracker, TrackerConfig

from .events import KeyEvent
from .frames import DepthFrame
from .plane import KeyPlane, default_placement, make_cam2plane, plane_from_depth
from .press import PressConfig, PressDetector


@dataclass(frozen=True)
class PlacementConfig:
    """Default placement without a calibration (seconds, metres)."""

    placement_s: float = 0.3            # both hands still and confident this long
    still_m: float = 0.004              # fingertips moving less than this count as still
    min_confidence: float = 0.6


@dataclass
class PipelineOutput:
    """events: key transitions of this frame; tracking: "ok" (a hand tracked with confidence),
    "lost" (a hand was lost this frame) or "none"; confidence: (2,) per hand (left, right);
    fingertips: (2, 5, 3) camera frame metres (NaN where untracked); heights: (2, 5) metres above
    the key plane (NaN without one); ms: processing time of the frame."""

    events: list[KeyEvent]
    tracking: str
    confidence: np.ndarray
    fingertips: np.ndarray
    heights: np.ndarray
    ms: float = 0.0
    placed: bool = False
    states: list = field(default_factory=list)


def left_hand_on_image_left(keyplane: KeyPlane, K: np.ndarray) -> bool:
    """Whether the typist's left hand appears on the image's left.

    The layout's x axis runs from the typist's left to right; if it points left in the image
    (a camera on the monitor, facing the typist) the hands are mirrored in the image.
    """
    layout2cam = keyplane.layout2cam
    w, h = keyplane.layout.size_m
    a = layout2cam @ np.array([0.0, h / 2, 0.0, 1.0])
    b = layout2cam @ np.array([w, h / 2, 0.0, 1.0])
    ua = K[0, 0] * a[0] / a[2] + K[0, 2]
    ub = K[0, 0] * b[0] / b[2] + K[0, 2]
    return bool(ub > ua)


def hand_directions(keyplane: KeyPlane) -> dict[str, tuple[float, float, float]]:
    """Which way a typist's hands face, camera frame, unit vectors (TrackerConfig's
    fingers_forward and desk_up): the fingers along the desk, away from the typist (the
    layout's -y axis: its rows run from the far edge, y = 0, towards the typist), and the back
    of the hand up from the desk (the layout's -z axis: its z points into the desk)."""
    layout2cam = np.asarray(keyplane.layout2cam, float)
    out = {}
    for name, axis in (("fingers_forward", 1), ("desk_up", 2)):
        d = -layout2cam[:3, axis] / np.linalg.norm(layout2cam[:3, axis])
        out[name] = (float(d[0]), float(d[1]), float(d[2]))
    return out


def facing_the_keyboard(cfg: TrackerConfig, keyplane: KeyPlane) -> TrackerConfig:
    """cfg with the hands' directions of `hand_directions`, unless it has directions already."""
    if cfg.fingers_forward is not None or cfg.desk_up is not None:
        return cfg
    return replace(cfg, **hand_directions(keyplane))


class Pipeline:
    def __init__(self, layout, K: np.ndarray, background: np.ndarray | None = None,
                 keyplane: KeyPlane | None = None, tracker_cfg: TrackerConfig | None = None,
                 press_cfg: PressConfig | None = None, preprocess_cfg: PreprocessConfig | None = None,
                 placement_cfg: PlacementConfig | None = None, seed: int = 0):
        self.layout = layout
        self.K = np.asarray(K, dtype=float)
        self.background = None if background is None else np.asarray(background, np.float32)
        self.preprocess_cfg = preprocess_cfg or PreprocessConfig()
        self.tracker_cfg = tracker_cfg or TrackerConfig()
        self.press_cfg = press_cfg or PressConfig()
        self.placement_cfg = placement_cfg or PlacementConfig()
        self.seed = seed
        self.keyplane = keyplane
        if keyplane is not None and preprocess_cfg is None:
            self.preprocess_cfg = replace(self.preprocess_cfg,
                                          left_is_image_left=left_hand_on_image_left(keyplane, self.K))
        if keyplane is not None:
            # (a hand fitted the wrong way round or turned over is then lost, not typed with)
            self.tracker_cfg = facing_the_keyboard(self.tracker_cfg, keyplane)
        self._plane = None
        if keyplane is None and self.background is not None:
            self._plane = plane_from_depth(self.background, self.K, rng=np.random.default_rng(seed))
        self.reset()

    def reset(self) -> None:
        """Forget all tracking and key state (after a reconnect or a reload). The caller releases
        the keys its sink holds first."""
        self.pre = Preprocessor(self.preprocess_cfg)
        self.tracker = Tracker(self.tracker_cfg, seed=self.seed)

        self.detector = PressDetector(self.layout, self.press_cfg)
        self._still_since = None
        self._last_tips = None
        self._track_start: list[float | None] = [None, None]

    @property
    def placed(self) -> bool:
        return self.keyplane is not None

    def release_all(self, t: float) -> list[KeyEvent]:
        return self.detector.release_all(t)

    def process(self, frame: DepthFrame) -> PipelineOutput:
        t0 = time.perf_counter()
        obs = self.pre.process(frame.depth, frame.K, self.background,
                               cut_necks=not self.tracker.assigns_by_model)
        states = self.tracker.update(obs, self.background)
        tips = np.stack([s.fingertips for s in states])                        # (2, 5, 3)
        # A new track earns the right to type: its fingers settle over its first frames (the
        # tracker's refits snap them into place), and nothing should be typed meanwhile.
        for k, s in enumerate(states):
            if s.initialised:
                self.detector.forget_floor(k)           # a new fit, a new bias
            if s.initialised or not s.present:
                self._track_start[k] = frame.timestamp if s.present else None
        warm = self.press_cfg.warmup_s
        conf = np.array([s.confidence * (min(1.0, (frame.timestamp - self._track_start[k]) / warm) if warm > 0 else 1.0)
                         if s.present and self._track_start[k] is not None else 0.0
                         for k, s in enumerate(states)])
        lost = any(s.lost for s in states)
        if self.keyplane is None:
            self._try_placement(frame.timestamp, tips, conf)
        events: list[KeyEvent] = []
        heights = np.full((2, 5), np.nan)
        if self.keyplane is not None:
            touch = self.keyplane.touches(tips)
            heights = touch.height
            observed = np.stack([s.finger_observed for s in states])
            refit = np.stack([s.finger_refit for s in states])
            events = self.detector.update(frame.timestamp, touch.height, touch.key_index, conf, observed=observed,
                                          refit=refit)
        tracking = "lost" if lost else ("ok" if np.any(conf >= self.press_cfg.min_confidence) else "none")
        return PipelineOutput(events=events, tracking=tracking, confidence=conf, fingertips=tips,
                              heights=heights, ms=1000.0 * (time.perf_counter() - t0),
                              placed=self.placed, states=states)

    def _try_placement(self, t: float, tips: np.ndarray, conf: np.ndarray) -> None:
        """Default placement: both hands confident and still for placement_s (see module doc)."""
        c = self.placement_cfg
        if self._plane is None or np.any(conf < c.min_confidence) or not np.isfinite(tips).all():
            self._still_since, self._last_tips = None, None
            return
        if self._last_tips is not None and np.max(np.linalg.norm(tips - self._last_tips, axis=-1)) < c.still_m:
            if self._still_since is None:
                self._still_since = t
            elif t - self._still_since >= c.placement_s:
                cam2plane = make_cam2plane(self._plane)
                plane2layout = default_placement(self._plane, cam2plane, self.layout, tips)
                self.keyplane = KeyPlane(cam2plane, plane2layout, self.layout)
                cfg = facing_the_keyboard(self.tracker_cfg, self.keyplane)
                if cfg is not self.tracker_cfg:
                    self.tracker_cfg = cfg
                    self.tracker.set_directions(cfg.fingers_forward, cfg.desk_up)
        else:
            self._still_since = None
        self._last_tips = tips
