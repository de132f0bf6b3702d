"""The frame loop of `vkeyboard run`: source -> pipeline -> sink, with every way out covered.

The loop owns the moments where a keystroke injector can go wrong: a signal, a crash in
the tracker, a camera pulled out, a hand leaving the view, a reload, a pause. In each of
them it releases every key through `sink.release_all()` first, so no key stays down.

Protocols (duck-typed; the real objects live elsewhere)
- `open_source() -> Iterable[DepthFrame]`: a factory, called once at start (a failure there
  propagates: the user sees the source's one-line reason and exit status 2) and again for
  every reconnect. Iterating yields frames; it may raise `SourceDisconnected` (or any
  exception: treated the same) when the device goes away; `StopIteration` (a replay that
  ended) stops the daemon with status 0. If the object has `close()`, the daemon calls it
  when it gives the stream up.
- `pipeline.process(frame) -> PipelineOutput(events, tracking, confidence)` and
  `pipeline.reset()`: forget key/press state (called on reconnect, reload, resume, after an
  exception), always after the sink released every key.
- `sink.emit(KeyEvent)`, `sink.release_all(timestamp=None)` (never raises),
  `sink.check_max_hold(now)` with `now` on the frame clock (`DepthFrame.timestamp`),
  called after every processed frame. The caller owns the sink and closes it.
- `reload() -> Pipeline | None` (optional): re-read config and layout; return the new pipeline
  (or None when the same object reconfigured itself). Raising keeps the running one.

How frames are dropped rather than falling behind
The source is read on a small reader thread that hands frames to the loop through a
one-frame slot. With `drop_when_behind` (the default, for live cameras and paced replays)
a new frame replaces one the loop has not taken yet, and the replaced frame counts as
`dropped`: the loop always works on the newest frame, never on a backlog. Without it
(`replay --fast`, evaluation) the reader waits for the loop, so every frame is processed.
The thread is also what detects a stall: no frame within `stall_timeout_s` counts as a
disconnect, while the loop keeps serving signals, pause and the watchdog.

Stop paths and their order (each one releases all keys first)
- SIGTERM / SIGINT: handlers set a flag; the loop stops at its next step (within `poll_s`),
  releases, sends STOPPING=1, returns 0.
- An exception from the pipeline or the sink: logged with its traceback, keys released,
  pipeline reset, the loop goes on with the next frame. After `max_consecutive_errors`
  failures in a row the daemon returns 1 (the choice: a tracker that fails on every frame
  is broken, not unlucky; under systemd `Restart=on-failure` then restarts it cleanly).
- Tracking leaving "ok" (lost, or no hand): released on the transition; events of frames
  that are not "ok" are never typed.
- SIGHUP: released, `reload()` called, RELOADING=1 then READY=1; a bad new config is logged
  at WARNING and the old one keeps running.
- Pause (from the control socket): released; frames are read but not processed, nothing is
  emitted until resume (which resets the pipeline).
- Disconnect or stall: released, pipeline reset, reconnect after 0.5, 1, 2, 4 ... s (at most
  `reconnect_max_s`); typing resumes with the first frame of the new stream.
- Corrupt frames (`frame_is_valid`) are counted and skipped before the pipeline sees them.

systemd: READY=1 after the first processed frame, WATCHDOG=1 from this loop at most every
half watchdog interval (so a hung pipeline gets the service restarted), STATUS= with fps
and tracking about every `status_interval_s`, STOPPING=1 on exit.

Privacy: key codes are logged only at DEBUG, and the daemon warns when DEBUG is on.
"""
from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .events import KeyEvent
from .frames import DepthFrame
from .notify import Notifier
from .sources.errors import SourceDisconnected

log = logging.getLogger(__name__)

TRACKING_STATES = ("ok", "lost", "none")


# --- the protocols ----------------------------------------------------------------------


