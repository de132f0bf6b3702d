"""`vkeyboard run`: configuration -> source, keyboard pipeline and sink, handed to the daemon loop.

`KeyboardPipeline` is what the daemon drives. It wraps `Pipeline` with what a live service needs
before it can type:
1. the static reference frame: taken from the source when it has one (a replay, the virtual
   typist), otherwise captured from the first `background_s` of frames, with the user asked to
   keep their hands out of view (nothing is typed meanwhile);
2. the key plane: from the calibration file when one is configured, from the source's ground
   truth for the virtual typist (its desk is "calibrated"), else the pipeline's default
   placement from the desk and the resting hands;
3. `reset()` (reconnect, reload, resume) forgets tracking and key state but keeps the reference
   frame and calibration; a new camera stream with a different image size starts over.
"""
from __future__ import annotations

import logging
import numpy as np

from handfit.tracker import TrackerConfig

from .config import Config, load_config
from .frames import DepthFrame
from .layout import Layout
from .pipeline import Pipeline, PipelineOutput

log = logging.getLogger("vkeyboard.service")


class KeyboardPipeline:
    """The daemon's pipeline (see the module docstring)."""

    def __init__(self, cfg: Config, layout: Layout, background: np.ndarray | None = None,
                 keyplane=None, background_s: float = 1.0):
        self.cfg = cfg
        self.layout = layout
        self.background = background
        self.keyplane = keyplane
        self.background_s = background_s
        self._capture: list[np.ndarray] = []
        self._capture_t0: float | None = None
        self._pipe: Pipeline | None = None

    def _tracker_cfg(self) -> TrackerConfig:
        return TrackerConfig(solver=self.cfg.tracker.solver)

    def reset(self) -> None:
        if self._pipe is not None:
            self._pipe.reset()
        self._capture, self._capture_t0 = [], None

    def release_all(self, t: float):
        return self._pipe.release_all(t) if self._pipe is not None else []

    def process(self, frame: DepthFrame) -> PipelineOutput:
        if self._pipe is not None and self._pipe.background is not None \
                and self._pipe.background.shape != frame.depth.shape:
            log.warning("the camera's image size changed to %s: capturing a new reference frame",
                        frame.depth.shape)
            self._pipe, self.background = None, None
        if self._pipe is None:
            if self.background is None:
                done = self._collect_background(frame)
                if not done:
                    return PipelineOutput(events=[], tracking="none", confidence=np.zeros(2),
                                          fingertips=np.full((2, 5, 3), np.nan), heights=np.full((2, 5), np.nan))
            self._pipe = Pipeline(self.layout, frame.K, background=self.background, keyplane=self.keyplane,
                                  tracker_cfg=self._tracker_cfg(), press_cfg=self.cfg.press)
        out = self._pipe.process(frame)
        if self.keyplane is None and self._pipe.placed:
            self.keyplane = self._pipe.keyplane
            log.info("keyboard placed under the resting hands (no calibration file)")
        return out

    def _collect_background(self, frame: DepthFrame) -> bool:
        if self._capture_t0 is None:
            self._capture_t0 = frame.timestamp
            log.warning("capturing the reference frame: keep your hands out of the camera's view for %.0f s",
                        self.background_s)
        self._capture.append(np.asarray(frame.depth, np.float32))
        if frame.timestamp - self._capture_t0 < self.background_s:
            return False
        stack = np.stack(self._capture)
        stack = np.where(stack > 0, stack, np.nan)
        with np.errstate(all="ignore"):
            bg = np.nanmedian(stack, axis=0)
        self.background = np.nan_to_num(bg, nan=0.0).astype(np.float32)
        self._capture = []
        log.info("reference frame captured from %d frames", len(stack))
        return True


def _calibration_keyplane(cfg: Config, layout: Layout):
    if not cfg.calibration.path:
        return None
    from .plane import KeyPlane, load_calibration

    return KeyPlane.from_calibration(load_calibration(cfg.calibration.path), layout)


def _source_options(cfg: Config) -> dict:
    spec = cfg.source.spec
    if spec.startswith("replay:"):
        return {"fast": cfg.source.fast, "loop": cfg.source.loop}
    if spec == "synthetic":
        return {"fast": cfg.source.fast, "loop": cfg.source.loop}
    return {}


def resolve_source(spec: str) -> str:
    """"auto": the backend of the first connected, supported depth camera (one line if none)."""
    if spec != "auto":
        return spec
    from .devices import list_devices
    from .errors import UserError

    found = list_devices()
    if not found:
        raise UserError("no depth camera connected (run `vkeyboard devices`); to try vkeyboard without one: "
                        "vkeyboard run --source synthetic --sink stdout")
    return found[0].model.backend


def build(cfg: Config):
    """(open_source factory, KeyboardPipeline, layout) for a configuration."""
    from .plane import KeyPlane
    from .sources import opened_source

    layout = Layout.load(cfg.layout.name)
    keyplane = _calibration_keyplane(cfg, layout)
    spec = resolve_source(cfg.source.spec)
    opts = _source_options(cfg)
    # Probe the source once for its reference frame (and, for the virtual typist, its desk).
    probe = opened_source(spec, **opts)
    try:
        background = probe.background_m() if callable(getattr(probe, "background_m", None)) else \
            getattr(probe, "background_m", None)
        gt = getattr(probe, "ground_truth", None)
        if keyplane is None and gt is not None:
            keyplane = KeyPlane.from_ground_truth(gt.plane, gt.layout2cam, layout)
        seq = getattr(probe, "sequence", None)
        if keyplane is None and seq is not None and seq.gt_plane is not None and seq.gt_layout2cam is not None:
            keyplane = KeyPlane.from_ground_truth(seq.gt_plane, seq.gt_layout2cam, layout)
    finally:
        close = getattr(probe, "close", None)
        if close:
            close()
    pipeline = KeyboardPipeline(cfg, layout, background=background, keyplane=keyplane)

    def open_source():
        return opened_source(spec, **opts)

    return open_source, pipeline, layout


def run(config_path: str | None, overrides: dict) -> int:
    from .daemon import DaemonSettings, run_service
    from .sinks import open_sink

    cfg = load_config(config_path, overrides)
    open_source, pipeline, layout = build(cfg)
    codes = tuple(layout.codes)
    sink = open_sink(cfg.sink.spec, layout, cfg)

    def reload():
        new_cfg = load_config(config_path, overrides)       # raises: the old one keeps running
        new_layout = Layout.load(new_cfg.layout.name)
        if tuple(new_layout.codes) != codes and cfg.sink.spec == "uinput":
            log.warning("the new layout has other keys than the virtual keyboard was created with; "
                        "restart the service to apply them")
        keyplane = _calibration_keyplane(new_cfg, new_layout) or pipeline.keyplane
        return KeyboardPipeline(new_cfg, new_layout, background=pipeline.background, keyplane=keyplane)

    settings = DaemonSettings(drop_when_behind=not cfg.source.fast)
    try:
        return run_service(open_source, pipeline, sink, settings=settings, reload=reload,
                           lock_path=cfg.daemon.lock_file, socket_path=cfg.daemon.control_socket)
    finally:
        sink.close()
