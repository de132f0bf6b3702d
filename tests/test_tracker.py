"""The tracker's hand bookkeeping: whose measurements are whose."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from conftest import fingertips_fitted_here_and_in_a_worker

from handfit import HandModel
from handfit.lm import LMConfig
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


def test_preprocessing_decides_parts_in_doubt_until_both_hands_are_tracked():
    # Before both hands have a fitted skin, nobody can tell a thumb touching the other hand
    # whose it is but the preprocessor (Preprocessor.process's cut_necks); then the tracker can.
    tracker = Tracker(TrackerConfig(workers=1))
    assert not tracker.assigns_by_model
    tracker.tracks["left"].q = placed(tracker.tracks["left"].model, -0.045)
    assert not tracker.assigns_by_model
    tracker.tracks["right"].q = placed(tracker.tracks["right"].model, 0.045)
    assert tracker.assigns_by_model


def test_with_one_hand_tracked_a_loose_part_goes_to_it_only_where_its_skin_is():
    # The left hand is tracked, the right one is coming back into view beside it: of the parts
    # preprocessing could not decide, those on the left hand's fitted skin are its, the rest
    # (the returning hand's own thumb) go to the returning hand, not lost.
    tracker = Tracker(TrackerConfig(workers=1))
    left = tracker.tracks["left"]
    left.q = placed(left.model, -0.045)
    V = left.model.vertices(left.q)
    hands = {"left": (V[::3], np.zeros((len(V[::3]), 2), np.int64)),
             "right": (V[::3] + [0.09, 0, 0], np.zeros((len(V[::3]), 2), np.int64))}
    rng = np.random.default_rng(1)
    on_left = left.model.fingertips(left.q)[0] + rng.normal(0, 0.001, (30, 3))
    returning = np.array([0.02, 0.08, 0.40]) + rng.normal(0, 0.002, (40, 3))   # 2 cm off its skin
    loose = np.concatenate([on_left, returning])
    out = tracker._give_loose(hands, (loose, np.zeros((len(loose), 2), np.int64)))
    assert len(out["left"][0]) == len(hands["left"][0]) + 30
    assert len(out["right"][0]) == len(hands["right"][0]) + 40
    assert np.array_equal(out["right"][0][-40:], returning)
    # With neither hand tracked the parts stay out (nobody can tell whose they are).
    left.q = None
    out = tracker._give_loose(hands, (loose, np.zeros((len(loose), 2), np.int64)))
    assert all(len(out[h][0]) == len(hands[h][0]) for h in hands)


def _rendered(model, q):
    """HandData of `model` at pose q over a desk 0.5 m from a camera looking at it (no noise)."""
    from handfit.fitdata import Background, HandData, Silhouette
    from handfit.render import render

    K = np.array([[475.0, 0, 319.5], [0, 475.0, 239.5], [0, 0, 1.0]])
    desk = [(np.array([0.0, 0.0, -1.0]), 0.50)]
    depth = render([(model.vertices(q), model.faces)], K, np.eye(4), planes=desk).depth
    bg = render([], K, np.eye(4), planes=desk).depth
    hand = (depth > 0) & (depth < bg - 0.008)
    v, u = np.nonzero(hand)
    z = depth[v, u].astype(float)
    P = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return HandData.from_depth(P, np.stack([u, v], 1), np.where(hand, depth, 0), K,
                               Silhouette.from_mask(hand), Background(bg, 0.012)), K


def test_a_finger_curled_out_of_its_data_is_restarted_and_reported_as_refit():
    """The press detector must know which fingertips jumped because the fit restarted them."""
    tracker = Tracker(TrackerConfig(workers=1, retry_every=1), seed=0)
    track = tracker.tracks["right"]
    m = track.model
    truth = placed(m, 0.0)
    data, K = _rendered(m, truth)
    curled = truth.copy()
    for joint, angle in (("pip_flex", 1.9), ("dip_flex", 1.3)):
        curled[m.dof_names.index(f"middle_{joint}")] = angle
    track.q, track.q_prev, track.frames, track._retry_turn = curled, curled, 4, 2   # the middle's turn
    st = track.update(data, K)
    tip_err = np.linalg.norm(st.fingertips[2] - m.fingertips(truth)[2])
    assert st.finger_refit.tolist() == [False, False, True, False, False]
    assert tip_err < 0.006
    # The next frame restarts nobody (the ring finger's turn, and it fits already).
    assert not track.update(data, K).finger_refit.any()


def test_a_hidden_fingers_motion_is_not_carried_into_the_next_frame():
    """Constant-velocity prediction for the palm and seen fingers only: an unseen fingertip's
    motion is the fit's guess, and carried forward it would drift (the overhead camera)."""
    cfg = TrackerConfig(workers=1, predict_gain=0.7, predict_gain_unseen=0.0)
    track = Tracker(cfg).tracks["right"]
    track._observed = np.array([1.0, 0.0, 1.0, 0.2, 1.0])     # index and ring unseen
    gains = track._predict_gains()
    names = track.model.dof_names
    for i, name in enumerate(names):
        hidden = name.startswith(("index_", "ring_"))
        assert gains[i] == (0.0 if hidden else 0.7), name


