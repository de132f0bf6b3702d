"""Layouts: the shipped files' geometry and characters, lookups, fingers, validation errors."""
from __future__ import annotations

import string
from pathlib import Path

import numpy as np
import pytest
import yaml

from vkeyboard.errors import UserError
from vkeyboard.events import KeyEvent
from vkeyboard.layout import (KEY_UNIT_M, Layout, LayoutError, available_layouts, format_layout_yaml,
                              parse_layout_yaml)

U = KEY_UNIT_M
TEXT_LAYOUTS = ["us-qwerty", "us-dvorak", "de-qwertz", "fr-azerty"]
ALL_LAYOUTS = TEXT_LAYOUTS + ["numpad"]


@pytest.fixture(scope="module")
def us() -> Layout:
    return Layout.load("us-qwerty")


def edges_u(key) -> tuple[float, float, float, float]:
    return tuple(round(v / U, 6) for v in key.bounds)


def typing_events(layout: Layout, text: str) -> list[tuple[str, bool]]:
    """Key events a typist would make for `text`: shift held around shifted characters."""
    events = []
    for ch in text:
        key, shift = layout.keys_for_char(ch)[0]
        if shift:
            events.append((layout.shift_key_for(key.code).code, True))
        events += [(key.code, True), (key.code, False)]
        if shift:
            events.append((layout.shift_key_for(key.code).code, False))
    return events


# ------------------------------------------------------------------ geometry

def test_us_qwerty_is_the_ansi_main_block(us):
    assert len(us.keys) == 61
    assert [round(v / U, 6) for v in us.size_m] == [15.0, 5.0]
    assert edges_u(us.key("KEY_GRAVE")) == (0, 0, 1, 1)
    assert edges_u(us.key("KEY_BACKSPACE")) == (13, 0, 15, 1)
    assert edges_u(us.key("KEY_TAB")) == (0, 1, 1.5, 2)
    assert edges_u(us.key("KEY_Q"))[0] == 1.5
    assert edges_u(us.key("KEY_BACKSLASH")) == (13.5, 1, 15, 2)
    assert edges_u(us.key("KEY_CAPSLOCK")) == (0, 2, 1.75, 3)
    assert edges_u(us.key("KEY_A"))[0] == 1.75
    assert edges_u(us.key("KEY_ENTER")) == (12.75, 2, 15, 3)
    assert edges_u(us.key("KEY_LEFTSHIFT")) == (0, 3, 2.25, 4)
    assert edges_u(us.key("KEY_Z"))[0] == 2.25
    assert edges_u(us.key("KEY_RIGHTSHIFT")) == (12.25, 3, 15, 4)
    assert edges_u(us.key("KEY_SPACE")) == (3.75, 4, 10, 5)
    assert [edges_u(us.key(c))[2] for c in ("KEY_LEFTCTRL", "KEY_LEFTMETA", "KEY_LEFTALT")] == [1.25, 2.5, 3.75]
    assert edges_u(us.key("KEY_RIGHTCTRL")) == (13.75, 4, 15, 5)
    # Each row is 1u below the last and every row ends at 15u.
    for row in range(5):
        keys = [k for k in us.keys if k.row == row]
        assert {round(k.y / U, 6) for k in keys} == {row}
        assert round(max(k.x + k.w for k in keys) / U, 6) == 15.0
    assert us.key("KEY_A").center == pytest.approx((2.25 * U, 2.5 * U))


def test_other_main_block_layouts_share_the_physical_keys(us):
    dvorak = Layout.load("us-dvorak")
    assert [(k.code, k.bounds) for k in dvorak.keys] == [(k.code, k.bounds) for k in us.keys]
    for name in ("de-qwertz", "fr-azerty"):
        iso = Layout.load(name)
        assert len(iso.keys) == 62
        assert edges_u(iso.key("KEY_LEFTSHIFT")) == (0, 3, 1.25, 4)
        assert edges_u(iso.key("KEY_102ND")) == (1.25, 3, 2.25, 4)
        assert edges_u(iso.key("KEY_Z"))[0] == 2.25
        assert edges_u(iso.key("KEY_ENTER")) == (13.75, 1, 15, 3)      # tall Enter, lower part
        assert edges_u(iso.key("KEY_BACKSLASH")) == (12.75, 2, 13.75, 3)
        assert edges_u(iso.key("KEY_SPACE")) == edges_u(us.key("KEY_SPACE"))


