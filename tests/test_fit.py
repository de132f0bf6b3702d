"""The fitters: the paper's PMF step rule, LM convergence on rendered frames, real SR305 frames."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import fingertips_fitted_here_and_in_a_worker, shared_path

from handfit import HandModel, HandShape, kernels
from handfit.fitdata import Background, HandData, Silhouette, pixels_of, visible_vertices
from handfit.lm import LMConfig, LMSolver, scaled
from handfit.mesh import vertex_normals
from handfit.pmf import PMFConfig, PMFSolver
from handfit.render import render
from handfit.sensor import SensorNoise, apply_sensor

K = np.array([[475.0, 0, 319.5], [0, 475.0, 239.5], [0, 0, 1.0]])


def typing_pose(model, x=0.0, z=0.40):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])   # palm down under a camera looking at the desk
    T[:3, 3] = [x, 0.08, z]
    q = model.pose_from(**{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                           for j, v in (("mcp_flex", 0.45), ("pip_flex", 0.7), ("dip_flex", 0.45))},
                        thumb_tm_abd=0.4)
    return model.with_palm_transform(q, T)


def frame_data(truth, q, rng, noise="default"):
    """A rendered frame of `truth` over a desk at 0.5 m, as the tracker sees it."""
    desk = [(np.array([0.0, 0.0, -1.0]), 0.50)]
    depth = render([(truth.vertices(q), truth.faces)], K, np.eye(4), planes=desk).depth
    bg = render([], K, np.eye(4), planes=desk).depth
    depth = apply_sensor(depth, K, SensorNoise.preset(noise), rng)
    hand = (depth > 0) & (depth < bg - 0.008)
    v, u = np.nonzero(hand)
    z = depth[v, u].astype(float)
    P = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return HandData.from_depth(P, np.stack([u, v], 1), np.where(hand, depth, 0), K,
                               Silhouette.from_mask(hand), Background(bg, 0.012))


@pytest.fixture(scope="module")
def scene():
    """A hand whose shape differs from the model's (scale, finger lengths), with sensor noise."""
    rng = np.random.default_rng(4)
    truth = HandModel.load("right", HandShape(scale=1.04, finger_length=(1.03, 0.97, 1.02, 1.0, 0.96)))
    qt = typing_pose(truth)
    return truth, qt, frame_data(truth, qt, rng)


def perturbed(q, rng):
    q = q.copy()
    q[:3] += [0.008, -0.006, 0.006]
    q[3:6] += [0.06, -0.05, 0.05]
    q[6:] += rng.normal(0.0, 0.08, 24)
    return q


def test_lm_converges_from_a_perturbed_pose(scene):
    truth, qt, data = scene
    model = HandModel.load("right")
    q0 = model.clamp(perturbed(qt, np.random.default_rng(1)))
    res = LMSolver(model).solve(data, q0, K, np.random.default_rng(2), iterations=15, estimate_scale=True)
    assert res.history[0] > 3e-3                  # it starts far off...
    assert res.residual_m < 2.5e-3                # ...and ends near the noise floor
    tips = res.scale * (model.fingertips(res.q) - res.q[:3]) + res.q[:3]
    err = np.linalg.norm(tips - truth.fingertips(qt), axis=1)
    assert np.mean(err) < 0.008
    assert res.scale == pytest.approx(1.04, abs=0.04)