def test_initialisation_tries_the_palm_turned_in_its_plane():
    """A fit that settled with the palm turned 8 degrees in its own plane (its fingers bent
    sideways to make up for it) is replaced by the turned refit that explains the data better."""
    from handfit.lm import FitResult
    from handfit.tracker import _rotation_about

    track = Tracker(TrackerConfig(workers=1), seed=0).tracks["right"]
    m = track.model
    truth = placed(m, 0.0)
    data, K = _rendered(m, truth)
    palm2cam = m.palm_transform(truth)
    centroid = data.points.mean(axis=0)
    turn = _rotation_about(palm2cam[:3, 2], np.deg2rad(8.0))
    T = np.eye(4)
    T[:3, :3] = turn @ palm2cam[:3, :3]
    T[:3, 3] = turn @ (palm2cam[:3, 3] - centroid) + centroid
    settled = FitResult(q=m.with_palm_transform(truth, T), scale=1.0, residual_m=0.004, iterations=0)

    def palm_error_deg(q):
        R = m.palm_transform(q)[:3, :3].T @ palm2cam[:3, :3]
        return np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))

    best = track._turned_palms(data, settled, K)
    assert palm_error_deg(settled.q) > 7.9
    assert palm_error_deg(best.q) < 3.0
    # Turned off, the settled fit is kept as it is.
    track.cfg = TrackerConfig(workers=1, init_palm_turns=(), init_palm_shifts=())
    assert track._turned_palms(data, settled, K) is settled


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

    monkeypatch.setattr(tracker_module._SharedFrame, "create", classmethod(lambda cls, nbytes: None))

    def by_the_socket(tracker, states, workers):
        assert (tracker._remote is not None) == (workers == 2)
        assert workers == 1 or tracker._remote.shared is None

    # (the first frame: both hands initialise)
    tips = fingertips_fitted_here_and_in_a_worker(1, check=by_the_socket)
    # (the same fit to rounding: the worker's BLAS may sum in another order)
    np.testing.assert_allclose(tips[1], tips[2], rtol=0, atol=1e-9)


def test_the_worker_builds_the_same_silhouette_as_this_process():
    """With a worker, the frame's silhouette comes from the worker (built while this process
    splits the hands): it must be the one Silhouette.from_mask builds here."""
    from handfit.fitdata import Silhouette
    from handfit.preprocess import Preprocessor
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text="fj", seed=1, camera="front")
    bg = typist.background_raw.astype(np.float32) * np.float32(typist.settings.depth_unit_m)
    pre = Preprocessor()
    tracker = Tracker(TrackerConfig(workers=2))
    try:
        assert tracker.start_worker(wait=60.0)
        tracker.update(pre.process(typist.depth_m(0), typist.K, bg), bg)
        remote = tracker._remote
        assert remote is not None
        if remote.shared is None:            # no memory files here: the old protocol only
            return
        obs = pre.process(typist.depth_m(1), typist.K, bg)
        assert remote.submit_frame(obs.depth_filtered, obs.K, bg, obs.background_band_m)
        remote.submit_hand(None)
        theirs = remote.silhouette()
        remote.result()
        ours = Silhouette.from_mask(obs.depth_filtered > 0)
        for k in ("dist", "gu", "gv"):
            a, b = getattr(ours, k), getattr(theirs, k)
            assert a.dtype == b.dtype and np.array_equal(a, b)
        assert (ours.u0, ours.v0, ours.image_size) == (theirs.u0, theirs.v0, theirs.image_size)
        del theirs
        # the tracker goes on with the worker in step
        states = tracker.update(pre.process(typist.depth_m(2), typist.K, bg), bg)
        assert all(s.present for s in states) and tracker._remote is remote
    finally:
        tracker.close()


