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
