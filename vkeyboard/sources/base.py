"""The Source seam: what every depth source offers, and `open_source` to pick one by name.

A source yields `DepthFrame`s (depth (H, W) float32 metres, 0 = no measurement; K (3, 3);
timestamp seconds on the source's clock). Life cycle:

    source = open_source("replay:session.npz", realtime=False)
    with source:                      # open() ... close(); open() again after close() reconnects
        for frame in source:          # ends at the end of a file; raises SourceDisconnected
            ...                       # when a device is unplugged or stalls

A source that cannot start raises `SourceError` with one line: not installed (and the extra to
install), runtime library missing, no device, no permission (and the udev rule), device busy.
"""
from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from typing import Iterator, Protocol, runtime_checkable

import numpy as np

from ..frames import DepthFrame
from .errors import SourceError

SPEC_FORMS = ("replay:FILE", "openni2", "realsense", "synthetic")


@dataclass(frozen=True)
class CameraSettings:
    """What the camera backends ask of the sensor, and when a silent sensor counts as lost.

    width, height: depth image size in pixels. fps: frames per second requested.
    frame_timeout_s: no frame for this long while streaming -> SourceDisconnected (the
    daemon then releases all keys and reconnects); a few frame periods plus USB hiccups.
    """

    width: int = 640
    height: int = 480
    fps: int = 30
    frame_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("width", "height", "fps"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"CameraSettings.{name} must be positive, got {getattr(self, name)}")
        if not self.frame_timeout_s > 0:
            raise ValueError(f"CameraSettings.frame_timeout_s must be positive, got {self.frame_timeout_s}")


@runtime_checkable
class Source(Protocol):
    """A depth source. `K` and `depth_unit_m` are known once open() has returned."""

    name: str
    K: np.ndarray | None

    def open(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Source": ...

    def __exit__(self, *exc_info) -> None: ...

    def __iter__(self) -> Iterator[DepthFrame]: ...


class SourceBase:
    """Shared plumbing: the context manager and the "not open" check."""

    name: str = "source"
    K: np.ndarray | None = None
    depth_unit_m: float | None = None     # metres per raw unit of the device (for recording)
    device_name: str | None = None        # e.g. "Intel RealSense SR305", once open

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __iter__(self) -> Iterator[DepthFrame]:
        raise NotImplementedError

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _not_open(self) -> RuntimeError:
        return RuntimeError(f"{self.name}: call open() (or use `with source:`) before iterating")


def open_source(spec: str, **opts) -> Source:
    """The (not yet opened) source named by `spec`.

    spec: "replay:FILE" (options realtime=True, loop=False, fast=False as the opposite of
    realtime, clock, sleep), "openni2" (settings, uri), "realsense" (settings, serial) or
    "synthetic" (the virtual typist, options as vkeyboard.simulate.SyntheticSource takes).
    Raises ValueError naming the spec (or the option) that is not understood, and SourceError
    if the synthetic source is not available.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"source spec must be one of {', '.join(SPEC_FORMS)}, got {spec!r}")
    spec = spec.strip()
    if spec.startswith("replay:"):
        path = spec[len("replay:"):]
        if not path:
            raise ValueError(f"source spec {spec!r} names no file: use replay:FILE.npz")
        if "fast" in opts:
            fast = opts.pop("fast")
            opts.setdefault("realtime", not fast)
        from .replay import ReplaySource
        return _construct(ReplaySource, spec, opts, path)
    if spec == "openni2":
        from .openni2 import OpenNI2Source
        return _construct(OpenNI2Source, spec, opts)
    if spec == "realsense":
        from .realsense import RealSenseSource
        return _construct(RealSenseSource, spec, opts)
    if spec == "synthetic":
        try:
            simulate = importlib.import_module("vkeyboard.simulate")
        except ModuleNotFoundError as exc:
            if exc.name not in ("vkeyboard.simulate", "vkeyboard"):
                raise                          # a real bug inside the simulator: show it
            raise SourceError("synthetic source not available (this build has no vkeyboard.simulate)") from exc
        factory = getattr(simulate, "SyntheticSource", None)
        if factory is None:
            raise SourceError("synthetic source not available (vkeyboard.simulate has no SyntheticSource)")
        return _construct(factory, spec, opts)
    raise ValueError(f"unknown source {spec!r}: expected one of {', '.join(SPEC_FORMS)}")


def opened_source(spec: str, **opts) -> Source:
    """`open_source(spec, **opts)`, opened: the factory the daemon calls at start and on reconnect.

    A failure to start is the source's one-line SourceError, raised here rather than on the
    first frame.
    """
    source = open_source(spec, **opts)
    source.open()
    return source


def _construct(factory, spec: str, opts: dict, *args):
    """factory(*args, **opts), with an option the backend does not take reported by name."""
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):            # not introspectable: let the call decide
        return factory(*args, **opts)
    accepts_any = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
    if not accepts_any:
        allowed = [n for n, p in signature.parameters.items()
                   if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)][len(args):]
        for name in opts:
            if name not in allowed:
                raise ValueError(f"source {spec!r} has no option {name!r} "
                                 f"(it takes: {', '.join(allowed) or 'none'})")
    return factory(*args, **opts)
