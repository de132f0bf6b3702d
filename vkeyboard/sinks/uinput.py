"""The uinput sink: a kernel virtual keyboard that types into any application.

The evdev-touching part is deliberately thin: one `UInput` device made by `device_factory`, and per
transition exactly `write(EV_KEY, code, 1 or 0)` then `syn()`. Tests pass a recording fake factory.

The device advertises EV_KEY for the layout's codes plus the modifiers, and EV_REP so that the
kernel auto-repeats a held key the way a hardware keyboard does (we never synthesise repeats).
"""
from __future__ import annotations

import grp
import logging
import os
import stat
from collections.abc import Callable, Iterable

import evdev
from evdev import ecodes

from ..errors import UserError
from .base import DEFAULT_MAX_HOLD_S, Sink

log = logging.getLogger(__name__)

DEVICE_NAME = "vkeyboard virtual keyboard"
UINPUT_PATH = "/dev/uinput"
# The group systemd/60-vkeyboard.rules gives write access to /dev/uinput.
UDEV_RULE_GROUP = "input"
UDEV_RULE = "systemd/60-vkeyboard.rules"

# Always advertised, whatever the layout: the virtual typist holds them for shifted characters and
# shortcuts, and an application sees them exactly as a hardware keyboard's.
MODIFIERS = (
    "KEY_LEFTSHIFT", "KEY_RIGHTSHIFT", "KEY_LEFTCTRL", "KEY_RIGHTCTRL",
    "KEY_LEFTALT", "KEY_RIGHTALT", "KEY_LEFTMETA", "KEY_RIGHTMETA",
)


class UInputUnavailable(UserError):
    """/dev/uinput cannot be used; the message says why and what to run."""


def check_uinput(path: str | os.PathLike = UINPUT_PATH) -> None:
    """Raise UInputUnavailable (one line: which problem, what to do) unless `path` is usable.

    In order: missing (the uinput module is not loaded), not writable (which group owns it and
    how to join it, or the udev rule to install), not a character device.
    """
    path = os.fspath(path)
    # 1. Missing: the uinput module creates the node when it loads.
    if not os.path.exists(path):
        raise UInputUnavailable(
            f"{path} does not exist: the uinput kernel module is not loaded; "
            f"run `sudo modprobe uinput` (and list uinput in /etc/modules-load.d/ to load it at boot)")
    st = os.stat(path)
    # 2. Not writable: say which group could write it, since that is the fix.
    if not os.access(path, os.W_OK):
        group = _group_name(st.st_gid)
        mode = stat.S_IMODE(st.st_mode)
        if st.st_gid != 0 and mode & stat.S_IWGRP:
            raise UInputUnavailable(
                f"no permission to write {path} (it belongs to group '{group}', mode {mode:04o}): "
                f"run `sudo usermod -aG {group} $USER` and log in again, or install the udev rule {UDEV_RULE}")
        raise UInputUnavailable(
            f"no permission to write {path} (group '{group}', mode {mode:04o}, no group may write it): "
            f"install the udev rule {UDEV_RULE} (copy it to /etc/udev/rules.d/, then "
            f"`sudo udevadm control --reload && sudo udevadm trigger`) and "
            f"run `sudo usermod -aG {UDEV_RULE_GROUP} $USER`")
    # 3. Something else at that path: uinput is a character device.
    if not stat.S_ISCHR(st.st_mode):
        raise UInputUnavailable(
            f"{path} is not a character device (is the uinput module loaded? `sudo modprobe uinput`)")


def _group_name(gid: int) -> str:
    try:
        return grp.getgrgid(gid).gr_name
    except KeyError:
        return str(gid)


def key_code_numbers(names: Iterable[str], *, argument: str = "codes") -> dict[str, int]:
    """Map evdev key names ("KEY_A") to their numbers; ValueError names `argument` and the name."""
    numbers = {}
    for name in names:
        number = ecodes.ecodes.get(name) if isinstance(name, str) else None
        if number is None or not name.startswith(("KEY_", "BTN_")):
            raise ValueError(f"{argument}: {name!r} is not an evdev key code name (such as 'KEY_A')")
        numbers[name] = number
    return numbers


class UInputSink(Sink):
    """Types through a uinput virtual keyboard.

    codes: the key code names the layout can produce (e.g. `layout.codes`); MODIFIERS are added.
    device_factory: called as `device_factory(events=..., name=DEVICE_NAME)` and must return an
        object with write(type, code, value), syn() and close(). The default (evdev.UInput) is
        preceded by `check_uinput(devnode)` so a missing or forbidden /dev/uinput is one clear line.
    """

    def __init__(self, codes: Iterable[str], *, max_hold_s: float = DEFAULT_MAX_HOLD_S,
                 device_factory: Callable[..., object] = evdev.UInput, devnode: str = UINPUT_PATH):
        super().__init__(max_hold_s=max_hold_s)
        if isinstance(codes, str):
            raise ValueError(f"codes must be a collection of key code names, got the string {codes!r}")
        self._numbers = key_code_numbers([*codes, *MODIFIERS])
        events = {ecodes.EV_KEY: sorted(set(self._numbers.values())), ecodes.EV_REP: []}
        if device_factory is evdev.UInput:
            check_uinput(devnode)
            try:
                self._device = evdev.UInput(events=events, name=DEVICE_NAME, devnode=devnode)
            except (OSError, evdev.UInputError) as exc:
                raise UInputUnavailable(f"cannot create the virtual keyboard on {devnode}: {exc}") from exc
        else:
            self._device = device_factory(events=events, name=DEVICE_NAME)
        log.info("virtual keyboard %r ready with %d keys", DEVICE_NAME, len(events[ecodes.EV_KEY]))

    def _check_code(self, code: str) -> None:
        if code not in self._numbers:
            # The message leaves the key out: exceptions get logged above DEBUG.
            log.debug("refused %s: not in the layout", code)
            raise ValueError("event.code is not a key of this virtual keyboard's layout (DEBUG logs which)")

    def _write(self, code: str, down: bool, timestamp: float) -> None:
        self._device.write(ecodes.EV_KEY, self._numbers[code], 1 if down else 0)
        self._device.syn()

    def _close(self) -> None:
        self._device.close()