def test_a_slender_hands_width_is_estimated_and_reported():
    """A hand 12 % narrower than the model (its bones as long): over its first frames the track
    settles on the width as well as the scale, reports both, and fits its fingertips with them."""
    from handfit import HandShape

    truth_model = HandModel.load("right", HandShape(width=0.88))
    truth = placed(truth_model, 0.0)
    data, K = _rendered(truth_model, truth)
    track = Tracker(TrackerConfig(workers=1), seed=0).tracks["right"]
    for _ in range(8):
        st = track.update(data, K)
    assert st.width == track.width == track.model.shape.width
    assert abs(st.width - 0.88) < 0.04 and abs(st.scale - 1.0) < 0.02
    assert np.linalg.norm(st.fingertips - truth_model.fingertips(truth), axis=1).max() < 0.005
    track.reset()                                   # a new track starts from the model's shape
    assert track.width == 1.0 and track.model is track.base_model


def test_a_large_and_a_small_hand_are_both_fitted_at_their_size():
    """Over its first frames the track estimates the hand's scale; a hand 9 % larger than the
    model and one 8 % smaller both come out within 2 % of their size, and equally close: the
    estimate is not pulled back towards the model's own size. (It was: in the first half of
    each frame's steps, where the scale is held, its prior alone stepped it towards 1 and the
    cost check then threw the whole step away, pose included. The large hand settled 2.5 %
    small, the small one 1 % large.)"""
    from handfit import HandShape

    ratios = []
    for size in (1.09, 0.92):
        truth_model = HandModel.load("right", HandShape(scale=size))
        rest = placed(truth_model, 0.0)
        rng = np.random.default_rng(1)
        track = Tracker(TrackerConfig(workers=1), seed=0).tracks["right"]
        scales = []
        for _ in range(20):                      # the fingers move a little from frame to frame
            q = rest.copy()
            q[6:] += rng.normal(0.0, 0.03, 24)
            data, K = _rendered(truth_model, truth_model.clamp(q))
            scales.append(track.update(data, K).scale)
        ratios.append(float(np.mean(scales[10:])) / size)
    assert all(abs(r - 1.0) < 0.02 for r in ratios), ratios
    assert abs(ratios[0] - ratios[1]) < 0.006, ratios


def test_a_hand_whose_fingers_are_longer_or_shorter_than_the_model_gets_their_lengths():
    """Fingers differ from the hand's proportions by several per cent. Over its first frames the
    track estimates each finger's length beside the scale and the width, reports them, and fits
    the fingertips with them: a finger fitted too long curls to fit its data and its tip lands
    short, one too short reaches past its data. (Fingers held out flat, where the camera sees
    them along their length: curled under a camera above the desk, a finger's last two bones
    are seen end-on and its length is hardly told from its flexion.)"""
    from handfit import HandShape

    truth_lengths = np.array([1.0, 1.07, 0.94, 1.05, 0.95])
    truth_model = HandModel.load("right", HandShape(finger_length=tuple(truth_lengths)))
    rest = placed(truth_model, 0.0)
    for f in ("index", "middle", "ring", "little"):
        for j, v in (("mcp_flex", 0.2), ("pip_flex", 0.25), ("dip_flex", 0.15)):
            rest[truth_model.dof_names.index(f"{f}_{j}")] = v

    def track_it(cfg):
        rng = np.random.default_rng(1)
        track = Tracker(TrackerConfig(workers=1), lm_cfg=cfg, seed=0).tracks["right"]
        errs = []
        # the shape estimated over the track's first second (scale_frames), then tracked with
        # it; the fingers move a little from frame to frame
        for _ in range(TrackerConfig().scale_frames + 10):
            q = truth_model.clamp(rest + np.r_[np.zeros(6), rng.normal(0.0, 0.03, 24)])
            data, K = _rendered(truth_model, q)
            st = track.update(data, K)
            errs.append(np.linalg.norm(st.fingertips - truth_model.fingertips(q), axis=1))
        return st, np.mean(errs[-10:], axis=0)

    st, err = track_it(LMConfig())
    found = np.array(st.finger_length)
    assert tuple(found) == st.finger_length
    # every long finger found longer, every short one shorter, by at least a quarter of the
    # truth (their mean held, the scale the hand's size); the thumb's length left alone
    moved = (found - 1.0)[1:] / (truth_lengths - 1.0)[1:]
    assert np.all(moved > 0.25), found
    assert found[0] == 1.0
    _, err_without = track_it(LMConfig(finger_length_sigma=0.0))
    assert err[1:].mean() < err_without[1:].mean() - 0.0015, (err, err_without)