def test_numpad_is_the_17_key_pad():
    pad = Layout.load("numpad")
    assert len(pad.keys) == 17
    assert [round(v / U, 6) for v in pad.size_m] == [4.0, 5.0]
    assert edges_u(pad.key("KEY_KPPLUS")) == (3, 1, 4, 3)
    assert edges_u(pad.key("KEY_KPENTER")) == (3, 3, 4, 5)
    assert edges_u(pad.key("KEY_KP0")) == (0, 4, 2, 5)
    assert pad.text_for_events(typing_events(pad, "12+7.5*3/4-6\n")) == "12+7.5*3/4-6\n"


# ------------------------------------------------------------------ characters

@pytest.mark.parametrize("name", TEXT_LAYOUTS)
def test_text_layouts_cover_letters_digits_punctuation_and_controls(name):
    layout = Layout.load(name)
    for ch in string.ascii_letters + string.digits + " .,\n\t\b":
        assert layout.keys_for_char(ch), ch
    for code in ("KEY_LEFTSHIFT", "KEY_RIGHTSHIFT", "KEY_ENTER", "KEY_BACKSPACE", "KEY_TAB", "KEY_SPACE"):
        layout.key(code)
    sentence = "The quick brown fox, 1 2 3. Jumps!\tover the lazy dog?\n"
    assert layout.text_for_events(typing_events(layout, sentence)) == sentence


def test_the_characters_are_the_layouts_own():
    us, dvorak = Layout.load("us-qwerty"), Layout.load("us-dvorak")
    de, fr = Layout.load("de-qwertz"), Layout.load("fr-azerty")
    assert [(k.code, s) for k, s in fr.keys_for_char("a")] == [("KEY_Q", False)]
    assert [(k.code, s) for k, s in fr.keys_for_char("1")] == [("KEY_1", True)]   # digits need shift
    assert [(k.code, s) for k, s in fr.keys_for_char("é")] == [("KEY_2", False)]
    assert [(k.code, s) for k, s in de.keys_for_char("z")] == [("KEY_Y", False)]
    assert [(k.code, s) for k, s in de.keys_for_char("Ö")] == [("KEY_SEMICOLON", True)]
    assert [(k.code, s) for k, s in dvorak.keys_for_char("o")] == [("KEY_S", False)]
    assert [(k.code, s) for k, s in us.keys_for_char("A")] == [("KEY_A", True)]
    assert [(k.code, s) for k, s in us.keys_for_char(" ")] == [("KEY_SPACE", False)]


def test_every_printable_ascii_character_types_on_us_qwerty(us):
    printable = "".join(chr(c) for c in range(32, 127))
    for ch in printable:
        ways = us.keys_for_char(ch)
        key, shift = ways[0]
        assert key.char(shift) == ch
        assert shift == (ch in '~!@#$%^&*()_+{}|:"<>?' or ch.isupper())
    assert us.text_for_events(typing_events(us, printable)) == printable
    assert us.can_type(printable) and not us.can_type("naïve")


def test_keys_for_char_names_what_it_cannot_type(us):
    with pytest.raises(ValueError, match=r"us-qwerty.*'é'"):
        us.keys_for_char("é")
    with pytest.raises(ValueError, match=r"^ch: .*'ab'"):
        us.keys_for_char("ab")


def test_text_for_events_shift_backspace_caps_and_chords(us):
    down_up = lambda code: [(code, True), (code, False)]
    events = ([("KEY_LEFTSHIFT", True)] + down_up("KEY_H") + [("KEY_LEFTSHIFT", False)]
              + down_up("KEY_E") + down_up("KEY_L") + down_up("KEY_P")
              + down_up("KEY_BACKSPACE") + down_up("KEY_L") + down_up("KEY_O")
              + [("KEY_RIGHTSHIFT", True)] + down_up("KEY_1") + [("KEY_RIGHTSHIFT", False)]
              + down_up("KEY_ENTER") + down_up("KEY_TAB"))
    assert us.text_for_events(events) == "Hello!\n\t"
    # Shift held across several keys capitalises all of them.
    assert us.text_for_events([("KEY_LEFTSHIFT", True)] + down_up("KEY_O") + down_up("KEY_K")
                              + [("KEY_LEFTSHIFT", False)] + down_up("KEY_K")) == "OKk"
    # Backspace at the start deletes nothing; Caps Lock changes letters only; Ctrl+C types nothing.
    assert us.text_for_events(down_up("KEY_BACKSPACE") + down_up("KEY_A")) == "a"
    assert us.text_for_events(down_up("KEY_CAPSLOCK") + down_up("KEY_A") + down_up("KEY_1")
                              + [("KEY_LEFTSHIFT", True)] + down_up("KEY_B")) == "A1b"
    assert us.text_for_events([("KEY_LEFTCTRL", True)] + down_up("KEY_C") + [("KEY_LEFTCTRL", False)]
                              + down_up("KEY_C")) == "c"
    # KeyEvent values work as they come from the detector.
    assert us.text_for_events([KeyEvent("KEY_X", True, 0.0), KeyEvent("KEY_X", False, 0.1)]) == "x"
    with pytest.raises(ValueError, match=r"events\[0\].*KEY_KP1.*us-qwerty"):
        us.text_for_events([("KEY_KP1", True)])


