"""The pause control: `pause`, `resume`, `status` over a Unix socket in the runtime directory.

A keystroke injector needs an off switch that works from a terminal while the camera
still sees hands, and only for the people allowed to type through it. So:

- The socket is `<runtime dir>/control.sock` (see `vkeyboard.lock.runtime_dirs`), mode 0600
  in a 0700 directory: only its owner can even connect.
- Each connection's peer credentials (SO_PEERCRED: pid, uid, gid of the connecting
  process, as the kernel recorded them at connect time) are checked again: only
  `allowed_uids` (the daemon's own uid and root) are served. Anyone else gets one
  refusal line and a WARNING naming their uid and pid in the log (not what they sent).
- The protocol is one request line, one JSON reply line, then the server closes:
  `pause` / `resume` / `status` -> `{"ok": true, "paused": ..., "fps": ..., ...}`;
  failures -> `{"ok": false, "error": "..."}`.

Threading (the choice documented): `ControlServer` runs its own background thread and
touches nothing but `DaemonState`, whose methods are locked. It never calls the sink: a
pause only sets a flag, and the frame loop, on its thread, releases the keys and stops
emitting. `pause` waits (up to `apply_timeout_s`) until the loop has done so, so when the
command returns, no key is down.
"""
from __future__ import annotations

import json
import logging
import os
import socket
import stat
import struct
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

from .errors import UserError
from .lock import runtime_dirs

log = logging.getLogger(__name__)

COMMANDS = ("pause", "resume", "status")
SOCKET_NAME = "control.sock"
# A request is one short word; anything longer is not ours and is cut off here.
MAX_REQUEST_BYTES = 256
# struct ucred from <sys/socket.h>: pid_t pid, uid_t uid, gid_t gid (three 32-bit ints).
_UCRED = struct.Struct("3i")


class ControlTarget(Protocol):
    """What the server drives: `vkeyboard.daemon.DaemonState` implements it."""

    def set_paused(self, paused: bool, wait_s: float = 0.0) -> bool: ...

    def snapshot(self) -> dict[str, Any]: ...


def socket_candidates(environ: Mapping[str, str] | None = None) -> list[Path]:
    """Where a control socket may be, most specific first (the daemon binds the first)."""
    return [directory / SOCKET_NAME for directory in runtime_dirs(environ)]


def default_socket_path(environ: Mapping[str, str] | None = None) -> Path:
    return socket_candidates(environ)[0]


