"""A progress bar on stderr for long commands (simulate, fit, record, eval)."""
from __future__ import annotations

import sys
import time
from typing import Callable, TextIO


def progress_bar(label: str, stream: TextIO | None = None, width: int = 30) -> Callable[[int, int], None]:
    """callable(done, total) drawing `label [#####.....] done/total` on one line of stderr.

    On a terminal it redraws in place at most ten times a second; on a pipe or log file it
    writes nothing until the end (one line), so logs stay readable.
    """
    stream = stream or sys.stderr
    tty = hasattr(stream, "isatty") and stream.isatty()
    last = [0.0]

    def update(done: int, total: int) -> None:
        now = time.monotonic()
        finished = done >= total
        if not finished and (not tty or now - last[0] < 0.1):
            return
        last[0] = now
        frac = done / total if total else 1.0
        bar = "#" * int(round(width * frac))
        line = f"{label} [{bar:<{width}}] {done}/{total}"
        stream.write(("\r" + line) if tty else line)
        if finished:
            stream.write("\n")
        stream.flush()

    return update