# ------------------------------------------------------------------ lookups

@pytest.mark.parametrize("name", ALL_LAYOUTS)
def test_key_at_centres_is_that_key(name):
    layout = Layout.load(name)
    centres = np.array([k.center for k in layout.keys])
    assert list(layout.key_index_at(centres)) == list(range(len(layout.keys)))
    for key in layout.keys:
        assert layout.key_at(*key.center) is key
    assert layout.key_index_at(centres).dtype == np.int64


def test_key_at_gaps_edges_and_outside(us):
    de = Layout.load("de-qwertz")
    assert de.key_at(13.6 * U, 1.5 * U) is None              # the ISO Enter's ledge is a gap
    assert de.key_at(13.8 * U, 1.5 * U).code == "KEY_ENTER"
    assert us.key_at(-0.001, 0.5 * U) is None
    assert us.key_at(15 * U + 0.001, 0.5 * U) is None
    assert us.key_at(7 * U, 5 * U + 0.001) is None
    # A point on the edge shared by two keys belongs to exactly one of them.
    assert us.key_at(2.75 * U, 2.5 * U).code == "KEY_S"
    xy = np.array([[2.25 * U, 2.5 * U], [-1.0, -1.0], [7 * U, 4.5 * U]])
    assert list(us.key_index_at(xy)) == [us.codes.index("KEY_A"), -1, us.codes.index("KEY_SPACE")]
    with pytest.raises(ValueError, match=r"^xy: .*\(3,\)"):
        us.key_index_at(np.zeros(3))


def test_a_point_just_off_the_keys_snaps_to_the_nearest_key(us):
    space = us.key("KEY_SPACE")
    below_space = [[space.x + space.w / 2, space.y + space.h + 0.003]]     # 3 mm in front of it
    assert list(us.key_index_at(below_space)) == [-1]
    assert list(us.key_index_at(below_space, snap_m=0.006)) == [us.codes.index("KEY_SPACE")]
    far = [[space.x + space.w / 2, space.y + space.h + 0.010]]
    assert list(us.key_index_at(far, snap_m=0.006)) == [-1]
    # A point on a key is unchanged by snapping, and a gap gets its nearest neighbour.
    xy = np.array([[2.25 * U, 2.5 * U]])
    assert list(us.key_index_at(xy, snap_m=0.006)) == [us.codes.index("KEY_A")]
    de = Layout.load("de-qwertz")
    assert de.key_index_at([[13.6 * U, 1.5 * U]], snap_m=0.006)[0] >= 0
    with pytest.raises(ValueError, match="snap_m"):
        us.key_index_at(xy, snap_m=-0.001)


def test_key_contains_with_margin_and_unknown_code(us):
    a = us.key("KEY_A")
    cx, cy = a.center
    assert a.contains(cx, cy, margin=0.009) and not a.contains(cx, cy, margin=0.01)
    assert a.contains(a.x - 0.001, cy, margin=-0.002) and not a.contains(a.x - 0.001, cy)
    with pytest.raises(KeyError, match=r"KEY_KP1.*us-qwerty"):
        us.key("KEY_KP1")
    assert len(us.codes) == 61 and us.codes[0] == "KEY_GRAVE"


# ------------------------------------------------------------------ fingers

