"""The frame loop: every stop path releases the keys; corrupt frames never reach the pipeline.

Fakes: a scripted pipeline (what it "detects" at which frame index), a recording sink with
the Sink contract (down/up/release_all), generator sources. The loop itself, its reader
thread, the signal handlers, the notify socket and the control socket are the real ones.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from vkeyboard.control import ControlServer, client_command
from vkeyboard.daemon import (DaemonSettings, DaemonState, PipelineOutput, frame_is_valid,
                              read_output, run_daemon, run_service)
from vkeyboard.errors import UserError
from vkeyboard.events import KeyEvent
from vkeyboard.frames import DepthFrame
from vkeyboard.lock import InstanceLock
from vkeyboard.notify import Notifier
from vkeyboard.sources.errors import SourceDisconnected, SourceError

K = np.array([[500.0, 0, 3], [0, 500.0, 2], [0, 0, 1]])
SHAPE = (4, 6)


def make_frame(index: int, depth: np.ndarray | None = None, fps: float = 30.0) -> DepthFrame:
    if depth is None:
        depth = np.full(SHAPE, 0.5, np.float32)
        depth[0, 0] = 0.0  # holes are normal
    return DepthFrame(depth=depth, K=K, timestamp=index / fps, index=index)


def frames(indices, **kw):
    for i in indices:
        yield make_frame(i, **kw)


def forever(start: int = 0):
    i = start
    while True:
        yield make_frame(i)
        i += 1


class RecordingSink:
    """A fake with the sink contract: `log` holds ("down"|"up", code, t) and ("release_all",)."""

    def __init__(self):
        self.log: list[tuple] = []
        self.held: dict[str, float] = {}
        self.max_hold_checks: list[float] = []

    def emit(self, event: KeyEvent) -> None:
        if event.down and event.code not in self.held:
            self.held[event.code] = event.timestamp
            self.log.append(("down", event.code, event.timestamp))
        elif not event.down and event.code in self.held:
            del self.held[event.code]
            self.log.append(("up", event.code, event.timestamp))

    def release_all(self, timestamp: float | None = None) -> None:
        for code in reversed(list(self.held)):
            self.log.append(("up", code, timestamp))
        self.held.clear()
        self.log.append(("release_all",))

    def check_max_hold(self, now: float) -> tuple:
        self.max_hold_checks.append(now)
        return ()

    def downs(self) -> list[str]:
        return [entry[1] for entry in self.log if entry[0] == "down"]


def down(code: str):
    return lambda frame: PipelineOutput([KeyEvent(code, True, frame.timestamp)], "ok", 0.9)


def up(code: str):
    return lambda frame: PipelineOutput([KeyEvent(code, False, frame.timestamp)], "ok", 0.9)


class ScriptedPipeline:
    """process() returns script[frame.index](frame) (default: tracking ok, no events)."""

    def __init__(self, script=None, default=None):
        self.script = dict(script or {})
        self.default = default
        self.seen: list[int] = []
        self.resets = 0

    def process(self, frame: DepthFrame) -> PipelineOutput:
        self.seen.append(frame.index)
        action = self.script.get(frame.index, self.default)
        result = action(frame) if callable(action) else action
        return result if result is not None else PipelineOutput([], "ok", 0.9)

    def reset(self) -> None:
        self.resets += 1


def raise_(exc: BaseException):
    def action(frame):
        raise exc
    return action


def then(*actions):
    def action(frame):
        result = None
        for a in actions:
            result = a(frame) or result
        return result
    return action


def sigterm(frame):
    signal.raise_signal(signal.SIGTERM)


def sighup(frame):
    signal.raise_signal(signal.SIGHUP)


QUIET = Notifier(None)
ORDERED = DaemonSettings(drop_when_behind=False, poll_s=0.01)


def run(source_factory, pipeline, sink, **kw):
    kw.setdefault("notifier", QUIET)
    kw.setdefault("settings", ORDERED)
    return run_daemon(source_factory, pipeline, sink, **kw)


class NotifyListener:
    """systemd's end of $NOTIFY_SOCKET: a datagram socket read on a thread, like pid 1 does."""

    def __init__(self, path):
        self.path = str(path)
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.socket.bind(self.path)
        self.socket.settimeout(0.02)
        self.lines: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        while not self._stop.is_set():
            try:
                self.lines.extend(self.socket.recv(4096).decode().strip().split("\n"))
            except TimeoutError:
                pass

    def close(self):
        self._stop.set()
        self._thread.join()
        self.socket.close()


