"""One vkeyboard at a time: an exclusive flock on a lock file that names its holder.

Two daemons typing from the same camera would double every keystroke, and two
processes cannot share the camera anyway. The first instance takes
`flock(LOCK_EX | LOCK_NB)` on the lock file and writes its pid into it; a second
instance fails to take the lock, reads the pid, and says who holds it.

Why flock and not "does the pid file exist": the kernel drops the lock when its
holder exits, however it exits (SIGKILL, a crash, a power cut of the runtime
tmpfs), so a stale file never blocks a restart. The file itself is never
unlinked: removing a lock file while another process has it open lets two
processes hold "the" lock on two different inodes.

The runtime directory (also home of the control socket) is, in order:
$RUNTIME_DIRECTORY (systemd sets it from the unit's RuntimeDirectory=),
$XDG_RUNTIME_DIR/vkeyboard (a user session), /run/vkeyboard (a system service).
"""
from __future__ import annotations

import errno
import fcntl
import os
import pwd
from collections.abc import Mapping
from pathlib import Path

from .errors import UserError

LOCK_NAME = "vkeyboard.lock"
SYSTEM_RUNTIME_DIR = Path("/run/vkeyboard")


def runtime_dirs(environ: Mapping[str, str] | None = None) -> list[Path]:
    """Candidate runtime directories, most specific first, without duplicates."""
    env = os.environ if environ is None else environ
    found: list[Path] = []
    systemd_dir = env.get("RUNTIME_DIRECTORY", "")
    if systemd_dir:
        # RuntimeDirectory= may list several directories, joined with ":".
        found.append(Path(systemd_dir.split(":")[0]))
    xdg = env.get("XDG_RUNTIME_DIR", "")
    if xdg:
        found.append(Path(xdg) / "vkeyboard")
    found.append(SYSTEM_RUNTIME_DIR)
    unique: list[Path] = []
    for path in found:
        if path not in unique:
            unique.append(path)
    return unique


def runtime_dir(environ: Mapping[str, str] | None = None) -> Path:
    """The runtime directory this process should use (the first candidate)."""
    return runtime_dirs(environ)[0]


def default_lock_path(environ: Mapping[str, str] | None = None) -> Path:
    return runtime_dir(environ) / LOCK_NAME


def _user_of_pid(pid: int | None, fallback_uid: int) -> str:
    """The login name owning process pid (or fallback_uid's name, or the bare uid)."""
    uid = fallback_uid
    if pid is not None:
        try:
            uid = os.stat(f"/proc/{pid}").st_uid
        except OSError:
            pass
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


class InstanceLock:
    """The single-instance lock; use as a context manager or acquire()/release().

    path: the lock file; default `<runtime dir>/vkeyboard.lock`. Its directory is
        created (mode 0700) when missing.
    """

    def __init__(self, path: str | os.PathLike[str] | None = None):
        self.path = Path(path) if path is not None else default_lock_path()
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> "InstanceLock":
        """Take the lock or raise UserError naming the holder's pid and user."""
        if self._fd is not None:
            return self
        try:
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise UserError(
                f"cannot create lock file {self.path}: {exc.strerror}"
                " (run as the service user, or set XDG_RUNTIME_DIR)") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder_pid, holder_uid = self._read_holder(fd)
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise UserError(f"cannot lock {self.path}: {exc.strerror}") from exc
            pid_text = str(holder_pid) if holder_pid is not None else "unknown"
            user = _user_of_pid(holder_pid, holder_uid)
            raise UserError(
                f"another vkeyboard is running (pid {pid_text}, user {user}) holding {self.path}"
            ) from None
        # Ours now: replace whatever an earlier holder left with our pid.
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (the file stays; see the module docstring)."""
        if self._fd is None:
            return
        try:
            os.ftruncate(self._fd, 0)
        except OSError:
            pass
        os.close(self._fd)  # closing the last descriptor releases the flock
        self._fd = None

    @staticmethod
    def _read_holder(fd: int) -> tuple[int | None, int]:
        """(pid written in the file or None, uid owning the file)."""
        try:
            text = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
            owner_uid = os.fstat(fd).st_uid
        except OSError:
            return None, os.getuid()
        return (int(text) if text.isdigit() else None), owner_uid

    def __enter__(self) -> "InstanceLock":
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