def test_finger_for_home_row_inner_columns_shift_and_thumbs(us):
    expected = {
        "KEY_A": ("left", "little"), "KEY_S": ("left", "ring"), "KEY_D": ("left", "middle"),
        "KEY_F": ("left", "index"), "KEY_G": ("left", "index"), "KEY_H": ("right", "index"),
        "KEY_J": ("right", "index"), "KEY_K": ("right", "middle"), "KEY_L": ("right", "ring"),
        "KEY_SEMICOLON": ("right", "little"), "KEY_T": ("left", "index"), "KEY_B": ("left", "index"),
        "KEY_Y": ("right", "index"), "KEY_N": ("right", "index"), "KEY_5": ("left", "index"),
        "KEY_6": ("right", "index"), "KEY_LEFTSHIFT": ("left", "little"),
        "KEY_RIGHTSHIFT": ("right", "little"), "KEY_ENTER": ("right", "little"),
        "KEY_BACKSPACE": ("right", "little"), "KEY_TAB": ("left", "little"),
        "KEY_CAPSLOCK": ("left", "little"), "KEY_SPACE": ("right", "thumb"),
    }
    assert {code: us.finger_for(code) for code in expected} == expected
    for code in us.codes:                                     # every key has a finger
        hand, finger = us.finger_for(code)
        assert hand in ("left", "right") and finger in ("thumb", "index", "middle", "ring", "little")
    # Physical position decides: on AZERTY the "a" (KEY_Q) is still the left little finger's.
    assert Layout.load("fr-azerty").finger_for("KEY_Q") == ("left", "little")
    assert us.shift_key_for("KEY_A").code == "KEY_RIGHTSHIFT"
    assert us.shift_key_for("KEY_L").code == "KEY_LEFTSHIFT"


def test_home_keys(us):
    assert {f: k.code for f, k in us.home_keys("left").items()} == {
        "little": "KEY_A", "ring": "KEY_S", "middle": "KEY_D", "index": "KEY_F", "thumb": "KEY_SPACE"}
    assert {f: k.code for f, k in us.home_keys("right").items()} == {
        "index": "KEY_J", "middle": "KEY_K", "ring": "KEY_L", "little": "KEY_SEMICOLON", "thumb": "KEY_SPACE"}
    pad = Layout.load("numpad")
    assert {f: k.code for f, k in pad.home_keys("right").items()} == {
        "index": "KEY_KP4", "middle": "KEY_KP5", "ring": "KEY_KP6", "little": "KEY_KPPLUS", "thumb": "KEY_KP0"}
    assert pad.home_keys("left") == {}
    assert pad.finger_for("KEY_KP7") == ("right", "index") and pad.finger_for("KEY_KP0") == ("right", "thumb")
    with pytest.raises(ValueError, match=r"^hand: .*'middle'"):
        us.home_keys("middle")


# ------------------------------------------------------------------ search path and writing

def test_search_path_env_first_then_checkout(tmp_path, monkeypatch):
    text = Path(Layout.load("numpad").source).read_text().replace("name: numpad", "name: my-pad")
    (tmp_path / "numpad.yaml").write_text(text)
    monkeypatch.setenv("VKEYBOARD_LAYOUTS", str(tmp_path))
    assert Layout.load("numpad").name == "my-pad"
    assert available_layouts()["numpad"] == tmp_path / "numpad.yaml"
    monkeypatch.delenv("VKEYBOARD_LAYOUTS")
    assert Layout.load("numpad").name == "numpad"
    assert set(ALL_LAYOUTS) <= set(available_layouts())
    with pytest.raises(LayoutError, match=r"no layout named 'no-such'.*layouts.*VKEYBOARD_LAYOUTS"):
        Layout.load("no-such")
    with pytest.raises(LayoutError, match=r"missing\.yaml: no such layout file"):
        Layout.load(tmp_path / "missing.yaml")


@pytest.mark.parametrize("name", ALL_LAYOUTS)
def test_writer_round_trips_every_shipped_layout(name):
    layout = Layout.load(name)
    data = yaml.safe_load(Path(layout.source).read_text())
    again = Layout.from_dict(parse_layout_yaml(format_layout_yaml(data), "rewritten"), "rewritten")
    assert again.keys == layout.keys and again.name == layout.name


# ------------------------------------------------------------------ validation

GOOD = """\
version: 1
name: tiny
rows:
  - y: 0
    keys:
      - {code: KEY_A, x: 0, plain: "a", shifted: "A"}
      - {code: KEY_B, plain: "b", shifted: "B"}
      - {code: KEY_LEFTSHIFT, w: 2, plain: null}
"""