@pytest.fixture
def notify_server(tmp_path):
    listener = NotifyListener(tmp_path / "notify.sock")
    yield listener.path, listener
    listener.close()


def drain(listener: NotifyListener) -> list[str]:
    time.sleep(0.05)  # let the last datagrams arrive
    return list(listener.lines)


# --- stop paths ------------------------------------------------------------------------


def test_sigterm_while_a_key_is_held_releases_it(notify_server):
    path, server = notify_server
    sink = RecordingSink()
    pipeline = ScriptedPipeline({2: down("KEY_A"), 6: sigterm})
    previous = signal.getsignal(signal.SIGTERM)
    status = run(lambda: forever(), pipeline, sink, notifier=Notifier(path))
    assert status == 0
    assert sink.log == [("down", "KEY_A", 2 / 30), ("up", "KEY_A", 6 / 30), ("release_all",)]
    assert sink.held == {}
    assert pipeline.seen == list(range(7))  # stopped at once, not a frame later
    assert signal.getsignal(signal.SIGTERM) is previous  # handlers restored
    messages = drain(server)
    assert messages[0] == "READY=1" and messages[-2] == "STOPPING=1"


def test_sigterm_to_a_running_process(tmp_path):
    """The real thing: a daemon process, kill -TERM from outside, the key comes up."""
    record = tmp_path / "keys.jsonl"
    script = tmp_path / "daemon.py"
    script.write_text(textwrap.dedent(f"""
        import json, logging, sys, time
        import numpy as np
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_daemon import make_frame, ScriptedPipeline, down
        from vkeyboard.daemon import run_daemon, DaemonSettings
        from vkeyboard.notify import Notifier
        logging.basicConfig(level=logging.INFO, stream=sys.stderr)

        class JsonSink:
            def __init__(self, path):
                self.out = open(path, "w"); self.held = set()
            def _write(self, code, is_down, t):
                self.out.write(json.dumps({{"code": code, "down": is_down}}) + "\\n"); self.out.flush()
            def emit(self, e):
                if e.down != (e.code in self.held):
                    (self.held.add if e.down else self.held.discard)(e.code); self._write(e.code, e.down, e.timestamp)
            def release_all(self, timestamp=None):
                for c in list(self.held): self._write(c, False, timestamp)
                self.held.clear()
            def check_max_hold(self, now): pass

        def paced():
            i = 0
            while True:
                time.sleep(0.01); yield make_frame(i); i += 1

        sys.exit(run_daemon(paced, ScriptedPipeline({{3: down("KEY_Q")}}), JsonSink({str(record)!r}),
                            notifier=Notifier(None), settings=DaemonSettings(poll_s=0.02)))
    """))
    child = subprocess.Popen([sys.executable, str(script)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while not (record.exists() and record.read_text().strip()):
            assert time.monotonic() < deadline and child.poll() is None, "the daemon never pressed the key"
            time.sleep(0.01)
        child.send_signal(signal.SIGTERM)
        _, stderr = child.communicate(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, stderr
    lines = [json.loads(line) for line in record.read_text().splitlines()]
    assert lines == [{"code": "KEY_Q", "down": True}, {"code": "KEY_Q", "down": False}]
    assert "stopping (SIGTERM)" in stderr
    assert "KEY_Q" not in stderr  # logged at INFO: no key identities


def test_sigint_stops_like_sigterm():
    sink = RecordingSink()
    pipeline = ScriptedPipeline({1: down("KEY_B"), 3: lambda f: signal.raise_signal(signal.SIGINT)})
    assert run(lambda: forever(), pipeline, sink) == 0
    assert sink.held == {} and sink.log[-2:] == [("up", "KEY_B", 3 / 30), ("release_all",)]


def test_exception_releases_every_key_and_the_loop_goes_on(caplog):
    sink = RecordingSink()
    pipeline = ScriptedPipeline({1: down("KEY_A"), 2: down("KEY_S"),
                                 3: raise_(RuntimeError("solver diverged")), 5: down("KEY_D")})
    state = DaemonState()
    with caplog.at_level(logging.ERROR, logger="vkeyboard.daemon"):
        status = run(lambda: frames(range(8)), pipeline, sink, state=state)
    assert status == 0
    release = sink.log.index(("release_all",))
    assert sink.log[:release] == [("down", "KEY_A", 1 / 30), ("down", "KEY_S", 2 / 30),
                                  ("up", "KEY_S", 3 / 30), ("up", "KEY_A", 3 / 30)]
    assert ("down", "KEY_D", 5 / 30) in sink.log[release:]  # typing went on
    assert pipeline.seen == list(range(8))
    assert pipeline.resets >= 1  # key state forgotten after the failure
    assert state.errors == 1 and state.processed == 7
    assert "solver diverged" in caplog.text and "Traceback" in caplog.text


def test_consecutive_failures_exit_non_zero():
    sink = RecordingSink()
    pipeline = ScriptedPipeline({0: down("KEY_A")}, default=raise_(ValueError("bad pose")))
    state = DaemonState()
    settings = DaemonSettings(drop_when_behind=False, poll_s=0.01, max_consecutive_errors=5)
    assert run(lambda: forever(), pipeline, sink, state=state, settings=settings) == 1
    assert state.errors == 5 and pipeline.seen == list(range(6))
    assert sink.held == {} and ("up", "KEY_A", 1 / 30) in sink.log


def test_a_success_resets_the_failure_count():
    pipeline = ScriptedPipeline({i: raise_(RuntimeError("x")) for i in range(0, 20) if i % 3})
    settings = DaemonSettings(drop_when_behind=False, poll_s=0.01, max_consecutive_errors=3)
    state = DaemonState()
    assert run(lambda: frames(range(20)), pipeline, RecordingSink(), state=state, settings=settings) == 0
    assert state.errors == 13


def test_tracking_lost_releases_and_types_nothing():
    sink = RecordingSink()
    lost_with_a_press = lambda f: PipelineOutput([KeyEvent("KEY_L", True, f.timestamp)], "lost", 0.1)
    pipeline = ScriptedPipeline({1: down("KEY_A"), 2: lost_with_a_press, 3: lost_with_a_press,
                                 4: lambda f: PipelineOutput([], "none", 0.0), 5: down("KEY_K")})
    state = DaemonState()
    assert run(lambda: frames(range(7)), pipeline, sink, state=state) == 0
    assert sink.log[:3] == [("down", "KEY_A", 1 / 30), ("up", "KEY_A", 2 / 30), ("release_all",)]
    assert "KEY_L" not in sink.downs()
    assert sink.downs() == ["KEY_A", "KEY_K"]
    assert sink.log.count(("release_all",)) == 2  # the lost transition, and exit
    assert len(sink.max_hold_checks) == 7  # checked on every processed frame


def test_sighup_with_a_bad_config_keeps_the_old_one(caplog, notify_server):
    path, server = notify_server
    sink = RecordingSink()
    pipeline = ScriptedPipeline({1: down("KEY_A"), 3: sighup, 5: down("KEY_Z")})

    def reload():
        raise UserError("/etc/vkeyboard/config.yaml: line 4: press_mm must be > 0, got -2")

    with caplog.at_level(logging.WARNING, logger="vkeyboard.daemon"):
        assert run(lambda: frames(range(7)), pipeline, sink, reload=reload, notifier=Notifier(path)) == 0
    assert sink.log[:3] == [("down", "KEY_A", 1 / 30), ("up", "KEY_A", 3 / 30), ("release_all",)]
    assert pipeline.seen == list(range(7))  # the old pipeline kept running
    assert "KEY_Z" in sink.downs()
    assert ("reload failed, keeping the running configuration: /etc/vkeyboard/config.yaml: "
            "line 4: press_mm must be > 0, got -2") in caplog.text
    messages = drain(server)
    assert messages.index("RELOADING=1") < len(messages) - 1 - messages[::-1].index("READY=1")


def test_sighup_with_a_good_config_swaps_the_pipeline():
    sink = RecordingSink()
    old = ScriptedPipeline({1: down("KEY_A"), 2: sighup})
    new = ScriptedPipeline({4: down("KEY_N")})
    assert run(lambda: frames(range(6)), old, sink, reload=lambda: new) == 0
    assert old.seen == [0, 1, 2] and new.seen == [3, 4, 5]
    assert sink.downs() == ["KEY_A", "KEY_N"] and sink.log[1] == ("up", "KEY_A", 2 / 30)


def test_pause_over_the_control_socket_types_nothing_until_resume(tmp_path):
    state = DaemonState()
    sink = RecordingSink()
    pipeline = ScriptedPipeline(default=lambda f: PipelineOutput(
        [KeyEvent("KEY_P", f.index % 2 == 0, f.timestamp)], "ok", 0.9))
    with ControlServer(state, tmp_path / "control.sock", accept_poll_s=0.02) as server:
        def source():
            yield from frames(range(0, 3))  # frame 2 presses KEY_P
            reply = client_command("pause", server.socket_path)  # returns once the loop paused
            assert reply["paused"] and reply["applied"]
            yield from frames(range(3, 7))
            assert client_command("status", server.socket_path)["paused"]
            assert client_command("resume", server.socket_path)["applied"]
            yield from frames(range(7, 10))

        assert run(source, pipeline, sink, state=state) == 0
    assert pipeline.seen == [0, 1, 2, 7, 8, 9]
    assert sink.log[:5] == [("down", "KEY_P", 0.0), ("up", "KEY_P", 1 / 30), ("down", "KEY_P", 2 / 30),
                            ("up", "KEY_P", 2 / 30), ("release_all",)]  # released on pause
    assert all(entry[2] >= 7 / 30 for entry in sink.log[5:] if len(entry) == 3)
    assert state.frames == 10 and state.processed == 6
    assert pipeline.resets >= 1  # resume starts from a clean key state


# --- corrupt frames ----------------------------------------------------------------------


def test_corrupt_frames_are_skipped_counted_and_never_typed(caplog):
    nan = np.full(SHAPE, 0.5, np.float32)
    nan[1, 2] = np.nan
    corrupt = {
        1: nan,
        2: np.zeros(SHAPE, np.float32),
        3: np.full((5, 6), 0.5, np.float32),  # the stream is 4x6
        4: np.full(SHAPE, 0.5, np.float64),
        5: np.full(SHAPE, -0.5, np.float32),
        6: np.full(SHAPE, np.inf, np.float32),
    }

    def source():
        for i in range(8):
            yield make_frame(i, depth=corrupt.get(i))

    sink = RecordingSink()
    pipeline = ScriptedPipeline(default=down("KEY_C"))
    pipeline.default = lambda f: PipelineOutput([KeyEvent(f"KEY_{f.index}", True, f.timestamp)], "ok", 1.0)
    state = DaemonState()
    with caplog.at_level(logging.WARNING, logger="vkeyboard.daemon"):
        assert run(source, pipeline, sink, state=state) == 0
    assert pipeline.seen == [0, 7]
    assert sink.downs() == ["KEY_0", "KEY_7"]
    assert state.corrupt == 6 and state.frames == 8 and state.processed == 2
    warnings = [r for r in caplog.records if "corrupt frame" in r.getMessage()]
    assert len(warnings) == 1  # rate limited: one warning, not one per frame at 30 fps
    assert "NaN" in warnings[0].getMessage()


@pytest.mark.parametrize("depth, reason", [
    (np.full(SHAPE, 0.5, np.float32), None),
    (np.zeros(SHAPE, np.float32), "zero everywhere"),
    (np.full(SHAPE, np.nan, np.float32), "24 NaN/inf pixels"),
    (np.full(SHAPE, 0.5, np.float64), "dtype is float64"),
    (np.full((2, 3, 4), 0.5, np.float32), "expected (H, W)"),
    (np.full((3, 6), 0.5, np.float32), "expected (4, 6)"),
])
def test_frame_is_valid_reasons(depth, reason):
    result = frame_is_valid(DepthFrame(depth, K, 0.0), expected_shape=SHAPE)
    if reason is None:
        assert result is None
    else:
        assert reason in result


def test_frame_is_valid_checks_its_arguments():
    assert "not a DepthFrame" in frame_is_valid(np.zeros(SHAPE, np.float32))
    assert "K is not" in frame_is_valid(DepthFrame(np.ones(SHAPE, np.float32), np.eye(2), 0.0))
    with pytest.raises(ValueError, match="expected_shape"):
        frame_is_valid(make_frame(0), expected_shape=(4, -6))


# --- the source: disconnects, stalls, falling behind ---------------------------------------


class FakeTime:
    def __init__(self):
        self.now = 0.0

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_disconnect_releases_and_reconnects_with_backoff():
    fake = FakeTime()
    opened_at: list[float] = []
    sink = RecordingSink()
    pipeline = ScriptedPipeline({1: down("KEY_A"), 11: down("KEY_B")})
    state = DaemonState()

    def stream(indices, then_raise=None):
        yield from frames(indices)
        if then_raise is not None:
            raise then_raise

    def open_source():
        opened_at.append(fake.now)
        call = len(opened_at)
        if call == 1:
            return stream(range(0, 3), SourceDisconnected("RealSense camera unplugged"))
        if 2 <= call <= 7:
            raise SourceError("no RealSense camera found (plug it in)")
        if call == 8:
            return stream(range(10, 13), SourceDisconnected("RealSense camera unplugged"))
        return stream(range(20, 22))

    assert run(open_source, pipeline, sink, state=state, clock=fake.clock, sleep=fake.sleep) == 0
    waits = np.diff(opened_at)
    # Doubling from 0.5 s, capped at 10 s; back to 0.5 s once frames flowed again.
    np.testing.assert_allclose(waits, [0.5, 1, 2, 4, 8, 10, 10, 0.5], atol=1e-6)
    assert sink.log[:3] == [("down", "KEY_A", 1 / 30), ("up", "KEY_A", 2 / 30), ("release_all",)]
    assert sink.downs() == ["KEY_A", "KEY_B"]  # typing resumed after the replug, no restart
    assert ("up", "KEY_B", 12 / 30) in sink.log
    assert pipeline.seen == [0, 1, 2, 10, 11, 12, 20, 21]
    assert state.reconnects == 2
    assert pipeline.resets >= 2


def test_a_stalled_source_counts_as_a_disconnect(caplog):
    unblock = threading.Event()
    calls = []

    def open_source():
        calls.append(time.monotonic())
        if len(calls) == 1:
            def stuck():
                yield from frames(range(3))
                unblock.wait(10)  # the device stopped sending, the SDK call never returns
            return stuck()
        return frames(range(10, 13))

    sink = RecordingSink()
    pipeline = ScriptedPipeline({1: down("KEY_A")})
    settings = DaemonSettings(drop_when_behind=False, poll_s=0.01, stall_timeout_s=0.2,
                              reconnect_initial_s=0.05)
    state = DaemonState()
    try:
        with caplog.at_level(logging.WARNING, logger="vkeyboard.daemon"):
            assert run(open_source, pipeline, sink, state=state, settings=settings) == 0
    finally:
        unblock.set()
    assert len(calls) == 2 and 0.2 <= calls[1] - calls[0] < 3.0
    assert sink.log[1:3] == [("up", "KEY_A", 2 / 30), ("release_all",)]
    assert pipeline.seen == [0, 1, 2, 10, 11, 12]
    assert "no frame for 0.2 s (stalled)" in caplog.text


def test_first_open_failure_is_the_users_one_line_error(notify_server):
    path, server = notify_server

    def open_source():
        raise SourceError("pyrealsense2 is not installed: pip install 'vkeyboard[realsense]'")

    with pytest.raises(SourceError, match="pip install"):
        run(open_source, ScriptedPipeline(), RecordingSink(), notifier=Notifier(path))
    assert drain(server) == ["STOPPING=1", "STATUS=stopped; 0 frames processed"]


def paced(n: int, period_s: float):
    def source():
        for i in range(n):
            time.sleep(period_s)
            yield make_frame(i)
    return source


def slow_pipeline(seconds: float) -> ScriptedPipeline:
    def slow(frame):
        time.sleep(seconds)
    return ScriptedPipeline(default=slow)


def test_frames_are_dropped_rather_than_falling_behind():
    state = DaemonState()
    pipeline = slow_pipeline(0.008)  # slower than the 2 ms source period
    settings = DaemonSettings(drop_when_behind=True, poll_s=0.01)
    assert run(paced(30, 0.002), pipeline, RecordingSink(), state=state, settings=settings) == 0
    assert state.dropped > 0
    assert state.frames + state.dropped == 30  # every frame is either taken or counted dropped
    assert state.processed == state.frames < 30
    assert pipeline.seen[-1] == 29  # it caught up to the newest frame
    assert pipeline.seen == sorted(pipeline.seen)


def test_no_drops_when_asked_to_process_everything():
    state = DaemonState()
    pipeline = slow_pipeline(0.004)
    assert run(paced(30, 0.001), pipeline, RecordingSink(), state=state) == 0
    assert state.dropped == 0 and pipeline.seen == list(range(30))


# --- systemd notifications, logs, the whole service ---------------------------------------


def test_ready_watchdog_status_stopping(notify_server):
    path, server = notify_server
    notifier = Notifier(path, watchdog_usec=100_000)  # 0.1 s watchdog: ping every >= 0.05 s
    settings = DaemonSettings(drop_when_behind=False, poll_s=0.01, status_interval_s=0.05)
    started = time.monotonic()
    assert run(paced(60, 0.005), ScriptedPipeline(), RecordingSink(), notifier=notifier,
               settings=settings) == 0
    elapsed = time.monotonic() - started
    messages = drain(server)
    assert messages.count("READY=1") == 1
    assert "WATCHDOG=1" in messages[messages.index("READY=1"):]  # the loop keeps pinging
    pings = messages.count("WATCHDOG=1")
    assert 2 <= pings <= elapsed / 0.05 + 2  # regular, and at most every half interval
    statuses = [m for m in messages if m.startswith("STATUS=") and "fps" in m]
    assert statuses and "tracking ok" in statuses[-1]
    assert messages[-2:] == ["STOPPING=1", "STATUS=stopped; 60 frames processed"]


def test_logs_at_info_never_name_keys(caplog):
    pipeline = ScriptedPipeline({1: down("KEY_SECRET"), 2: raise_(RuntimeError("boom")),
                                 3: down("KEY_HIDDEN"),
                                 4: lambda f: PipelineOutput([], "lost", 0.0), 5: sighup})
    with caplog.at_level(logging.INFO, logger="vkeyboard"):
        assert run(lambda: frames(range(8)), pipeline, RecordingSink()) == 0
    assert caplog.records, "the daemon logs its life cycle at INFO"
    assert not [r for r in caplog.records if r.levelno >= logging.INFO and "KEY_" in r.getMessage()]


def test_debug_logging_announces_itself(caplog):
    with caplog.at_level(logging.DEBUG, logger="vkeyboard"):
        assert run(lambda: frames(range(3)), ScriptedPipeline({1: down("KEY_D")}), RecordingSink()) == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert "DEBUG logging is on: typed keys appear in this log" in warnings
    assert any("KEY_D" in r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG)


def test_run_service_locks_serves_and_releases(tmp_path):
    lock_path = tmp_path / "rt" / "vkeyboard.lock"
    socket_path = tmp_path / "rt" / "control.sock"
    seen = {}

    def source():
        yield from frames(range(3))
        seen["status"] = client_command("status", socket_path)
        with pytest.raises(UserError, match="another vkeyboard is running"):
            InstanceLock(lock_path).acquire()
        seen["second"] = True
        yield from frames(range(3, 5))

    sink = RecordingSink()
    status = run_service(source, ScriptedPipeline({1: down("KEY_A")}), sink,
                         settings=ORDERED, lock_path=str(lock_path), socket_path=str(socket_path))
    assert status == 0
    assert seen["status"]["processed"] >= 2 and seen["second"]
    assert sink.held == {} and sink.log[-1] == ("release_all",)
    assert not socket_path.exists()  # cleaned up
    with InstanceLock(lock_path):  # and the lock is free again
        pass


def test_settings_name_the_bad_field():
    with pytest.raises(ValueError, match="stall_timeout_s"):
        DaemonSettings(stall_timeout_s=0)
    with pytest.raises(ValueError, match="max_consecutive_errors"):
        DaemonSettings(max_consecutive_errors=0)
    with pytest.raises(ValueError, match="reconnect_max_s"):
        DaemonSettings(reconnect_initial_s=5, reconnect_max_s=1)
    with pytest.raises(ValueError, match="tracking must be one of ok, lost, none"):
        PipelineOutput([], "maybe", 0.5)
    with pytest.raises(ValueError, match="sink lacks emit, release_all, check_max_hold"):
        run_daemon(lambda: frames(range(1)), ScriptedPipeline(), object(), notifier=QUIET)


def test_a_richer_pipeline_output_is_accepted():
    """The real pipeline returns its own output class, with per-hand confidences."""
    from dataclasses import dataclass

    @dataclass
    class RichOutput:
        events: list
        tracking: str
        confidence: np.ndarray
        fingertips: np.ndarray

    def rich(frame):
        return RichOutput([KeyEvent("KEY_R", True, frame.timestamp)], "ok",
                          np.array([np.nan, 0.8]), np.full((2, 5, 3), np.nan))

    sink, state = RecordingSink(), DaemonState()
    assert run(lambda: frames(range(2)), ScriptedPipeline({1: rich}), sink, state=state) == 0
    assert sink.downs() == ["KEY_R"] and state.errors == 0 and state.confidence == 0.8
    with pytest.raises(ValueError, match="tracking must be one of"):
        read_output(RichOutput([], "fine", np.ones(2), np.ones(1)))
