"""Sinks: the exact uinput event sequences (through a recording fake of the evdev device), stuck
keys released, /dev/uinput diagnostics, stdout text, the JSON-lines recorder, and privacy."""
from __future__ import annotations

import grp
import io
import json
import logging
import os
from pathlib import Path
from types import SimpleNamespace

import pytest
from evdev import ecodes

from vkeyboard.errors import UserError
from vkeyboard.events import KeyEvent
from vkeyboard.sinks import (MODIFIERS, RecordSink, StdoutSink, UInputSink, UInputUnavailable,
                             check_uinput, open_sink, parse_sink_spec)
from vkeyboard.sinks.uinput import DEVICE_NAME

GOLDEN = Path(__file__).parent / "golden"
EV_KEY = ecodes.EV_KEY
SYN = "SYN"


class RecordingDevice:
    """Stands in for evdev.UInput: records write/syn/close in order."""

    def __init__(self, events=None, name=None, fail_on=()):
        self.events, self.name = events, name
        self.calls: list = []
        self.fail_on = set(fail_on)  # (code, value) pairs whose write raises OSError
        self.on_write = None

    def write(self, etype, code, value):
        if (code, value) in self.fail_on:
            raise OSError(19, "No such device")
        self.calls.append((etype, code, value))
        if self.on_write is not None:
            self.on_write(etype, code, value)

    def syn(self):
        self.calls.append(SYN)

    def close(self):
        self.calls.append("CLOSE")


def make_uinput(codes=("KEY_A", "KEY_B", "KEY_C"), **kwargs):
    devices = []

    def factory(**kw):
        devices.append(RecordingDevice(**kw))
        return devices[-1]

    sink = UInputSink(list(codes), device_factory=factory, **kwargs)
    return sink, devices[0]


def down(code, t=0.0):
    return KeyEvent(code, True, t)


def up(code, t=0.0):
    return KeyEvent(code, False, t)


A, B, C = ecodes.KEY_A, ecodes.KEY_B, ecodes.KEY_C


# -- uinput: exact sequences -------------------------------------------------------------------

def test_uinput_device_is_named_and_advertises_layout_modifiers_and_autorepeat():
    sink, dev = make_uinput(["KEY_A", "KEY_SPACE"])
    assert dev.name == DEVICE_NAME == "vkeyboard virtual keyboard"
    keys = set(dev.events[EV_KEY])
    assert {ecodes.KEY_A, ecodes.KEY_SPACE} <= keys
    assert {ecodes.ecodes[m] for m in MODIFIERS} <= keys
    assert ecodes.KEY_Z not in keys
    assert ecodes.EV_REP in dev.events  # the kernel auto-repeats held keys


def test_uinput_press_and_release_is_key_syn_key_syn():
    sink, dev = make_uinput()
    sink.emit(down("KEY_A", 1.0))
    assert sink.held == {"KEY_A"}
    sink.emit(up("KEY_A", 1.1))
    assert dev.calls == [(EV_KEY, A, 1), SYN, (EV_KEY, A, 0), SYN]
    assert sink.held == set()


def test_uinput_no_double_down_and_no_stray_up():
    sink, dev = make_uinput()
    sink.emit(up("KEY_B", 0.0))          # not down: ignored
    sink.emit(down("KEY_A", 0.0))
    sink.emit(down("KEY_A", 0.1))        # already down: ignored
    sink.emit(up("KEY_A", 0.2))
    sink.emit(up("KEY_A", 0.3))          # already up: ignored
    assert dev.calls == [(EV_KEY, A, 1), SYN, (EV_KEY, A, 0), SYN]


def test_release_all_releases_in_reverse_press_order_and_twice_is_harmless():
    sink, dev = make_uinput()
    for code in ("KEY_B", "KEY_A", "KEY_C"):
        sink.emit(down(code, 0.5))
    dev.calls.clear()
    sink.release_all()
    assert dev.calls == [(EV_KEY, C, 0), SYN, (EV_KEY, A, 0), SYN, (EV_KEY, B, 0), SYN]
    sink.release_all()
    assert len(dev.calls) == 6
    assert sink.held == set()