def test_the_worker_reports_its_hands_shape_back_to_this_process():
    """The tracker splits touching hands by their fitted skins, so the right hand's shape, fitted
    in the worker, is kept in step here."""
    def check(tracker, states, workers):
        local = tracker.tracks["right"]
        assert states[1].width != 1.0                 # (it has been fitted)
        assert (local.scale, local.width) == (states[1].scale, states[1].width)
        assert local.model.shape.width == states[1].width
        assert states[1].finger_length != (1.0,) * 5
        assert local.finger_length == local.model.shape.finger_length == states[1].finger_length

    fingertips_fitted_here_and_in_a_worker(4, check)


def _two_hand_frames(n):
    from handfit.preprocess import Preprocessor
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text="fj", seed=1, camera="front")
    bg = typist.background_raw.astype(np.float32) * np.float32(typist.settings.depth_unit_m)
    pre = Preprocessor()
    return [(pre.process(typist.depth_m(k), typist.K, bg), bg) for k in range(n)]


def test_a_second_hand_does_not_wait_for_the_worker_to_start():
    """The worker takes about a second to start: until it is ready both hands are fitted here,
    then it takes the right hand over, in step with what was fitted here."""
    frames = _two_hand_frames(3)
    tracker = Tracker(TrackerConfig(workers=2))
    here = Tracker(TrackerConfig(workers=1))
    try:
        states = tracker.update(*frames[0])
        assert all(s.present for s in states)
        assert tracker._remote is None and tracker._worker is not None     # started, not ready yet
        assert tracker.start_worker(wait=60.0)
        for obs, bg in frames[1:]:
            states = tracker.update(obs, bg)
        assert tracker._remote is not None
        for obs, bg in frames:
            ref = here.update(obs, bg)
        np.testing.assert_allclose([s.fingertips for s in states], [s.fingertips for s in ref], atol=1e-9)
    finally:
        tracker.close()
        here.close()


def test_a_worker_that_dies_while_starting_leaves_both_hands_here(caplog):
    frames = _two_hand_frames(2)
    tracker = Tracker(TrackerConfig(workers=2))
    try:
        tracker.start_worker()
        tracker._worker.proc.kill()                   # killed before it said it was ready
        tracker._worker.proc.wait()
        for obs, bg in frames:
            states = tracker.update(obs, bg)
        assert all(s.present for s in states)
        assert tracker._remote is None and tracker._worker is None and tracker.cfg.workers == 1
        assert "worker process failed" in caplog.text
    finally:
        tracker.close()


def test_closing_the_tracker_stops_a_worker_that_never_got_a_hand():
    tracker = Tracker(TrackerConfig(workers=2))
    assert tracker.start_worker(wait=60.0)
    proc = tracker._worker.proc
    tracker.close()
    assert proc.returncode == 0 and tracker._worker is None


def test_a_worker_that_cannot_be_started_leaves_both_hands_here(monkeypatch, caplog):
    """No python to run (a broken install, a process limit): one warning, both hands fitted here."""
    from handfit import tracker as tracker_module

    def refuse(*args, **kwargs):
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(tracker_module.subprocess, "Popen", refuse)
    tracker = Tracker(TrackerConfig(workers=2))
    try:
        states = tracker.update(*_two_hand_frames(1)[0])
        assert all(s.present for s in states)
        assert tracker._worker is None and tracker.cfg.workers == 1
        assert "worker process failed" in caplog.text
    finally:
        tracker.close()


def test_a_frame_after_a_fingertip_moved_fast_gets_more_steps():
    """A strike: the fitted index fingertip moved more than moving_tip_m in the last frame and is
    still behind the hand. The next frame takes lm_iterations_moving steps (on the typist's
    sequences the usual ones leave a struck fingertip millimetres above the desk for a frame or
    two; bench/typing.py measures what it buys); a hand that held still takes the usual steps."""
    def frame_after(q_prev, q, truth, cfg):
        track = Tracker(cfg, seed=0).tracks["right"]
        data, K = _rendered(track.model, truth)
        track.q_prev, track.q, track.frames, track.scale_frozen = q_prev, q, 40, True
        track._observed = np.ones(5)
        st = track.update(data, K)
        return st, np.linalg.norm(st.fingertips[1] - track.model.fingertips(truth)[1])

    m = Tracker(TrackerConfig(workers=1)).tracks["right"].model
    pip, dip = m.dof_names.index("index_pip_flex"), m.dof_names.index("index_dip_flex")
    truth, lagging, before = (placed(m, 0.0) for _ in range(3))
    truth[pip], lagging[pip], before[pip] = 0.1, 0.45, 0.75     # extended onto the key; the fit behind
    # (the DIP straightening with the PIP, as one tendon drives both)
    truth[dip], lagging[dip], before[dip] = 0.07, 0.3, 0.5
    moved = np.linalg.norm(m.fingertips(lagging)[1] - m.fingertips(before)[1])
    assert moved > TrackerConfig().moving_tip_m
    cfg = TrackerConfig(workers=1, retry_every=0, predict_gain=0.0)
    st, err = frame_after(before, lagging, truth, cfg)
    st4, err4 = frame_after(before, lagging, truth, replace(cfg, lm_iterations_moving=cfg.lm_iterations))
    assert st.iterations == cfg.lm_iterations_moving and st4.iterations == cfg.lm_iterations
    assert err < 0.002 and err4 < 0.002
    still, _ = frame_after(lagging, lagging, truth, cfg)
    assert still.iterations == cfg.lm_iterations


