"""Shared test fixtures: the third-party data folder and seeded randomness."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
# ../shared/data beside the clone, as laid out for developers and CI; overridable.
SHARED_DATA = Path(os.environ.get("VKEYBOARD_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_path(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test with the reason it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent (third-party data lives in ../shared/data, not in the repo)")
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def makehuman_skin(model):
    """The MakeHuman right-hand skin re-skinned onto our skeleton (a skin the fitter does not use).

    Skips the calling test with a reason when ../shared/data/makehuman-hand/ is absent.
    """
    from handfit.retarget import RetargetedSkin

    return RetargetedSkin.from_npz(shared_path("makehuman-hand", "right_hand.npz"), model)


def fingertips_fitted_here_and_in_a_worker(n_frames: int, check=None) -> dict:
    """{workers: (2, 5, 3) fingertips after n_frames of a short front-camera typist sequence},
    tracked with both hands fitted in this process (workers=1) and with the right hand in a
    worker process (workers=2). check(tracker, states, workers), if given, runs before the
    tracker is closed."""
    from handfit.preprocess import Preprocessor
    from handfit.tracker import Tracker, TrackerConfig
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text="fj", seed=1, camera="front")
    bg = typist.background_raw.astype(np.float32) * np.float32(typist.settings.depth_unit_m)
    frames = [typist.depth_m(k) for k in range(n_frames)]
    tips = {}
    for workers in (1, 2):
        pre = Preprocessor()
        tracker = Tracker(TrackerConfig(workers=workers))
        # (the worker ready before the first frame: it fits the right hand from frame 0 on)
        assert workers == 1 or tracker.start_worker(frames[0].shape, wait=60.0)
        try:
            for depth in frames:
                states = tracker.update(pre.process(depth, typist.K, bg), bg)
            if check is not None:
                check(tracker, states, workers)
        finally:
            tracker.close()
        tips[workers] = np.stack([s.fingertips for s in states])
    return tips