def test_close_releases_then_closes_and_everything_after_is_safe():
    sink, dev = make_uinput()
    sink.emit(down("KEY_A"))
    sink.emit(down("KEY_B"))
    sink.close()
    assert dev.calls[-5:] == [(EV_KEY, B, 0), SYN, (EV_KEY, A, 0), SYN, "CLOSE"]
    sink.release_all()
    sink.close()
    assert dev.calls.count("CLOSE") == 1
    with pytest.raises(RuntimeError, match="closed"):
        sink.emit(down("KEY_A"))


def test_context_manager_releases_on_exception():
    sink, dev = make_uinput()
    with pytest.raises(ZeroDivisionError):
        with sink:
            sink.emit(down("KEY_C"))
            1 / 0
    assert dev.calls == [(EV_KEY, C, 1), SYN, (EV_KEY, C, 0), SYN, "CLOSE"]


def test_release_all_goes_on_after_a_failed_write(caplog):
    sink, dev = make_uinput()
    sink.emit(down("KEY_A"))
    sink.emit(down("KEY_B"))
    dev.fail_on = {(B, 0)}
    sink.release_all()  # must not raise
    assert dev.calls[-2:] == [(EV_KEY, A, 0), SYN]
    assert sink.held == set()
    assert "1 of 2 key releases failed" in caplog.text


def test_failed_key_up_stays_held_so_release_all_retries_it():
    sink, dev = make_uinput()
    sink.emit(down("KEY_A"))
    dev.fail_on = {(A, 0)}
    with pytest.raises(OSError):
        sink.emit(up("KEY_A"))
    assert sink.held == {"KEY_A"}
    dev.fail_on = set()
    sink.release_all()
    assert dev.calls[-2:] == [(EV_KEY, A, 0), SYN]


def test_release_all_during_a_key_down_write_still_ends_released():
    # A signal handler runs between two bytecodes of the main thread: here, inside the key-down.
    sink, dev = make_uinput()

    def interrupt(etype, code, value):
        dev.on_write = None
        sink.release_all()

    dev.on_write = interrupt
    sink.emit(down("KEY_A"))
    assert dev.calls[-2:] == [(EV_KEY, A, 0), SYN]
    assert sink.held == set()


def test_max_hold_releases_a_stuck_key_without_naming_it_above_debug(caplog):
    sink, dev = make_uinput(max_hold_s=2.0)
    sink.emit(down("KEY_A", 10.0))
    sink.emit(down("KEY_B", 11.5))
    caplog.set_level(logging.INFO)
    assert sink.check_max_hold(11.9) == ()
    assert sink.check_max_hold(12.5) == ("KEY_A",)
    assert dev.calls[-2:] == [(EV_KEY, A, 0), SYN]
    assert sink.held == {"KEY_B"}
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "max_hold_s" in warnings[0].getMessage()
    assert "KEY_" not in caplog.text
    # A later event runs the check too: KEY_B (down at 11.5) is stuck by 14.0.
    sink.emit(down("KEY_C", 14.0))
    assert dev.calls[-4:] == [(EV_KEY, B, 0), SYN, (EV_KEY, C, 1), SYN]


def test_release_all_with_a_bad_timestamp_still_releases(tmp_path):
    sink = RecordSink(tmp_path / "r.jsonl")
    sink.emit(down("KEY_A", 3.0))
    sink.release_all(timestamp=float("nan"))
    assert sink.held == set()
    assert json.loads((tmp_path / "r.jsonl").read_text().splitlines()[-1]) == {"t": 3.0, "code": "KEY_A", "down": False}
    with pytest.raises(ValueError, match="now must be finite"):
        sink.check_max_hold(float("nan"))


def test_max_hold_must_be_positive_seconds():
    with pytest.raises(ValueError, match="max_hold_s"):
        make_uinput(max_hold_s=0)
    with pytest.raises(ValueError, match="max_hold_s"):
        make_uinput(max_hold_s=float("inf"))


