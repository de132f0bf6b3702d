"""Keyboard layouts: where each key lies on the desk and what it types.

A layout is a set of axis-aligned key rectangles in the *layout frame*: origin at the
top-left corner of the layout's bounding box, x to the right along the rows, y from the
top row towards the typist (z = x × y points into the desk), metres.  Each key carries
its evdev code name (``KEY_A``) and the characters it types without and with shift.

The evdev code is the *physical position* of the key, named as the kernel names it for a
US keymap: on AZERTY the key that types "a" is ``KEY_Q``.  The characters are what the
layout produces there; vkeyboard emits codes and the desktop's keymap turns them into text.

The file format (YAML, ``version: 1``), in key units (1u = 19.05 mm unless ``unit_mm``
says otherwise)::

    version: 1
    name: us-qwerty
    description: ...              # optional
    unit_mm: 19.05                # optional, the size of 1u
    rows:
      - y: 0                      # top of the row in key units; default: previous row + 1
        keys:
          - {code: KEY_GRAVE, x: 0, plain: "`", shifted: "~"}
          - {code: KEY_1, plain: "1", shifted: "!"}
          - {code: KEY_BACKSPACE, w: 2, plain: "\\b"}

Per key: ``code`` (required); ``x`` (default: the previous key's right edge, 0 for the
first key of a row); ``y`` (default: the row's y); ``w``, ``h`` (default 1); ``plain``
(required: one character, or null for keys that type none like shift); ``shifted``
(default: the same as ``plain``; null for none).  Special characters: space " ",
enter "\\n", tab "\\t", backspace "\\b".

Where ``Layout.load(name)`` looks, in order: an explicit path (anything with a ``/`` or
ending in ``.yaml``/``.yml``); each directory of ``$VKEYBOARD_LAYOUTS`` (``:``-separated);
the checkout's ``layouts/`` beside the package (``Path(__file__).parents[1] / "layouts"``,
which an editable install also uses); ``/usr/share/vkeyboard/layouts``.
"""
from __future__ import annotations

import json
import math
import os
import re
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import yaml

from .errors import UserError

KEY_UNIT_M = 0.01905
"""One key unit (1u), the standard key pitch, metres."""

FORMAT_VERSION = 1
SYSTEM_LAYOUT_DIR = Path("/usr/share/vkeyboard/layouts")
CHECKOUT_LAYOUT_DIR = Path(__file__).resolve().parents[1] / "layouts"

HANDS = ("left", "right")
FINGERS = ("thumb", "index", "middle", "ring", "little")
SHIFT_CODES = ("KEY_LEFTSHIFT", "KEY_RIGHTSHIFT")
# Chords with these held are commands (Ctrl+C), not text; AltGr's third level is not modelled.
_COMMAND_MODIFIERS = frozenset({"KEY_LEFTCTRL", "KEY_RIGHTCTRL", "KEY_LEFTALT", "KEY_RIGHTALT",
                                "KEY_LEFTMETA", "KEY_RIGHTMETA"})
# The four control characters a key may type; every other character must be printable.
SPECIAL_CHARS = {" ": "space", "\n": "enter", "\t": "tab", "\b": "backspace"}


@dataclass(frozen=True)
class LayoutTolerances:
    """How strict the loader is about geometry."""

    # Keys may overlap by this much (key units) before it is an error: hand-written
    # decimals such as 1.33 + 1.67 leave slivers that are not real overlaps.
    overlap_u: float = 0.01


class LayoutError(UserError, ValueError):
    """A layout file or dict that cannot be used; the message is one line naming
    the file, the key and the problem."""


