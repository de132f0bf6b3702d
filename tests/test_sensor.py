"""handfit.sensor: the structured-light model on depth images whose truth we know."""
from __future__ import annotations

import math

import numpy as np
import pytest

from handfit.sensor import SensorNoise, apply_sensor, from_raw, to_raw

K = np.array([[476.0, 0.0, 319.5], [0.0, 476.0, 239.5], [0.0, 0.0, 1.0]])
SIZE = (480, 640)


def flat(z: float) -> np.ndarray:
    """A wall facing the camera at depth z (metres)."""
    return np.full(SIZE, z, dtype=np.float32)


def tilted_plane(angle_rad: float, z0: float = 0.5) -> np.ndarray:
    """Depth of a plane through (0, 0, z0) whose normal is angle_rad from the optical axis,
    tilted about the camera's y axis: points with z = z0 + tan(angle) x."""
    u = np.arange(SIZE[1], dtype=np.float64)[None, :]
    rx = (u - K[0, 2]) / K[0, 0]
    # z = z0 + tan(a) * x and x = rx z  =>  z = z0 / (1 - tan(a) rx).
    z = z0 / (1.0 - math.tan(angle_rad) * rx)
    z = np.where((z > 0) & (z < 5.0), z, 0.0)          # the part behind the camera: nothing
    return np.broadcast_to(z, SIZE).astype(np.float32).copy()


def test_preset_none_is_the_identity():
    rng = np.random.default_rng(0)
    depth = tilted_plane(math.radians(30))
    depth[100:200, 100:300] = 0.0                      # missing pixels stay missing
    depth[300:, :50] = 3.0                             # even beyond any sensor's range
    out = apply_sensor(depth, K, SensorNoise.preset("none"), rng)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, depth)
    assert out is not depth


def test_default_axial_noise_at_half_a_metre_is_about_1_5_mm_and_grows_with_z_squared():
    noise = SensorNoise.preset("default")
    stds = {}
    for z in (0.5, 1.0):
        out = apply_sensor(flat(z), K, noise, np.random.default_rng(1))
        measured = out[out > 0]
        assert len(measured) > 0.95 * out.size         # a flat wall: almost everything measured
        stds[z] = float(np.std(measured - z))
        assert abs(float(np.mean(measured)) - z) < 1e-4   # unbiased
    assert 1.2e-3 < stds[0.5] < 1.8e-3                  # published: ~1-2 mm at 0.5 m
    assert 3.3 < stds[1.0] / stds[0.5] < 4.7            # ~ (1.0 / 0.5)^2 = 4


def test_depth_is_quantised_in_disparity_steps_growing_with_z_squared():
    noise = SensorNoise(sigma_z_at_1m=0.004, quant_step_at_1m=0.004, edge_band_px=0,
                        speckle_prob=0.0, hole_prob=0.0)
    for z in (0.5, 1.0):
        out = apply_sensor(flat(z), K, noise, np.random.default_rng(2))
        levels = np.unique(out[out > 0])
        gaps = np.diff(levels)
        step = noise.quant_step_at_1m * z * z
        assert np.allclose(gaps, step, rtol=0.05)      # neighbouring levels one step apart
        assert len(levels) >= 3


def test_range_limits_give_zeros():
    noise = SensorNoise.preset("default")
    depth = flat(0.5)
    depth[:, :200] = 0.15                               # nearer than 0.2 m
    depth[:, 440:] = 1.8                                # farther than 1.5 m
    out = apply_sensor(depth, K, noise, np.random.default_rng(3))
    assert not out[:, :199].any()
    assert not out[:, 441:].any()
    assert (out[:, 202:438] > 0).mean() > 0.95


def test_pixels_at_depth_discontinuities_drop_out():
    noise = SensorNoise(edge_dropout_prob=0.8, edge_band_px=1, speckle_prob=0.0, hole_prob=0.0)
    depth = flat(0.6)
    depth[:, 320:] = 0.4                                # a 20 cm step (a finger above the desk)
    out = apply_sensor(depth, K, noise, np.random.default_rng(4))
    at_step = out[:, 319:321]
    assert 0.7 < (at_step == 0).mean() < 0.9            # ~edge_dropout_prob of them
    assert (out[:, 300:317] > 0).all() and (out[:, 323:340] > 0).all()
    # A wider band drops more, on both sides.
    wide = apply_sensor(depth, K, SensorNoise(edge_dropout_prob=0.8, edge_band_px=3, speckle_prob=0.0,
                                              hole_prob=0.0), np.random.default_rng(4))
    assert (wide[:, 317:323] == 0).mean() > 0.7
    # Silhouettes against nothing (0) are discontinuities too.
    hand = np.zeros(SIZE, np.float32)
    hand[200:280, 250:400] = 0.45
    out = apply_sensor(hand, K, noise, np.random.default_rng(4))
    rim = np.concatenate([out[200, 251:399], out[279, 251:399], out[201:279, 250], out[201:279, 399]])
    assert (rim == 0).mean() > 0.7
    assert (out[205:275, 255:395] > 0).all()