def test_a_hand_lost_soon_after_it_was_found_waits_before_it_is_initialised_again():
    """A hand the data cannot hold (half out of view) is lost within frames of its initialisation;
    the slot then waits reinit_wait_frames before the next (costly) initialisation, instead of
    initialising every few frames. A hand lost after it was tracked a while is looked for at once."""
    cfg = TrackerConfig(workers=1, retry_every=0)
    track = Tracker(cfg, seed=0).tracks["right"]
    q = placed(track.model, 0.0)
    data, K = _rendered(track.model, q)
    inits = []

    def initialise(data, K):                                 # (the search itself is tested elsewhere)
        inits.append(1)
        track._residual = 0.0
        return q.copy(), 0

    track.initialise = initialise
    track._confidence_from = lambda *coverage: 0.0          # the data does not hold the hand
    present = [track.update(data, K).present for _ in range(cfg.lost_frames + cfg.reinit_wait_frames + 1)]
    assert present == [True] * cfg.lost_frames + [False] * cfg.reinit_wait_frames + [True]
    assert len(inits) == 2
    track.reset()
    track.update(data, K)
    track.frames = cfg.young_frames + 1                      # tracked a while, then lost
    for _ in range(cfg.lost_frames - 1):
        track.update(data, K)
    assert track.update(data, K).present and len(inits) == 4


def _turned(model, q, data, axis, angle=np.pi):
    """q with its palm turned by angle about its own axis (0: x, across the fingers; 2: z, its
    normal) through the data's centroid: turned over or pitched up, or its fingers on the
    wrist's data."""
    from handfit.tracker import _rotation_about

    palm2cam = model.palm_transform(q)
    c = data.points.mean(axis=0)
    turn = _rotation_about(palm2cam[:3, axis], angle)
    T = np.eye(4)
    T[:3, :3] = turn @ palm2cam[:3, :3]
    T[:3, 3] = turn @ (palm2cam[:3, 3] - c) + c
    return model.with_palm_transform(q, T)


FORWARD = (0.0, -1.0, 0.0)      # where `placed` points the fingers (up the image)
UP = (0.0, 0.0, -1.0)           # ...and the back of the hand (at the camera, away from the desk)


def test_knowing_which_way_the_hands_face_initialisation_keeps_a_fit_facing_that_way():
    """A hand's outline is nearly as long one way as the other and nearly as flat on either
    side: a fit the wrong way round or turned over can explain the data as well as the right
    one (here made to explain it better), and without the directions it was kept."""
    m = HandModel.load("right")
    truth = placed(m, 0.0)
    data, K = _rendered(m, truth)
    forward, up = np.array(FORWARD), np.array(UP)

    def facing(q):
        palm2cam = m.palm_transform(q)
        return float(palm2cam[:3, 1] @ forward) > 0.0 and float(palm2cam[:3, 2] @ up) > 0.0

    def initialised(cfg):
        track = Tracker(cfg, seed=0).tracks["right"]
        plain = track.chamfer
        # (the wrong ways score 5 mm better than they do)
        track.chamfer = lambda q, *a, **k: plain(q, *a, **k) - (0.0 if facing(q) else 0.005)
        st = track.update(data, K)
        return st, track

    st, track = initialised(TrackerConfig(workers=1, retry_every=0))
    assert st.present and not facing(st.q)
    st, track = initialised(TrackerConfig(workers=1, retry_every=0, fingers_forward=FORWARD, desk_up=UP))
    assert st.present and not st.lost and facing(st.q)
    assert np.max(np.linalg.norm(st.fingertips - m.fingertips(truth), axis=1)) < 0.015


