"""The tracker's hand bookkeeping: whose measurements are whose."""
from __future__ import annotations

import numpy as np

from handfit import HandModel
from handfit.tracker import Tracker, TrackerConfig


def placed(model, x):
    """A palm-down typing pose of `model`, its palm centred at x (metres) 40 cm from the camera."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, 0.08, 0.40]
    q = model.pose_from(**{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                           for j, v in (("mcp_flex", 0.45), ("pip_flex", 0.7), ("dip_flex", 0.45))})
    return model.with_palm_transform(q, T)


def test_a_loose_thumb_goes_to_the_hand_whose_thumb_is_there_and_strays_are_dropped():
    tracker = Tracker(TrackerConfig(workers=1))
    skins = {}
    for label, x in (("left", -0.045), ("right", 0.045)):   # hands close together: boxes overlap
        track = tracker.tracks[label]
        track.q = placed(track.model, x)
        skins[label] = track.model.vertices(track.q)
    hands = {h: (V[::3], np.zeros((len(V[::3]), 2), np.int64)) for h, V in skins.items()}
    tips = {h: tracker.tracks[h].model.fingertips(tracker.tracks[h].q) for h in skins}
    # A loose part: measurements around each thumb tip, and a stray blob 20 cm away from both.
    rng = np.random.default_rng(0)
    thumbs = np.concatenate([tips["left"][0] + rng.normal(0, 0.003, (30, 3)),
                             tips["right"][0] + rng.normal(0, 0.003, (30, 3))])
    stray = np.array([0.0, 0.30, 0.40]) + rng.normal(0, 0.003, (20, 3))
    loose = np.concatenate([thumbs, stray])
    out = tracker._assign_by_model(hands, (loose, np.zeros((len(loose), 2), np.int64)))
    got = {h: {tuple(p) for p in out[h][0]} for h in out}
    assert all(tuple(p) in got["left"] for p in thumbs[:30])
    assert all(tuple(p) in got["right"] for p in thumbs[30:])
    assert not any(tuple(p) in got[h] for p in stray for h in got)
    # The hands' own measurements stay where they were.
    assert len(out["left"][0]) == len(hands["left"][0]) + 30
    assert len(out["right"][0]) == len(hands["right"][0]) + 30


def test_the_frame_buffer_shared_with_the_worker_returns_what_was_written_or_refuses():
    from handfit.tracker import _SharedFrame

    shared = _SharedFrame.create(64 * 48 * 4 + 200 * 40 + 256)
    if shared is None:                       # no memory files here: frames go by the socket
        return
    rng = np.random.default_rng(0)
    depth = rng.random((48, 64)).astype(np.float32)
    points, pixels = rng.random((200, 3)), rng.integers(0, 64, (200, 2))
    try:
        layout = shared.write([depth, points, pixels])
        back = shared.read(layout)
        for a, b in zip((depth, points, pixels), back):
            assert b.dtype == a.dtype and np.array_equal(a, b)
        # more than fits: refused (the caller pickles the frame instead), nothing half-written
        assert shared.write([depth, rng.random((400, 3))]) is None
        assert np.array_equal(shared.read(layout)[0], depth)
        del back
    finally:
        shared.close()


def test_without_a_shared_frame_buffer_the_worker_gets_its_frames_by_the_socket(monkeypatch):
    """Where memory files are missing (or a frame does not fit), frames are pickled as before:
    the same fit as fitting both hands here."""
    from handfit import tracker as tracker_module
    from handfit.preprocess import Preprocessor
    from vkeyboard.simulate import VirtualTypist

    monkeypatch.setattr(tracker_module._SharedFrame, "create", classmethod(lambda cls, nbytes: None))
    typist = VirtualTypist(text="fj", seed=1, camera="front")
    bg = typist.background_raw.astype(np.float32) * np.float32(typist.settings.depth_unit_m)
    frames = [typist.depth_m(0)]          # (the first frame: both hands initialise)
    tips = {}
    for workers in (1, 2):
        pre = Preprocessor()
        tracker = Tracker(TrackerConfig(workers=workers))
        try:
            for depth in frames:
                states = tracker.update(pre.process(depth, typist.K, bg), bg)
            assert (tracker._remote is not None) == (workers == 2)
            assert workers == 1 or tracker._remote.shared is None
        finally:
            tracker.close()
        tips[workers] = np.stack([s.fingertips for s in states])
    np.testing.assert_array_equal(tips[1], tips[2])