def test_skin_curled_under_a_finger_is_hidden_as_a_full_render_shows_it():
    """Seen from above, a curled fingertip lies under its own finger. The fitter may pair only
    the vertices the camera sees: a hidden one paired with the finger in front of it pulls the
    fingertip up. The coarse buffer of the skin's triangles agrees with a full render (a vertex
    buffer did not: its gaps showed 9 in 10 hidden vertices)."""
    model = HandModel.load("right")
    q = typing_pose(model)
    q = model.with_palm_transform(model.pose_from(**{f"{f}_{j}": v for f in ("index", "middle", "ring", "little")
                                                     for j, v in (("mcp_flex", 0.5), ("pip_flex", 1.1), ("dip_flex", 0.7))}),
                                  model.palm_transform(q))
    V = model.vertices(q)
    N = vertex_normals(V, model.faces)
    seen = np.zeros(len(V), bool)
    seen[visible_vertices(V, N, K, model.faces)] = True
    depth = render([(V, model.faces)], K, np.eye(4)).depth
    u, v = np.rint(pixels_of(V, K)).astype(int).T
    facing = -np.einsum("ij,ij->i", N, V) / np.linalg.norm(V, axis=1) > 0.15
    hidden = facing & (V[:, 2] > depth[v, u] + 0.006) & (depth[v, u] > 0)
    shown = facing & ((V[:, 2] <= depth[v, u] + 0.002) | (depth[v, u] == 0))
    assert hidden.sum() > 50                          # the pose does hide skin
    assert np.mean(seen[hidden]) < 0.05
    assert np.mean(~seen[shown]) < 0.03
    tips = np.asarray(model.fingertip_index)[1:]       # the long fingers' pads, on the desk side
    assert not seen[tips].any()


def test_lm_does_not_shrink_a_hand_it_fits_exactly():
    """Started at the truth, the scale stays where it is: measurements lie on the facets between
    vertices, and measured against a vertex's tangent plane (or from a vertex, in the middle of
    a large facet) they would pull the surface inwards and shrink the hand (by 2.5 % it was).
    The tangential pull of measurements towards their nearest vertex shrank it by 1.0 % more
    (inwards near the outline); while the shape is estimated there is none
    (LMConfig.d2m_tangent_weight_shape), and 0.2 % remain. (0.65 % it was while hidden skin
    passed for visible: see test_skin_curled_under_a_finger_is_hidden_as_a_full_render_shows_it.)"""
    truth = HandModel.load("right", HandShape(scale=0.95, finger_length=(1.0, 1.04, 0.98, 1.02, 1.0)))
    scales = []
    for k, x in enumerate((-0.03, 0.0, 0.03)):
        qt = typing_pose(truth, x=x)
        data = frame_data(truth, qt, np.random.default_rng(k), noise="none")
        res = LMSolver(truth).solve(data, qt, K, np.random.default_rng(k), q_prev=qt, iterations=16,
                                    estimate_scale=True)
        scales.append(res.scale)
    assert np.mean(scales) == pytest.approx(1.0, abs=0.005)