def test_a_hand_fitted_the_wrong_way_round_or_turned_over_is_lost_at_once_and_found_again():
    cfg = TrackerConfig(workers=1, retry_every=0, fingers_forward=FORWARD, desk_up=UP)
    for axis, angle in ((2, np.pi), (0, np.pi)):       # turned round, turned over
        track = Tracker(cfg, seed=0).tracks["right"]
        m = track.model
        truth = placed(m, 0.0)
        data, K = _rendered(m, truth)
        track.update(data, K)                                   # (a track a while old: no wait)
        track.frames = cfg.young_frames + 1
        track.q = track.q_prev = _turned(m, track.q, data, axis, angle)
        st = track.update(data, K)
        assert st.lost and st.confidence == 0.0
        st = track.update(data, K)                              # initialised again, the right way
        assert st.initialised and not st.lost
        assert np.max(np.linalg.norm(st.fingertips - m.fingertips(truth), axis=1)) < 0.015


def _tracked_once():
    """A right-hand track (no retries) that has fitted one rendered frame of its own model:
    (track, truth pose, data, K); its shape not yet settled."""
    track = Tracker(TrackerConfig(workers=1, retry_every=0), seed=0).tracks["right"]
    truth = placed(track.model, 0.0)
    data, K = _rendered(track.model, truth)
    track.update(data, K)
    return track, truth, data, K


def _settle(track) -> None:
    """Mark the track's shape as settled (its first second over)."""
    track.frames = track.cfg.scale_frames
    track.scale_frozen = True


def test_a_hand_whose_settled_shape_ran_to_the_end_of_its_range_is_lost_and_found_again():
    # A fit gone wrong (a hand initialised half in view) can swell the hand to make up for its
    # misplaced fingers; once the shape has settled at a limit of its range the fit is not
    # trusted: lost, and initialised again from the data.
    track, truth, data, K = _tracked_once()
    m = track.model
    assert not track.shape_at_limit()
    _settle(track)                               # settled...
    track.width = track.lm.cfg.width_range[1]    # ...at the widest a hand may be
    st = track.update(data, K)
    assert st.lost and st.confidence == 0.0
    st = track.update(data, K)
    assert st.initialised and not st.lost and not track.shape_at_limit()
    assert np.max(np.linalg.norm(st.fingertips - m.fingertips(truth), axis=1)) < 0.015
    # While the shape is still being estimated a limit is no verdict: initialisations end there.
    track.width, track.scale_frozen = track.lm.cfg.width_range[1], False
    assert not track.shape_at_limit()


def test_a_hand_with_a_finger_shorter_than_the_models_range_stays_tracked_once_settled():
    # Hands' proportions vary beyond the range a finger's length is fitted in (the MakeHuman
    # hand's little finger settles at its end): the settled hand is tracked on, not lost and
    # initialised again every second.
    track, _, data, K = _tracked_once()
    _settle(track)
    lo = track.lm.cfg.finger_length_range[0]
    track.finger_length = (1.0, 1.0, 1.0, 1.0, lo)          # the little finger at the range's end
    st = track.update(data, K)
    assert not st.lost and not st.initialised and st.confidence > 0.5


def test_the_hands_directions_must_be_directions():
    import pytest

    for name in ("fingers_forward", "desk_up"):
        for bad in ((0.0, 0.0, 0.0), (1.0, 2.0), (np.nan, 0.0, 1.0)):
            with pytest.raises(ValueError, match=f"{name} must be None or a direction"):
                Tracker(TrackerConfig(workers=1, **{name: bad}))
    tracker = Tracker(TrackerConfig(workers=1))
    with pytest.raises(ValueError, match="desk_up must be None or a direction"):
        tracker.set_directions((0.0, -1.0, 0.0), (0.0, 0.0, 0.0))
    tracker.set_directions((0.0, -2.0, 0.0), None)                      # (made a unit vector)
    assert tracker.tracks["left"].cfg.fingers_forward == (0.0, -1.0, 0.0)


def test_the_hands_directions_set_later_reach_the_worker_process():
    """The application learns the directions when it places the keyboard, after the worker
    has taken the right hand over: set then, the worker's hand is judged by them too."""
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text="fj", seed=1, camera="front")
    forward = -typist.scene.layout2cam[:3, 1]
    frames = _two_hand_frames(3)
    tracker = Tracker(TrackerConfig(workers=2, fingers_forward=tuple(forward)))
    try:
        assert tracker.start_worker(frames[0][0].depth_filtered.shape, wait=60.0)
        for obs, bg in frames[:2]:
            states = tracker.update(obs, bg)
        assert tracker._remote is not None                   # the right hand is in the worker
        assert all(s.present and not s.lost for s in states)
        tracker.set_directions(tuple(-forward), None)        # now every hand points backwards
        states = tracker.update(*frames[2])
        assert [s.lost for s in states] == [True, True]
    finally:
        tracker.close()