def test_surfaces_at_grazing_angles_are_missing():
    noise = SensorNoise(grazing_angle_rad=math.radians(70), edge_band_px=0, speckle_prob=0.0,
                        hole_prob=0.0, max_range_m=5.0)
    tilt = math.radians(60)
    depth = tilted_plane(tilt)
    out = apply_sensor(depth, K, noise, np.random.default_rng(5))
    # The true angle between the plane's normal (-sin t, 0, cos t) and each pixel's ray.
    v, u = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(SIZE)], -1)
    cos = np.abs(ray @ np.array([-math.sin(tilt), 0.0, math.cos(tilt)])) / np.linalg.norm(ray, axis=-1)
    angle = np.degrees(np.arccos(cos))
    assert (angle < 65).sum() > 10000 and (angle > 75).sum() > 10000
    seen = depth > 0
    assert (out[seen & (angle < 68)] > 0).all()
    assert (out[seen & (angle > 72)] == 0).all()


def test_speckle_and_holes_remove_a_few_pixels():
    noise = SensorNoise(speckle_prob=0.002, hole_prob=0.0001, hole_radius_px=2, edge_band_px=0)
    out = apply_sensor(flat(0.5), K, noise, np.random.default_rng(6))
    missing = (out == 0).mean()
    # 0.2 % speckle plus ~31 holes of ~21 pixels each (~0.2 %).
    assert 0.002 < missing < 0.008


def test_same_seed_same_output_and_the_input_is_untouched():
    depth = tilted_plane(math.radians(40))
    depth[200:260, 300:360] = 0.35
    before = depth.copy()
    noise = SensorNoise.preset("high")
    a = apply_sensor(depth, K, noise, np.random.default_rng(42))
    b = apply_sensor(depth, K, noise, np.random.default_rng(42))
    c = apply_sensor(depth, K, noise, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(depth, before)


def test_high_preset_is_noisier_than_default():
    rng = np.random.default_rng(7)
    d = apply_sensor(flat(0.5), K, SensorNoise.preset("default"), rng)
    h = apply_sensor(flat(0.5), K, SensorNoise.preset("high"), rng)
    assert np.std(h[h > 0]) > 1.5 * np.std(d[d > 0])
    assert (h == 0).mean() > (d == 0).mean()


def test_unknown_preset_names_it_and_the_choices():
    with pytest.raises(ValueError, match=r"'loud'.*none, default, high"):
        SensorNoise.preset("loud")


@pytest.mark.parametrize("field, value", [("sigma_z_at_1m", -1.0), ("edge_dropout_prob", 1.5),
                                          ("grazing_angle_rad", 2.0), ("min_range_m", 2.0),
                                          ("hole_radius_px", 1.5)])
def test_bad_parameters_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        SensorNoise(**{field: value})


def test_bad_arguments_are_named():
    rng = np.random.default_rng(0)
    noise = SensorNoise.preset("default")
    with pytest.raises(ValueError, match="depth"):
        apply_sensor(np.zeros(5, np.float32), K, noise, rng)
    with pytest.raises(ValueError, match="depth"):
        apply_sensor(np.zeros(SIZE, np.uint16), K, noise, rng)
    with pytest.raises(ValueError, match="K"):
        apply_sensor(flat(0.5), np.eye(2), noise, rng)
    with pytest.raises(ValueError, match="noise"):
        apply_sensor(flat(0.5), K, "default", rng)
    with pytest.raises(ValueError, match="rng"):
        apply_sensor(flat(0.5), K, noise, 42)


def test_raw_round_trip():
    depth = np.array([[0.0, 0.5, 0.123456], [1.2, 9.0, -0.1]], dtype=np.float32)
    raw = to_raw(depth, 0.000125)                       # SR305: 0.125 mm per count
    assert raw.dtype == np.uint16
    assert raw[0, 0] == 0 and raw[0, 1] == 4000
    assert raw[1, 1] == 0 and raw[1, 2] == 0            # beyond 8.19 m and negative: missing
    back = from_raw(raw, 0.000125)
    assert back.dtype == np.float32
    ok = raw > 0
    np.testing.assert_allclose(back[ok], depth[ok], atol=0.0000625 + 1e-7)
    assert back[0, 0] == 0
    with pytest.raises(ValueError, match="depth_unit_m"):
        to_raw(depth, 0.0)
    with pytest.raises(ValueError, match="raw"):
        from_raw(depth, 0.001)
