"""The stdout sink: the typed text as it comes (what the demo shows).

Characters come from the layout on key-down: `layout.key(code)` returns an object with `.plain`
and `.shifted` strings; shift is tracked from KEY_LEFTSHIFT/KEY_RIGHTSHIFT being held. Each
character is flushed at once, so the text appears while the hand types.

Choices (a text stream cannot do everything a keyboard can):
- Enter prints "\\n", Tab "\\t", Space " " (when the layout gives them no character).
- Backspace on a terminal prints "\\b \\b", which erases the last character on screen; on a pipe
  or file it prints the single "\\b" control character, so the output keeps exactly what was typed
  and a reader (or `col -b`) can apply it.
- While Ctrl, Alt or Meta is held nothing is printed: that is a shortcut, not text.
- Key-ups, modifiers alone and keys without a character print nothing; auto-repeat is not shown.
- Caps Lock is not tracked.
"""
from __future__ import annotations

import sys
from typing import TextIO

from ..errors import UserError
from .base import DEFAULT_MAX_HOLD_S, Sink

SHIFTS = frozenset({"KEY_LEFTSHIFT", "KEY_RIGHTSHIFT"})
SHORTCUT_MODIFIERS = frozenset({
    "KEY_LEFTCTRL", "KEY_RIGHTCTRL", "KEY_LEFTALT", "KEY_RIGHTALT", "KEY_LEFTMETA", "KEY_RIGHTMETA",
})
# Keys whose text is a control character rather than a glyph a layout file would list.
WHITESPACE = {"KEY_ENTER": "\n", "KEY_KPENTER": "\n", "KEY_TAB": "\t", "KEY_SPACE": " "}
BACKSPACE = "KEY_BACKSPACE"


class StdoutSink(Sink):
    """Prints typed characters to `stream` (default sys.stdout).

    layout: duck-typed, `layout.key(code)` -> object with `.plain` and `.shifted` (str or None);
        a code the layout does not know (LookupError, ValueError, UserError or None) prints nothing.
    """

    def __init__(self, layout, stream: TextIO | None = None, *, max_hold_s: float = DEFAULT_MAX_HOLD_S):
        super().__init__(max_hold_s=max_hold_s)
        if not callable(getattr(layout, "key", None)):
            raise ValueError("layout must have a key(code) method returning .plain/.shifted characters")
        self._layout = layout
        self._stream = sys.stdout if stream is None else stream
        try:
            self._tty = bool(self._stream.isatty())
        except (AttributeError, ValueError):
            self._tty = False

    def text_for(self, code: str, shifted: bool) -> str:
        """The text a key-down of `code` prints, given the shift state ("" for none)."""
        if code == BACKSPACE:
            return "\b \b" if self._tty else "\b"
        try:
            key = self._layout.key(code)
        except (LookupError, ValueError, UserError):
            key = None
        if key is not None:
            plain = getattr(key, "plain", None) or ""
            upper = getattr(key, "shifted", None) or plain
            text = upper if shifted else plain
            if text:
                return text
        return WHITESPACE.get(code, "")

    def _write(self, code: str, down: bool, timestamp: float) -> None:
        if not down or code in SHIFTS or code in SHORTCUT_MODIFIERS:
            return
        held = self._held
        if any(m in held for m in SHORTCUT_MODIFIERS):
            return
        text = self.text_for(code, shifted=any(s in held for s in SHIFTS))
        if text:
            self._stream.write(text)
            self._stream.flush()

    def _close(self) -> None:
        # The stream is the caller's (usually sys.stdout): flush it, never close it.
        self._stream.flush()