@dataclass(frozen=True)
class Key:
    """One key: a rectangle in the layout frame and what it types.

    code: evdev key code name of the physical position, e.g. "KEY_A".
    x, y: top-left corner, metres, layout frame.   w, h: width and height, metres.
    plain, shifted: the character typed without / with shift, or None.
    row: index of the row in the layout file the key is listed in.
    """

    code: str
    x: float
    y: float
    w: float
    h: float
    plain: str | None
    shifted: str | None
    row: int

    @property
    def center(self) -> tuple[float, float]:
        """(x, y) of the key's centre, metres, layout frame."""
        return (self.x + 0.5 * self.w, self.y + 0.5 * self.h)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1), metres, layout frame."""
        return (self.x, self.y, self.x + self.w, self.y + self.h)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether the point (x, y) (metres, layout frame) lies on the key.

        margin: metres; the key's outline shrunk by this much on every side (a negative
        margin grows it).  Edges count as inside.
        """
        return (self.x + margin <= x <= self.x + self.w - margin
                and self.y + margin <= y <= self.y + self.h - margin)

    def char(self, shift: bool, caps_lock: bool = False) -> str | None:
        """The character this key types with the given modifier state, or None.

        Caps Lock swaps the case of letters only (a key whose shifted character is its
        plain one in upper case), as on a PC.
        """
        if caps_lock and self.plain is not None and self.plain.isalpha() \
                and self.shifted == self.plain.upper() != self.plain:
            shift = not shift
        return self.shifted if shift else self.plain


# Standard touch-typing assignment by physical position (evdev code = US position).
# Home row A S D F / J K L ; ; the index fingers also take the inner columns
# (5 T G B and 6 Y H N); the little fingers everything outwards of the home block.
_FINGER_TABLE: dict[str, tuple[str, str]] = {}


def _assign(hand: str, finger: str, codes: str) -> None:
    for code in codes.split():
        _FINGER_TABLE["KEY_" + code] = (hand, finger)


_assign("left", "little", "ESC GRAVE 1 TAB Q CAPSLOCK A LEFTSHIFT 102ND Z LEFTCTRL LEFTMETA")
_assign("left", "ring", "2 W S X")
_assign("left", "middle", "3 E D C")
_assign("left", "index", "4 5 R T F G V B")
_assign("left", "thumb", "LEFTALT")
_assign("right", "thumb", "SPACE RIGHTALT")
_assign("right", "index", "6 7 Y U H J N M")
_assign("right", "middle", "8 I K COMMA")
_assign("right", "ring", "9 O L DOT")
_assign("right", "little", "0 MINUS EQUAL BACKSPACE P LEFTBRACE RIGHTBRACE BACKSLASH "
        "SEMICOLON APOSTROPHE ENTER SLASH RIGHTSHIFT RIGHTMETA COMPOSE RIGHTCTRL")
# Numeric pad, right hand: index on the 7/4/1 column, middle 5, ring 6, little on the
# outer column, thumb on 0.
_assign("right", "index", "NUMLOCK KP7 KP4 KP1")
_assign("right", "middle", "KPSLASH KP8 KP5 KP2")
_assign("right", "ring", "KPASTERISK KP9 KP6 KP3 KPDOT")
_assign("right", "little", "KPMINUS KPPLUS KPENTER")
_assign("right", "thumb", "KP0")

# The rest key of each finger: the main block's home row, else the numeric pad's.
_HOME_CODES = {
    "left": ({"little": "KEY_A", "ring": "KEY_S", "middle": "KEY_D", "index": "KEY_F",
              "thumb": "KEY_SPACE"},),
    "right": ({"index": "KEY_J", "middle": "KEY_K", "ring": "KEY_L", "little": "KEY_SEMICOLON",
               "thumb": "KEY_SPACE"},
              {"index": "KEY_KP4", "middle": "KEY_KP5", "ring": "KEY_KP6", "little": "KEY_KPPLUS",
               "thumb": "KEY_KP0"}),
}