@dataclass(frozen=True)
class PipelineOutput:
    """What the pipeline makes of one frame.

    events: key transitions caused by this frame, in order (frame clock timestamps).
    tracking: "ok" (a hand is tracked), "lost" (tracking failed), "none" (no hand in view).
    confidence: tracking confidence in [0, 1] (reported, not acted on here).
    This is the minimal shape; the loop accepts any object with these three attributes
    (see read_output), e.g. vkeyboard.pipeline's own richer output.
    """

    events: list[KeyEvent] = field(default_factory=list)
    tracking: str = "ok"
    confidence: float = 1.0

    def __post_init__(self) -> None:
        if self.tracking not in TRACKING_STATES:
            raise ValueError(f"tracking must be one of {', '.join(TRACKING_STATES)}, got {self.tracking!r}")
        if not all(isinstance(e, KeyEvent) for e in self.events):
            raise ValueError("events must be a list of KeyEvent")


def read_output(output: object) -> tuple[list[KeyEvent], str, float]:
    """(events, tracking, confidence) of any PipelineOutput-like object, checked.

    Duck-typed, so a pipeline's richer output class (with fingertips, timings, ...) works:
    it needs `events` (KeyEvent list), `tracking` (one of TRACKING_STATES) and `confidence`
    (a float, or per-hand confidences of which the highest is reported; NaN counts as 0).
    """
    tracking = getattr(output, "tracking", None)
    if tracking not in TRACKING_STATES:
        raise ValueError(f"pipeline output tracking must be one of {', '.join(TRACKING_STATES)}, "
                         f"got {tracking!r}")
    events = list(getattr(output, "events", None) or [])
    if not all(isinstance(e, KeyEvent) for e in events):
        raise ValueError("pipeline output events must be a list of KeyEvent")
    raw = np.asarray(getattr(output, "confidence", 0.0), dtype=float)
    finite = raw[np.isfinite(raw)]
    confidence = float(finite.max()) if finite.size else 0.0
    return events, str(tracking), confidence


class Pipeline(Protocol):
    def process(self, frame: DepthFrame) -> PipelineOutput: ...

    def reset(self) -> None: ...


class KeySink(Protocol):
    def emit(self, event: KeyEvent) -> None: ...

    def release_all(self, timestamp: float | None = None) -> None: ...

    def check_max_hold(self, now: float) -> Any: ...


SourceFactory = Callable[[], Iterable[DepthFrame]]
ReloadCallback = Callable[[], "Pipeline | None"]


@dataclass(frozen=True)
class DaemonSettings:
    """The loop's timing and tolerance knobs (seconds unless named otherwise).

    stall_timeout_s: no frame for this long counts as a disconnect.
    reconnect_initial_s, reconnect_max_s: the reconnect backoff doubles from the first up
        to the second.
    max_consecutive_errors: failed frames in a row before the daemon exits with status 1.
    drop_when_behind: skip frames the loop cannot keep up with (see the module docstring).
    status_interval_s: how often fps is measured and STATUS= sent.
    poll_s: how long the loop waits for a frame before it checks signals, pause, watchdog.
    corrupt_log_interval_s: at most one WARNING per this interval about corrupt frames.
    expected_shape: (H, W) every frame must have; None takes the first valid frame's
        shape for each stream (so a change of shape mid-stream is corrupt).
    """

    stall_timeout_s: float = 2.0
    reconnect_initial_s: float = 0.5
    reconnect_max_s: float = 10.0
    max_consecutive_errors: int = 30
    drop_when_behind: bool = True
    status_interval_s: float = 1.0
    poll_s: float = 0.05
    corrupt_log_interval_s: float = 10.0
    expected_shape: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        for name in ("stall_timeout_s", "reconnect_initial_s", "reconnect_max_s",
                     "status_interval_s", "poll_s", "corrupt_log_interval_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must be >= "
                             f"reconnect_initial_s ({self.reconnect_initial_s})")
        if isinstance(self.max_consecutive_errors, bool) or not isinstance(self.max_consecutive_errors, int) \
                or self.max_consecutive_errors < 1:
            raise ValueError(f"max_consecutive_errors must be an integer >= 1, got {self.max_consecutive_errors!r}")
        if self.expected_shape is not None:
            _check_shape(self.expected_shape)