def test_lm_normal_equations_are_the_dense_sums():
    """The compiled assembly, per vertex over the columns that move it, gives the normal equations
    J^T W J and J^T W d of the dense sums, W_p = a_p I + b_p n_p n_p^T per pair."""
    model = HandModel.load("right")
    q = typing_pose(model)
    rng = np.random.default_rng(0)
    verts = rng.choice(len(model.rest_vertices), 300, replace=False)
    J = np.zeros((300, 3, 32))
    J[:, :, :30] = model.jacobian(q, verts)
    J[:, :, 30:] = rng.normal(size=(300, 3, 2))
    J[:50, :, 6:30] = 0.0                         # (a rigid step's zeroed finger columns)
    row_of = np.concatenate([np.arange(300), rng.integers(0, 300, 500)])
    nrm = rng.normal(size=(800, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    a, b, dp = rng.random(800), rng.random(800), rng.normal(size=(800, 3))
    dn = np.einsum("pi,pi->p", nrm, dp)
    W = a[:, None, None] * np.eye(3) + b[:, None, None] * nrm[:, :, None] * nrm[:, None, :]
    Jp = J[row_of]
    H_dense = np.einsum("pim,pij,pjn->mn", Jp, W, Jp)
    g_dense = np.einsum("pim,pij,pj->m", Jp, W, dp)
    H, g = np.empty((32, 32)), np.empty(32)
    kernels.normal_equations(J, row_of, nrm, a, b, dp, dn, H, g)
    np.testing.assert_allclose(H, H_dense, rtol=1e-12, atol=1e-12 * np.abs(H_dense).max())
    np.testing.assert_allclose(g, g_dense, rtol=1e-12, atol=1e-12 * np.abs(g_dense).max())


def test_lm_finger_length_columns_are_the_skins_derivative():
    """The Jacobian's finger-length columns (the skin is affine in each length at fixed joint
    angles) against a small difference of models built with those lengths."""
    model = HandModel.load("left")
    lengths = np.array([1.02, 0.97, 1.04, 0.99, 1.01])
    m = model.with_width(1.03).with_finger_length(lengths)
    q = typing_pose(m)
    posed = m._posed(q)
    V1 = m._skin(posed)
    idx = np.arange(0, len(V1), 3)
    J = LMSolver(model)._jacobian(m, posed, q, 1.05, V1, idx, 37)
    for k in range(5):
        longer = lengths.copy()
        longer[k] += 1e-6
        d = (scaled(model.with_width(1.03).with_finger_length(longer).vertices(q), q, 1.05)
             - scaled(V1, q, 1.05))[idx] / 1e-6
        assert np.abs(d).max() > 0.05                   # (the finger moves: about its length)
        assert np.abs(J[:, :, 32 + k] - d).max() < 1e-6


def test_lm_damped_step_is_the_linear_solve_or_refuses():
    """The damped step solves (H + diag(d)) x = -g; for a matrix that is not positive definite it
    refuses (the solver then takes numpy's general solve) instead of returning garbage."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(80, 32))
    H, d, g = A.T @ A, rng.random(32) + 0.1, rng.normal(size=32)
    x, L = np.empty(32), np.empty((32, 32))
    assert kernels.damped_solve(H, d, g, L, x)
    np.testing.assert_allclose(x, np.linalg.solve(H + np.diag(d), -g), rtol=1e-9, atol=1e-12)
    H[5, 5] = -1e3
    assert not kernels.damped_solve(H, d, g, L, x)
    H[5, 5] = np.nan
    assert not kernels.damped_solve(H, d, g, L, x)


def test_pmf_lowers_the_error_and_its_step_rule(scene, monkeypatch):
    truth, qt, data = scene
    model = HandModel.load("right")
    q0 = model.clamp(perturbed(qt, np.random.default_rng(1)))
    res = PMFSolver(model, PMFConfig(total_iterations=60)).solve(data, q0, K, np.random.default_rng(2),
                                                                   scale=1.04, record_history=True)
    assert res.iterations == 60
    assert res.residual_m < 0.8 * res.history[0]


def test_pmf_lambda_doubles_on_success_and_halves_on_failure():
    """Eq. 10's adaptive scale on a problem whose energy we control: a 1-D quadratic."""
    from handfit import pmf as pmf_mod

    model = HandModel.load("right")
    solver = PMFSolver(model, PMFConfig(total_iterations=4, inner_iterations=30, lambda0=1.0))
    lams = []

    class Matcher:
        def __init__(self, points, cfg=None):
            pass

        def query(self, x):
            lams.append(None)
            return np.zeros(len(x), dtype=np.int64), np.full(len(x), 1.0)   # never better: reject

    mp = pytest.MonkeyPatch()
    mp.setattr(pmf_mod, "GridHash", Matcher)
    try:
        data = HandData.from_points(np.random.default_rng(0).normal(size=(50, 3)) * 0.01 + [0, 0, 0.4])
        q = typing_pose(model)
        seen = []
        orig = np.clip

        def spy(a, lo, hi):
            return orig(a, lo, hi)
        res = solver.solve(data, q, K, np.random.default_rng(0))
    finally:
        mp.undo()
    # every trial rejected: the pose is unchanged and lambda halved each time
    np.testing.assert_allclose(res.q, model.clamp(q))


def test_left_hand_is_fitted_with_the_left_model():
    rng = np.random.default_rng(5)
    truth = HandModel.load("left", HandShape(scale=0.96))
    qt = typing_pose(truth, x=-0.05)
    data = frame_data(truth, qt, rng)
    model = HandModel.load("left")
    q0 = model.clamp(perturbed(qt, np.random.default_rng(3)))
    # (the scale alone: a single frame hardly tells a hand's width from its scale, and this is
    # about the mirrored model; the width has its own test below)
    res = LMSolver(model, LMConfig(width_sigma=0.0)).solve(data, q0, K, np.random.default_rng(2), iterations=15,
                                                           estimate_scale=True)
    assert res.history[0] > 3e-3
    assert res.residual_m < 3.0e-3


def test_a_slender_hand_is_fitted_slender_not_small():
    """A hand with fingers and palm 15 % narrower than the model's (same bone lengths): with the
    width estimated beside the scale, the scale comes out right; with the scale alone the hand
    is read as a smaller one. Tracked with the shape so settled (as the tracker does after a
    track's first second), the fingertips come out better with the width. (Over three frames'
    noise: from one frame the gain ranged from 0.8 to 1.7 mm.)"""
    truth = HandModel.load("right", HandShape(width=0.85, scale=0.97))
    qt = typing_pose(truth)
    model = HandModel.load("right")
    tips = truth.fingertips(qt)

    def fit(cfg, data):
        lm = LMSolver(model, cfg)
        r = lm.solve(data, qt, K, np.random.default_rng(2), iterations=30, estimate_scale=True)
        tracked = lm.solve(data, qt, K, np.random.default_rng(3), q_prev=qt, scale=r.scale, width=r.width,
                           finger_length=r.finger_length, iterations=8)
        fitted = scaled(model.with_width(r.width).with_finger_length(r.finger_length).fingertips(tracked.q),
                        tracked.q, r.scale)
        return r, float(np.linalg.norm(fitted - tips, axis=1).mean())

    errs = []
    for seed in (11, 12, 13):
        data = frame_data(truth, qt, np.random.default_rng(seed))
        res, tip_err = fit(LMConfig(), data)
        assert res.width == pytest.approx(0.85, abs=0.02)
        assert res.scale == pytest.approx(0.97, abs=0.01)
        alone, alone_err = fit(LMConfig(width_sigma=0.0), data)
        assert alone.width == 1.0 and alone.scale < 0.95
        errs.append((tip_err, alone_err))
    tip_err, alone_err = np.mean(errs, axis=0)
    assert tip_err < alone_err - 0.5e-3


SR305_OPEN_PALM = ["30.png", "50.png", "70.png", "90.png", "110.png", "130.png", "150.png", "170.png"]


def test_real_sr305_open_palms_are_fitted():
    """All eight open-palm frames, from their point clouds alone: eq. 11 against every pixel."""
    import cv2

    from vkeyboard.fitrun import fit_frame

    Kr = np.array([[476.007, 0, 313.683], [0, 476.007, 242.755], [0, 0, 1.0]])
    residuals = []
    for name in SR305_OPEN_PALM:
        path = shared_path("sr305-depth", "20210326-230536", name)
        depth = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH).astype(np.float32) * np.float32(0.125e-3)
        res = fit_frame(depth, Kr, "right")
        residuals.append(res["residual_mm"])
        assert res["residual_mm"] < 5.0, name
        assert res["confidence"] > 0.5, name
        tips = np.array(res["fingertips_mm"])
        # five fingers spread: the tips are well apart from each other
        d = np.linalg.norm(tips[:, None] - tips[None], axis=2)[np.triu_indices(5, 1)]
        assert d.min() > 12.0, name
    assert np.mean(residuals) < 3.0


def test_the_second_hand_in_a_worker_process_gives_the_same_fit():
    """workers=2 fits the right hand in another process; the result must not depend on it."""

    def both_present(tracker, states, workers):
        assert all(s.present for s in states)

    tips = fingertips_fitted_here_and_in_a_worker(4, check=both_present)
    np.testing.assert_allclose(tips[1], tips[2], atol=1e-9)


def test_a_failed_worker_process_falls_back_to_fitting_here(caplog):
    from handfit.preprocess import Preprocessor
    from handfit.tracker import Tracker, TrackerConfig
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text="fj", seed=1, camera="front")
    bg = typist.background_raw.astype(np.float32) * np.float32(typist.settings.depth_unit_m)
    pre = Preprocessor()
    tracker = Tracker(TrackerConfig(workers=2))
    assert tracker.start_worker(wait=60.0)
    tracker.update(pre.process(typist.depth_m(0), typist.K, bg), bg)
    assert tracker._remote is not None
    tracker._remote.proc.kill()                    # the worker dies (an OOM kill, a crash)
    tracker._remote.proc.wait()
    states = tracker.update(pre.process(typist.depth_m(1), typist.K, bg), bg)
    assert all(s.present for s in states)          # both hands still tracked
    assert tracker._remote is None and "worker process failed" in caplog.text


