"""Depth sources: replay pacing/looping/end/failure, background capture, source specs, cameras
without a camera, and `vkeyboard record` from a replay."""
from __future__ import annotations

import ctypes
import importlib.util
import io
import sys
import types
import zipfile

import numpy as np
import pytest

from vkeyboard.cli import main
from vkeyboard.frames import DepthFrame
from vkeyboard.sequence import Sequence, read_sequence, write_sequence
from vkeyboard.sources import SourceDisconnected, SourceError, open_source, opened_source
from vkeyboard.sources.background import BackgroundSettings, capture_background
from vkeyboard.sources.replay import ReplaySource

T, H, W = 10, 6, 8
PERIOD = 1 / 30


class FakeClock:
    """Monotonic seconds that move only when slept on (or when the test says so)."""

    def __init__(self, start: float = 100.0):
        self.now = start
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds > 0
        self.sleeps.append(seconds)
        self.now += seconds


@pytest.fixture
def seq_file(tmp_path, rng):
    # Irregular spacing: pacing must follow the file's timestamps, not a nominal rate.
    timestamps = 5.0 + np.cumsum(np.r_[0.0, PERIOD + rng.uniform(-0.005, 0.005, T - 1)])
    depth = rng.integers(3000, 5000, size=(T, H, W), dtype=np.uint16)
    path = tmp_path / "seq.npz"
    write_sequence(path, Sequence(
        depth_raw=depth, depth_unit_m=1e-4, K=np.array([[100.0, 0, 4], [0, 100.0, 3], [0, 0, 1]]),
        timestamps=timestamps, background_raw=np.full((H, W), 5000, np.uint16),
        meta={"device": "Intel RealSense SR305"}))
    return path, depth, timestamps


def test_replay_yields_frames_at_their_timestamps(seq_file):
    path, depth, timestamps = seq_file
    clock = FakeClock()
    yielded_at, frames = [], []
    with ReplaySource(path, clock=clock, sleep=clock.sleep) as source:
        assert source.K[0, 0] == 100.0 and source.depth_unit_m == pytest.approx(1e-4)
        for frame in source:
            yielded_at.append(clock.now)
            frames.append(frame)
            clock.now += 0.004                          # the consumer takes a little time
    np.testing.assert_allclose(np.array(yielded_at) - yielded_at[0], timestamps - timestamps[0], atol=1e-9)
    assert [f.timestamp for f in frames] == pytest.approx(list(timestamps))
    assert [f.index for f in frames] == list(range(T))
    np.testing.assert_allclose(frames[4].depth, depth[4] * 1e-4, rtol=1e-6)
    assert frames[4].depth.dtype == np.float32


def test_replay_behind_schedule_does_not_sleep_or_drop(seq_file):
    path, _, _ = seq_file
    clock = FakeClock()
    with ReplaySource(path, clock=clock, sleep=clock.sleep) as source:
        count = 0
        for _ in source:
            clock.now += 0.1                            # a consumer slower than 30 fps
            count += 1
    assert count == T and clock.sleeps == []


def test_replay_fast_never_waits(seq_file):
    path, _, timestamps = seq_file
    clock = FakeClock()
    source = open_source(f"replay:{path}", fast=True, clock=clock, sleep=clock.sleep)
    with source:
        frames = list(source)
    assert len(frames) == T and clock.sleeps == []
    assert [f.timestamp for f in frames] == pytest.approx(list(timestamps))


def test_replay_loops_with_increasing_timestamps(seq_file):
    path, depth, timestamps = seq_file
    with ReplaySource(path, realtime=False, loop=True) as source:
        frames = []
        for frame in source:
            frames.append(frame)
            if len(frames) == 2 * T + 3:
                break
    stamps = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(stamps) > 0)
    gap = stamps[T] - stamps[T - 1]                    # the loop seam: about one frame period
    assert 0.5 * PERIOD < gap < 1.5 * PERIOD
    np.testing.assert_array_equal(frames[T].depth, frames[0].depth)
    np.testing.assert_array_equal(frames[2 * T + 2].depth, frames[2].depth)
    assert [f.index for f in frames] == list(range(2 * T + 3))