@dataclass(frozen=True)
class Layout:
    """A keyboard layout: its keys in the layout frame (metres) and what they type.

    name: the layout's name (``us-qwerty``).  keys: in file order.
    source: the file it came from, for error messages.
    """

    name: str
    keys: tuple[Key, ...]
    source: str = "<memory>"
    description: str = ""
    unit_m: float = KEY_UNIT_M
    _by_code: dict = field(init=False, repr=False, compare=False)
    _rects: np.ndarray = field(init=False, repr=False, compare=False)
    _by_char: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.keys:
            raise ValueError(f"keys: layout {self.name!r} has no keys")
        by_code: dict[str, int] = {}
        for i, key in enumerate(self.keys):
            if key.code in by_code:
                raise ValueError(f"keys: duplicate code {key.code} in layout {self.name!r}")
            by_code[key.code] = i
        object.__setattr__(self, "_by_code", by_code)
        object.__setattr__(self, "_rects", np.array([k.bounds for k in self.keys], dtype=np.float64))
        # Every way to type a character, unshifted ways first (fewer keys to strike).
        by_char: dict[str, list[tuple[int, bool]]] = {}
        for needs_shift in (False, True):
            for i, key in enumerate(self.keys):
                ch = key.shifted if needs_shift else key.plain
                if ch is None or (needs_shift and ch == key.plain):
                    continue
                by_char.setdefault(ch, []).append((i, needs_shift))
        object.__setattr__(self, "_by_char", by_char)

    # ---------------------------------------------------------------- loading

    @classmethod
    def load(cls, name_or_path: str | os.PathLike) -> "Layout":
        """Load a layout by name (``us-qwerty``) from the search path, or from a file path."""
        path = find_layout(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise LayoutError(f"{path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
        except OSError as exc:
            raise LayoutError(f"{path}: cannot read the layout file ({exc.strerror})") from None
        return cls.from_dict(parse_layout_yaml(text, str(path)), source=str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<memory>",
                  tolerances: LayoutTolerances = LayoutTolerances()) -> "Layout":
        """Validate a parsed layout file (key units) and build the layout (metres).

        Raises LayoutError naming `source`, the key and the problem.
        """
        return _LayoutReader(source, tolerances).read(data)

    # ---------------------------------------------------------------- geometry

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the layout's bounding box, metres."""
        return (float(self._rects[:, 2].max()), float(self._rects[:, 3].max()))

    @property
    def codes(self) -> tuple[str, ...]:
        """Every key's evdev code name, in file order (a uinput device's capabilities)."""
        return tuple(k.code for k in self.keys)

    def key(self, code: str) -> Key:
        """The key with evdev code name `code`; KeyError naming the code and the layout."""
        try:
            return self.keys[self._by_code[code]]
        except (KeyError, TypeError):
            raise KeyError(f"no key {code!r} in layout {self.name!r} ({self.source})") from None

    def key_at(self, x: float, y: float) -> Key | None:
        """The key under the point (x, y), metres, layout frame; None in a gap or outside."""
        i = int(self.key_index_at(np.array([[x, y]], dtype=np.float64))[0])
        return None if i < 0 else self.keys[i]

    def key_index_at(self, xy: np.ndarray, snap_m: float = 0.0) -> np.ndarray:
        """Index into `keys` of the key under each point, -1 where there is none.

        xy: (n, 2) float, metres, layout frame.  Returns (n,) int64.
        A key covers [x0, x1) × [y0, y1), so a point on an edge shared by two
        neighbours belongs to exactly one of them (the right/lower one).
        snap_m: a point on no key but within this distance of one (in a gap, or just
        beyond the layout's edge) gets the nearest key.
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy: expected shape (n, 2), got {xy.shape}")
        if not (np.isfinite(snap_m) and snap_m >= 0):
            raise ValueError(f"snap_m must be a distance >= 0 in metres, got {snap_m!r}")
        px, py = xy[:, 0:1], xy[:, 1:2]                                   # (n, 1)
        r = self._rects                                                    # (k, 4)
        inside = (px >= r[:, 0]) & (px < r[:, 2]) & (py >= r[:, 1]) & (py < r[:, 3])  # (n, k)
        index = np.argmax(inside, axis=1).astype(np.int64)
        off = ~inside.any(axis=1)
        index[off] = -1
        if snap_m > 0 and off.any():
            # Distance from each point to each key's rectangle (0 inside it).
            dx = np.maximum(np.maximum(r[:, 0] - px[off], px[off] - r[:, 2]), 0.0)   # (m, k)
            dy = np.maximum(np.maximum(r[:, 1] - py[off], py[off] - r[:, 3]), 0.0)
            d = np.hypot(dx, dy)
            nearest = np.argmin(d, axis=1)
            near = d[np.arange(len(nearest)), nearest] <= snap_m
            index[np.flatnonzero(off)[near]] = nearest[near]
        return index

    # ---------------------------------------------------------------- characters

    def keys_for_char(self, ch: str) -> list[tuple[Key, bool]]:
        """Every way to type `ch`: [(key, needs_shift)], unshifted ways first.

        E.g. "A" -> [(KEY_A, True)].  ValueError naming the character when the layout
        cannot type it.
        """
        if not isinstance(ch, str) or len(ch) != 1:
            raise ValueError(f"ch: expected one character, got {ch!r}")
        ways = self._by_char.get(ch)
        if not ways:
            raise ValueError(f"ch: layout {self.name!r} cannot type {ch!r} "
                             f"(no key types it, with or without shift)")
        return [(self.keys[i], needs_shift) for i, needs_shift in ways]

    def can_type(self, text: str) -> bool:
        """Whether every character of `text` has a key (with or without shift)."""
        return all(ch in self._by_char for ch in text)

    def text_for_events(self, events: Iterable[Any]) -> str:
        """The text a sequence of key events types on this layout.

        events: (code, down) pairs or objects with ``.code`` and ``.down`` (KeyEvent),
        in time order.  Either shift held gives the shifted character; Caps Lock toggles
        the case of letters; backspace deletes the previous character; enter types
        "\\n" and tab "\\t"; a key struck while Ctrl, Alt or Super is held types nothing.
        ValueError naming the code if an event's key is not in this layout.
        """
        held: set[str] = set()
        caps_lock = False
        out: list[str] = []
        for i, event in enumerate(events):
            code, down = (event.code, event.down) if hasattr(event, "code") else event
            if code not in self._by_code:
                raise ValueError(f"events[{i}]: code {code!r} is not a key of layout {self.name!r}")
            if not down:
                held.discard(code)
                continue
            held.add(code)
            if code == "KEY_CAPSLOCK":
                caps_lock = not caps_lock
                continue
            if held & _COMMAND_MODIFIERS:
                continue
            shift = any(s in held for s in SHIFT_CODES)
            ch = self.keys[self._by_code[code]].char(shift, caps_lock)
            if ch == "\b":
                if out:
                    out.pop()
            elif ch is not None:
                out.append(ch)
        return "".join(out)

    # ---------------------------------------------------------------- fingers

    def finger_for(self, code: str) -> tuple[str, str]:
        """(hand, finger) that strikes `code` in standard touch typing.

        hand: "left" | "right"; finger: "thumb" | "index" | "middle" | "ring" | "little".
        Space goes to the right thumb (both thumbs rest on it; see home_keys).  A key
        outside the touch-typing table (F-keys, arrows, ...) goes to the finger of the
        nearest table key by horizontal distance, thumbs excluded.
        """
        key = self.key(code)
        if code in _FINGER_TABLE:
            return _FINGER_TABLE[code]
        best, best_dist = None, math.inf
        for other in self.keys:
            assigned = _FINGER_TABLE.get(other.code)
            if assigned is None or assigned[1] == "thumb":
                continue
            dist = abs(other.center[0] - key.center[0])
            if dist < best_dist:
                best, best_dist = assigned, dist
        if best is None:
            raise ValueError(f"code: no touch-typing finger for {code} in layout {self.name!r} "
                             f"(it has none of the standard keys to take one from)")
        return best

    def home_keys(self, hand: str) -> dict[str, Key]:
        """The rest key of each finger of `hand` ("left" | "right"): finger -> Key.

        Left: A S D F and space for the thumb; right: J K L ; and space; on a numeric pad
        (right hand only) 4 5 6 + and 0.  Fingers whose rest key the layout lacks are
        absent (a numeric pad gives the left hand none).
        """
        if hand not in HANDS:
            raise ValueError(f"hand: expected 'left' or 'right', got {hand!r}")
        for table in _HOME_CODES[hand]:
            found = {finger: self.key(code) for finger, code in table.items() if code in self._by_code}
            if any(finger != "thumb" for finger in found):
                return found
        return {}

    def shift_key_for(self, code: str) -> Key:
        """The shift key to hold while striking `code` for its shifted character: the one
        on the other hand (touch typing), else whichever shift the layout has."""
        hand = self.finger_for(code)[0]
        preferred = ["KEY_RIGHTSHIFT", "KEY_LEFTSHIFT"] if hand == "left" else ["KEY_LEFTSHIFT", "KEY_RIGHTSHIFT"]
        for shift in preferred:
            if shift in self._by_code:
                return self.key(shift)
        raise ValueError(f"code: layout {self.name!r} has no shift key to type shifted {code}")


# -------------------------------------------------------------------- search path

def layout_search_path() -> list[Path]:
    """Directories searched for ``<name>.yaml``, in order."""
    dirs = [Path(p) for p in os.environ.get("VKEYBOARD_LAYOUTS", "").split(os.pathsep) if p]
    dirs += [CHECKOUT_LAYOUT_DIR, SYSTEM_LAYOUT_DIR]
    return dirs


def _looks_like_path(name_or_path: str) -> bool:
    return "/" in name_or_path or os.sep in name_or_path or name_or_path.endswith((".yaml", ".yml"))


def find_layout(name_or_path: str | os.PathLike) -> Path:
    """The file of a layout given by name or path; LayoutError listing where it looked."""
    text = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or _looks_like_path(text):
        path = Path(text)
        if not path.is_file():
            raise LayoutError(f"{path}: no such layout file")
        return path
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+-]*", text):
        raise LayoutError(f"layout name {text!r}: expected a name like 'us-qwerty' or a path to a .yaml file")
    dirs = layout_search_path()
    for directory in dirs:
        for ext in (".yaml", ".yml"):
            path = directory / (text + ext)
            if path.is_file():
                return path
    known = ", ".join(sorted(available_layouts())) or "none"
    raise LayoutError(f"no layout named {text!r} in {', '.join(map(str, dirs))} (found: {known}); "
                      f"pass a path to a .yaml file or add its directory to $VKEYBOARD_LAYOUTS")


def available_layouts() -> dict[str, Path]:
    """name -> file of every layout on the search path (the first of a name wins)."""
    found: dict[str, Path] = {}
    for directory in layout_search_path():
        if not directory.is_dir():
            continue
        for path in sorted(directory.iterdir()):
            if path.suffix in (".yaml", ".yml") and path.is_file():
                found.setdefault(path.stem, path)
    return found


# -------------------------------------------------------------------- evdev codes

# Used when python-evdev is not importable: the keyboard keys of linux/input-event-codes.h.
_FALLBACK_KEY_NAMES = frozenset(
    ["KEY_" + c for c in "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789"]
    + [f"KEY_F{i}" for i in range(1, 25)]
    + [f"KEY_KP{i}" for i in range(10)]
    + ["KEY_" + n for n in (
        "ESC MINUS EQUAL BACKSPACE TAB LEFTBRACE RIGHTBRACE ENTER LEFTCTRL SEMICOLON APOSTROPHE "
        "GRAVE LEFTSHIFT BACKSLASH COMMA DOT SLASH RIGHTSHIFT KPASTERISK LEFTALT SPACE CAPSLOCK "
        "NUMLOCK SCROLLLOCK KPMINUS KPPLUS KPDOT KPENTER KPSLASH KPEQUAL KPCOMMA 102ND RO YEN "
        "ZENKAKUHANKAKU KATAKANA HIRAGANA HENKAN MUHENKAN KATAKANAHIRAGANA HANGEUL HANJA "
        "RIGHTCTRL RIGHTALT RIGHTMETA LEFTMETA COMPOSE MENU SYSRQ PRINT PAUSE INSERT DELETE HOME "
        "END PAGEUP PAGEDOWN UP DOWN LEFT RIGHT FN LINEFEED MUTE VOLUMEDOWN VOLUMEUP POWER "
        "PLAYPAUSE NEXTSONG PREVIOUSSONG STOPCD").split()])


def known_key_names() -> frozenset[str]:
    """Every evdev KEY_* name (python-evdev's table, or a built-in list without it)."""
    global _KNOWN_KEY_NAMES
    if _KNOWN_KEY_NAMES is None:
        try:
            from evdev import ecodes
            _KNOWN_KEY_NAMES = frozenset(n for n in ecodes.ecodes if n.startswith("KEY_"))
        except ImportError:
            _KNOWN_KEY_NAMES = _FALLBACK_KEY_NAMES
    return _KNOWN_KEY_NAMES


_KNOWN_KEY_NAMES: frozenset[str] | None = None


# -------------------------------------------------------------------- reading

class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that refuses a mapping with the same field twice (PyYAML would keep the
    last silently, hiding a typo in a hand-edited file)."""


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"field {key!r} given twice",
                                                    key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


def parse_layout_yaml(text: str, source: str) -> Any:
    """YAML text -> the plain data; LayoutError with the line number on a syntax error."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise LayoutError(f"{source}: {where}not valid YAML ({problem}); fix the syntax there") from None


_TOP_FIELDS = ("version", "name", "description", "unit_mm", "rows")
_ROW_FIELDS = ("y", "keys")
_KEY_FIELDS = ("code", "x", "y", "w", "h", "plain", "shifted")


def find_overlap(rects_u: np.ndarray, tolerance_u: float) -> tuple[int, int, float, float] | None:
    """The first pair of rectangles overlapping by more than `tolerance_u` in both axes.

    rects_u: (k, 4) float64 (x0, y0, x1, y1), any unit.  Returns (i, j, overlap_x, overlap_y)
    with i < j and j the first rectangle (in order) that overlaps an earlier one, or None.
    """
    r = np.asarray(rects_u, dtype=np.float64)
    ox = np.minimum(r[:, None, 2], r[None, :, 2]) - np.maximum(r[:, None, 0], r[None, :, 0])  # (k, k)
    oy = np.minimum(r[:, None, 3], r[None, :, 3]) - np.maximum(r[:, None, 1], r[None, :, 1])
    bad = np.triu((ox > tolerance_u) & (oy > tolerance_u), k=1)
    if not bad.any():
        return None
    # Report the earliest key in file order that overlaps something before it.
    j = int(np.argmax(bad.any(axis=0)))
    i = int(np.argmax(bad[:, j]))
    return i, j, float(ox[i, j]), float(oy[i, j])


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_char(value: Any) -> str | None:
    """None if `value` is a valid key character (or null), else the problem."""
    if value is None:
        return None
    if not isinstance(value, str):
        return (f"must be one character in quotes or null, got {value!r} "
                f"(YAML read it as {type(value).__name__}; write it in quotes)")
    if len(value) != 1:
        return f"must be one character, got {value!r} ({len(value)} characters)"
    if value not in SPECIAL_CHARS and unicodedata.category(value).startswith("C"):
        return f"must be a printable character or one of ' ', '\\n', '\\t', '\\b', got {value!r}"
    return None


class _LayoutReader:
    """Validates a parsed layout file; every error names the source, the key and the problem."""

    def __init__(self, source: str, tolerances: LayoutTolerances):
        self.source = source
        self.tol = tolerances

    def fail(self, where: str, problem: str) -> None:
        prefix = f"{self.source}: {where}: " if where else f"{self.source}: "
        raise LayoutError(prefix + problem)

    def unknown_fields(self, where: str, item: dict, known: tuple[str, ...]) -> None:
        for name in item:
            if name not in known:
                self.fail(where, f"unknown field {name!r} (known: {', '.join(known)})")

    def number(self, where: str, item: dict, name: str, default: float, positive: bool = False) -> float:
        value = item.get(name, default)
        if not _is_number(value):
            self.fail(where, f"field {name!r} must be a number, got {value!r}")
        if positive and value <= 0:
            self.fail(where, f"field {name!r} must be positive, got {value!r}")
        return float(value)

    def read(self, data: Any) -> Layout:
        # 1. The top level: version, name, rows.
        if not isinstance(data, dict):
            kind = "an empty file" if data is None else f"a {type(data).__name__}"
            self.fail("", f"expected a mapping with 'version', 'name' and 'rows', got {kind}")
        self.unknown_fields("", data, _TOP_FIELDS)
        if "version" not in data:
            self.fail("", f"missing field 'version' (add 'version: {FORMAT_VERSION}' at the top)")
        version = data["version"]
        if version != FORMAT_VERSION or isinstance(version, bool):
            self.fail("", f"version {version!r} is not supported (this vkeyboard reads layout "
                          f"version {FORMAT_VERSION})")
        for name in ("name", "rows"):
            if name not in data:
                self.fail("", f"missing field {name!r}")
        name = data["name"]
        if not isinstance(name, str) or not name.strip():
            self.fail("", f"field 'name' must be a non-empty string, got {name!r}")
        description = data.get("description", "")
        if not isinstance(description, str):
            self.fail("", f"field 'description' must be a string, got {description!r}")
        unit_m = self.number("", data, "unit_mm", KEY_UNIT_M * 1000.0, positive=True) / 1000.0
        rows = data["rows"]
        if not isinstance(rows, list) or not rows:
            self.fail("", f"field 'rows' must be a non-empty list of rows, got {rows!r:.60}")

        # 2. Every key, in key units; x runs on from the previous key's right edge.
        raw: list[tuple[str, float, float, float, float, str | None, str | None, int]] = []
        where_of: list[str] = []
        first_use: dict[str, str] = {}
        known = known_key_names()
        row_y = -1.0
        for r, row in enumerate(rows):
            where = f"rows[{r}]"
            if not isinstance(row, dict):
                self.fail(where, f"expected a mapping with 'y' and 'keys', got {row!r:.60}")
            self.unknown_fields(where, row, _ROW_FIELDS)
            row_y = self.number(where, row, "y", row_y + 1.0)
            keys = row.get("keys")
            if keys is None:
                self.fail(where, "missing field 'keys'")
            if not isinstance(keys, list) or not keys:
                self.fail(where, f"field 'keys' must be a non-empty list, got {keys!r:.60}")
            next_x = 0.0
            for k, item in enumerate(keys):
                where = f"rows[{r}].keys[{k}]"
                if not isinstance(item, dict):
                    self.fail(where, f"expected a mapping like {{code: KEY_A, plain: \"a\"}}, got {item!r:.60}")
                code = item.get("code")
                if code is None:
                    self.fail(where, "missing field 'code' (the evdev key name, e.g. KEY_A)")
                if not isinstance(code, str):
                    self.fail(where, f"field 'code' must be an evdev key name like KEY_A, got {code!r}")
                where = f"{where} ({code})"
                self.unknown_fields(where, item, _KEY_FIELDS)
                if code not in known:
                    self.fail(where, f"unknown evdev key code {code!r} (names as in "
                                     f"linux/input-event-codes.h, e.g. KEY_A, KEY_LEFTSHIFT)")
                if code in first_use:
                    self.fail(where, f"duplicate code {code}, already used by {first_use[code]}")
                first_use[code] = f"rows[{r}].keys[{k}]"
                x = self.number(where, item, "x", next_x)
                y = self.number(where, item, "y", row_y)
                w = self.number(where, item, "w", 1.0, positive=True)
                h = self.number(where, item, "h", 1.0, positive=True)
                if "plain" not in item:
                    self.fail(where, "missing field 'plain' (the character it types, or null for none)")
                chars = []
                for field_name in ("plain", "shifted"):
                    value = item.get(field_name, item["plain"])
                    problem = _check_char(value)
                    if problem:
                        self.fail(where, f"field {field_name!r} {problem}")
                    chars.append(value)
                raw.append((code, x, y, w, h, chars[0], chars[1], r))
                where_of.append(where)
                next_x = x + w

        # 3. No two keys may share floor space.
        rects = np.array([[x, y, x + w, y + h] for _, x, y, w, h, *_ in raw], dtype=np.float64)
        overlap = find_overlap(rects, self.tol.overlap_u)
        if overlap is not None:
            i, j, ox, oy = overlap
            self.fail(where_of[j], f"overlaps {where_of[i]} by {ox:.2f}u x {oy:.2f}u; "
                                   f"fix its x/y or the widths")

        # 4. Into metres, with the origin at the bounding box's top-left corner.
        x0, y0 = float(rects[:, 0].min()), float(rects[:, 1].min())
        keys_m = tuple(Key(code=code, x=(x - x0) * unit_m, y=(y - y0) * unit_m, w=w * unit_m,
                           h=h * unit_m, plain=plain, shifted=shifted, row=r)
                       for code, x, y, w, h, plain, shifted, r in raw)
        return Layout(name=name, keys=keys_m, source=self.source, description=description,
                      unit_m=unit_m)


# -------------------------------------------------------------------- writing

def _yaml_number(value: float) -> str:
    text = f"{float(value):.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _yaml_string(value: str | None) -> str:
    # A JSON string is a valid YAML double-quoted scalar, escapes (\n, \t, \b) included.
    return "null" if value is None else json.dumps(value, ensure_ascii=False)


def format_layout_yaml(data: dict, header: str = "") -> str:
    """A layout dict (the file format, key units) as YAML in the house style.

    One key per line as a flow mapping; x only where it does not follow on from the
    previous key (and on each row's first key); y, w, h only where they differ from
    the defaults.  header: comment lines (without '#') to put at the top.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines.append(f"version: {data['version']}")
    name = data["name"]
    bare = re.fullmatch(r"[A-Za-z][A-Za-z0-9_.+-]*", name) and name.lower() not in ("null", "true", "false", "yes", "no", "on", "off")
    lines.append(f"name: {name if bare else _yaml_string(name)}")
    if data.get("description"):
        lines.append(f"description: {_yaml_string(data['description'])}")
    if "unit_mm" in data:
        lines.append(f"unit_mm: {_yaml_number(data['unit_mm'])}")
    lines.append("rows:")
    row_y = -1.0
    for row in data["rows"]:
        row_y = float(row.get("y", row_y + 1.0))
        lines.append(f"  - y: {_yaml_number(row_y)}")
        lines.append("    keys:")
        next_x = None
        for key in row["keys"]:
            parts = [f"code: {key['code']}"]
            x = float(key.get("x", next_x if next_x is not None else 0.0))
            if next_x is None or abs(x - next_x) > 1e-9:
                parts.append(f"x: {_yaml_number(x)}")
            if "y" in key and abs(float(key["y"]) - row_y) > 1e-9:
                parts.append(f"y: {_yaml_number(key['y'])}")
            for name in ("w", "h"):
                if abs(float(key.get(name, 1.0)) - 1.0) > 1e-9:
                    parts.append(f"{name}: {_yaml_number(key[name])}")
            parts.append(f"plain: {_yaml_string(key.get('plain'))}")
            parts.append(f"shifted: {_yaml_string(key.get('shifted', key.get('plain')))}")
            lines.append("      - {" + ", ".join(parts) + "}")
            next_x = x + float(key.get("w", 1.0))
    return "\n".join(lines) + "\n"