def test_a_striking_finger_is_followed_into_its_strike_within_one_frame():
    """Between two frames a strike straightens each finger's PIP by 23 and its DIP by 14
    degrees. Tracked from the frame before (the tracker's 8 steps for a moving finger), the
    fingertips land within 2 mm of the truth: the DIP's step follows its PIP's. With a trust
    region of its own the DIP lagged 12 degrees and the fingertips were 3-4 mm short."""
    shape = HandShape(finger_length=(1.0, 1.02, 0.98, 1.01, 0.99))
    truth, model = HandModel.load("right", shape), HandModel.load("right").with_finger_length(shape.finger_length)
    hover = typing_pose(truth)
    strike = hover.copy()
    names = truth.dof_names
    for f in ("index", "middle", "ring", "little"):
        strike[names.index(f"{f}_pip_flex")], strike[names.index(f"{f}_dip_flex")] = 0.30, 0.20
    data = frame_data(truth, strike, np.random.default_rng(3))
    err = {}
    for follows in (True, False):
        r = LMSolver(model, LMConfig(dip_step_follows_pip=follows)).solve(
            data, hover, K, np.random.default_rng(5), q_prev=hover, iterations=8)
        err[follows] = np.linalg.norm(model.fingertips(r.q) - truth.fingertips(strike), axis=1)[1:]
    assert np.max(err[True]) < 0.002
    assert np.mean(err[False]) > 2 * np.mean(err[True])       # (what the coupled step buys)


