"""Import keyboard-layout-editor (KLE) JSON into vkeyboard's layout format.

KLE (keyboard-layout-editor.com) saves a keyboard as an array of rows; each row is an array
of strings (one key each, its legends joined by "\\n") and objects (properties for the keys
that follow).  What this importer relies on, as KLE itself reads the format:

1. An object as the array's first element is the keyboard's metadata (name, author, ...).
2. Within a row, a key is placed at the current (x, y) with the current width and height;
   after each key x advances by its width and w, h (and the second rectangle x2, y2, w2,
   h2) reset to defaults.  Property x and y are *offsets* that accumulate; other properties
   (alignment a, colours, profile, rotation) carry over from key to key and row to row.
3. At the end of a row y advances by 1 and x returns to the rotation origin rx (0 usually).
   rx / ry move that origin and reset x, y to it (a "cluster").  A key with a rotation
   angle r other than 0 cannot be represented here (our keys are axis-aligned): refused.
4. A legend string's lines land on 12 positions according to the alignment flags a
   (default 4): with a = 4, "!\\n1" puts "!" top-left and "1" bottom-left — shifted above,
   plain below, the convention of printed keycaps.
5. Decals (d) are labels drawn on the case, not keys: skipped.  Oddly shaped keys (ISO
   Enter: x2, y2, w2, h2) keep only their main rectangle.

Legends are mapped to evdev codes for a US layout (letters, digits, punctuation by their
"shifted\\nplain" pair, F-keys, modifiers and named keys); a legend used twice (Shift, Ctrl,
Enter, a digit alone on a numeric pad) takes the left / main-block code first and the right
/ keypad code next.  The characters written are the US ones of each code.

Rows and keys in messages count from 1, as they appear in the editor.
"""
from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .layout import FORMAT_VERSION, KEY_UNIT_M, Layout, LayoutError, LayoutTolerances, find_overlap


class KleError(LayoutError):
    """A KLE file that cannot be imported; one line naming the file, the row, the key and
    the problem."""


@dataclass(frozen=True)
class KleImportRules:
    """Thresholds of the importer."""

    # A key with no legend at least this wide (key units) is the space bar.
    space_min_w: float = 3.0


# ---------------------------------------------------------------------- US characters

_MAIN_CODES = ("GRAVE 1 2 3 4 5 6 7 8 9 0 MINUS EQUAL Q W E R T Y U I O P LEFTBRACE RIGHTBRACE "
               "BACKSLASH A S D F G H J K L SEMICOLON APOSTROPHE Z X C V B N M COMMA DOT SLASH").split()
_MAIN_PLAIN = "`1234567890-=qwertyuiop[]\\asdfghjkl;'zxcvbnm,./"
_MAIN_SHIFTED = "~!@#$%^&*()_+QWERTYUIOP{}|ASDFGHJKL:\"ZXCVBNM<>?"

US_CHARS: dict[str, tuple[str | None, str | None]] = {
    "KEY_" + c: (p, s) for c, p, s in zip(_MAIN_CODES, _MAIN_PLAIN, _MAIN_SHIFTED)}
"""evdev code -> (plain, shifted) characters of a US keymap; keys absent here type nothing."""
US_CHARS.update({"KEY_SPACE": (" ", " "), "KEY_TAB": ("\t", "\t"), "KEY_ENTER": ("\n", "\n"),
                 "KEY_BACKSPACE": ("\b", "\b"), "KEY_KPENTER": ("\n", "\n"), "KEY_102ND": ("<", ">"),
                 "KEY_KPSLASH": ("/", "/"), "KEY_KPASTERISK": ("*", "*"),
                 "KEY_KPMINUS": ("-", "-"), "KEY_KPPLUS": ("+", "+"), "KEY_KPDOT": (".", None)})
US_CHARS.update({f"KEY_KP{d}": (str(d), None) for d in range(10)})  # Num Lock on

# (shifted, plain) legend pair -> code, for the printed "!\n1" keycaps of the main block.
_PAIRS = {(s, p): "KEY_" + c for c, p, s in zip(_MAIN_CODES, _MAIN_PLAIN, _MAIN_SHIFTED) if not p.isalpha()}
_PAIRS[(">", "<")] = "KEY_102ND"  # the ISO key left of Z

# One character alone: the main-block code first, the keypad's next.
_KEYPAD_OF_CHAR = {"/": "KEY_KPSLASH", "*": "KEY_KPASTERISK", "-": "KEY_KPMINUS", "+": "KEY_KPPLUS",
                   ".": "KEY_KPDOT", **{str(d): f"KEY_KP{d}" for d in range(10)}}


