"""The record sink: every key transition as one JSON object a line (JSON Lines).

    {"t": 12.034, "code": "KEY_A", "down": true}

t is the event timestamp in seconds (the frame clock), code the evdev key name, down true for a
key-down and false for a key-up. Releases written by release_all/close/max-hold are recorded too,
so a recording always ends with every key up. Each line is flushed as it is written, so a reader
(or a test) sees it at once and a crash loses nothing already typed.

The file is created, or truncated if it exists, when the sink opens: one file, one run. (Appending
would mix runs whose clocks restart at zero.)
"""
from __future__ import annotations

import json
import os

from ..errors import UserError
from .base import DEFAULT_MAX_HOLD_S, Sink


class RecordSink(Sink):
    """Writes key transitions to `path` as JSON Lines (created or truncated on open)."""

    def __init__(self, path: str | os.PathLike, *, max_hold_s: float = DEFAULT_MAX_HOLD_S):
        super().__init__(max_hold_s=max_hold_s)
        self.path = os.fspath(path)
        if not self.path:
            raise ValueError("path must name a file to record key events into, got ''")
        try:
            self._file = open(self.path, "w", encoding="utf-8")
        except OSError as exc:
            raise UserError(f"cannot open {self.path} to record key events: {exc.strerror or exc}") from exc

    def _write(self, code: str, down: bool, timestamp: float) -> None:
        self._file.write(json.dumps({"t": timestamp, "code": code, "down": down}) + "\n")
        self._file.flush()

    def _close(self) -> None:
        self._file.close()