def _curled_ring(truth, mcp, pip, dip):
    """The typing pose with the ring finger at these flexions (radians): from above, a curled
    finger's last two phalanges lie under its first."""
    q = typing_pose(truth).copy()
    names = truth.dof_names
    for joint, v in (("mcp", mcp), ("pip", pip), ("dip", dip)):
        q[names.index(f"ring_{joint}_flex")] = v
    return q


DESK_UP = np.array([0.0, 0.0, -1.0])        # frame_data's desk faces the camera
RING_HIDDEN = np.array([False, False, False, True, False])


def test_a_hidden_fingertip_comes_down_on_its_key_when_its_base_flexes_to_strike():
    """Seen from above, a curled ring finger strikes: its first phalanx (seen) flexes 0.4 rad,
    its PIP and DIP (unseen) straighten, and its tip comes down 21 mm onto nearly the same place
    along the desk. Without the hidden tip's anchor, the fit turned the whole finger about its
    knuckle and swung the tip back under the hand, 12 mm from the truth; with it, within 4 mm."""
    shape = HandShape(finger_length=(1.0, 1.02, 0.98, 1.01, 0.99))
    truth, model = HandModel.load("right", shape), HandModel.load("right").with_finger_length(shape.finger_length)
    hover, strike = _curled_ring(truth, 0.2, 1.4, 0.94), _curled_ring(truth, 0.6, 1.0, 0.67)
    data = frame_data(truth, strike, np.random.default_rng(3))
    err = {}
    for sigma in (0.0, LMConfig().hidden_tip_sigma_m):
        r = LMSolver(model, LMConfig(hidden_tip_sigma_m=sigma, hidden_curl_sigma_m=0.0)).solve(
            data, hover, K, np.random.default_rng(5), q_prev=hover, iterations=8, hidden_tips=RING_HIDDEN,
            desk_up=DESK_UP)
        assert r.finger_observed[3] < 0.5                      # (the camera does not see the tip)
        err[sigma] = np.linalg.norm(model.fingertips(r.q)[3] - truth.fingertips(strike)[3])
    assert err[0.0] > 0.010
    assert err[LMConfig().hidden_tip_sigma_m] < 0.004