def _codes_for_char(ch: str) -> list[str]:
    if "a" <= ch.lower() <= "z" and len(ch) == 1:
        return ["KEY_" + ch.upper()]
    codes = ["KEY_" + c for c, p, s in zip(_MAIN_CODES, _MAIN_PLAIN, _MAIN_SHIFTED) if ch in (p, s)]
    if ch in _KEYPAD_OF_CHAR:
        codes.append(_KEYPAD_OF_CHAR[ch])
    return codes


# Named keys: the legend lower-cased with spaces, dashes, dots and underscores removed.
_NAMED: dict[str, list[str]] = {}


def _name(codes: str, *legends: str) -> None:
    for legend in legends:
        _NAMED[legend] = ["KEY_" + c for c in codes.split()]


_name("ESC", "esc", "escape")
_name("BACKSPACE", "backspace", "bksp", "bkspc", "bkspace", "⌫")
_name("TAB", "tab", "⇥", "↹")
_name("CAPSLOCK", "capslock", "caps", "capslk", "⇪")
_name("ENTER KPENTER", "enter", "return", "ret", "↵", "⏎", "⌅", "↩")
_name("LEFTSHIFT RIGHTSHIFT", "shift", "⇧")
_name("LEFTSHIFT", "lshift", "leftshift")
_name("RIGHTSHIFT", "rshift", "rightshift")
_name("LEFTCTRL RIGHTCTRL", "ctrl", "control", "ctl", "strg", "⌃")
_name("LEFTCTRL", "lctrl", "leftctrl")
_name("RIGHTCTRL", "rctrl", "rightctrl")
_name("LEFTALT RIGHTALT", "alt", "option", "opt", "⌥")
_name("LEFTALT", "lalt", "leftalt")
_name("RIGHTALT", "ralt", "rightalt", "altgr")
_name("LEFTMETA RIGHTMETA", "win", "windows", "super", "meta", "cmd", "command", "⌘", "gui", "os")
_name("LEFTMETA", "lwin", "lgui", "leftwin", "leftsuper")
_name("RIGHTMETA", "rwin", "rgui", "rightwin", "rightsuper")
_name("COMPOSE", "menu", "app", "apps", "application", "▤", "≣")
_name("FN", "fn")
_name("SPACE", "space", "spacebar", "␣")
_name("INSERT", "insert", "ins")
_name("DELETE", "delete", "del", "⌦")
_name("HOME", "home")
_name("END", "end")
_name("PAGEUP", "pageup", "pgup", "pgu")
_name("PAGEDOWN", "pagedown", "pgdn", "pgdown", "pgd")
_name("UP", "up", "↑")
_name("DOWN", "down", "↓")
_name("LEFT", "left", "←")
_name("RIGHT", "right", "→")
_name("SYSRQ", "printscreen", "prtsc", "prtscr", "prtscn", "print", "psc", "sysrq", "prtscsysrq",
      "printscreensysrq")  # the kernel reports a PC's Print Screen key as KEY_SYSRQ
_name("SCROLLLOCK", "scrolllock", "scrlk", "scrlck", "scroll", "scrolllk")
_name("PAUSE", "pause", "break", "pausebreak")
_name("NUMLOCK", "numlock", "num", "numlk")
for _i in range(1, 25):
    _name(f"F{_i}", f"f{_i}")

# Legends of the navigation layer printed under keypad digits ("7\nHome").
_KEYPAD_NAV = {"home", "end", "pgup", "pgdn", "pageup", "pagedown", "ins", "insert", "del", "delete",
               "↑", "↓", "←", "→", "up", "down", "left", "right"}

# Icon fonts KLE offers (<i class='fa fa-windows'></i>): words in the class -> a legend.
_ICON_WORDS = (("backspace", "backspace"), ("windows", "win"), ("apple", "cmd"), ("linux", "super"),
               ("tux", "super"), ("ubuntu", "super"), ("return", "enter"), ("enter", "enter"),
               ("tab", "tab"), ("shift", "shift"), ("caps", "capslock"), ("menu", "menu"))

_TAG = re.compile(r"<[A-Za-z/][^>]*>")


def clean_legend(legend: str) -> str:
    """A legend as text: HTML tags removed (an icon becomes its name), entities decoded."""
    text = html.unescape(_TAG.sub("", legend)).strip()
    if not text and _TAG.search(legend):
        classes = " ".join(re.findall(r"class\s*=\s*['\"]([^'\"]*)['\"]", legend)).lower()
        for word, name in _ICON_WORDS:
            if word in classes:
                return name
    return text


def _norm(legend: str) -> str:
    return re.sub(r"[\s_.\-]+", "", legend.lower())


