"""The virtual typist as a depth source (`--source synthetic`, the embedded default of `demo`).

    with SyntheticSource(text="Hello world.", seed=0, camera="top") as source:
        source.K, source.background_m, source.ground_truth.events
        for frame in source:           # DepthFrame, rendered on the fly
            ...

The motion, poses and ground truth are planned when the source is made (a fraction of a second
per second of typing); each frame is rendered when it is asked for, exactly as `vkeyboard
simulate` would write it (a replay of the simulated file gives the same depth).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ..frames import DepthFrame
from .typist import VirtualTypist


@dataclass(frozen=True)
class GroundTruth:
    """What really happened in a synthetic stream (camera frame, metres, seconds).

    events: [{"key", "down_t", "up_t", "hand", "finger"}], sorted by down_t.
    plane: (4,) [nx, ny, nz, d], n.x + d = 0, n towards the camera.
    layout2cam: (4, 4) layout frame -> camera frame.
    fingertips: (T, 2, 5, 3) pads per frame (hand 0 left, 1 right; thumb..little), NaN when a
        hand is absent. poses: (T, 2, 30) hand parameters, camera frame.
    timestamps: (T,) seconds. text: the phrase typed (None for an idle stream). layout: its name.
    idle_segments: {"left"|"right": [{"kind", "t0", "t1"}]} of an idle stream.
    """

    events: list
    plane: np.ndarray
    layout2cam: np.ndarray
    fingertips: np.ndarray
    poses: np.ndarray
    timestamps: np.ndarray
    text: str | None
    layout: str
    idle_segments: dict


class SyntheticSource:
    """Depth frames of the virtual typist, rendered on the fly (see the module docstring).

    text, seed, camera, wpm, noise, layout, skin, idle_s: as `VirtualTypist` takes them
    (text None and idle_s None: the default sentence). realtime: pace frames to their
    timestamps (as a camera would deliver them); fast: the opposite of realtime (the config's
    name). loop: start again at the end, timestamps increasing. size: (H, W) override.
    clock, sleep: the pacing's time source and wait (replaceable in tests).
    """

    name = "synthetic"

    def __init__(self, text: str | None = None, seed: int = 0, camera: str = "top", wpm: float = 60,
                 noise: str = "default", layout: str = "us-qwerty", skin=None, idle_s: float | None = None,
                 realtime: bool = False, fast: bool | None = None, loop: bool = False,
                 size: tuple[int, int] | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.typist = VirtualTypist(text=text, seed=seed, camera=camera, wpm=wpm, noise=noise,
                                    layout=layout, skin=skin, idle_s=idle_s, size=size)
        self.realtime = bool(realtime) if fast is None else not bool(fast)
        self.loop = bool(loop)
        self.clock = clock
        self.sleep = sleep
        ty = self.typist
        self.K = ty.K.copy()
        self.depth_unit_m = ty.settings.depth_unit_m
        self.device_name = f"virtual typist ({ty.scene.camera.name} camera, seed {ty.seed})"
        self.fps = ty.fps
        self.meta = ty.meta
        self.ground_truth = GroundTruth(
            events=ty.events, plane=ty.scene.plane_cam, layout2cam=ty.scene.layout2cam,
            fingertips=ty.gt_fingertips, poses=ty.gt_pose, timestamps=ty.timestamps.copy(),
            text=ty.text, layout=ty.layout.name, idle_segments=ty.meta["idle_segments"])
        self._background_m = None

    @property
    def background_m(self) -> np.ndarray:
        """(H, W) float32 metres: the desk without hands, with the same sensor noise."""
        if self._background_m is None:
            raw = self.typist.background_raw
            self._background_m = raw.astype(np.float32) * np.float32(self.depth_unit_m)
        return self._background_m

    def __len__(self) -> int:
        return self.typist.n_frames

    # -- the Source protocol --------------------------------------------------------------------
    def open(self) -> None:
        """Nothing to open (everything was planned in the constructor)."""

    def close(self) -> None:
        """Nothing to close."""

    def __enter__(self) -> "SyntheticSource":
        self.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def __iter__(self) -> Iterator[DepthFrame]:
        ty = self.typist
        period = 1.0 / ty.fps
        duration = ty.n_frames * period
        start = self.clock()
        index = 0
        rounds = 0
        while True:
            for k in range(ty.n_frames):
                t = float(ty.timestamps[k]) + rounds * duration
                if self.realtime:
                    wait = start + t - self.clock()
                    if wait > 0:
                        self.sleep(wait)
                yield DepthFrame(depth=ty.depth_m(k), K=self.K, timestamp=t, index=index)
                index += 1
            if not self.loop:
                return
            rounds += 1