def test_uinput_refuses_unknown_codes_naming_the_argument():
    with pytest.raises(ValueError, match=r"codes: 'KEY_NOPE' is not an evdev key code"):
        make_uinput(["KEY_A", "KEY_NOPE"])
    sink, dev = make_uinput(["KEY_A"])
    with pytest.raises(ValueError, match="event.code") as info:
        sink.emit(down("KEY_Z"))
    assert "KEY_Z" not in str(info.value)  # exception text gets logged; it must not name keys
    assert dev.calls == [] and sink.held == set()


def test_emit_validates_the_event():
    sink, _ = make_uinput()
    with pytest.raises(ValueError, match="event must be a KeyEvent"):
        sink.emit(("KEY_A", True, 0.0))
    with pytest.raises(ValueError, match="event.timestamp"):
        sink.emit(KeyEvent("KEY_A", True, float("nan")))


# -- /dev/uinput diagnostics -------------------------------------------------------------------

def test_check_uinput_missing_says_module_not_loaded(tmp_path):
    path = tmp_path / "uinput"
    with pytest.raises(UInputUnavailable) as info:
        check_uinput(path)
    message = str(info.value)
    assert str(path) in message and "modprobe uinput" in message and "\n" not in message
    assert isinstance(info.value, UserError)


def _some_non_root_group() -> grp.struct_group:
    for g in grp.getgrall():
        if g.gr_gid != 0:
            return g
    pytest.skip("no non-root group on this machine")


def test_check_uinput_no_permission_names_the_owning_group(tmp_path, monkeypatch):
    group = _some_non_root_group()
    path = tmp_path / "uinput"
    path.touch()
    os.chown(path, -1, group.gr_gid)
    path.chmod(0o660)
    # Tests run as root, which may write anything: deny it the way a normal user is denied.
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == str(path) else real_access(p, mode))
    with pytest.raises(UInputUnavailable) as info:
        check_uinput(path)
    message = str(info.value)
    assert "no permission" in message and f"'{group.gr_name}'" in message
    assert f"sudo usermod -aG {group.gr_name} $USER" in message
    assert "60-vkeyboard.rules" in message and "\n" not in message


def test_check_uinput_root_only_node_points_at_the_udev_rule(tmp_path, monkeypatch):
    path = tmp_path / "uinput"
    path.touch()
    os.chown(path, -1, 0)
    path.chmod(0o600)
    monkeypatch.setattr(os, "access", lambda p, mode: False)
    with pytest.raises(UInputUnavailable) as info:
        check_uinput(path)
    message = str(info.value)
    assert "no permission" in message and "0600" in message
    assert "udev rule systemd/60-vkeyboard.rules" in message
    assert "usermod -aG root" not in message  # joining root is never the advice


def test_check_uinput_regular_file_is_not_a_device(tmp_path):
    path = tmp_path / "uinput"
    path.touch()
    with pytest.raises(UInputUnavailable, match="not a character device"):
        check_uinput(path)


def test_uinput_sink_checks_the_node_before_creating_the_device(tmp_path):
    with pytest.raises(UInputUnavailable, match="modprobe uinput"):
        UInputSink(["KEY_A"], devnode=str(tmp_path / "uinput"))


# -- stdout ------------------------------------------------------------------------------------

class TinyLayout:
    """Duck-typed layout: key(code) -> .plain/.shifted, KeyError for codes it lacks."""

    CHARS = {"KEY_H": ("h", "H"), "KEY_I": ("i", "I"), "KEY_1": ("1", "!"), "KEY_SPACE": (" ", " "),
             "KEY_DOT": (".", ">")}
    codes = list(CHARS) + ["KEY_BACKSPACE", "KEY_ENTER"]

    def key(self, code):
        plain, shifted = self.CHARS[code]
        return SimpleNamespace(plain=plain, shifted=shifted)