def test_replay_end_of_file_ends_iteration_and_can_restart(seq_file):
    path, _, _ = seq_file
    source = ReplaySource(path, realtime=False)
    with pytest.raises(RuntimeError, match="open"):
        next(iter(source))
    with source:
        assert len(list(source)) == T
        assert len(list(source)) == T                   # a new iteration starts again
        np.testing.assert_allclose(source.background_m(), np.full((H, W), 0.5), rtol=1e-6)
        assert source.device_name == "Intel RealSense SR305"


def write_truncated_file(path, claimed_frames: int, present_frames: int) -> None:
    """A file whose depth header claims more frames than the member holds (a crashed writer)."""
    frame = np.arange(H * W, dtype="<u2").reshape(H, W)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<u2", "fortran_order": False,
                                                  "shape": (claimed_frames, H, W)})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("depth.npy", header.getvalue() + frame.tobytes() * present_frames)
        for key, value in (("depth_unit_m", np.array(0.001)), ("K", np.eye(3) * [100, 100, 1]),
                           ("timestamps", np.arange(claimed_frames) * PERIOD)):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, value)
            zf.writestr(f"{key}.npy", buf.getvalue())


def test_replay_of_truncated_member_disconnects_mid_stream(tmp_path):
    path = tmp_path / "truncated.npz"
    write_truncated_file(path, claimed_frames=10, present_frames=4)
    got = []
    with ReplaySource(path, realtime=False) as source:
        with pytest.raises(SourceDisconnected) as info:
            for frame in source:
                got.append(frame)
    assert len(got) == 4
    message = str(info.value)
    assert "\n" not in message and str(path) in message and "frame 4 of 10" in message


def test_replay_of_corrupt_member_disconnects(tmp_path, rng):
    from test_sequence import corrupt_depth_member
    # Big enough that the damage sits far from the header, as in a real recording.
    n = 40
    path = tmp_path / "corrupt.npz"
    write_sequence(path, Sequence(depth_raw=rng.integers(0, 5000, size=(n, 60, 80), dtype=np.uint16),
                                  depth_unit_m=1e-3, K=np.eye(3), timestamps=np.arange(n) * PERIOD))
    corrupt_depth_member(path)
    got = []
    with ReplaySource(path, realtime=False) as source:
        with pytest.raises(SourceDisconnected, match="damaged") as info:
            for frame in source:
                got.append(frame)
    assert 0 < len(got) < n and "\n" not in str(info.value)