def test_the_worker_process_imports_the_same_handfit_as_this_one(tmp_path, monkeypatch):
    """Started from a directory that holds another handfit, the worker still runs this one."""
    from handfit.tracker import _WorkerProcess

    fake = tmp_path / "handfit"
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError('the wrong handfit')\n")
    (fake / "tracker.py").write_text("raise ImportError('the wrong handfit')\n")
    monkeypatch.chdir(tmp_path)
    worker = _WorkerProcess((48, 64))
    try:
        assert worker.poll_ready(60.0)
    finally:
        worker.close()


def test_a_hand_pitched_far_up_from_the_desk_faces_the_wrong_way():
    """A typing hand's back faces up, give or take the roll and pitch of a real hand; fitted
    with its back to the typist (pitched up 75 degrees, in an idle minute its thumb then came
    down as a strike) it does not."""
    track = Tracker(TrackerConfig(workers=1, fingers_forward=FORWARD, desk_up=UP), seed=0).tracks["right"]
    m = track.model
    q = placed(m, 0.0)
    data, _ = _rendered(m, q)
    assert not track.turned_away(q)
    assert not track.turned_away(_turned(m, q, data, 0, np.deg2rad(45.0)))
    assert not track.turned_away(_turned(m, q, data, 1, np.deg2rad(45.0)))       # rolled
    assert track.turned_away(_turned(m, q, data, 0, np.deg2rad(75.0)))
    assert track.turned_away(_turned(m, q, data, 1, np.deg2rad(75.0)))


def test_the_residual_counts_the_loose_part_the_tracker_gave_the_hand():
    """Two thumbs together over the space bar come out of preprocessing as a part of neither
    hand; the tracker gives each thumb to its hand and fits it there. Eq. 11 of `vkeyboard fit`
    must measure the thumb against those measurements, not call a thumb fitted on its data
    centimetres off."""
    from scipy.spatial import cKDTree

    from handfit.preprocess import HandObservation, Observation
    from handfit.render import render
    from vkeyboard.fitrun import full_resolution_error

    tracker = Tracker(TrackerConfig(workers=1, retry_every=0), seed=0)
    truth = {h: placed(tracker.tracks[h].model, x) for h, x in (("left", -0.06), ("right", 0.06))}
    skins = {h: tracker.tracks[h].model.vertices(truth[h]) for h in truth}
    K = np.array([[475.0, 0, 319.5], [0, 475.0, 239.5], [0, 0, 1.0]])
    desk = [(np.array([0.0, 0.0, -1.0]), 0.50)]
    depth = render([(skins[h], tracker.tracks[h].model.faces) for h in truth], K, np.eye(4), planes=desk).depth
    bg = render([], K, np.eye(4), planes=desk).depth
    fg = (depth > 0) & (depth < bg - 0.008)
    v, u = np.nonzero(fg)
    z = depth[v, u].astype(float)
    P = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    UV = np.stack([u, v], 1)
    # whose skin, and whether a thumb bone carries it: the nearest skin vertex says
    m = tracker.tracks["right"].model
    _, nearest = cKDTree(np.concatenate([skins["left"], skins["right"]])).query(P)
    right = nearest >= len(skins["left"])
    thumb_bones = [m.bone_names.index(b) for b in ("thumb_metacarpal", "thumb_proximal", "thumb_distal")]
    is_thumb = right & np.isin(m.bone_index[nearest % len(skins["left"]), 0], thumb_bones)
    assert 100 < is_thumb.sum() < right.sum() // 3
    hands = []
    for label, sel in (("left", ~right), ("right", right & ~is_thumb)):   # the right hand without its thumb
        mask = np.zeros_like(fg)
        mask[v[sel], u[sel]] = True
        hands.append(HandObservation(label=label, points=P[sel], pixels=UV[sel], mask=mask,
                                     bbox=(0, 0, 640, 480), track_id=len(hands)))
    obs = Observation(hands=hands, depth_filtered=np.where(fg, depth, 0).astype(np.float32), K=K,
                      loose_points=P[is_thumb], loose_pixels=UV[is_thumb])
    for h in truth:
        tracker.tracks[h].q = truth[h]
    st = tracker.update(obs, bg)[1]
    assert len(tracker.fitted_points["right"]) == right.sum()      # the thumb was given to it
    alone = full_resolution_error(m, st, hands[1], obs.depth_filtered, K)
    given = full_resolution_error(m, st, hands[1], obs.depth_filtered, K, tracker.fitted_points["right"])
    assert given < 0.001 < alone
    tracker.close()