def candidate_codes(legends: list[str], w: float, rules: KleImportRules = KleImportRules()) -> list[str]:
    """Possible evdev codes of a key, in order of preference, from its legends.

    legends: the key's non-front legends in reading order (top, centre, bottom rows of the
    keycap), already cleaned.  w: width in key units.  [] when nothing matches.
    """
    legends = [legend for legend in legends if legend]
    if not legends:
        return ["KEY_SPACE"] if w >= rules.space_min_w else []
    if len(legends) >= 2:
        top, bottom = legends[0], legends[-1]
        if (top, bottom) in _PAIRS:
            return [_PAIRS[(top, bottom)]]
        if top in _KEYPAD_OF_CHAR and top != "-" and _norm(bottom) in _KEYPAD_NAV:
            return [_KEYPAD_OF_CHAR[top]]
    if len(legends) == 1 and len(legends[0]) == 1:
        codes = _codes_for_char(legends[0])
        if codes:
            return codes
    joined = _norm("".join(legends))
    if joined in _NAMED:
        return list(_NAMED[joined])
    for legend in legends:
        if _norm(legend) in _NAMED:
            return list(_NAMED[_norm(legend)])
    return []


# ---------------------------------------------------------------------- reading KLE

# Where the n-th line of a legend string goes on the keycap, for each alignment a = 0..7.
# Positions in reading order: 0 1 2 top (left, centre, right), 3 4 5 middle, 6 7 8 bottom,
# 9 10 11 the front face; -1: the line is not shown.  (KLE's own table.)
_LABEL_POSITIONS = (
    (0, 6, 2, 8, 9, 11, 3, 5, 1, 4, 7, 10),
    (1, 7, -1, -1, 9, 11, 4, -1, -1, -1, -1, 10),
    (3, -1, 5, -1, 9, 11, -1, -1, 4, -1, -1, 10),
    (4, -1, -1, -1, 9, 11, -1, -1, -1, -1, -1, 10),
    (0, 6, 2, 8, 10, -1, 3, 5, 1, 4, 7, -1),
    (1, 7, -1, -1, 10, -1, 4, -1, -1, -1, -1, -1),
    (3, -1, 5, -1, 10, -1, -1, -1, 4, -1, -1, -1),
    (4, -1, -1, -1, 10, -1, -1, -1, -1, -1, -1, -1),
)


@dataclass(frozen=True)
class KleKey:
    """One key as KLE places it.

    row, index: 1-based row (metadata not counted) and key number within it.
    x, y, w, h: key units, KLE's frame (x right, y down).  legend: the string as written.
    labels: 12 strings in reading order ("" where empty).  rotation: degrees.
    """

    row: int
    index: int
    x: float
    y: float
    w: float
    h: float
    legend: str
    labels: tuple[str, ...]
    rotation: float = 0.0
    decal: bool = False
    second_rect: bool = False

    @property
    def where(self) -> str:
        shown = "\n".join(line for line in self.legend.split("\n") if line)  # KLE pads with empty lines
        return f"row {self.row}, key {self.index} (legend {shown!r})"

    def main_legends(self) -> list[str]:
        """Cleaned, non-empty legends of the top, centre and bottom rows of the keycap."""
        return [text for text in (clean_legend(label) for label in self.labels[:9]) if text]


_NUMBER_PROPS = ("x", "y", "w", "h", "x2", "y2", "w2", "h2", "r", "rx", "ry")


def _lenient_json(text: str) -> Any:
    """Parse KLE's "Raw data" form too: JSON5-style bare keys ({x:1}), trailing commas and
    rows without the enclosing brackets.  Line numbers in errors stay those of `text`."""
    parts = re.split(r'("(?:[^"\\]|\\.)*")', text)  # odd indices: string literals
    for i in range(0, len(parts), 2):
        parts[i] = re.sub(r"([{,]\s*)([A-Za-z_][A-Za-z0-9_]*)(\s*:)", r'\1"\2"\3', parts[i])
        parts[i] = re.sub(r",(\s*[\]}])", r"\1", parts[i])
    quoted = "".join(parts)
    # A trailing comma before the end of the text would break the wrapping below.
    quoted = re.sub(r",\s*$", "", quoted)
    data = json.loads("[" + quoted + "]")
    # The download form has its own brackets: unwrap [[rows...]] once.
    if len(data) == 1 and isinstance(data[0], list) and data[0] \
            and all(isinstance(item, (list, dict)) for item in data[0]):
        data = data[0]
    return data