def load_text(tmp_path: Path, text: str) -> Layout:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return Layout.load(path)


def test_a_small_valid_file_and_its_defaults(tmp_path):
    layout = load_text(tmp_path, GOOD)
    assert [edges_u(k) for k in layout.keys] == [(0, 0, 1, 1), (1, 0, 2, 1), (2, 0, 4, 1)]
    assert layout.key("KEY_LEFTSHIFT").shifted is None
    assert load_text(tmp_path, GOOD.replace("  - y: 0\n", "  - y: 3\n")).key("KEY_A").y == 0.0  # origin at bbox
    assert load_text(tmp_path, GOOD + "unit_mm: 18\n").size_m == pytest.approx((0.072, 0.018))


@pytest.mark.parametrize("old, new, message", [
    ("KEY_B,", "KEY_BB,", r"bad\.yaml: rows\[0\]\.keys\[1\] \(KEY_BB\): unknown evdev key code 'KEY_BB'"),
    ("KEY_B,", "KEY_A,", r"rows\[0\]\.keys\[1\] \(KEY_A\): duplicate code KEY_A, already used by rows\[0\]\.keys\[0\]"),
    ("{code: KEY_B,", "{code: KEY_B, x: 0.5,",
     r"rows\[0\]\.keys\[1\] \(KEY_B\): overlaps rows\[0\]\.keys\[0\] \(KEY_A\) by 0\.50u x 1\.00u"),
    ("{code: KEY_B, ", "{", r"rows\[0\]\.keys\[1\]: missing field 'code'"),
    ('plain: "b", ', "", r"rows\[0\]\.keys\[1\] \(KEY_B\): missing field 'plain'"),
    ("version: 1\n", "", r"bad\.yaml: missing field 'version'"),
    ("version: 1", "version: 2", r"bad\.yaml: version 2 is not supported .*version 1"),
    ("name: tiny\n", "", r"bad\.yaml: missing field 'name'"),
    ("    keys:\n", "    kees:\n", r"rows\[0\]: unknown field 'kees'"),
    ("w: 2", "w: wide", r"rows\[0\]\.keys\[2\] \(KEY_LEFTSHIFT\): field 'w' must be a number, got 'wide'"),
    ("w: 2", "w: -2", r"\(KEY_LEFTSHIFT\): field 'w' must be positive"),
    ('plain: "b"', "plain: 1", r"\(KEY_B\): field 'plain' must be one character in quotes .*int"),
    ('shifted: "B"', 'shifted: "BB"', r"\(KEY_B\): field 'shifted' must be one character, got 'BB'"),
    ('shifted: "B"', 'shfited: "B"', r"\(KEY_B\): unknown field 'shfited'"),
    ("{code: KEY_B,", "{code: KEY_B, plain: 'b',", r"bad\.yaml: line 7: not valid YAML \(field 'plain' given twice\)"),
    ('shifted: "B"}', 'shifted: "B"', r"bad\.yaml: line 8: not valid YAML"),
    ("rows:", "rows: []\nold:", r"bad\.yaml: unknown field 'old'"),
])
def test_validation_errors_name_file_key_and_problem(tmp_path, old, new, message):
    assert old in GOOD
    with pytest.raises(LayoutError, match=message) as info:
        load_text(tmp_path, GOOD.replace(old, new, 1))
    text = str(info.value)
    assert "\n" not in text and str(tmp_path / "bad.yaml") in text
    assert isinstance(info.value, UserError) and isinstance(info.value, ValueError)


def test_validation_of_the_file_as_a_whole(tmp_path):
    with pytest.raises(LayoutError, match=r"bad\.yaml: expected a mapping .*an empty file"):
        load_text(tmp_path, "")
    with pytest.raises(LayoutError, match=r"bad\.yaml: field 'rows' must be a non-empty list"):
        load_text(tmp_path, "version: 1\nname: x\nrows: []\n")
    with pytest.raises(LayoutError, match=r"rows\[0\]: missing field 'keys'"):
        load_text(tmp_path, "version: 1\nname: x\nrows:\n  - y: 0\n")
    # Touching keys and slivers under the tolerance are fine.
    ok = GOOD.replace("{code: KEY_B,", "{code: KEY_B, x: 0.995,")
    assert len(load_text(tmp_path, ok).keys) == 3
