"""OpenNI2 depth cameras (PrimeSense Carmine, Asus Xtion, Kinect v1, Orbbec Astra).

Through the `openni` Python bindings (`pip install 'vkeyboard[openni]'`) and the OpenNI2
runtime (Debian: `apt install libopenni2-0`, which ships libOpenNI2.so.0 and the PS1080
driver). A 640x480 depth stream at 30 fps; depth in the device's own unit (1 mm or 100 um per
the stream's pixel format) converted to metres; intrinsics from the stream's field of view;
timestamps from the device clock (microseconds).
"""
from __future__ import annotations

import ctypes.util
import math
import os
import sysconfig
from typing import Iterator

import numpy as np

from ..devices import permission_problem
from ..frames import DepthFrame
from .base import CameraSettings, SourceBase
from .errors import SourceDisconnected, SourceError

NO_DEVICE = "openni2: no OpenNI2 depth camera found (is it plugged in? run `vkeyboard devices`)"
NOT_INSTALLED = "openni2: the OpenNI2 Python bindings are not installed (pip install 'vkeyboard[openni]')"
NO_RUNTIME = ("openni2: the OpenNI2 runtime library libOpenNI2.so is missing "
              "(sudo apt install libopenni2-0, or set OPENNI2_REDIST64 to its folder)")
BUSY = ("openni2: the camera is busy: another program (another vkeyboard?) is using it; "
        "close that program and retry")


def _import_bindings():
    try:
        from openni import openni2
    except ImportError as exc:
        raise SourceError(NOT_INSTALLED) from exc
    return openni2


def _library_candidates() -> list[str]:
    """Where libOpenNI2 may be: the SDK's variables, the bindings' folders, Debian's multiarch path.

    The bindings look only for "libOpenNI2.so" (the -dev symlink); Debian's runtime package
    ships "libOpenNI2.so.0", so we load it ourselves.
    """
    dirs = [os.environ[v] for v in ("OPENNI2_REDIST64", "OPENNI2_REDIST") if os.environ.get(v)]
    multiarch = sysconfig.get_config_var("MULTIARCH") or ""
    dirs += [f"/usr/lib/{multiarch}" if multiarch else "", "/usr/lib", "/usr/local/lib", "/lib"]
    names = []
    for d in filter(None, dirs):
        names += [os.path.join(d, "libOpenNI2.so"), os.path.join(d, "libOpenNI2.so.0")]
    found = ctypes.util.find_library("OpenNI2")      # via the ld cache, e.g. "libOpenNI2.so.0"
    if found:
        names.append(found)
    # A bare name (from the ld cache) is resolved by the loader; a path must exist.
    return [n for n in dict.fromkeys(names) if not os.path.isabs(n) or os.path.exists(n)]


def _start_runtime(openni2) -> None:
    """Load libOpenNI2 and initialise it once per process (reconnects reuse it)."""
    if openni2.is_initialized():
        return
    from openni import _openni2 as c_api
    from openni.utils import InitializationError, OpenNIError
    if not getattr(c_api, "_the_dll", None):
        for candidate in _library_candidates():
            try:
                c_api.load_dll(candidate)
            except OSError:
                continue
            # initialize() then skips its own search (which knows only "libOpenNI2.so").
            openni2.loaded_dll_directory = os.path.dirname(candidate) or "."
            break
        else:
            raise SourceError(NO_RUNTIME)
    try:
        openni2.initialize()
    except (InitializationError, OpenNIError) as exc:
        raise SourceError(f"openni2: the OpenNI2 runtime failed to start ({_message(exc)}); "
                          f"reinstall libopenni2-0") from exc


def _message(exc: Exception) -> str:
    """The bindings' OpenNIError carries (status, message bytes, logfile): the message, one line."""
    parts = [a.decode(errors="replace") if isinstance(a, bytes) else str(a)
             for a in getattr(exc, "args", ()) if a is not None]
    text = parts[1] if len(parts) > 1 else (parts[0] if parts else type(exc).__name__)
    return " ".join(text.split())


def _open_error(exc: Exception) -> SourceError:
    """One line for a failed oniDeviceOpen: no device, busy, no permission, or the SDK's words."""
    msg = _message(exc)
    low = msg.lower()
    if "no devices found" in low or "no device" in low:
        return SourceError(NO_DEVICE)
    if "busy" in low or "already" in low:
        return SourceError(BUSY)
    hint = permission_problem("openni2")
    if hint:
        return SourceError(f"openni2: cannot open the camera: {hint}")
    if "failed to open the usb device" in low or "permission" in low or "access" in low:
        return SourceError("openni2: no permission to open the camera (install "
                           "systemd/60-vkeyboard.rules into /etc/udev/rules.d/, then replug it), "
                           "or it is busy in another program")
    return SourceError(f"openni2: cannot open the camera ({msg})")