def parse_kle(text: str, source: str) -> tuple[dict, list[KleKey]]:
    """KLE JSON text -> (metadata, keys in file order).  KleError naming source and position."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = _lenient_json(text)
        except json.JSONDecodeError as exc:
            raise KleError(f"{source}: line {exc.lineno}: not valid KLE JSON ({exc.msg}); "
                           f"use keyboard-layout-editor's Download JSON or its Raw data") from None
    if not isinstance(data, list) or not data:
        raise KleError(f"{source}: expected KLE's array of rows of keys (keyboard-layout-editor's "
                       f"Download JSON), got {'an empty array' if data == [] else type(data).__name__}")
    meta: dict = {}
    keys: list[KleKey] = []
    # 1. The running state that properties modify and keys inherit.
    x = y = 0.0
    w = h = 1.0
    second = False
    align = 4
    rotation = 0.0
    cluster_x = cluster_y = 0.0
    decal = False
    row_number = 0
    for element_index, row in enumerate(data):
        if isinstance(row, dict):
            if element_index != 0:
                raise KleError(f"{source}: element {element_index + 1} of the top array is an object; "
                               f"only the first element may be the keyboard's metadata")
            meta = row
            continue
        if not isinstance(row, list):
            raise KleError(f"{source}: element {element_index + 1} of the top array: expected a row "
                           f"(an array of keys), got {row!r:.40}")
        row_number += 1
        key_number = 0
        for item_index, item in enumerate(row):
            if isinstance(item, str):
                # 2. A key: placed with the current state, which then moves on.
                key_number += 1
                labels = [""] * 12
                for line, legend in enumerate(item.split("\n")[:12]):
                    position = _LABEL_POSITIONS[align][line]
                    if position >= 0 and legend:
                        labels[position] = legend
                keys.append(KleKey(row=row_number, index=key_number, x=x, y=y, w=w, h=h,
                                   legend=item, labels=tuple(labels), rotation=rotation,
                                   decal=decal, second_rect=second))
                x += w
                w = h = 1.0
                second = decal = False
                continue
            where = f"{source}: row {row_number}, before key {key_number + 1}"
            if not isinstance(item, dict):
                raise KleError(f"{where}: expected a legend string or a property object, got {item!r:.40}")
            for name in _NUMBER_PROPS:
                if name in item and (isinstance(item[name], bool) or not isinstance(item[name], (int, float))):
                    raise KleError(f"{where}: property {name!r} must be a number, got {item[name]!r}")
            if item_index != 0 and any(name in item for name in ("r", "rx", "ry")):
                raise KleError(f"{where}: rotation (r, rx, ry) may only be set before a row's first key")
            # 3. Properties: rotation origin first (it resets the position), then offsets.
            if "r" in item:
                rotation = float(item["r"])
            if "rx" in item:
                cluster_x = float(item["rx"])
                x, y = cluster_x, cluster_y
            if "ry" in item:
                cluster_y = float(item["ry"])
                x, y = cluster_x, cluster_y
            if "a" in item:
                if item["a"] not in range(8) or isinstance(item["a"], bool):
                    raise KleError(f"{where}: property 'a' (legend alignment) must be 0..7, got {item['a']!r}")
                align = int(item["a"])
            x += float(item.get("x", 0.0))
            y += float(item.get("y", 0.0))
            if item.get("w"):
                w = float(item["w"])
            if item.get("h"):
                h = float(item["h"])
            if any(item.get(name) for name in ("x2", "y2", "w2", "h2")):
                second = True
            if item.get("d"):
                decal = True
        # 4. End of the row: down one, back to the cluster's left edge.
        y += 1.0
        x = cluster_x
    return meta, keys


# ---------------------------------------------------------------------- import

@dataclass
class KleImport:
    """The result of an import: `data` is a layout dict in the file format (key units),
    already validated; `warnings` one line each (dropped keys, approximations)."""

    data: dict
    warnings: list[str] = field(default_factory=list)

    @property
    def layout(self) -> Layout:
        return Layout.from_dict(self.data, source=self.data["name"])


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def import_kle(text: str, source: str, name: str | None = None, skip_unknown: bool = False,
               rules: KleImportRules = KleImportRules(),
               tolerances: LayoutTolerances = LayoutTolerances()) -> KleImport:
    """Turn KLE JSON text into a validated layout dict (see the module docstring).

    source: the file name for messages.  name: the layout's name (default: the metadata's
    name, else the file's stem).  skip_unknown: drop keys whose legend has no evdev code,
    with a warning each, instead of failing.
    """
    meta, kle_keys = parse_kle(text, source)
    warnings: list[str] = []
    # 1. What is not a key (decals), or not a key we can place (rotated).
    placed = [key for key in kle_keys if not key.decal]
    for key in placed:
        if abs(key.rotation) > 1e-9:
            raise KleError(f"{source}: {key.where}: rotated keys (r = {key.rotation:g} degrees) are not "
                           f"supported, vkeyboard's keys are axis-aligned; remove the rotation in "
                           f"keyboard-layout-editor")
    # 2. Codes: keys with one possible code claim it first ("?\n/" is KEY_SLASH wherever it
    #    is), then keys with several take the first one still free, in file order (the
    #    first "Shift" is the left one, a "/" alone after "?\n/" is the keypad's).
    candidates = [candidate_codes(key.main_legends(), key.w, rules) for key in placed]
    codes: list[str | None] = [None] * len(placed)
    taken: dict[str, KleKey] = {}
    for unambiguous in (True, False):
        for i, key in enumerate(placed):
            if (len(candidates[i]) == 1) != unambiguous:
                continue
            free = [code for code in candidates[i] if code not in taken]
            if free:
                codes[i] = free[0]
                taken[free[0]] = key
                continue
            if len(candidates[i]) == 1:
                problem = f"its code {candidates[i][0]} is already taken by {taken[candidates[i][0]].where}"
            elif candidates[i]:
                problem = f"all its codes ({', '.join(candidates[i])}) are already taken"
            else:
                problem = "no evdev key code for this legend in a US layout"
            if not skip_unknown:
                raise KleError(f"{source}: {key.where}: {problem}; relabel it in keyboard-layout-editor "
                               f"or pass --skip-unknown to drop it")
            warnings.append(f"{source}: {key.where}: {problem}; dropped")
    kept = [(key, code) for key, code in zip(placed, codes) if code is not None]
    for key, code in kept:
        if key.second_rect:
            warnings.append(f"{source}: {key.where}: {code} approximated by its main {key.w:g}u x "
                            f"{key.h:g}u rectangle (the second rectangle x2/y2/w2/h2 is not modelled)")
    if not kept:
        raise KleError(f"{source}: no keys to import")

    # 3. Keys sharing floor space (alternative keys drawn on top of each other).
    rects = [[k.x, k.y, k.x + k.w, k.y + k.h] for k, _ in kept]
    overlap = find_overlap(rects, tolerances.overlap_u)
    if overlap is not None:
        i, j, ox, oy = overlap
        raise KleError(f"{source}: {kept[j][0].where} overlaps {kept[i][0].where} by {ox:.2f}u x {oy:.2f}u; "
                       f"delete or move one of them in keyboard-layout-editor")

    # 4. Our rows: KLE's rows, origin moved to the top-left of the bounding box.
    x0 = min(k.x for k, _ in kept)
    y0 = min(k.y for k, _ in kept)
    rows: list[dict] = []
    for key, code in kept:
        if not rows or rows[-1]["_kle_row"] != key.row:
            rows.append({"_kle_row": key.row, "y": round(key.y - y0, 6), "keys": []})
        plain, shifted = US_CHARS.get(code, (None, None))
        entry: dict[str, Any] = {"code": code, "x": round(key.x - x0, 6)}
        if abs((key.y - y0) - rows[-1]["y"]) > 1e-9:
            entry["y"] = round(key.y - y0, 6)
        if key.w != 1.0:
            entry["w"] = key.w
        if key.h != 1.0:
            entry["h"] = key.h
        entry["plain"], entry["shifted"] = plain, shifted
        rows[-1]["keys"].append(entry)
    for row in rows:
        del row["_kle_row"]

    kle_name = meta.get("name") if isinstance(meta.get("name"), str) else ""
    layout_name = name or _slug(kle_name) or _slug(Path(source).stem) or "imported"
    author = meta.get("author") if isinstance(meta.get("author"), str) else ""
    description = f"Imported from {Path(source).name} (keyboard-layout-editor)"
    if kle_name:
        description += f": {kle_name}" + (f" by {author}" if author else "")
    data = {"version": FORMAT_VERSION, "name": layout_name, "description": description,
            "unit_mm": round(KEY_UNIT_M * 1000.0, 4), "rows": rows}
    Layout.from_dict(data, source=source, tolerances=tolerances)  # the same checks as loading
    return KleImport(data=data, warnings=warnings)


def import_kle_file(path: str | Path, name: str | None = None, skip_unknown: bool = False) -> KleImport:
    """import_kle on a file; KleError if it cannot be read."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise KleError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise KleError(f"{path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    except OSError as exc:
        raise KleError(f"{path}: cannot read ({exc.strerror})") from None
    return import_kle(text, str(path), name=name, skip_unknown=skip_unknown)
