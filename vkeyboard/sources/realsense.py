"""Intel RealSense cameras (SR300/SR305 coded light; D400 series) through pyrealsense2.

`pip install 'vkeyboard[realsense]'` (the PyPI wheels bundle librealsense). A 640x480 z16
depth stream at 30 fps; metres per unit from the device's depth sensor (`get_depth_scale`);
intrinsics from the stream profile; timestamps from the frames (milliseconds, device clock).
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from ..devices import permission_problem
from ..frames import DepthFrame
from .base import CameraSettings, SourceBase
from .errors import SourceDisconnected, SourceError

NO_DEVICE = "no RealSense camera found (is it plugged in? run `vkeyboard devices`)"
NOT_INSTALLED = "realsense: pyrealsense2 is not installed (pip install 'vkeyboard[realsense]')"
BUSY = ("realsense: the camera is busy: another program (another vkeyboard, realsense-viewer?) "
        "is using it; close that program and retry")


def _import_sdk():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        text = str(exc)
        if ".so" in text or "cannot open shared object" in text:   # built from source, lib gone
            raise SourceError(f"realsense: the librealsense runtime library is missing ({text}); "
                              f"reinstall pyrealsense2 or librealsense2") from exc
        raise SourceError(NOT_INSTALLED) from exc
    if not hasattr(rs, "pipeline"):     # a namespace package left by a broken install
        raise SourceError(NOT_INSTALLED)
    return rs


def _first_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _start_error(exc: Exception, settings: CameraSettings) -> SourceError:
    """One line for a failed pipeline.start(): no device, busy, no permission, unsupported mode."""
    msg = _first_line(exc)
    low = msg.lower()
    if "no device connected" in low:
        return SourceError(NO_DEVICE)
    if "busy" in low:
        return SourceError(BUSY)
    hint = permission_problem("realsense")
    if hint:
        return SourceError(f"realsense: cannot open the camera: {hint}")
    if "permission" in low or "access" in low:
        return SourceError("realsense: no permission to open the camera (install "
                           "systemd/60-vkeyboard.rules into /etc/udev/rules.d/, then replug it)")
    if "resolve" in low:
        return SourceError(f"realsense: the camera offers no {settings.width}x{settings.height} z16 "
                           f"depth at {settings.fps} fps ({msg})")
    return SourceError(f"realsense: cannot start the camera ({msg})")


class RealSenseSource(SourceBase):
    """Depth frames from a RealSense camera.

    settings: size, rate and stall timeout. serial: a specific camera; default the first.
    open() raises SourceError with one line (not installed, no camera, no permission, busy);
    iterating raises SourceDisconnected when `wait_for_frames` times out or fails.
    """

    def __init__(self, settings: CameraSettings = CameraSettings(), serial: str | None = None):
        self.settings = settings
        self.serial = serial
        self.name = "realsense"
        self._pipeline = None

    def open(self) -> None:
        self.close()
        rs = _import_sdk()
        s = self.settings
        # 1. Is there a camera at all? (pipeline.start would say "No device connected" too, but
        #    a camera the user may not open is not listed either: say which it is.)
        try:
            ctx = rs.context()
            n_devices = len(ctx.query_devices())
        except RuntimeError as exc:
            raise SourceError(f"realsense: cannot list cameras ({_first_line(exc)})") from exc
        if n_devices == 0:
            hint = permission_problem("realsense")
            raise SourceError(f"realsense: cannot open the camera: {hint}" if hint else NO_DEVICE)
        # 2. Stream depth only, at the requested size and rate.
        pipeline = rs.pipeline(ctx)
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, s.width, s.height, rs.format.z16, s.fps)
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            raise _start_error(exc, s) from exc
        # 3. The device's own depth unit and the stream's intrinsics.
        try:
            device = profile.get_device()
            self.device_name = device.get_info(rs.camera_info.name)
            self.depth_unit_m = float(device.first_depth_sensor().get_depth_scale())
            intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
            self.K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        except RuntimeError as exc:
            pipeline.stop()
            raise SourceError(f"realsense: cannot read the camera's depth scale or intrinsics "
                              f"({_first_line(exc)})") from exc
        self._pipeline = pipeline

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except RuntimeError:                 # already stopped, or the camera is gone
                pass
        self._pipeline = None

    def __iter__(self) -> Iterator[DepthFrame]:
        if self._pipeline is None:
            raise self._not_open()
        pipeline = self._pipeline
        timeout_ms = int(round(self.settings.frame_timeout_s * 1000))
        scale = np.float32(self.depth_unit_m)
        index = 0
        while self._pipeline is pipeline:
            try:
                frames = pipeline.wait_for_frames(timeout_ms)
                depth_frame = frames.get_depth_frame()
                if not depth_frame:
                    continue
                raw = np.asanyarray(depth_frame.get_data()).copy()       # (H, W) uint16
                timestamp = depth_frame.get_timestamp() * 1e-3          # ms -> s, device clock
            except RuntimeError as exc:
                raise SourceDisconnected(f"realsense: no frame from {self.device_name} within "
                                         f"{timeout_ms / 1000:g} s ({_first_line(exc)}); "
                                         f"unplugged or stalled") from exc
            yield DepthFrame(depth=raw.astype(np.float32) * scale, K=self.K, timestamp=timestamp,
                             index=index)
            index += 1