def _turned_round(model, truth, data) -> np.ndarray:
    """truth with its palm turned half round in its own plane (the fingers on the wrist's data)."""
    from handfit.tracker import _rotation_about

    palm2cam = model.palm_transform(truth)
    centroid = data.points.mean(axis=0)
    turn = _rotation_about(palm2cam[:3, 2], np.pi)
    T = np.eye(4)
    T[:3, :3] = turn @ palm2cam[:3, :3]
    T[:3, 3] = turn @ (palm2cam[:3, 3] - centroid) + centroid
    return model.with_palm_transform(truth, T)


def _comes_back_turned_round(cfg: TrackerConfig):
    """A right-hand track that fitted rendered data of its own model well for a few frames, then
    lost the hand and found it again fitted turned round, its shape settled: (track, truth,
    data, K)."""
    track = Tracker(cfg, seed=0).tracks["right"]
    truth = placed(track.model, 0.0)
    data, K = _rendered(track.model, truth)
    for _ in range(5):
        track.update(data, K)
    track.reset()
    q = _turned_round(track.model, truth, data)
    track.q, track.q_prev = q, q
    _settle(track)
    return track, truth, data, K


def test_a_fit_that_explains_its_data_badly_at_full_confidence_is_initialised_afresh():
    # Coverage cannot tell a hand fitted turned round (with no directions to say which way the
    # hands face) from a good fit: 0.85 confidence, fingertips 15 cm off, for as long as it is
    # tracked. Its symmetric error can, against what this hand's good fits measured: the second
    # retry that finds it that much higher restarts the fit.
    cfg = TrackerConfig(workers=1, retry_every=1, rescue_history_min=4)
    track, truth, data, K = _comes_back_turned_round(replace(cfg, rescue_margin_m=0))
    for _ in range(4):
        st = track.update(data, K)
    tips = track.model.fingertips(truth)
    assert st.confidence > 0.8 and np.min(np.linalg.norm(st.fingertips - tips, axis=1)) > 0.1   # never repaired

    track, truth, data, K = _comes_back_turned_round(cfg)
    shape = (track.scale, track.width, track.finger_length)
    first, second = track.update(data, K), track.update(data, K)
    assert not first.initialised                 # (one high reading is not yet a verdict)
    assert second.initialised and not second.lost          # the application restarts the hand
    assert second.finger_refit.all()
    assert np.max(np.linalg.norm(second.fingertips - tips, axis=1)) < 0.005
    assert (track.scale, track.width, track.finger_length) == shape        # the settled shape held
    assert track.q_prev is None                  # (the jump is no motion to carry forward)
    assert not track.update(data, K).initialised

    # With too few readings of its own to know what is usual for the hand, nothing is restarted.
    track, truth, data, K = _comes_back_turned_round(replace(cfg, rescue_history_min=50))
    assert not any(track.update(data, K).initialised for _ in range(3))


def test_a_good_fit_is_not_restarted_and_a_fresh_fit_no_better_is_not_taken(monkeypatch):
    from handfit.tracker import HandTrack

    calls = []
    initialise = HandTrack.initialise
    monkeypatch.setattr(HandTrack, "initialise", lambda self, *a, **k: calls.append(1) or initialise(self, *a, **k))
    track, truth, data, K = _tracked_once()
    calls.clear()                                # (its first frame's initialisation)
    track.cfg = replace(track.cfg, retry_every=1, rescue_history_min=2)
    _settle(track)
    for _ in range(8):
        assert not track.update(data, K).initialised
    assert not calls                             # its symmetric error never rose above its usual
    # Tried on the good fit, the fresh fit is no better: the track goes on as it was.
    q, shape = track.q.copy(), (track.scale, track.width, track.finger_length)
    assert track.rescue(data, q, K) is None and len(calls) == 1
    assert (track.scale, track.width, track.finger_length) == shape
    st = track.update(data, K)
    assert not st.initialised and np.max(np.abs(track.q - q)) < 0.05
    assert np.max(np.linalg.norm(st.fingertips - track.model.fingertips(truth), axis=1)) < 0.004
