"""The sink contract: key transitions in, with the bookkeeping that keeps keys from sticking.

Every sink (uinput, stdout, record) shares one piece of state handling, written once here:

- `held` is the set of keys currently down; a key-down for a key already down and a key-up for a
  key not down are ignored, so a sink never emits a double down or a stray up.
- `release_all()` releases every held key, last pressed first (the way fingers lift off a chord).
  It is what the daemon calls on SIGTERM/SIGINT, on an exception, when tracking is lost, on reload
  and on exit, so it must never fail: it works after write errors, twice in a row and after close.
- `check_max_hold(now)` releases keys held for longer than `max_hold_s`, because a key down for
  that long is a stuck press (a lost hand, a frozen tracker), not typing. `emit` runs it first.

Privacy: key identities are logged only at DEBUG. Warnings (a stuck key released, a write that
failed) say what happened without naming the key.
"""
from __future__ import annotations

import logging
import math
import threading
from abc import ABC, abstractmethod

from ..events import KeyEvent

log = logging.getLogger(__name__)

DEFAULT_MAX_HOLD_S = 10.0


class Sink(ABC):
    """Where key events go. Subclasses implement `_write` (one transition) and maybe `_close`.

    max_hold_s: seconds a key may stay down before `check_max_hold` releases it; > 0, finite.
    Timestamps are the frame clock of `KeyEvent.timestamp` (seconds).
    """

    def __init__(self, *, max_hold_s: float = DEFAULT_MAX_HOLD_S):
        if isinstance(max_hold_s, bool) or not isinstance(max_hold_s, (int, float)):
            raise ValueError(f"max_hold_s must be a number of seconds, got {max_hold_s!r}")
        if not (math.isfinite(max_hold_s) and max_hold_s > 0):
            raise ValueError(f"max_hold_s must be a finite number of seconds > 0, got {max_hold_s!r}")
        self.max_hold_s = float(max_hold_s)
        # code -> timestamp of its key-down; dict order is press order.
        self._held: dict[str, float] = {}
        self._last_timestamp = 0.0
        self._closed = False
        # Bumped by every release_all, so an emit interrupted by one (a signal handler runs on
        # the main thread between two bytecodes) can tell that its key-down landed afterwards.
        self._release_generation = 0
        # Serialises emit/release_all between threads (e.g. a control-socket thread pausing);
        # re-entrant because a signal handler may call release_all in the middle of an emit.
        self._lock = threading.RLock()

    # -- the public contract ------------------------------------------------------------------

    @property
    def held(self) -> frozenset[str]:
        """The key codes currently down (a snapshot)."""
        return frozenset(self._held)

    @property
    def closed(self) -> bool:
        return self._closed

    def emit(self, event: KeyEvent) -> None:
        """Send one key transition; repeats of the current state are ignored (no double down)."""
        if not isinstance(event, KeyEvent):
            raise ValueError(f"event must be a KeyEvent, got {type(event).__name__}")
        if not isinstance(event.code, str) or not event.code:
            raise ValueError(f"event.code must be a key code name such as 'KEY_A', got {event.code!r}")
        if not math.isfinite(event.timestamp):
            raise ValueError(f"event.timestamp must be finite seconds, got {event.timestamp!r}")
        with self._lock:
            if self._closed:
                raise RuntimeError("emit on a closed sink")
            self._check_code(event.code)
            self._last_timestamp = max(self._last_timestamp, event.timestamp)
            self.check_max_hold(event.timestamp)
            if event.down:
                self._press(event.code, event.timestamp)
            else:
                self._release(event.code, event.timestamp)

    def release_all(self, timestamp: float | None = None) -> None:
        """Release every held key, last pressed first. Never raises.

        timestamp: seconds for the releases; None uses the latest event timestamp seen.
        """
        if timestamp is not None and not (isinstance(timestamp, (int, float)) and math.isfinite(timestamp)):
            # Refusing would leave keys down; the last event time is a fine stand-in.
            log.warning("release_all: timestamp %r is not finite seconds, using the last event time", timestamp)
            timestamp = None
        with self._lock:
            t = self._last_timestamp if timestamp is None else float(timestamp)
            # 1. Forget the keys before writing, so a re-entrant call (a signal during this loop)
            #    does not release them twice and a failed write cannot leave them "held" forever.
            order = list(reversed(self._held))
            self._held.clear()
            self._release_generation += 1
            if self._closed or not order:
                return
            log.debug("releasing all keys: %s", order)
            # 2. Write each release on its own, so one failure does not keep the others down.
            failures = 0
            for code in order:
                try:
                    self._write(code, False, t)
                except Exception as exc:  # noqa: BLE001 - releasing must go on whatever broke
                    failures += 1
                    log.debug("release of %s failed: %r", code, exc)
                    last_error = exc
            if failures:
                log.warning("release_all: %d of %d key releases failed (%s: %s)",
                            failures, len(order), type(last_error).__name__, last_error)

    def check_max_hold(self, now: float) -> tuple[str, ...]:
        """Release keys down for longer than `max_hold_s` at time `now` (seconds, frame clock).

        Returns the codes released (for the caller; they are not logged above DEBUG).
        """
        if isinstance(now, bool) or not isinstance(now, (int, float)) or not math.isfinite(now):
            raise ValueError(f"now must be finite seconds on the frame clock, got {now!r}")
        with self._lock:
            if self._closed:
                return ()
            stuck = [code for code, t_down in self._held.items() if now - t_down > self.max_hold_s]
            released = []
            for code in reversed(stuck):
                held_s = now - self._held[code]
                try:
                    self._write(code, False, now)
                except Exception as exc:  # noqa: BLE001 - same reasoning as release_all
                    log.warning("max hold: releasing a stuck key failed (%s: %s)", type(exc).__name__, exc)
                self._held.pop(code, None)
                released.append(code)
                log.warning("released a key held for %.1f s (longer than max_hold_s = %.1f s)",
                            held_s, self.max_hold_s)
                log.debug("max hold released %s", code)
            return tuple(released)

    def close(self) -> None:
        """Release every key, then free the backend. Safe to call more than once."""
        with self._lock:
            if self._closed:
                return
            self.release_all()
            self._closed = True
            try:
                self._close()
            except Exception as exc:  # noqa: BLE001 - closing is best effort, keys are released
                log.warning("closing the %s sink failed (%s: %s)", type(self).__name__, type(exc).__name__, exc)

    def __enter__(self) -> "Sink":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # -- what subclasses provide --------------------------------------------------------------

    @abstractmethod
    def _write(self, code: str, down: bool, timestamp: float) -> None:
        """Deliver one transition to the backend (already deduplicated by the base class)."""

    def _close(self) -> None:
        """Free the backend; keys are already released."""

    def _check_code(self, code: str) -> None:
        """Raise ValueError if this backend cannot send `code` (before any state changes)."""

    # -- bookkeeping --------------------------------------------------------------------------

    def _press(self, code: str, timestamp: float) -> None:
        if code in self._held:
            log.debug("ignored key-down for %s: already down", code)
            return
        generation = self._release_generation
        # Held before the write: if the write fails half-way, release_all still sends the up.
        self._held[code] = timestamp
        log.debug("down %s", code)
        self._write(code, True, timestamp)
        if self._release_generation != generation:
            # A release_all ran while this key-down was being written (a signal handler): the
            # key went down after everything was released, so release it too.
            self._held.pop(code, None)
            self._write(code, False, timestamp)

    def _release(self, code: str, timestamp: float) -> None:
        if code not in self._held:
            log.debug("ignored key-up for %s: not down", code)
            return
        log.debug("up %s", code)
        # Still held until the write succeeds, so a failed up is retried by release_all.
        self._write(code, False, timestamp)
        self._held.pop(code, None)