def intrinsics_from_fov(width: int, height: int, hfov_rad: float, vfov_rad: float) -> np.ndarray:
    """(3, 3) float64 pinhole K from the image size and the fields of view (radians).

    fx = (W / 2) / tan(hfov / 2), likewise fy; the principal point at (W / 2, H / 2), which is
    where OpenNI's own depth-to-world conversion puts the optical axis.
    """
    if not (0 < hfov_rad < math.pi and 0 < vfov_rad < math.pi):
        raise ValueError(f"hfov_rad and vfov_rad must be in (0, pi), got {hfov_rad}, {vfov_rad}")
    fx = (width / 2.0) / math.tan(hfov_rad / 2.0)
    fy = (height / 2.0) / math.tan(vfov_rad / 2.0)
    return np.array([[fx, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


class OpenNI2Source(SourceBase):
    """Depth frames from an OpenNI2 camera.

    settings: size, rate and stall timeout. uri: a specific device (OpenNI URI such as
    "1d27/0601@3/2"); default the first one. open() raises SourceError with one line when the
    SDK, the runtime, the device or the permission is missing; iterating raises
    SourceDisconnected when no frame arrives within settings.frame_timeout_s.
    """

    def __init__(self, settings: CameraSettings = CameraSettings(), uri: str | None = None):
        self.settings = settings
        self.uri = uri
        self.name = "openni2"
        self._openni2 = None
        self._device = None
        self._stream = None

    def open(self) -> None:
        self.close()
        openni2 = _import_bindings()
        _start_runtime(openni2)
        from openni.utils import OpenNIError
        # 1. The device: none listed is "no device"; a listed one that fails to open is explained.
        try:
            if self.uri is None and not openni2.Device.enumerate_uris():
                hint = permission_problem("openni2")
                raise SourceError(f"openni2: cannot open the camera: {hint}" if hint else NO_DEVICE)
            device = openni2.Device(self.uri.encode() if self.uri else None)
        except OpenNIError as exc:
            raise _open_error(exc) from exc
        try:
            self._start_stream(openni2, device)
        except OpenNIError as exc:
            device.close()
            raise SourceError(f"openni2: cannot start the depth stream ({_message(exc)})") from exc
        except BaseException:
            device.close()
            raise
        self._openni2 = openni2
        self._device = device

    def _start_stream(self, openni2, device) -> None:
        s = self.settings
        info = device.get_device_info()
        self.device_name = " ".join(
            p.decode(errors="replace").strip() for p in (info.vendor, info.name) if p) or "OpenNI2 camera"
        stream = device.create_depth_stream()
        if stream is None:
            raise SourceError(f"openni2: {self.device_name} has no depth sensor")
        # 1. Pick the requested size and rate in a metric pixel format (1 mm preferred: every
        #    PS1080-class device offers it; 100 um where that is the only one).
        units = {openni2.PIXEL_FORMAT_DEPTH_1_MM: 1e-3, openni2.PIXEL_FORMAT_DEPTH_100_UM: 1e-4}
        modes = device.get_sensor_info(openni2.SENSOR_DEPTH).videoModes
        wanted = [m for m in modes if (m.resolutionX, m.resolutionY, m.fps) == (s.width, s.height, s.fps)]
        chosen = next((m for fmt in units for m in wanted if m.pixelFormat == fmt), None)
        if chosen is None:
            offered = ", ".join(sorted({f"{m.resolutionX}x{m.resolutionY}@{m.fps}" for m in modes}))
            stream.close()
            raise SourceError(f"openni2: {self.device_name} offers no {s.width}x{s.height} depth at "
                              f"{s.fps} fps in millimetres (it offers {offered or 'nothing'})")
        stream.set_video_mode(chosen)
        try:
            stream.set_mirroring_enabled(False)   # keep the true camera geometry for fitting
        except Exception:                       # not every driver supports the property
            pass
        # 2. The unit actually in force, and intrinsics from the stream's field of view.
        self.depth_unit_m = units.get(stream.get_video_mode().pixelFormat, units[chosen.pixelFormat])
        self.K = intrinsics_from_fov(s.width, s.height, stream.get_horizontal_fov(),
                                     stream.get_vertical_fov())
        stream.start()
        self._stream = stream

    def close(self) -> None:
        for handle in (self._stream, self._device):
            if handle is not None:
                try:
                    handle.close()
                except Exception:               # an unplugged device fails to close: it is gone
                    pass
        self._stream = None
        self._device = None

    def __iter__(self) -> Iterator[DepthFrame]:
        if self._stream is None:
            raise self._not_open()
        from openni.utils import OpenNIError
        openni2, stream, timeout = self._openni2, self._stream, self.settings.frame_timeout_s
        index = 0
        while self._stream is stream:
            try:
                ready = openni2.wait_for_any_stream([stream], timeout=timeout)
                if ready is None:
                    raise SourceDisconnected(f"openni2: no frame from {self.device_name} for "
                                             f"{timeout:g} s (unplugged or stalled)")
                frame = stream.read_frame()
                try:
                    raw = np.ctypeslib.as_array(frame.get_buffer_as_uint16())
                    height, width = frame.height, frame.width
                    stride = frame.stride // 2 if frame.stride else width
                    raw = raw[: height * stride].reshape(height, stride)[:, :width].copy()
                    timestamp = frame.timestamp * 1e-6       # device clock, microseconds
                finally:
                    frame.close()
            except OpenNIError as exc:
                raise SourceDisconnected(f"openni2: {self.device_name} stopped streaming "
                                         f"({_message(exc)})") from exc
            depth = raw.astype(np.float32) * np.float32(self.depth_unit_m)
            yield DepthFrame(depth=depth, K=self.K, timestamp=timestamp, index=index)
            index += 1