def test_replay_of_missing_or_broken_file_fails_to_open(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        ReplaySource(tmp_path / "nope.npz").open()
    broken = tmp_path / "broken.npz"
    np.savez(broken, depth=np.ones((2, 3, 4), np.uint16))
    with pytest.raises(SourceError, match=r"'depth_unit_m' is missing"):
        opened_source(f"replay:{broken}")


# --- background --------------------------------------------------------------------------


def frames_from(depths, period=PERIOD, t0=0.0):
    for i, d in enumerate(depths):
        yield DepthFrame(depth=np.asarray(d, np.float32), K=np.eye(3), timestamp=t0 + i * period, index=i)


def test_background_is_median_of_measured_samples(rng):
    n = 30
    truth = rng.uniform(0.4, 0.6, size=(H, W)).astype(np.float32)
    depths = np.repeat(truth[None], n, axis=0) + rng.normal(0, 0.001, (n, H, W)).astype(np.float32)
    depths[:, 0, 0] = 0.0                               # never measured
    depths[: n // 3, 1, 1] = 0.0                        # dropouts in a third of the frames
    depths[:, 2, 2] = 0.0
    depths[:5, 2, 2] = 0.5                              # measured in only 5 of 30 frames: flicker
    depths[n // 2, 3, 3] = 9.0                          # one outlier does not move a median
    background = capture_background(frames_from(depths), seconds=1.0)
    assert background.shape == (H, W) and background.dtype == np.float32
    assert background[0, 0] == 0.0 and background[2, 2] == 0.0
    assert background[1, 1] == pytest.approx(truth[1, 1], abs=0.002)   # zeros did not pull it down
    assert background[3, 3] == pytest.approx(truth[3, 3], abs=0.002)
    np.testing.assert_allclose(background[4:], truth[4:], atol=0.002)


def test_background_takes_one_second_and_leaves_the_rest(rng):
    depths = np.full((90, H, W), 0.5, np.float32)
    frames = frames_from(depths)
    fractions = []
    capture_background(frames, seconds=1.0, progress=fractions.append)
    assert len(fractions) == 30                         # 30 frames = 1 s at 30 fps
    assert fractions[-1] == 1.0 and fractions == sorted(fractions)
    assert next(frames).index == 30                     # the iterator goes on from there


def test_background_errors():
    with pytest.raises(ValueError, match="seconds"):
        capture_background(iter([]), seconds=0)
    with pytest.raises(SourceError, match="no frames"):
        capture_background(iter([]))
    with pytest.raises(ValueError, match="min_valid_fraction"):
        BackgroundSettings(min_valid_fraction=0)


# --- source specs --------------------------------------------------------------------------


def test_open_source_parses_specs(seq_file):
    path, _, _ = seq_file
    replay = open_source(f"replay:{path}", loop=True)
    assert isinstance(replay, ReplaySource) and replay.loop and replay.realtime
    assert open_source("openni2").name == "openni2"
    assert open_source("realsense").name == "realsense"


@pytest.mark.parametrize("spec", ["kinect", "", "replay:", "REPLAY:x.npz"])
def test_unknown_spec_names_it_and_the_allowed_forms(spec):
    with pytest.raises(ValueError) as info:
        open_source(spec)
    message = str(info.value)
    assert repr(spec) in message
    if spec.strip() != "replay:":
        assert "replay:FILE, openni2, realsense, synthetic" in message


def test_unknown_option_is_named(seq_file):
    path, _, _ = seq_file
    with pytest.raises(ValueError, match=r"no option 'speed'.*realtime"):
        open_source(f"replay:{path}", speed=2)


def test_synthetic_source_absent(monkeypatch):
    monkeypatch.setitem(sys.modules, "vkeyboard.simulate", None)   # as if the module did not exist
    with pytest.raises(SourceError, match="synthetic source not available"):
        open_source("synthetic")


# --- cameras, with no camera connected -------------------------------------------------------


def one_line_source_error(spec: str) -> str:
    with pytest.raises(SourceError) as info:
        opened_source(spec)
    message = str(info.value)
    assert message and "\n" not in message and "Traceback" not in message
    return message


@pytest.mark.parametrize("spec, module, extra", [("openni2", "openni", "openni"),
                                                 ("realsense", "pyrealsense2", "realsense")])
def test_sdk_not_installed_says_which_extra(monkeypatch, spec, module, extra):
    monkeypatch.setitem(sys.modules, module, None)
    assert f"pip install 'vkeyboard[{extra}]'" in one_line_source_error(spec)


def test_openni2_without_camera_fails_in_one_line():
    if importlib.util.find_spec("openni") is None:
        pytest.skip("the openni bindings are not installed (pip install 'vkeyboard[openni]')")
    message = one_line_source_error("openni2")
    from vkeyboard.sources import openni2
    if "runtime library" in message:
        assert "apt install libopenni2-0" in message
        pytest.skip("libopenni2-0 is not installed: checked the runtime-missing message only")
    assert message in (openni2.NO_DEVICE, openni2.BUSY) or "cannot open the camera" in message


def test_realsense_without_camera_fails_in_one_line():
    if importlib.util.find_spec("pyrealsense2") is None:
        pytest.skip("pyrealsense2 is not installed (pip install 'vkeyboard[realsense]')")
    message = one_line_source_error("realsense")
    assert message == "no RealSense camera found (is it plugged in? run `vkeyboard devices`)" or \
        "cannot open the camera" in message


def test_fov_intrinsics():
    from vkeyboard.sources.openni2 import intrinsics_from_fov
    K = intrinsics_from_fov(640, 480, np.deg2rad(58.0), np.deg2rad(45.0))
    assert K[0, 0] == pytest.approx(320 / np.tan(np.deg2rad(29.0)))
    assert (K[0, 2], K[1, 2]) == (320, 240)
    with pytest.raises(ValueError, match="hfov_rad"):
        intrinsics_from_fov(640, 480, 0.0, 1.0)


# --- vkeyboard record ----------------------------------------------------------------------


@pytest.fixture
def regular_file(tmp_path, rng):
    """A replay at exactly 30 fps, so that 0.1 s is exactly 3 frames."""
    depth = rng.integers(3000, 5000, size=(T, H, W), dtype=np.uint16)
    timestamps = 5.0 + np.arange(T) * PERIOD
    path = tmp_path / "regular.npz"
    write_sequence(path, Sequence(depth_raw=depth, depth_unit_m=1e-4, K=np.eye(3) * [100, 100, 1],
                                  timestamps=timestamps, meta={"device": "Intel RealSense SR305"}))
    return path, depth, timestamps


def test_record_from_replay_writes_a_sequence(tmp_path, regular_file, capsys):
    path, depth, timestamps = regular_file
    out = tmp_path / "rec.npz"
    args = ["record", "--source", f"replay:{path}", "--seconds", "0.1", "--background-seconds", "0.1",
            "--out", str(out), "--text", "hello world", "--fast"]
    assert main(args) == 0
    rec = read_sequence(out)
    # Background from frames 0-2 (0.1 s at 30 fps), then 3 frames of recording.
    assert len(rec) == 3
    np.testing.assert_array_equal(rec.depth_raw, depth[3:6])
    np.testing.assert_allclose(rec.timestamps, timestamps[3:6] - timestamps[3], atol=1e-9)
    np.testing.assert_array_equal(rec.background_raw, np.median(depth[:3], axis=0).round())
    assert rec.text == "hello world" and rec.gt_pose is None and rec.gt_events is None
    assert rec.meta["source"] == f"replay:{path}" and rec.meta["device"] == "Intel RealSense SR305"
    assert "recorded_at" in rec.meta and rec.depth_unit_m == pytest.approx(1e-4)
    captured = capsys.readouterr()
    assert f"wrote {out}: 3 frames" in captured.out
    assert "hello world" in captured.err                # the phrase to type is shown
    # 2. An existing file is not replaced without --force.
    before = out.read_bytes()
    assert main(args[:-1] + ["--text", "other"]) == 2
    assert "pass --force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(args + ["--force"]) == 0


def test_record_short_source_keeps_what_it_got(tmp_path, regular_file, capsys):
    path, _, _ = regular_file
    out = tmp_path / "short.npz"
    assert main(["record", "--source", f"replay:{path}", "--seconds", "5", "--background-seconds", "0.1",
                 "--out", str(out), "--fast"]) == 0
    assert len(read_sequence(out)) == T - 3
    assert "ended after" in capsys.readouterr().err


def test_record_refuses_bad_arguments_before_recording(tmp_path, capsys):
    assert main(["record", "--source", "openni2", "--seconds", "0", "--out", str(tmp_path / "a.npz")]) == 2
    assert "--seconds must be positive" in capsys.readouterr().err
    assert main(["record", "--source", "openni2", "--seconds", "1", "--out", str(tmp_path / "a.txt")]) == 2
    assert ".npz" in capsys.readouterr().err
    assert main(["record", "--source", "kinect", "--seconds", "1", "--out", str(tmp_path / "a.npz")]) == 2
    assert "unknown source 'kinect'" in capsys.readouterr().err


# --- camera glue, against small stand-ins of the SDKs (no camera here) -----------------------
# The real libraries are exercised above (no camera -> one line); these check what happens once
# frames flow: unit conversion, intrinsics, device timestamps, stalls -> SourceDisconnected.


class FakeRealSense:
    """Just enough of pyrealsense2 for RealSenseSource: n_frames frames, then a timeout."""

    def __init__(self, n_frames=3, start_error=None, n_devices=1):
        self.n_frames, self.start_error, self.n_devices = n_frames, start_error, n_devices
        self.stopped = False
        self.enabled = None
        fake = self
        mod = types.ModuleType("pyrealsense2")
        mod.stream = types.SimpleNamespace(depth="depth")
        mod.format = types.SimpleNamespace(z16="z16")
        mod.camera_info = types.SimpleNamespace(name="name")

        class context:
            def query_devices(self):
                return [object()] * fake.n_devices

        class config:
            def enable_stream(self, *args):
                fake.enabled = args

            def enable_device(self, serial):
                pass

        class Frame:
            def __init__(self, i):
                self.i = i

            def __bool__(self):
                return True

            def get_data(self):
                return np.full((480, 640), 1000 + self.i, np.uint16)

            def get_timestamp(self):
                return 1.5e6 + self.i * 33.3          # ms on the device clock

        class pipeline:
            def __init__(self, ctx):
                self.sent = 0

            def start(self, cfg):
                if fake.start_error:
                    raise RuntimeError(fake.start_error)
                intr = types.SimpleNamespace(fx=476.0, fy=476.5, ppx=313.7, ppy=242.8)
                device = types.SimpleNamespace(
                    get_info=lambda what: "Intel RealSense SR305",
                    first_depth_sensor=lambda: types.SimpleNamespace(get_depth_scale=lambda: 0.000125))
                stream = types.SimpleNamespace(
                    as_video_stream_profile=lambda: types.SimpleNamespace(get_intrinsics=lambda: intr))
                return types.SimpleNamespace(get_device=lambda: device, get_stream=lambda s: stream)

            def wait_for_frames(self, timeout_ms):
                if self.sent >= fake.n_frames:
                    raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
                self.sent += 1
                return types.SimpleNamespace(get_depth_frame=lambda i=self.sent - 1: Frame(i))

            def stop(self):
                fake.stopped = True

        mod.context, mod.config, mod.pipeline = context, config, pipeline
        self.module = mod


def test_realsense_frames_units_intrinsics_and_stall(monkeypatch):
    fake = FakeRealSense(n_frames=3)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake.module)
    source = opened_source("realsense")
    assert fake.enabled == ("depth", 640, 480, "z16", 30)
    assert source.device_name == "Intel RealSense SR305" and source.depth_unit_m == 0.000125
    np.testing.assert_allclose(source.K, [[476.0, 0, 313.7], [0, 476.5, 242.8], [0, 0, 1]])
    got = []
    with pytest.raises(SourceDisconnected, match="no frame from Intel RealSense SR305 within 2 s"):
        for frame in source:
            got.append(frame)
    assert len(got) == 3
    assert got[1].depth[0, 0] == pytest.approx(1001 * 0.000125) and got[1].depth.dtype == np.float32
    assert got[1].timestamp - got[0].timestamp == pytest.approx(0.0333)
    source.close()
    assert fake.stopped


@pytest.mark.parametrize("error, expected", [
    ("No device connected", "no RealSense camera found"),
    ("xioctl(VIDIOC_S_FMT) failed, errno=16 Last Error: Device or resource busy", "busy"),
    ("Couldn't resolve requests", "offers no 640x480 z16 depth at 30 fps"),
])
def test_realsense_start_errors_are_one_line(monkeypatch, error, expected):
    monkeypatch.setitem(sys.modules, "pyrealsense2", FakeRealSense(start_error=error).module)
    assert expected in one_line_source_error("realsense")


def fake_openni(n_frames=2, uris=("1d27/0601@1/4",), open_error=None, formats=("1_MM",)):
    """Modules `openni`, `openni.openni2`, `openni._openni2`, `openni.utils` as RealSense above."""
    utils = types.ModuleType("openni.utils")

    class OpenNIError(Exception):
        pass

    utils.OpenNIError, utils.InitializationError = OpenNIError, type("InitializationError", (Exception,), {})
    c_api = types.ModuleType("openni._openni2")
    c_api._the_dll = True                               # "already loaded"
    oni = types.ModuleType("openni.openni2")
    oni.PIXEL_FORMAT_DEPTH_1_MM, oni.PIXEL_FORMAT_DEPTH_100_UM, oni.SENSOR_DEPTH = "1_MM", "100_UM", "depth"
    state = {"initialized": False, "closed": []}
    oni.is_initialized = lambda: state["initialized"]
    oni.initialize = lambda *a: state.update(initialized=True)
    modes = [types.SimpleNamespace(resolutionX=640, resolutionY=480, fps=30, pixelFormat=f) for f in formats]
    modes.append(types.SimpleNamespace(resolutionX=320, resolutionY=240, fps=60, pixelFormat="1_MM"))

    class Frame:
        def __init__(self, i):
            self.i, self.width, self.height, self.stride = i, 640, 480, 1280
            self.timestamp = 10_000_000 + i * 33_367       # microseconds, device clock
            self._buf = (ctypes.c_uint16 * (640 * 480))()
            np.ctypeslib.as_array(self._buf)[:] = 500 + i

        def get_buffer_as_uint16(self):
            return self._buf

        def close(self):
            pass

    class Stream:
        def __init__(self):
            self.mode, self.sent = None, 0

        def set_video_mode(self, mode):
            self.mode = mode

        def get_video_mode(self):
            return self.mode

        def set_mirroring_enabled(self, on):
            raise OpenNIError("not supported")          # must be tolerated

        def get_horizontal_fov(self):
            return np.deg2rad(58.0)

        def get_vertical_fov(self):
            return np.deg2rad(45.0)

        def start(self):
            pass

        def read_frame(self):
            self.sent += 1
            return Frame(self.sent - 1)

        def close(self):
            state["closed"].append("stream")

    class Device:
        def __init__(self, uri):
            if open_error:
                raise OpenNIError("ONI_STATUS_ERROR", open_error.encode(), None)

        @staticmethod
        def enumerate_uris():
            return list(uris)

        def get_device_info(self):
            return types.SimpleNamespace(vendor=b"PrimeSense", name=b"PS1080")

        def get_sensor_info(self, sensor):
            return types.SimpleNamespace(videoModes=modes)

        def create_depth_stream(self):
            self.stream = Stream()
            state["stream"] = self.stream
            return self.stream

        def close(self):
            state["closed"].append("device")

    def wait_for_any_stream(streams, timeout=None):
        return streams[0] if streams[0].sent < n_frames else None

    oni.Device, oni.wait_for_any_stream = Device, wait_for_any_stream
    package = types.ModuleType("openni")
    package.openni2, package._openni2, package.utils = oni, c_api, utils
    modules = {"openni": package, "openni.openni2": oni, "openni._openni2": c_api, "openni.utils": utils}
    return modules, state


def install(monkeypatch, modules):
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)


@pytest.mark.parametrize("formats, unit", [(("100_UM", "1_MM"), 1e-3), (("100_UM",), 1e-4)])
def test_openni2_frames_units_intrinsics_and_stall(monkeypatch, formats, unit):
    modules, state = fake_openni(n_frames=2, formats=formats)
    install(monkeypatch, modules)
    source = opened_source("openni2")
    assert source.device_name == "PrimeSense PS1080" and source.depth_unit_m == unit
    assert state["stream"].mode.resolutionX == 640 and state["stream"].mode.fps == 30
    assert source.K[0, 0] == pytest.approx(320 / np.tan(np.deg2rad(29.0)))
    got = []
    with pytest.raises(SourceDisconnected, match="no frame from PrimeSense PS1080 for 2 s"):
        for frame in source:
            got.append(frame)
    assert len(got) == 2 and got[1].depth.shape == (480, 640)
    assert got[1].depth[5, 5] == pytest.approx(501 * unit)
    assert got[1].timestamp - got[0].timestamp == pytest.approx(0.033367)
    source.close()
    assert state["closed"] == ["stream", "device"]


@pytest.mark.parametrize("kwargs, expected", [
    (dict(uris=()), "no OpenNI2 depth camera found"),
    (dict(open_error='Could not open "1d27/0601@1/4": Failed to open the USB device!'), "no permission"),
    (dict(open_error="Device is busy"), "busy"),
    (dict(formats=("SHIFT_9_2",)), "offers no 640x480 depth at 30 fps"),
])
def test_openni2_open_errors_are_one_line(monkeypatch, kwargs, expected):
    modules, _ = fake_openni(**kwargs)
    install(monkeypatch, modules)
    assert expected in one_line_source_error("openni2")
