"""Preprocessing: background, filtering, segmentation into hands, tracks, back-projection."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from conftest import shared_path
from handfit.preprocess import (PreprocessConfig, Preprocessor, back_project, normalized_gaussian,
                                project)

H, W = 240, 320
K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
DESK = 0.8        # metres: the static background plane
HAND_Z = 0.5      # metres: the hands in front of it (1 px = 1.67 mm there)
SR305_K = np.array([[476.007, 0.0, 313.683], [0.0, 476.007, 242.755], [0.0, 0.0, 1.0]])


def scene(blobs, rng=None, noise=0.0005, z=HAND_Z):
    """A desk plane with disc-shaped "hands" in front of it.

    blobs: list of (u, v, radius_px). Each disc is a shallow dome (1 cm deep) at depth z.
    Returns (depth (H, W) float32 metres, background (H, W) float32 metres).
    """
    rng = rng or np.random.default_rng(0)
    background = np.full((H, W), DESK, np.float32)
    depth = background.copy()
    vv, uu = np.mgrid[0:H, 0:W]
    for u, v, r in blobs:
        d2 = ((uu - u) ** 2 + (vv - v) ** 2) / float(r * r)
        inside = d2 < 1
        dome = z - 0.01 * np.sqrt(np.clip(1 - d2, 0, 1))
        depth = np.where(inside, np.minimum(depth, dome), depth)
    depth = depth + rng.normal(0, noise, depth.shape).astype(np.float32)
    return depth.astype(np.float32), background


def run(pre, blobs, rng=None):
    """One synthetic frame through pre, with its reference frame."""
    depth, background = scene(blobs, rng)
    return pre.process(depth, K, background)


def test_background_subtraction_finds_two_hands_labelled_by_x():
    depth, background = scene([(80, 120, 36), (240, 120, 36)])
    obs = Preprocessor(PreprocessConfig(stride=1)).process(depth, K, background)
    assert obs.mode == "background"
    assert [h.label for h in obs.hands] == ["left", "right"]
    left, right = obs.hands
    assert left.centroid[0] < 0 < right.centroid[0]
    assert left.track_id != right.track_id
    for hand, u in ((left, 80), (right, 240)):
        area = np.pi * 36 ** 2
        assert 0.8 * area < hand.mask.sum() <= area            # the disc minus its eroded rim
        assert abs(hand.pixels[:, 0].mean() - u) < 1.0
        assert np.all(np.abs(hand.points[:, 2] - (HAND_Z - 0.005)) < 0.007)
        u0, v0, bw, bh = hand.bbox
        assert hand.mask[v0:v0 + bh, u0:u0 + bw].sum() == hand.mask.sum()
        assert hand.points.shape == (hand.mask.sum(), 3) and hand.pixels.dtype == np.int64
    # Nothing of the desk survives.
    assert obs.depth_filtered[~(left.mask | right.mask)].max() == 0


def test_track_ids_and_labels_persist_while_hands_move():
    pre = Preprocessor()
    rng = np.random.default_rng(1)
    first = run(pre, [(80, 120, 36), (240, 120, 36)], rng)
    ids = {h.label: h.track_id for h in first.hands}
    for step in range(1, 6):
        depth, bg = scene([(80 + 4 * step, 120 - 2 * step, 36), (240 - 3 * step, 120, 36)], rng)
        obs = pre.process(depth, K, bg)
        assert {h.label: h.track_id for h in obs.hands} == ids
    # A hand that leaves and comes back far away is a new track.
    run(pre, [(90, 110, 36)], rng)
    obs = run(pre, [(90, 110, 36), (250, 200, 30)], rng)
    assert obs.hand("left").track_id == ids["left"]
    assert obs.hand("right").track_id not in ids.values()


def test_single_new_hand_labelled_by_image_half_and_override_persists():
    pre = Preprocessor()
    obs = run(pre, [(250, 120, 36)])
    assert [h.label for h in obs.hands] == ["right"]
    pre.set_label(obs.hands[0].track_id, "left")
    obs = run(pre, [(252, 121, 36)])
    assert [h.label for h in obs.hands] == ["left"]
    with pytest.raises(ValueError, match="track_id"):
        pre.set_label(99, "left")
    with pytest.raises(ValueError, match="label"):
        pre.set_label(obs.hands[0].track_id, "middle")


def test_touching_hands_are_split_along_previous_tracks():
    pre = Preprocessor()
    rng = np.random.default_rng(2)
    first = run(pre, [(100, 120, 32), (220, 120, 32)], rng)
    ids = {h.label: h.track_id for h in first.hands}
    # The hands move together until their discs overlap: one connected region, 0.19 m wide
    # (narrower than split_width_m, so only the tracks can tell there are two).
    for u_left, u_right in ((118, 200), (130, 188), (136, 184)):
        obs = run(pre, [(u_left, 120, 32), (u_right, 120, 32)], rng)
        assert {h.label: h.track_id for h in obs.hands} == ids
        left, right = obs.hand("left"), obs.hand("right")
        assert abs(left.pixels[:, 0].mean() - u_left) < 6
        assert abs(right.pixels[:, 0].mean() - u_right) < 6
        assert not (left.mask & right.mask).any()


def test_wide_region_without_tracks_is_split_in_x():
    # Two discs of 0.14 m overlapping by 14 px: one region 0.26 m wide, no previous frame.
    depth, bg = scene([(115, 120, 42), (185, 120, 42)])
    obs = Preprocessor().process(depth, K, bg)
    assert [h.label for h in obs.hands] == ["left", "right"]
    assert abs(obs.hands[0].pixels[:, 0].mean() - 115) < 8
    assert abs(obs.hands[1].pixels[:, 0].mean() - 185) < 8
    # With a single hand allowed, it stays one region.
    one = Preprocessor(PreprocessConfig(max_hands=1)).process(depth, K, bg)
    assert len(one.hands) == 1 and one.hands[0].mask.sum() > 1.5 * obs.hands[0].mask.sum()


def test_speckle_is_removed_but_small_regions_above_it_are_kept():
    depth, bg = scene([])
    depth[20:27, 20:27] = 0.5      # 49 px, 25 after the rim's erosion: speckle
    depth[100:112, 100:112] = 0.5  # 144 px, 100 after erosion: a (tiny) region, not speckle
    cfg = PreprocessConfig(min_hand_pixels=20, speckle_min_pixels=60, rim_erosion_with_background_px=1)
    obs = Preprocessor(cfg).process(depth, K, bg)
    assert len(obs.hands) == 1
    assert obs.hands[0].mask[100:112, 100:112].sum() > 80
    assert obs.depth_filtered[15:30, 15:30].max() == 0


def test_a_thumb_cut_off_by_a_depth_jump_stays_with_its_hand():
    # Two hands, a "thumb" 3 cm behind the right one that touches it in the image (the depth
    # jump at its outline disconnects it), and a stray blob of the same size far from both.
    depth, bg = scene([(80, 120, 36), (220, 120, 36)])
    thumb, _ = scene([(265, 120, 12)], z=HAND_Z + 0.03)
    stray, _ = scene([(160, 30, 12)], z=HAND_Z)
    depth = np.minimum(depth, np.minimum(thumb, stray))
    obs = Preprocessor(PreprocessConfig(stride=1)).process(depth, K, bg)
    left, right = obs.hands
    assert right.mask[115:125, 262:270].all()             # the thumb is part of the right hand
    assert not left.mask[:, 240:].any()
    assert not (left.mask | right.mask)[20:40, 150:170].any()   # the stray blob joins no hand
    default = PreprocessConfig(stride=1)
    off = Preprocessor(dataclasses.replace(default, attach_distance_m=0.0)).process(depth, K, bg)
    assert not off.hands[1].mask[115:125, 262:270].any()    # without attaching it is lost


def thumbs_touching(right_u: int):
    """Two hands whose thumbs touch over the space bar: the right hand's thumb (a bar 10 px
    tall, 4 cm in front of its palm, so the depth jump cuts it from the palm) reaches across to
    the left hand and touches it at its tip, at the left hand's depth, by a neck 2 px tall. The
    right hand's disc is at right_u. Returns (depth, background, the thumb's pixels (H, W) bool)."""
    depth, bg = scene([(80, 120, 36), (right_u, 120, 36)])
    thumb = np.zeros((H, W), bool)
    thumb[115:125, 126:right_u - 10] = True       # the thumb, over the right palm's left part
    thumb[119:121, 112:126] = True               # its tip touching the left hand's rim
    # Its depth: the left hand's at the tip, nearing the camera towards its base (continuous).
    u = np.arange(W)
    ramp = HAND_Z - 0.04 * np.clip((u - 112) / float(right_u - 36 - 112), 0, 1)
    depth = np.where(thumb, ramp[None, :], depth).astype(np.float32)
    return depth, bg, thumb


def test_a_thumb_touching_the_other_hand_only_at_its_tip_is_left_to_the_tracker():
    depth, bg, thumb = thumbs_touching(right_u=200)
    pre = Preprocessor(PreprocessConfig(stride=1))
    obs = pre.process(depth, K, bg)
    left, right = obs.hands
    # The thumb is nobody's by position: it hangs on the left hand by a neck and lies over the
    # right palm. It is passed on as loose (the tracker's fitted hands decide), not given to
    # the left hand it touches.
    body = thumb.copy()
    body[:, :128] = False                       # the bar, away from its tip
    assert not (left.mask & body).any() and not (right.mask & body).any()
    loose = np.zeros((H, W), bool)
    loose[obs.loose_pixels[:, 1], obs.loose_pixels[:, 0]] = True
    assert loose[body].mean() > 0.9
    assert left.mask[100:140, 60:100].all()           # the left hand itself is whole
    # Without the neck cut the left hand takes the thumb.
    off = Preprocessor(PreprocessConfig(stride=1, neck_cut_px=0)).process(depth, K, bg)
    assert off.hands[0].mask[body].mean() > 0.9


def test_a_part_hanging_on_a_neck_stays_with_its_hand_when_the_other_hand_is_far():
    # The same bar with no hand under it (the other hand 8 cm beyond its end): it can only be
    # the left hand's own.
    depth, bg, thumb = thumbs_touching(right_u=280)
    depth[thumb] = HAND_Z
    depth[115:125, 180:W] = np.where(thumb[115:125, 180:W], bg[115:125, 180:W], depth[115:125, 180:W])
    obs = Preprocessor(PreprocessConfig(stride=1)).process(depth, K, bg)
    left, right = obs.hands
    bar = thumb.copy()
    bar[:, 180:] = False
    assert left.mask[bar].mean() > 0.9 and len(obs.loose_points) == 0


def test_flying_pixels_at_the_rim_and_spikes_are_removed():
    depth, bg = scene([(160, 120, 40)], noise=0.0)
    vv, uu = np.mgrid[0:H, 0:W]
    r = np.hypot(uu - 160, vv - 120)
    disc = (r < 40).astype(np.uint8)
    disc_rim = (disc - cv2.erode(disc, np.ones((3, 3), np.uint8))).astype(bool)
    depth[disc_rim] = HAND_Z + 0.015   # mixed pixels just behind the hand: connected to it
    far_rim = (r >= 40) & (r < 42)
    depth[far_rim] = 0.65              # mixed pixels half-way to the desk
    spikes = [(118, 150), (100, 170), (140, 160), (125, 135)]
    for v, u in spikes:
        depth[v, u] += 0.015           # isolated outliers, within the continuity jump
    obs = Preprocessor(PreprocessConfig(rim_erosion_with_background_px=1)).process(depth, K, bg)
    assert len(obs.hands) == 1
    hand = obs.hands[0]
    assert not (hand.mask & (disc_rim | far_rim)).any()
    assert hand.points[:, 2].max() < HAND_Z + 0.001
    assert hand.points[:, 2].min() > HAND_Z - 0.011
    for v, u in spikes:
        assert not hand.mask[v, u]
    # The (eroded) rim: the outermost ring of the hand's own pixels goes too.
    depth, bg = scene([(160, 120, 40)], noise=0.0)
    hand = Preprocessor(PreprocessConfig(rim_erosion_with_background_px=1)).process(depth, K, bg).hands[0]
    assert not (hand.mask & disc_rim).any()
    assert hand.mask[(r < 38)].all()


def test_gaussian_is_a_normalised_convolution_that_does_not_bleed_zeros():
    rng = np.random.default_rng(3)
    depth = np.full((40, 40), 0.5, np.float32)
    mask = rng.random((40, 40)) > 0.3          # holes everywhere
    depth[~mask] = 0.0
    out = normalized_gaussian(depth, mask, 0.85)
    np.testing.assert_allclose(out[mask], 0.5, atol=1e-6)
    assert (out[~mask] == 0).all()
    # It smooths: noise on a plane shrinks.
    noisy = (0.5 + rng.normal(0, 0.002, (40, 40))).astype(np.float32)
    full = np.ones((40, 40), bool)
    assert normalized_gaussian(noisy, full, 0.85)[2:-2, 2:-2].std() < 0.6 * noisy.std()
    # In the pipeline, a flat hand with holes keeps its depth everywhere.
    depth, bg = scene([(160, 120, 40)], noise=0.0)
    depth[vv_uu_holes(rng)] = 0.0
    hand = Preprocessor().process(depth, K, bg).hands[0]
    assert np.abs(hand.points[:, 2] - (HAND_Z - 0.005)).max() < 0.0056


def vv_uu_holes(rng):
    """Random single-pixel holes over the disc at (160, 120)."""
    v = rng.integers(90, 150, 60)
    u = rng.integers(130, 190, 60)
    return v, u


def test_back_projection_inverts_projection():
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-0.2, 0.2, 50), rng.uniform(-0.1, 0.1, 50),
                              rng.uniform(0.3, 1.0, 50)])
    uv = project(points, K)
    np.testing.assert_allclose(back_project(uv[:, 0], uv[:, 1], points[:, 2], K), points, atol=1e-12)
    # And the points of an observation project back onto their pixels.
    depth, bg = scene([(80, 120, 36)])
    hand = Preprocessor().process(depth, K, bg).hands[0]
    np.testing.assert_allclose(project(hand.points, K), hand.pixels, atol=1e-9)


def test_stride_subsamples_points_but_not_the_mask():
    depth, bg = scene([(160, 120, 40)])
    full = Preprocessor(PreprocessConfig(stride=1)).process(depth, K, bg).hands[0]
    sub = Preprocessor(PreprocessConfig(stride=2)).process(depth, K, bg).hands[0]
    assert (sub.mask == full.mask).all()
    assert PreprocessConfig().stride == 2     # the default: the fitter works on every other pixel
    assert abs(sub.points.shape[0] - full.points.shape[0] / 4) < 0.05 * full.points.shape[0]
    assert (sub.pixels % 2 == 0).all()


def test_nearest_blob_splits_a_hand_from_the_body_behind_it():
    # No reference frame: a "body" plane 7 cm behind the hand lies inside the depth band, so only
    # the depth-continuity condition can separate them.
    depth, _ = scene([(160, 120, 40)], z=0.55)
    depth[depth > 0.7] = 0.62
    obs = Preprocessor().process(depth, K)
    assert obs.mode == "nearest" and len(obs.hands) == 1
    hand = obs.hands[0]
    assert hand.points[:, 2].max() < 0.552
    assert 0.8 * np.pi * 40 ** 2 < hand.mask.sum() <= np.pi * 40 ** 2


def test_empty_frame_gives_no_hands():
    obs = Preprocessor().process(np.zeros((H, W), np.float32), K)
    assert obs.hands == [] and obs.depth_filtered.shape == (H, W)
    depth, bg = scene([])
    assert Preprocessor().process(depth, K, bg).hands == []


def test_bad_inputs_name_the_argument():
    pre = Preprocessor()
    depth, bg = scene([])
    with pytest.raises(ValueError, match="depth"):
        pre.process(depth[None], K)
    with pytest.raises(ValueError, match="depth"):
        pre.process((depth * 8000).astype(np.uint16), K)
    with pytest.raises(ValueError, match="K"):
        pre.process(depth, K[:2])
    with pytest.raises(ValueError, match="K"):
        pre.process(depth, -K)
    with pytest.raises(ValueError, match="background"):
        pre.process(depth, K, bg[:10])
    with pytest.raises(ValueError, match="max_hands"):
        PreprocessConfig(max_hands=3)
    with pytest.raises(ValueError, match="background_threshold_m"):
        PreprocessConfig(background_threshold_m=0)
    with pytest.raises(ValueError, match="stride"):
        PreprocessConfig(stride=0)
    with pytest.raises(ValueError, match="forearm_cut"):
        PreprocessConfig(forearm_cut="sometimes")


def _real_frames():
    root = shared_path("sr305-depth")
    frames = sorted(root.glob("*/*.png"))
    assert len(frames) == 19
    return frames


def test_real_sr305_frames_give_one_hand_of_plausible_size():
    """Every real frame: one hand, 3,000-40,000 pixels, 8-25 cm across, at 0.33-0.70 m.

    Measured (forearm cut): 4,700-12,600 pixels, largest extent 13-24 cm; the smallest is a
    half-closed hand at 0.63 m.
    """
    for path in _real_frames():
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) * 0.125e-3          # depth unit 0.125 mm
        obs = Preprocessor().process(depth, SR305_K)
        assert len(obs.hands) == 1, path
        hand = obs.hands[0]
        assert 3000 <= hand.mask.sum() <= 40000, (path, hand.mask.sum())
        lo, hi = np.percentile(hand.points, [0.5, 99.5], axis=0)
        extent = hi - lo
        assert 0.08 <= extent[:2].max() <= 0.25, (path, extent)
        assert extent[2] <= 0.15, (path, extent)
        assert 0.33 <= np.median(hand.points[:, 2]) <= 0.70, path


def test_forearm_cut_shortens_the_real_hand():
    # The open palm with the forearm reaching up to the image's top edge.
    path = shared_path("sr305-depth", "20210326-230536", "150.png")
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) * 0.125e-3
    cut = Preprocessor().process(depth, SR305_K).hands[0]
    whole = Preprocessor(dataclasses.replace(PreprocessConfig(), forearm_cut="off")).process(depth, SR305_K).hands[0]
    assert np.ptp(whole.points[:, 1]) > 0.3           # hand and forearm: over 30 cm
    assert np.ptp(cut.points[:, 1]) < 0.2
    assert (cut.mask & ~whole.mask).sum() == 0


def test_a_fingertip_just_above_the_desk_is_kept_but_desk_noise_is_not():
    """Hysteresis: the last millimetres of a finger touching the desk (2-5 mm in front of it,
    under background_threshold_m) are foreground where they touch the hand; a patch of the desk
    as near, touching nothing, is not."""
    rng = np.random.default_rng(3)
    background = np.full((H, W), DESK, np.float32)
    depth = background.copy()
    depth[60:180, 40:120] = DESK - 0.03                  # a "hand" 3 cm in front of the desk
    # Its finger, sloping down from 30 mm in front of the desk at u = 120 to a pad 3.5 mm in
    # front of it (the pad's underside on the desk) from u = 140 to 160.
    slope = np.concatenate([np.linspace(0.03, 0.0035, 21), np.full(20, 0.0035)])
    depth[100:112, 120:161] = DESK - slope
    weak_part = (slope < 0.005) & (np.arange(41) < 38)  # under the strong threshold (the very
    #                                                     end blurs into the desk around it)
    depth[40:52, 220:250] = DESK - 0.0035                # the same depth, alone: desk noise
    noise = rng.normal(0, 0.0008, (2, H, W)).astype(np.float32)
    obs = Preprocessor(PreprocessConfig(stride=1, max_hands=1)).process(depth + noise[0], K, background + noise[1])
    (hand,) = obs.hands
    tip = hand.mask[101:111, 120:161][:, weak_part]
    assert tip.mean() > 0.8
    assert not hand.mask[40:52, 220:250].any()
    assert obs.background_band_m < PreprocessConfig().background_threshold_m
    # Without the hysteresis only the hand itself is found, and the band is the full threshold.
    obs = Preprocessor(PreprocessConfig(stride=1, max_hands=1, weak_window_px=0)).process(
        depth + noise[0], K, background + noise[1])
    assert obs.hands[0].mask[100:112, 120:161][:, weak_part].mean() < 0.2
    assert obs.background_band_m == pytest.approx(0.005 + 0.002)


def test_weak_threshold_must_lie_under_the_strong_one():
    with pytest.raises(ValueError, match="weak_threshold_m"):
        PreprocessConfig(weak_threshold_m=0.006)