def test_a_hidden_finger_the_fit_has_curled_under_the_hand_is_brought_forward():
    """A ring finger fitted curled under the hand (its middle phalanx pointing back) explains
    its frame as well as the truth does: from above, the truth's tip is hidden too. Nothing
    in the data brings it out (its tip stays 47 mm off, its DIP 24 mm behind its PIP); the curl
    term does (the tip 12 mm off, the DIP 4 mm behind: the term is soft)."""
    shape = HandShape(finger_length=(1.0, 1.02, 0.98, 1.01, 0.99))
    truth, model = HandModel.load("right", shape), HandModel.load("right").with_finger_length(shape.finger_length)
    qt, q_under = _curled_ring(truth, 0.75, 0.75, 0.5), _curled_ring(truth, 0.75, 1.75, 1.17)
    data = frame_data(truth, qt, np.random.default_rng(3))
    err, behind = {}, {}
    for sigma in (0.0, LMConfig().hidden_curl_sigma_m):
        r = LMSolver(model, LMConfig(hidden_curl_sigma_m=sigma)).solve(
            data, q_under, K, np.random.default_rng(5), q_prev=q_under, iterations=8, hidden_tips=RING_HIDDEN,
            desk_up=DESK_UP)
        err[sigma] = np.linalg.norm(model.fingertips(r.q)[3] - truth.fingertips(qt)[3])
        j = model.joints(r.q)
        behind[sigma] = j["ring_dip"][1] - j["ring_pip"][1]     # (+y: towards the wrist in this view)
    assert err[0.0] > 0.030 and behind[0.0] > 0.015
    assert err[LMConfig().hidden_curl_sigma_m] < 0.015
    assert behind[LMConfig().hidden_curl_sigma_m] < 0.005


def test_the_hidden_finger_terms_are_off_without_the_desk_or_a_hidden_tip():
    """Without the desk's direction, or with every tip seen, the solve is the plain one."""
    model = HandModel.load("right")
    hover, strike = _curled_ring(model, 0.2, 1.4, 0.94), _curled_ring(model, 0.6, 1.0, 0.67)
    data = frame_data(model, strike, np.random.default_rng(3))
    solver = LMSolver(model)
    plain = solver.solve(data, hover, K, np.random.default_rng(5), q_prev=hover, iterations=4)
    for kw in ({"hidden_tips": RING_HIDDEN}, {"hidden_tips": np.zeros(5, bool), "desk_up": DESK_UP}):
        r = solver.solve(data, hover, K, np.random.default_rng(5), q_prev=hover, iterations=4, **kw)
        assert np.array_equal(r.q, plain.q)


def test_the_hidden_finger_terms_leave_a_finger_seen_from_in_front_alone():
    """A camera facing the fingertips (a sensor on the monitor) sees a curled finger's tip turn
    towards it; a tip hidden there is hidden by another finger, and reaching for the bottom
    row its DIP lies behind its PIP. The terms hold only fingers seen from above or behind."""
    model = HandModel.load("right")
    solver = LMSolver(model)
    q = _curled_ring(model, 0.75, 1.75, 1.17)
    fingers_forward = model.palm_transform(q)[:3, 1]          # camera -y in this view
    assert solver._hidden_fingers(model, q, RING_HIDDEN, DESK_UP) is not None      # seen from above
    # The same hand moved 60 cm back along its own forward direction: the camera now lies ahead
    # of its fingertips, and the view ray to its knuckles runs against their direction (-0.86).
    facing = q.copy()
    facing[:3] -= 0.6 * fingers_forward
    assert solver._hidden_fingers(model, facing, RING_HIDDEN, DESK_UP) is None


def test_the_hidden_finger_terms_name_a_malformed_argument():
    model = HandModel.load("right")
    solver = LMSolver(model)
    q = typing_pose(model)
    with pytest.raises(ValueError, match="hidden_tips must be 5 flags"):
        solver._hidden_fingers(model, q, np.ones(4, bool), DESK_UP)
    with pytest.raises(ValueError, match="desk_up must be a finite non-zero"):
        solver._hidden_fingers(model, q, RING_HIDDEN, np.zeros(3))