def peer_credentials(conn: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a connected AF_UNIX socket."""
    raw = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
    pid, uid, gid = _UCRED.unpack(raw)
    return pid, uid, gid


class ControlServer:
    """Serves the control protocol on a Unix stream socket from a background thread.

    state: the daemon's `DaemonState` (anything with `set_paused` and `snapshot`).
    socket_path: default `default_socket_path()`; its directory is created with mode 0700.
    allowed_uids: uids that may send commands; default {this process's euid, 0 (root)}.
    apply_timeout_s: how long `pause`/`resume` wait for the frame loop to act on them.
    """

    def __init__(
        self,
        state: ControlTarget,
        socket_path: str | os.PathLike[str] | None = None,
        *,
        allowed_uids: Iterable[int] | None = None,
        apply_timeout_s: float = 1.0,
        accept_poll_s: float = 0.2,
    ):
        if apply_timeout_s < 0:
            raise ValueError(f"apply_timeout_s must be >= 0 seconds, got {apply_timeout_s!r}")
        if accept_poll_s <= 0:
            raise ValueError(f"accept_poll_s must be > 0 seconds, got {accept_poll_s!r}")
        self.state = state
        self.socket_path = Path(socket_path) if socket_path is not None else default_socket_path()
        self.allowed_uids = frozenset({os.geteuid(), 0} if allowed_uids is None else allowed_uids)
        self.apply_timeout_s = float(apply_timeout_s)
        self._accept_poll_s = float(accept_poll_s)
        self._listener: socket.socket | None = None
        self._bound_inode: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # --- policy (pure, so tests can drive it without a second user) -----------------

    def is_allowed(self, uid: int) -> bool:
        return uid in self.allowed_uids

    def handle_request(self, line: str, peer_uid: int, peer_pid: int = 0) -> dict[str, Any]:
        """The reply to one request line from a peer with uid peer_uid."""
        if not self.is_allowed(peer_uid):
            log.warning("control socket: refused a connection from uid %d (pid %d): "
                        "only uids %s may control vkeyboard",
                        peer_uid, peer_pid, sorted(self.allowed_uids))
            return {"ok": False,
                    "error": f"refused: uid {peer_uid} may not control vkeyboard "
                             f"(only the user running it, or root)"}
        command = line.strip().lower()
        if command == "pause":
            applied = self.state.set_paused(True, wait_s=self.apply_timeout_s)
            log.info("paused by uid %d (pid %d)", peer_uid, peer_pid)
            return {"ok": True, "applied": applied, **self.state.snapshot()}
        if command == "resume":
            applied = self.state.set_paused(False, wait_s=self.apply_timeout_s)
            log.info("resumed by uid %d (pid %d)", peer_uid, peer_pid)
            return {"ok": True, "applied": applied, **self.state.snapshot()}
        if command == "status":
            return {"ok": True, **self.state.snapshot()}
        shown = command[:32] + ("..." if len(command) > 32 else "")
        return {"ok": False, "error": f"unknown command {shown!r} (allowed: {', '.join(COMMANDS)})"}

    # --- lifecycle ----------------------------------------------------------------------

    def start(self) -> "ControlServer":
        """Bind the socket (mode 0600) and start serving; UserError if another server is live."""
        if self._thread is not None:
            return self
        path = self.socket_path
        try:
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create the runtime directory {path.parent}: {exc.strerror}") from exc
        self._remove_stale(path)
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        try:
            listener.bind(str(path))
            # The 0700 directory already keeps others out; 0600 says so on the socket too.
            os.chmod(path, 0o600)
            listener.listen(8)
        except OSError as exc:
            listener.close()
            raise UserError(f"cannot create the control socket {path}: {exc.strerror}") from exc
        listener.settimeout(self._accept_poll_s)
        self._listener = listener
        self._bound_inode = os.stat(path).st_ino
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="vkeyboard-control", daemon=True)
        self._thread.start()
        log.info("control socket at %s", path)
        return self

    def stop(self) -> None:
        """Stop serving and remove the socket file (only if it is still the one we made)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        try:
            if self._bound_inode is not None and os.stat(self.socket_path).st_ino == self._bound_inode:
                os.unlink(self.socket_path)
        except OSError:
            pass
        self._bound_inode = None

    def __enter__(self) -> "ControlServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the thread ---------------------------------------------------------------------

    @staticmethod
    def _remove_stale(path: Path) -> None:
        """Unlink a socket file left by a dead daemon; refuse to steal a live one."""
        try:
            mode = os.lstat(path).st_mode
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(mode):
            raise UserError(f"{path} exists and is not a socket; remove it and start vkeyboard again")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        probe.settimeout(0.5)
        try:
            probe.connect(str(path))
        except OSError:
            os.unlink(path)  # nobody listens: a leftover
            return
        finally:
            probe.close()
        raise UserError(f"another vkeyboard is serving the control socket {path}")

    def _serve(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                log.exception("control socket: accept failed")
                continue
            try:
                self._handle_connection(conn)
            except Exception:  # noqa: BLE001 - one bad client must not end the control thread
                log.exception("control socket: a request failed")
            finally:
                conn.close()

    def _handle_connection(self, conn: socket.socket) -> None:
        conn.settimeout(2.0)
        pid, uid, _gid = peer_credentials(conn)
        # The request is read even from a refused peer (never parsed), so the peer sees our
        # reply instead of a broken pipe when it writes after we would have closed.
        data = b""
        try:
            while b"\n" not in data and len(data) < MAX_REQUEST_BYTES:
                chunk = conn.recv(MAX_REQUEST_BYTES - len(data))
                if not chunk:
                    break
                data += chunk
        except (TimeoutError, ConnectionError):
            pass
        line = data.split(b"\n", 1)[0].decode("utf-8", "replace") if self.is_allowed(uid) else ""
        reply = self.handle_request(line, uid, pid)
        conn.sendall((json.dumps(reply, sort_keys=True) + "\n").encode("utf-8"))


def client_command(command: str, socket_path: str | os.PathLike[str] | None = None,
                   *, timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one command to the running daemon and return its JSON reply.

    command: "pause", "resume" or "status".
    socket_path: default: the first of `socket_candidates()` that exists.
    Raises UserError (one line) when vkeyboard is not running, the socket refuses us,
    or the daemon answers with an error.
    """
    if command not in COMMANDS:
        raise ValueError(f"command must be one of {', '.join(COMMANDS)}, got {command!r}")
    if socket_path is not None:
        candidates = [Path(socket_path)]
    else:
        candidates = socket_candidates()
    path = next((p for p in candidates if p.exists()), None)
    if path is None:
        where = " or ".join(str(p) for p in candidates)
        raise UserError(f"vkeyboard is not running (no control socket at {where})")
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    conn.settimeout(timeout_s)
    try:
        try:
            conn.connect(str(path))
        except PermissionError:
            raise UserError(f"no permission to use the control socket {path}: only the user running "
                            "vkeyboard, or root, may control it (try sudo)") from None
        except (ConnectionRefusedError, FileNotFoundError):
            raise UserError(f"vkeyboard is not running (stale control socket at {path})") from None
        try:
            conn.sendall(f"{command}\n".encode("ascii"))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed early (a refusal): its reply is still readable
        data = b""
        try:
            while not data.endswith(b"\n"):
                chunk = conn.recv(65536)
                if not chunk:
                    break
                data += chunk
        except ConnectionResetError:
            pass
    except TimeoutError:
        raise UserError(f"vkeyboard did not answer on {path} within {timeout_s:g} s") from None
    finally:
        conn.close()
    try:
        reply = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UserError(f"unreadable reply from {path}: {data[:80]!r}") from None
    if not isinstance(reply, dict):
        raise UserError(f"unreadable reply from {path}: {data[:80]!r}")
    if not reply.get("ok", False):
        raise UserError(str(reply.get("error", "the daemon refused the command")))
    return reply
