"""The value that flows into every sink: one key going down or up."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KeyEvent:
    """A key transition.

    code: evdev key code name, e.g. "KEY_A", "KEY_LEFTSHIFT".
    down: True for key-down (press), False for key-up (release).
    timestamp: seconds, the frame clock of the frame that caused it.
    """

    code: str
    down: bool
    timestamp: float
