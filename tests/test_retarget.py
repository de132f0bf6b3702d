"""A foreign skin (MakeHuman's) posed by our skeleton."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import makehuman_skin

from handfit import HandModel
from handfit.retarget import RetargetedSkin


@pytest.mark.parametrize("side", ["right", "left"])
def test_makehuman_skin_follows_our_skeleton(side):
    model = HandModel.load(side)
    skin = makehuman_skin(model)
    assert skin.rest_vertices.shape == (1595, 3)
    q = model.pose_from(index_mcp_flex=1.0, index_pip_flex=1.2, palm_tz=0.45, palm_rz=0.4)
    V = skin.vertices(q)
    ours = model.vertices(q)
    # The same hand: bounding boxes agree to about a centimetre.
    assert np.all(np.abs(V.min(0) - ours.min(0)) < 0.015)
    assert np.all(np.abs(V.max(0) - ours.max(0)) < 0.015)
    # But not the same surface: their vertices are on average millimetres away from ours.
    from scipy.spatial import cKDTree
    d, _ = cKDTree(ours).query(V)
    assert 0.001 < np.mean(d) < 0.01
    # Our fingertip pads lie near their skin.
    dt, _ = cKDTree(V).query(model.fingertips(q))
    assert np.all(dt < 0.008)


def test_left_is_mirrored():
    r, lf = HandModel.load("right"), HandModel.load("left")
    sr, sl = makehuman_skin(r), makehuman_skin(lf)
    np.testing.assert_allclose(sl.rest_vertices, sr.rest_vertices * [-1, 1, 1], atol=1e-12)


def test_bad_skin_file_is_named(tmp_path):
    bad = tmp_path / "skin.npz"
    np.savez(bad, vertices_m=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"skin\.npz: skin file has no 'weights'"):
        RetargetedSkin.from_npz(bad, HandModel.load("right"))
