"""Replay a sequence file as a depth source, paced by its timestamps or as fast as possible."""
from __future__ import annotations

import os
import time
from typing import Callable, Iterator

import numpy as np

from ..frames import DepthFrame
from ..sequence import Sequence, SequenceError, read_sequence
from .base import SourceBase
from .errors import SourceDisconnected, SourceError

# Used as the loop gap when a file has a single frame (no frame period to measure).
_DEFAULT_PERIOD_S = 1.0 / 30.0


class ReplaySource(SourceBase):
    """Frames of a sequence file, in order.

    path: the .npz sequence file. realtime: pace frames by the file's timestamps (frame i is
    yielded `timestamps[i] - timestamps[0]` seconds after the first); False replays as fast as
    the consumer takes them (`--fast`). loop: start again at the end; timestamps keep
    increasing across loops (each loop is shifted by the file's duration plus one frame
    period). clock, sleep: the time source and the wait (monotonic seconds), replaceable in tests.

    The file's frames are read one at a time, so long recordings do not fill memory; a frame
    that cannot be read mid-stream raises SourceDisconnected, as an unplugged camera would.
    """

    def __init__(self, path: str | os.PathLike, realtime: bool = True, loop: bool = False,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.path = os.fspath(path)
        self.realtime = bool(realtime)
        self.loop = bool(loop)
        self.clock = clock
        self.sleep = sleep
        self.name = f"replay:{self.path}"
        self._seq: Sequence | None = None

    # -- life cycle ---------------------------------------------------------------------------

    def open(self) -> None:
        """Read and validate the file's header and small members (depth is read on demand)."""
        self.close()
        if not os.path.exists(self.path):
            raise SourceError(f"replay file {self.path} does not exist")
        try:
            self._seq = read_sequence(self.path, mmap=True)
        except SequenceError as exc:
            raise SourceError(str(exc)) from exc
        self.K = self._seq.K
        self.depth_unit_m = self._seq.depth_unit_m
        self.device_name = self._seq.meta.get("device") or f"replay of {os.path.basename(self.path)}"

    def close(self) -> None:
        if self._seq is not None:
            self._seq.close()
        self._seq = None

    @property
    def sequence(self) -> Sequence:
        """The open file (ground truth, text, layout, meta)."""
        if self._seq is None:
            raise self._not_open()
        return self._seq

    def background_m(self) -> np.ndarray | None:
        """The file's background, (H, W) float32 metres, or None if it has none."""
        return self.sequence.background_m()

    # -- frames -------------------------------------------------------------------------------

    def __iter__(self) -> Iterator[DepthFrame]:
        seq = self.sequence
        timestamps = seq.timestamps
        n_frames = len(seq)
        period = float(np.median(np.diff(timestamps))) if n_frames > 1 else _DEFAULT_PERIOD_S
        loop_span = float(timestamps[-1] - timestamps[0]) + period
        start_wall = None
        index = 0
        repeat = 0
        while True:
            for i in range(n_frames):
                if self._seq is not seq:      # closed (or reopened) while iterating: stop
                    return
                # 1. Decode first, so that decoding time does not delay the frame.
                try:
                    depth = seq.depth_m(i)
                except SequenceError as exc:
                    raise SourceDisconnected(f"replay {self.path}: {exc}") from exc
                t = float(timestamps[i]) + repeat * loop_span
                # 2. Wait until the frame's time relative to the first frame (never catch up by
                #    dropping: a slow consumer just slows the replay down).
                if self.realtime:
                    if start_wall is None:
                        start_wall = self.clock()
                    delay = start_wall + (t - float(timestamps[0])) - self.clock()
                    if delay > 0:
                        self.sleep(delay)
                yield DepthFrame(depth=depth, K=seq.K, timestamp=t, index=index)
                index += 1
            if not self.loop:
                return
            repeat += 1
