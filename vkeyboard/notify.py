"""systemd's service notification protocol, written directly on $NOTIFY_SOCKET.

Under `Type=notify` systemd passes the path of a datagram socket in $NOTIFY_SOCKET;
the service tells it how it is doing by sending newline-separated `KEY=VALUE`
datagrams: `READY=1` once it serves, `WATCHDOG=1` as a keep-alive (when the unit
has `WatchdogSec=`, systemd exports $WATCHDOG_USEC and kills a service that stays
silent longer), `STATUS=...` as one free-text line for `systemctl status`,
`RELOADING=1` / `STOPPING=1` around a reload and on shutdown.

The protocol is small enough to speak without libsystemd: an AF_UNIX SOCK_DGRAM
socket, where a path starting with "@" names the Linux abstract namespace (the
"@" becomes a NUL byte). Outside systemd (no $NOTIFY_SOCKET) every call is a
no-op, so the daemon calls the notifier unconditionally.

Sending never raises and never blocks: a notification that cannot be delivered must
not stop the keyboard; it is logged once at WARNING and again only at DEBUG.
"""
from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends sd_notify messages to one socket address, or nothing at all.

    address: the $NOTIFY_SOCKET value ("/run/systemd/notify" or "@abstract-name"),
        or None for a notifier that does nothing (not started by systemd).
    watchdog_usec: $WATCHDOG_USEC in microseconds, or None when the unit has no
        watchdog (or the watchdog is meant for another process, see from_env).
    """

    def __init__(self, address: str | None = None, watchdog_usec: int | None = None):
        if address is not None and (not isinstance(address, str) or address in ("", "@")):
            raise ValueError(f"address must be a socket path or '@name', got {address!r}")
        if watchdog_usec is not None and (not isinstance(watchdog_usec, int) or watchdog_usec <= 0):
            raise ValueError(f"watchdog_usec must be a positive integer, got {watchdog_usec!r}")
        self.address = address
        self.watchdog_usec = watchdog_usec
        self._socket: socket.socket | None = None
        self._warned = False

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> "Notifier":
        """The notifier systemd asked for through the environment.

        $NOTIFY_SOCKET absent or empty: a no-op notifier. $WATCHDOG_USEC is used only
        when $WATCHDOG_PID is unset or names this process (systemd sets it so that a
        forked child does not keep its parent's watchdog alive).
        """
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET") or None
        watchdog_usec: int | None = None
        raw_usec = env.get("WATCHDOG_USEC", "")
        raw_pid = env.get("WATCHDOG_PID", "")
        if raw_usec:
            try:
                usec = int(raw_usec)
            except ValueError:
                log.warning("ignoring WATCHDOG_USEC=%r: not an integer", raw_usec)
            else:
                for_us = not raw_pid or raw_pid == str(os.getpid())
                if usec > 0 and for_us:
                    watchdog_usec = usec
        if address == "@":  # an abstract name with no name: nowhere to send
            address = None
        return cls(address, watchdog_usec)

    @property
    def enabled(self) -> bool:
        """True when messages go somewhere (the process runs under systemd)."""
        return self.address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """The unit's watchdog timeout in seconds, or None without a watchdog.

        Send WATCHDOG=1 at least twice per interval (systemd's own advice is every
        half interval) so one late frame does not get the service killed.
        """
        return None if self.watchdog_usec is None else self.watchdog_usec / 1e6

    # --- the messages -------------------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """READY=1: start-up is finished (the first frame went through the loop)."""
        return self._send("READY=1", status)

    def watchdog(self) -> bool:
        """WATCHDOG=1, only when the unit has a watchdog; returns whether it was sent."""
        if self.watchdog_usec is None:
            return False
        return self._send("WATCHDOG=1")

    def status(self, text: str) -> bool:
        """STATUS=text: one line shown by `systemctl status`."""
        if not isinstance(text, str):
            raise ValueError(f"text must be a string, got {type(text).__name__}")
        return self._send(None, text)

    def reloading(self) -> bool:
        """RELOADING=1: a reload began; send ready() when it is done."""
        return self._send("RELOADING=1")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1: the service is shutting down."""
        return self._send("STOPPING=1", status)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    # --- the wire -----------------------------------------------------------------

    def _send(self, line: str | None, status: str | None = None) -> bool:
        if self.address is None:
            return False
        lines = [] if line is None else [line]
        if status is not None:
            # STATUS is one line; a newline would start another (bogus) assignment.
            lines.append("STATUS=" + " ".join(status.splitlines()))
        payload = ("\n".join(lines) + "\n").encode("utf-8")
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            if self._socket is None:
                # Non-blocking: if the manager's queue is full, this notification is lost,
                # but the frame loop (which sends them) never waits on systemd.
                self._socket = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            self._socket.sendto(payload, target)
            return True
        except OSError as exc:
            level = logging.DEBUG if self._warned else logging.WARNING
            self._warned = True
            log.log(level, "cannot notify systemd at %s: %s", self.address, exc)
            return False

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