class FlushCountingStream(io.StringIO):
    """A text stream that notes, at each write, how many earlier writes are still unflushed."""

    def __init__(self, tty=False):
        super().__init__()
        self.tty = tty
        self.unflushed = 0
        self.unflushed_at_write: list[int] = []

    def write(self, text):
        self.unflushed_at_write.append(self.unflushed)
        self.unflushed += 1
        return super().write(text)

    def flush(self):
        self.unflushed = 0
        super().flush()

    def isatty(self):
        return self.tty


def type_keys(sink, codes, shift_codes=()):
    t = 0.0
    for code in codes:
        t += 0.1
        if code.startswith("+"):
            sink.emit(down(code[1:], t))
        elif code.startswith("-"):
            sink.emit(up(code[1:], t))
        else:
            sink.emit(down(code, t))
            sink.emit(up(code, t + 0.05))


def test_stdout_types_text_with_shift_and_flushes_every_character():
    stream = FlushCountingStream()
    sink = StdoutSink(TinyLayout(), stream)
    type_keys(sink, ["+KEY_LEFTSHIFT", "KEY_H", "-KEY_LEFTSHIFT", "KEY_I", "KEY_SPACE",
                     "+KEY_RIGHTSHIFT", "KEY_1", "-KEY_RIGHTSHIFT", "KEY_ENTER"])
    assert stream.getvalue() == "Hi !\n"
    # Every character was flushed before the next one came, and the last one too.
    assert stream.unflushed_at_write == [0] * 5 and stream.unflushed == 0


def test_stdout_backspace_erases_on_a_tty_and_is_kept_on_a_pipe():
    keys = ["KEY_H", "KEY_I", "KEY_BACKSPACE", "KEY_I"]
    tty = FlushCountingStream(tty=True)
    type_keys(StdoutSink(TinyLayout(), tty), keys)
    assert tty.getvalue() == "hi\b \bi"
    pipe = FlushCountingStream(tty=False)
    type_keys(StdoutSink(TinyLayout(), pipe), keys)
    assert pipe.getvalue() == "hi\bi"


def test_stdout_prints_nothing_for_shortcuts_and_unknown_keys():
    stream = FlushCountingStream()
    sink = StdoutSink(TinyLayout(), stream)
    type_keys(sink, ["+KEY_LEFTCTRL", "KEY_H", "-KEY_LEFTCTRL", "KEY_F5", "KEY_I"])
    assert stream.getvalue() == "i"


def test_stdout_with_the_shipped_us_qwerty_layout():
    layout_module = pytest.importorskip("vkeyboard.layout", reason="vkeyboard.layout is not written yet")
    try:
        layout = layout_module.Layout.load("us-qwerty")
    except layout_module.LayoutError as exc:
        pytest.skip(f"no us-qwerty layout yet: {exc}")
    stream = FlushCountingStream()
    type_keys(StdoutSink(layout, stream), ["+KEY_LEFTSHIFT", "KEY_H", "-KEY_LEFTSHIFT", "KEY_I", "KEY_COMMA",
                                           "KEY_SPACE", "KEY_X", "KEY_BACKSPACE", "+KEY_RIGHTSHIFT", "KEY_SLASH"])
    assert stream.getvalue() == "Hi, x\b?"


def test_stdout_needs_a_layout_with_key():
    with pytest.raises(ValueError, match="layout"):
        StdoutSink(object(), io.StringIO())


# -- record ------------------------------------------------------------------------------------

def test_record_writes_one_flushed_json_line_per_transition(tmp_path):
    path = tmp_path / "keys.jsonl"
    sink = RecordSink(path)
    sink.emit(down("KEY_A", 0.25))
    # Flushed as it goes: readable while the sink is still open.
    assert json.loads(path.read_text()) == {"t": 0.25, "code": "KEY_A", "down": True}
    sink.emit(up("KEY_A", 0.5))
    sink.emit(down("KEY_LEFTSHIFT", 1.0))
    sink.emit(down("KEY_B", 1.25))
    lines = path.read_text().splitlines()
    assert len(lines) == 4
    sink.close()  # release_all writes the releases, last pressed first, at the last time seen
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert records[4:] == [{"t": 1.25, "code": "KEY_B", "down": False},
                           {"t": 1.25, "code": "KEY_LEFTSHIFT", "down": False}]