def _check_shape(shape: object) -> tuple[int, int]:
    if not (isinstance(shape, tuple) and len(shape) == 2
            and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in shape)):
        raise ValueError(f"expected_shape must be a (H, W) tuple of positive ints, got {shape!r}")
    return shape  # type: ignore[return-value]


# --- frame checks -----------------------------------------------------------------------


def frame_is_valid(frame: object, expected_shape: tuple[int, int] | None = None) -> str | None:
    """None for a frame the pipeline may see, else the reason it is corrupt (one line).

    A valid frame is a DepthFrame whose depth is (H, W) float32 metres, finite, >= 0 and
    not zero everywhere (a sensor that measured nothing at all is broken, not looking at an
    empty desk), with a finite (3, 3) K and a finite timestamp.
    expected_shape: (H, W) the depth must have, or None for any 2-D shape.
    """
    if expected_shape is not None:
        _check_shape(expected_shape)
    if not isinstance(frame, DepthFrame):
        return f"not a DepthFrame but {type(frame).__name__}"
    depth = frame.depth
    if not isinstance(depth, np.ndarray):
        return f"depth is {type(depth).__name__}, not an array"
    if depth.dtype != np.float32:
        return f"depth dtype is {depth.dtype}, expected float32 metres"
    if depth.ndim != 2 or depth.size == 0:
        return f"depth shape is {depth.shape}, expected (H, W)"
    if expected_shape is not None and depth.shape != tuple(expected_shape):
        return f"depth shape is {depth.shape}, expected {tuple(expected_shape)}"
    K = frame.K
    if not isinstance(K, np.ndarray) or K.shape != (3, 3) or not np.isfinite(K).all():
        return "K is not a finite (3, 3) matrix"
    if not isinstance(frame.timestamp, (int, float)) or not math.isfinite(frame.timestamp):
        return f"timestamp is {frame.timestamp!r}, not finite seconds"
    # min/max propagate NaN, so two reductions find NaN, inf, negatives and all-zero.
    lo, hi = float(depth.min()), float(depth.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        bad = int(np.count_nonzero(~np.isfinite(depth)))
        return f"depth has {bad} NaN/inf pixels"
    if lo < 0:
        return f"depth has negative values (min {lo:.3f} m)"
    if hi == 0:
        return "depth is zero everywhere (no measurement in the whole image)"
    return None


# --- shared state (the loop writes, the control socket reads) ---------------------------


class DaemonState:
    """Everything `vkeyboard status` reports, plus the requests the loop acts on.

    Counters: frames (taken from the source by the loop), processed (went through the
    pipeline), dropped (replaced before the loop could take them: it was behind), corrupt
    (skipped by frame_is_valid), errors (pipeline/sink exceptions), reconnects.
    Thread safety: the control thread calls set_paused/snapshot; the frame loop calls the
    rest. Signal handlers only assign plain attributes (stop_requested, reload_requested),
    never take the lock, because they run on the loop's own thread.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.pause_requested = False
        self.paused = False  # what the loop has applied
        self.loop_running = False
        self.stop_requested: str | None = None  # the reason, e.g. "SIGTERM"
        self.reload_requested = False
        self.source = "starting"  # starting | connected | reconnecting | stopped
        self.tracking = "none"
        self.confidence = 0.0
        self.fps = 0.0
        self.frames = 0
        self.processed = 0
        self.dropped = 0
        self.corrupt = 0
        self.errors = 0
        self.reconnects = 0
        self.started_at = time.time()

    def set_paused(self, paused: bool, wait_s: float = 0.0) -> bool:
        """Ask the loop to pause or resume; wait up to wait_s until it has (keys released).

        Returns whether the loop applied it in time (True at once when no loop runs).
        """
        with self._cond:
            self.pause_requested = bool(paused)
            if not self.loop_running:
                self.paused = self.pause_requested
                return True
            return self._cond.wait_for(lambda: self.paused == self.pause_requested, timeout=wait_s)

    def request_stop(self, reason: str) -> None:
        if self.stop_requested is None:
            self.stop_requested = reason

    def request_reload(self) -> None:
        self.reload_requested = True

    def snapshot(self) -> dict[str, Any]:
        with self._cond:
            return {
                "paused": self.paused,
                "source": self.source,
                "tracking": self.tracking,
                "confidence": round(self.confidence, 3),
                "fps": round(self.fps, 2),
                "frames": self.frames,
                "processed": self.processed,
                "dropped": self.dropped,
                "corrupt": self.corrupt,
                "errors": self.errors,
                "reconnects": self.reconnects,
                "uptime_s": round(time.time() - self.started_at, 1),
            }

    def _apply_pause(self, paused: bool) -> None:
        with self._cond:
            self.paused = paused
            self._cond.notify_all()

    def _set_running(self, running: bool) -> None:
        with self._cond:
            self.loop_running = running
            if not running:
                self.paused = self.pause_requested
            self._cond.notify_all()

    def status_line(self) -> str:
        """The one line for systemd's STATUS=."""
        if self.source == "reconnecting":
            return "reconnecting to the depth camera"
        if self.paused:
            return f"paused (nothing is typed); {self.frames} frames"
        return (f"{self.fps:.1f} fps, tracking {self.tracking}, "
                f"{self.dropped} dropped, {self.corrupt} corrupt, {self.errors} errors")


# --- the reader thread ------------------------------------------------------------------


class _SourceEnded(Exception):
    """The source iterator is exhausted (a replay reached its end)."""


class _FrameFeed:
    """Reads one opened source on a thread and hands the newest frame to the loop."""

    def __init__(self, stream: Iterable[DepthFrame], drop_when_behind: bool):
        self._stream = stream
        self._iterator: Iterator[DepthFrame] = iter(stream)
        self._drop = drop_when_behind
        self._cond = threading.Condition()
        self._pending: DepthFrame | None = None
        self._end: BaseException | None = None
        self._replaced = 0
        self._closed = False
        self._thread = threading.Thread(target=self._read, name="vkeyboard-source", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._closed:
            try:
                frame = next(self._iterator)
            except StopIteration:
                self._finish(_SourceEnded())
                return
            except BaseException as exc:  # noqa: BLE001 - handed to the loop, which decides
                self._finish(exc)
                return
            with self._cond:
                if self._drop:
                    if self._pending is not None:
                        self._replaced += 1
                else:
                    while self._pending is not None and not self._closed:
                        self._cond.wait(0.1)
                if self._closed:
                    return
                self._pending = frame
                self._cond.notify_all()

    def _finish(self, exc: BaseException) -> None:
        with self._cond:
            self._end = exc
            self._cond.notify_all()

    def get(self, timeout: float) -> DepthFrame | None:
        """The next frame, None after timeout; raises the source's end or exception.

        A frame read before the source failed is still delivered first.
        """
        with self._cond:
            if self._pending is None and self._end is None:
                self._cond.wait(timeout)
            if self._pending is not None:
                frame, self._pending = self._pending, None
                self._cond.notify_all()
                return frame
            if self._end is not None:
                raise self._end
            return None

    def take_replaced(self) -> int:
        with self._cond:
            n, self._replaced = self._replaced, 0
            return n

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        close = getattr(self._stream, "close", None)
        if callable(close):
            try:
                close()
            except Exception as exc:  # noqa: BLE001 - e.g. a generator still running on the thread
                log.debug("closing the source: %r", exc)
        # A reader stuck inside the device's own read cannot be interrupted; it is a daemon
        # thread and its frames are discarded once closed.
        self._thread.join(timeout=0.2)


# --- the loop ---------------------------------------------------------------------------


def run_daemon(
    open_source: SourceFactory,
    pipeline: Pipeline,
    sink: KeySink,
    *,
    notifier: Notifier | None = None,
    state: DaemonState | None = None,
    settings: DaemonSettings | None = None,
    reload: ReloadCallback | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    handle_signals: bool = True,
) -> int:
    """Run the frame loop until a stop; return the exit status (0 clean, 1 too many errors).

    open_source: the source factory (see the module docstring); its first failure propagates.
    notifier: systemd notifications (default: `Notifier.from_env()`).
    state: the shared DaemonState (pass the one the ControlServer serves).
    clock, sleep: seconds; injectable so tests can run the reconnect backoff without waiting.
    handle_signals: install SIGTERM/SIGINT (stop) and SIGHUP (reload) handlers; only possible
        on the main thread, and the previous handlers are restored on return.
    """
    loop = _FrameLoop(open_source, pipeline, sink,
                      notifier=notifier if notifier is not None else Notifier.from_env(),
                      state=state if state is not None else DaemonState(),
                      settings=settings if settings is not None else DaemonSettings(),
                      reload=reload, clock=clock, sleep=sleep)
    return loop.run(handle_signals)


class _FrameLoop:
    def __init__(self, open_source: SourceFactory, pipeline: Pipeline, sink: KeySink, *,
                 notifier: Notifier, state: DaemonState, settings: DaemonSettings,
                 reload: ReloadCallback | None, clock: Callable[[], float],
                 sleep: Callable[[float], None]):
        if not callable(open_source):
            raise ValueError("open_source must be a callable returning an iterable of DepthFrame")
        for name, obj, methods in (("pipeline", pipeline, ("process", "reset")),
                                   ("sink", sink, ("emit", "release_all", "check_max_hold"))):
            missing = [m for m in methods if not callable(getattr(obj, m, None))]
            if missing:
                raise ValueError(f"{name} lacks {', '.join(missing)}")
        self.open_source = open_source
        self.pipeline = pipeline
        self.sink = sink
        self.notifier = notifier
        self.state = state
        self.settings = settings
        self.reload = reload
        self.clock = clock
        self.sleep = sleep
        self.feed: _FrameFeed | None = None
        self.ready_sent = False
        self.last_timestamp: float | None = None  # frame clock of the newest frame
        self.stream_shape: tuple[int, int] | None = settings.expected_shape
        self.consecutive_errors = 0
        self.backoff_s = settings.reconnect_initial_s
        now = clock()
        self.last_frame_at = now
        self.last_watchdog_at = -math.inf
        self.last_status_at = now
        self.processed_at_last_status = 0
        self.last_corrupt_log_at = -math.inf
        self.exit_status = 0

    # -- outer shell ------------------------------------------------------------------

    def run(self, handle_signals: bool) -> int:
        previous = self._install_signals() if handle_signals else {}
        self.state._set_running(True)
        try:
            if logging.getLogger("vkeyboard").isEnabledFor(logging.DEBUG):
                log.warning("DEBUG logging is on: typed keys appear in this log")
            self.feed = self._open()
            log.info("depth source open; waiting for the first frame")
            status = self._loop()
        finally:
            self._release("exit")
            if self.feed is not None:
                self.feed.close()
                self.feed = None
            self.state.source = "stopped"
            self.state._set_running(False)
            self.notifier.stopping(f"stopped; {self.state.processed} frames processed")
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        # A release_all that raised (against its contract) makes the exit a failure too.
        return max(status, self.exit_status)

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            log.debug("not on the main thread: signal handlers not installed")
            return {}
        state = self.state

        def stop(signum: int, _frame: object) -> None:
            state.request_stop(signal.Signals(signum).name)

        def reload(_signum: int, _frame: object) -> None:
            state.request_reload()

        previous = {}
        for signum, handler in ((signal.SIGTERM, stop), (signal.SIGINT, stop), (signal.SIGHUP, reload)):
            previous[signum] = signal.signal(signum, handler)
        return previous

    # -- the loop ---------------------------------------------------------------------

    def _loop(self) -> int:
        while True:
            self._service()
            if self.state.stop_requested is not None:
                log.info("stopping (%s): all keys released", self.state.stop_requested)
                return 0
            if self.feed is None:
                self.feed = self._reconnect()
                continue
            try:
                frame = self.feed.get(self.settings.poll_s)
            except _SourceEnded:
                log.info("the depth source ended; stopping")
                return 0
            except Exception as exc:  # noqa: BLE001 - every source failure means: reconnect
                self._lost_source(exc)
                continue
            self.state.dropped += self.feed.take_replaced()
            if frame is None:
                if self.clock() - self.last_frame_at > self.settings.stall_timeout_s:
                    self._lost_source(SourceDisconnected(
                        f"no frame for {self.settings.stall_timeout_s:g} s (stalled)"))
                continue
            self.last_frame_at = self.clock()
            self.backoff_s = self.settings.reconnect_initial_s
            if self.state.source != "connected":
                self.state.source = "connected"
            if self._handle_frame(frame) == "fatal":
                return 1

    def _handle_frame(self, frame: object) -> str:
        state = self.state
        state.frames += 1
        reason = frame_is_valid(frame, self.stream_shape)
        if reason is not None:
            state.corrupt += 1
            now = self.clock()
            level = logging.DEBUG
            if now - self.last_corrupt_log_at >= self.settings.corrupt_log_interval_s:
                level, self.last_corrupt_log_at = logging.WARNING, now
            index = getattr(frame, "index", "?")
            log.log(level, "skipped corrupt frame %s: %s (%d corrupt so far)", index, reason, state.corrupt)
            return "skipped"
        assert isinstance(frame, DepthFrame)
        if self.stream_shape is None:
            self.stream_shape = frame.depth.shape  # type: ignore[assignment]
        self.last_timestamp = frame.timestamp
        if state.paused:
            return "paused"
        try:
            events, tracking, confidence = read_output(self.pipeline.process(frame))
            if state.stop_requested is None:
                self._apply(events, tracking, confidence, frame.timestamp)
        except Exception:  # noqa: BLE001 - the loop must survive a bad frame
            state.errors += 1
            self.consecutive_errors += 1
            log.exception("frame %d failed; all keys released, going on (%d in a row)",
                          frame.index, self.consecutive_errors)
            self._release("error")
            self._reset_pipeline()
            if self.consecutive_errors >= self.settings.max_consecutive_errors:
                log.error("%d frames in a row failed; exiting with status 1 so the service restarts",
                          self.consecutive_errors)
                return "fatal"
            return "error"
        self.consecutive_errors = 0
        state.processed += 1
        if not self.ready_sent:
            self.ready_sent = True
            self.notifier.ready(f"running; tracking {state.tracking}")
            log.info("first frame processed; ready")
        return "processed"

    def _apply(self, events: list[KeyEvent], tracking: str, confidence: float, timestamp: float) -> None:
        """Type the frame's events, or release everything when the hand is not tracked."""
        previous = self.state.tracking
        self.state.tracking = tracking
        self.state.confidence = confidence
        if tracking == "ok":
            for event in events:
                log.debug("key %s %s", event.code, "down" if event.down else "up")
                self.sink.emit(event)
        elif previous == "ok":
            self._release(f"tracking {tracking}")
        self.sink.check_max_hold(timestamp)

    # -- housekeeping between frames --------------------------------------------------

    def _service(self) -> None:
        """Act on pause/resume and reload requests; send watchdog and status when due."""
        state = self.state
        if state.pause_requested != state.paused:
            if state.pause_requested:
                self._release("pause")
                log.info("paused: all keys released, nothing is typed until resume")
            else:
                self._reset_pipeline()
                log.info("resumed")
            state._apply_pause(state.pause_requested)
        if state.reload_requested:
            state.reload_requested = False
            self._reload()
        now = self.clock()
        interval = self.notifier.watchdog_interval_s
        if interval is not None and now - self.last_watchdog_at >= interval / 2:
            self.notifier.watchdog()
            self.last_watchdog_at = now
        elapsed = now - self.last_status_at
        if elapsed >= self.settings.status_interval_s:
            state.fps = (state.processed - self.processed_at_last_status) / elapsed
            self.processed_at_last_status = state.processed
            self.last_status_at = now
            self.notifier.status(state.status_line())

    def _reload(self) -> None:
        self.notifier.reloading()
        self._release("reload")
        if self.reload is None:
            log.info("SIGHUP: keys released; nothing to reload")
        else:
            try:
                replacement = self.reload()
            except Exception as exc:  # noqa: BLE001 - a bad config must not stop the keyboard
                log.warning("reload failed, keeping the running configuration: %s", exc)
            else:
                if replacement is not None:
                    self.pipeline = replacement
                log.info("configuration reloaded")
        self._reset_pipeline()
        if self.ready_sent:
            self.notifier.ready(self.state.status_line())

    def _release(self, why: str) -> None:
        try:
            self.sink.release_all(self.last_timestamp)
        except Exception:  # noqa: BLE001 - the contract says never; if it does, keep going
            log.exception("release_all failed (%s)", why)
            self.exit_status = 1
        log.debug("released all keys (%s)", why)

    def _reset_pipeline(self) -> None:
        try:
            self.pipeline.reset()
        except Exception:  # noqa: BLE001
            log.exception("pipeline.reset failed")

    # -- the source ---------------------------------------------------------------------

    def _open(self) -> _FrameFeed:
        stream = self.open_source()
        self.last_frame_at = self.clock()
        self.stream_shape = self.settings.expected_shape
        return _FrameFeed(stream, self.settings.drop_when_behind)

    def _lost_source(self, exc: BaseException) -> None:
        """Release, reset, and drop the stream; the loop reconnects next."""
        self._release("source lost")
        self._reset_pipeline()
        if self.feed is not None:
            self.state.dropped += self.feed.take_replaced()
            self.feed.close()
            self.feed = None
        self.state.source = "reconnecting"
        self.state.tracking = "none"
        what = str(exc) if isinstance(exc, SourceDisconnected) else f"{type(exc).__name__}: {exc}"
        log.warning("depth source lost (%s); all keys released, reconnecting", what)
        self.notifier.status(self.state.status_line())

    def _reconnect(self) -> _FrameFeed | None:
        """Wait the backoff, then try to open the source again; None to try again later."""
        delay = self.backoff_s
        self.backoff_s = min(self.backoff_s * 2, self.settings.reconnect_max_s)
        log.info("reconnecting to the depth source in %.1f s", delay)
        if not self._wait(delay):
            return None
        try:
            feed = self._open()
        except Exception as exc:  # noqa: BLE001 - unplugged still: try again later
            log.warning("reconnect failed: %s", exc)
            return None
        self.state.reconnects += 1
        log.info("depth source reopened")
        return feed

    def _wait(self, seconds: float) -> bool:
        """Sleep in poll_s slices, still serving requests; False when asked to stop."""
        remaining = seconds
        while remaining > 0:
            self._service()
            if self.state.stop_requested is not None:
                return False
            step = min(self.settings.poll_s, remaining)
            self.sleep(step)
            remaining -= step
        return True


# --- the service around the loop --------------------------------------------------------


def run_service(
    open_source: SourceFactory,
    pipeline: Pipeline,
    sink: KeySink,
    *,
    settings: DaemonSettings | None = None,
    reload: ReloadCallback | None = None,
    lock_path: str | None = None,
    socket_path: str | None = None,
) -> int:
    """What `vkeyboard run` calls: single-instance lock, control socket, notifier, loop.

    Raises UserError (one line) when another instance holds the lock or the source cannot
    start. The caller closes the sink afterwards.
    """
    from .control import ControlServer
    from .lock import InstanceLock

    try:
        sys.stderr.reconfigure(line_buffering=True)  # type: ignore[union-attr]
    except (AttributeError, ValueError):
        pass  # not a text stream we can reconfigure (a test's capture): fine
    state = DaemonState()
    with InstanceLock(lock_path), ControlServer(state, socket_path), Notifier.from_env() as notifier:
        return run_daemon(open_source, pipeline, sink, notifier=notifier, state=state,
                          settings=settings, reload=reload)