def test_record_matches_the_golden_file_and_truncates_an_old_recording(tmp_path):
    path = tmp_path / "keys.jsonl"
    path.write_text("an old run\n" * 3)
    events = [down("KEY_LEFTSHIFT", 0.125), down("KEY_H", 0.25), up("KEY_H", 0.375),
              up("KEY_LEFTSHIFT", 0.5), down("KEY_I", 0.625), down("KEY_I", 0.7), up("KEY_I", 0.75),
              down("KEY_DOT", 1.0), up("KEY_A", 1.1)]  # a repeated down and a stray up: not recorded
    with RecordSink(path) as sink:
        for event in events:
            sink.emit(event)
        sink.release_all(timestamp=2.5)
    assert path.read_text().splitlines() == (GOLDEN / "record_Hi.jsonl").read_text().splitlines()


def test_record_unwritable_path_is_one_line_user_error(tmp_path):
    with pytest.raises(UserError, match=r"cannot open .*missing.*keys\.jsonl"):
        RecordSink(tmp_path / "missing" / "keys.jsonl")


# -- open_sink ---------------------------------------------------------------------------------

def test_open_sink_specs(tmp_path):
    layout = TinyLayout()
    config = SimpleNamespace(sink=SimpleNamespace(max_hold_s=3.0))  # a Config: .sink is used
    sink = open_sink("uinput", layout, config, device_factory=RecordingDevice)
    assert isinstance(sink, UInputSink) and sink.max_hold_s == 3.0
    stream = io.StringIO()
    sink = open_sink("stdout", layout, SimpleNamespace(max_hold_s=4.0), stream=stream)
    assert isinstance(sink, StdoutSink) and sink.max_hold_s == 4.0
    sink = open_sink(f"record:{tmp_path / 'r.jsonl'}", layout, None)
    assert isinstance(sink, RecordSink) and sink.path == str(tmp_path / "r.jsonl")
    sink.close()


@pytest.mark.parametrize("spec", ["speaker", "record", "record:", "stdout:x", "UINPUT", ""])
def test_open_sink_unknown_spec_names_it_and_the_allowed_forms(spec):
    with pytest.raises(ValueError) as info:
        open_sink(spec, TinyLayout(), None)
    message = str(info.value)
    assert repr(spec) in message and "uinput, stdout, record:FILE" in message


def test_parse_sink_spec():
    assert parse_sink_spec("record:a:b.jsonl") == ("record", "a:b.jsonl")
    assert parse_sink_spec("uinput") == ("uinput", None)


# -- privacy -----------------------------------------------------------------------------------

def _type_secret(tmp_path, stream):
    secret = ["KEY_H", "KEY_I", "KEY_1"]
    layout = TinyLayout()
    sinks = [make_uinput(layout.codes, max_hold_s=1.0)[0], StdoutSink(layout, stream, max_hold_s=1.0),
             RecordSink(tmp_path / "r.jsonl", max_hold_s=1.0)]
    for sink in sinks:
        type_keys(sink, secret)
        sink.emit(down("KEY_DOT", 5.0))
        sink.emit(up("KEY_H", 5.1))          # a stray up
        sink.check_max_hold(9.0)              # KEY_DOT is stuck
        sink.emit(down("KEY_SPACE", 9.5))
        sink.close()


def test_nothing_typed_appears_in_the_logs_at_info(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    _type_secret(tmp_path, io.StringIO())
    assert "max_hold_s" in caplog.text       # the stuck key was reported...
    assert "KEY_" not in caplog.text         # ...without naming any key
    caplog.clear()
    caplog.set_level(logging.DEBUG)
    _type_secret(tmp_path, io.StringIO())
    assert "KEY_DOT" in caplog.text           # DEBUG does name keys: the check above can fail
