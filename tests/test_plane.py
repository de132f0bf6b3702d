"""The key plane: desk fit with outliers, the plane and layout frames, calibration files, placement."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import pytest
import yaml

from vkeyboard import plane as plane_mod
from vkeyboard.errors import UserError
from vkeyboard.plane import (
    Calibration,
    CalibrationError,
    KeyPlane,
    Plane,
    PlaneFitConfig,
    default_placement,
    fit_plane,
    load_calibration,
    make_cam2plane,
    make_plane2layout,
    placement_parameters,
    plane2layout_from_layout2cam,
    plane_from_depth,
    save_calibration,
)

U = 0.01905  # one key unit, metres


# -- a stand-in for vkeyboard.layout.Layout (same methods, a few rows of the ANSI block) ---------

@dataclass(frozen=True)
class Key:
    code: str
    x: float
    y: float
    w: float
    h: float
    plain: str
    shifted: str
    row: int


class StandInLayout:
    """Rows of 1u keys from a start x, in the layout frame (metres, origin top-left)."""

    ROWS = [
        (1.5, ["KEY_Q", "KEY_W", "KEY_E", "KEY_R", "KEY_T", "KEY_Y", "KEY_U", "KEY_I", "KEY_O", "KEY_P"]),
        (1.75, ["KEY_A", "KEY_S", "KEY_D", "KEY_F", "KEY_G", "KEY_H", "KEY_J", "KEY_K", "KEY_L", "KEY_SEMICOLON"]),
        (2.25, ["KEY_Z", "KEY_X", "KEY_C", "KEY_V", "KEY_B", "KEY_N", "KEY_M", "KEY_COMMA", "KEY_DOT", "KEY_SLASH"]),
    ]

    def __init__(self):
        keys = []
        for row, (start, codes) in enumerate(self.ROWS):
            for i, code in enumerate(codes):
                keys.append(Key(code, (start + i) * U, row * U, U, U, code[4:].lower(), code[4:], row))
        keys.append(Key("KEY_SPACE", 3.75 * U, 3 * U, 6.25 * U, U, " ", " ", 3))
        self.keys = tuple(keys)
        self.size_m = (13.0 * U, 4.0 * U)
        self._rects = np.array([[k.x, k.y, k.x + k.w, k.y + k.h] for k in keys])

    def key_index_at(self, xy, snap_m=0.0):       # no snapping: these tests place tips on keys
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        inside = ((xy[:, None, 0] >= self._rects[:, 0]) & (xy[:, None, 0] < self._rects[:, 2])
                  & (xy[:, None, 1] >= self._rects[:, 1]) & (xy[:, None, 1] < self._rects[:, 3]))
        return np.where(inside.any(axis=1), inside.argmax(axis=1), -1)

    def key_at(self, x, y):
        i = int(self.key_index_at([[x, y]])[0])
        return self.keys[i] if i >= 0 else None

    def centre(self, code):
        k = next(k for k in self.keys if k.code == code)
        return np.array([k.x + k.w / 2, k.y + k.h / 2])


LAYOUT = StandInLayout()


# -- synthetic scenes ----------------------------------------------------------------------------

def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# A "front" camera looking down at the desk at about 45 degrees, 0.5 m above it.
DESK = Plane(_unit([0.05, -0.70, -0.71]), 0.5)
K = np.array([[476.0, 0.0, 320.0], [0.0, 476.0, 240.0], [0.0, 0.0, 1.0]])


def _plane_basis(plane):
    u = _unit(np.cross(plane.normal, [1.0, 0.0, 0.0]))
    return u, np.cross(plane.normal, u)


def _desk_centre(plane):
    """Where the optical axis meets the desk."""
    return np.array([0.0, 0.0, -plane.d / plane.normal[2]])


def _angle_deg(a, b):
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(_unit(a), _unit(b)))))))


def _scene_points(rng, n=6000, outlier_fraction=0.3, noise_m=0.001):
    """Desk points with noise, plus outliers: half a monitor plane, half scattered (body, clutter)."""
    n_out = int(n * outlier_fraction)
    n_desk = n - n_out
    u, v = _plane_basis(DESK)
    ab = rng.uniform(-0.3, 0.3, size=(n_desk, 2))
    desk = (_desk_centre(DESK) + ab[:, :1] * u + ab[:, 1:] * v
            + rng.normal(0.0, noise_m, size=(n_desk, 1)) * DESK.normal)
    monitor = np.column_stack([rng.uniform(-0.3, 0.3, n_out // 2), rng.uniform(-0.4, -0.1, n_out // 2),
                               np.full(n_out // 2, 0.9) + rng.normal(0, noise_m, n_out // 2)])
    scattered = rng.uniform([-0.4, -0.3, 0.3], [0.4, 0.3, 1.0], size=(n_out - n_out // 2, 3))
    points = np.concatenate([desk, monitor, scattered])
    return points[rng.permutation(len(points))]


def _check_recovers_desk(fitted):
    assert _angle_deg(fitted.normal, DESK.normal) < 0.5
    # Distance error where the keyboard is: the desk point under the optical axis.
    assert abs(fitted.signed_distance(_desk_centre(DESK))) < 0.001
    assert abs(fitted.d - DESK.d) < 0.001
    # Towards the camera: the camera centre is above the desk, and for this camera n_z < 0.
    assert fitted.d > 0 and fitted.normal[2] < 0


# -- the fit -------------------------------------------------------------------------------------

def test_ransac_with_30_percent_outliers_recovers_the_desk(rng):
    points = _scene_points(rng)
    fitted = fit_plane(points, PlaneFitConfig(), np.random.default_rng(7))
    _check_recovers_desk(fitted)
    assert 0.65 < fitted.inlier_fraction < 0.75
    assert 0.0005 < fitted.rms_residual_m < 0.0015


def test_fit_is_repeatable_with_the_same_seed(rng):
    points = _scene_points(rng)
    a = fit_plane(points, PlaneFitConfig(), np.random.default_rng(3))
    b = fit_plane(points, PlaneFitConfig(), np.random.default_rng(3))
    assert np.array_equal(a.as_array(), b.as_array())


def test_normal_points_towards_the_camera_whatever_the_sign_of_the_input():
    flipped = Plane(-DESK.normal * 3.0, -DESK.d * 3.0)
    assert np.allclose(flipped.as_array(), DESK.as_array())
    assert flipped.signed_distance(np.zeros(3)) == pytest.approx(0.5)


def _render_background(rng):
    """A background frame: the desk, a monitor filling the top of the image, missing pixels."""
    H, W = 480, 640
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], axis=-1)
    # Ray x = s r meets n . x + d = 0 at s = -d / (n . r); depth is s (r_z = 1).
    denom = rays @ DESK.normal
    depth = np.where(denom < -1e-6, -DESK.d / np.minimum(denom, -1e-6), 0.0)
    depth[:150] = 0.8                                   # the monitor: 30 % of the rows
    depth += rng.normal(0.0, 0.001, size=depth.shape) * (depth > 0)
    depth[rng.random((H, W)) < 0.1] = 0.0               # no measurement
    return depth.astype(np.float32)


def test_plane_from_depth_on_a_background_frame(rng):
    depth = _render_background(rng)
    fitted = plane_from_depth(depth, K, PlaneFitConfig(), np.random.default_rng(1))
    _check_recovers_desk(fitted)


@pytest.mark.parametrize("call, message", [
    (lambda: fit_plane(np.zeros((10, 2))), "points must have shape"),
    (lambda: fit_plane(np.full((500, 3), np.nan)), "points must be finite"),
    (lambda: fit_plane(np.ones((20, 3))), "points: 20 points are too few"),
    (lambda: fit_plane(np.random.default_rng(0).uniform(-1, 1, (2000, 3)) + [0, 0, 3]), "no plane found"),
    (lambda: plane_from_depth(np.zeros((48, 64), np.float32), K), "depth: only 0 valid pixels"),
    (lambda: plane_from_depth(np.ones((48, 64), np.float32), np.eye(2)), "K must be"),
    (lambda: PlaneFitConfig(inlier_distance_m=0), "inlier_distance_m must be"),
])
def test_fit_errors_name_the_argument(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# -- frames --------------------------------------------------------------------------------------

def test_cam2plane_puts_the_desk_at_height_zero_and_the_camera_above(rng):
    cam2plane = make_cam2plane(DESK)
    R = cam2plane[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    u, v = _plane_basis(DESK)
    on_desk = _desk_centre(DESK) + rng.uniform(-0.3, 0.3, (50, 1)) * u + rng.uniform(-0.3, 0.3, (50, 1)) * v
    mapped = on_desk @ R.T + cam2plane[:3, 3]
    assert np.allclose(mapped[:, 2], 0.0, atol=1e-12)
    # The camera centre is d above the desk, straight over the plane frame's origin.
    assert np.allclose(cam2plane[:3, 3], [0.0, 0.0, DESK.d])
    # A point 5 mm towards the camera from the desk is at height +5 mm.
    above = _desk_centre(DESK) + 0.005 * DESK.normal
    assert (cam2plane @ [*above, 1.0])[2] == pytest.approx(0.005)
    # The plane x axis is the camera x axis seen in the desk.
    assert np.dot(R[0], [1.0, 0.0, 0.0]) > 0.99


def test_plane2layout_flips_height_into_the_desk_and_round_trips():
    plane2layout = make_plane2layout([0.12, -0.05], math.radians(20.0), 1.0)
    # 1. The layout origin is where it was put, at height 0.
    assert np.allclose(plane2layout @ [0.12, -0.05, 0.0, 1.0], [0, 0, 0, 1], atol=1e-12)
    # 2. A fingertip 6 mm above the desk has layout z = -6 mm (layout z points into the desk).
    assert (plane2layout @ [0.2, 0.1, 0.006, 1.0])[2] == pytest.approx(-0.006)
    # 3. Moving along the layout's rows is moving in the placed direction on the desk.
    layout2plane = np.linalg.inv(plane2layout)
    step = layout2plane @ [0.1, 0, 0, 1] - layout2plane @ [0, 0, 0, 1]
    assert np.allclose(step[:2], 0.1 * np.array([math.cos(math.radians(20)), math.sin(math.radians(20))]))
    # 4. x_layout x y_layout = z_layout = -plane z.
    x_l, y_l = layout2plane[:3, 0], layout2plane[:3, 1]
    assert np.allclose(np.cross(x_l, y_l), [0, 0, -1])
    origin, angle, scale = placement_parameters(plane2layout)
    assert np.allclose(origin, [0.12, -0.05]) and angle == pytest.approx(math.radians(20)) and scale == 1.0
    scaled = make_plane2layout([0.0, 0.0], 0.0, 0.9)
    assert placement_parameters(scaled)[2] == pytest.approx(0.9)


def _true_placement():
    return make_plane2layout([-0.12, 0.08], math.radians(-8.0), 1.0)


def _layout_points_to_cam(cam2plane, plane2layout, xy, height=0.0):
    """Layout xy (n, 2) at a height above the desk -> camera frame (n, 3)."""
    xy = np.atleast_2d(xy)
    layout_pts = np.column_stack([xy, np.full(len(xy), -height), np.ones(len(xy))])
    cam = np.linalg.inv(plane2layout @ cam2plane) @ layout_pts.T
    return cam[:3].T


def test_key_plane_touches_give_key_height_and_layout_position():
    cam2plane, plane2layout = make_cam2plane(DESK), _true_placement()
    key_plane = KeyPlane(cam2plane, plane2layout, LAYOUT)
    f_centre, j_centre = LAYOUT.centre("KEY_F"), LAYOUT.centre("KEY_J")
    tips = np.full((2, 5, 3), np.nan)
    tips[0, 1] = _layout_points_to_cam(cam2plane, plane2layout, f_centre, 0.003)[0]
    tips[1, 1] = _layout_points_to_cam(cam2plane, plane2layout, j_centre, 0.012)[0]
    tips[1, 2] = _layout_points_to_cam(cam2plane, plane2layout, [-0.05, 0.01], 0.0)[0]  # off the keys
    touch = key_plane.touches(tips)
    assert touch.height.shape == (2, 5) and touch.key_index.shape == (2, 5) and touch.xy_layout.shape == (2, 5, 2)
    codes = [LAYOUT.keys[i].code if i >= 0 else None for i in touch.key_index.ravel()]
    assert codes[1] == "KEY_F" and codes[6] == "KEY_J" and codes[7] is None
    assert touch.height[0, 1] == pytest.approx(0.003) and touch.height[1, 1] == pytest.approx(0.012)
    assert np.allclose(touch.xy_layout[0, 1], f_centre)
    assert touch.key_index[0, 0] == -1 and np.isnan(touch.height[0, 0])
    with pytest.raises(ValueError, match="fingertips_cam must have shape"):
        key_plane.touches(np.zeros((2, 5, 2)))


def test_key_plane_from_ground_truth_matches_the_layout_pose():
    cam2plane, plane2layout = make_cam2plane(DESK), _true_placement()
    layout2cam = np.linalg.inv(plane2layout @ cam2plane)
    key_plane = KeyPlane.from_ground_truth(DESK.as_array(), layout2cam, LAYOUT)
    assert np.allclose(key_plane.layout2cam, layout2cam)
    assert np.allclose(plane2layout_from_layout2cam(cam2plane, layout2cam), plane2layout)
    # A layout whose z points out of the desk is not a layout lying on it.
    wrong = layout2cam @ np.diag([1.0, -1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="plane2layout must rotate within the desk only"):
        plane2layout_from_layout2cam(cam2plane, wrong)


# -- the default placement ----------------------------------------------------------------------

HOME = {(0, 4): "KEY_A", (0, 3): "KEY_S", (0, 2): "KEY_D", (0, 1): "KEY_F",
        (1, 1): "KEY_J", (1, 2): "KEY_K", (1, 3): "KEY_L", (1, 4): "KEY_SEMICOLON"}


def _resting_tips(rng, cam2plane, plane2layout, spread_m=0.003):
    """Fingertips resting on the home keys (with a few mm of hand-shape spread), thumbs on space."""
    tips = np.full((2, 5, 3), np.nan)
    for (hand, finger), code in HOME.items():
        xy = LAYOUT.centre(code) + rng.normal(0.0, spread_m, 2)
        tips[hand, finger] = _layout_points_to_cam(cam2plane, plane2layout, xy, 0.001)[0]
    tips[0, 0] = _layout_points_to_cam(cam2plane, plane2layout, LAYOUT.centre("KEY_SPACE") - [0.03, 0], 0.001)[0]
    return tips


def test_default_placement_puts_f_and_j_under_the_index_tips(rng):
    cam2plane, truth = make_cam2plane(DESK), _true_placement()
    tips = _resting_tips(rng, cam2plane, truth)
    placed = default_placement(DESK, cam2plane, LAYOUT, tips)
    key_plane = KeyPlane(cam2plane, placed, LAYOUT)
    touch = key_plane.touches(tips)
    assert LAYOUT.keys[touch.key_index[0, 1]].code == "KEY_F"
    assert LAYOUT.keys[touch.key_index[1, 1]].code == "KEY_J"
    # Close to the true placement: the 8 fingers' spread averages out.
    origin, angle, scale = placement_parameters(placed)
    true_origin, true_angle, _ = placement_parameters(truth)
    assert np.linalg.norm(origin - true_origin) < 0.006
    assert abs(math.degrees(angle - true_angle)) < 1.5 and scale == pytest.approx(1.0)
    # Every home fingertip lands within 4 mm of where the true placement has it (each tip is
    # itself off its key centre by the 3 mm hand-shape spread).
    true_xy = KeyPlane(cam2plane, truth, LAYOUT).touches(tips).xy_layout
    home = [hand_finger for hand_finger in HOME]
    errors = [np.linalg.norm(touch.xy_layout[h, f] - true_xy[h, f]) for h, f in home]
    assert max(errors) < 0.004


def test_default_placement_accepts_a_dict_and_missing_fingers(rng):
    cam2plane, truth = make_cam2plane(DESK), _true_placement()
    tips = _resting_tips(rng, cam2plane, truth, spread_m=0.0)
    tips[1, 4] = np.nan                                  # the right little finger is not seen
    placed = default_placement(DESK, cam2plane, LAYOUT, {"left": tips[0], "right": tips[1]})
    assert np.allclose(placed, truth, atol=1e-9)
    only_index = np.full((10, 3), np.nan)
    only_index[1], only_index[6] = tips[0, 1], tips[1, 1]
    assert np.allclose(default_placement(DESK, cam2plane, LAYOUT, only_index), truth, atol=1e-9)


@pytest.mark.parametrize("tips, message", [
    (np.full((2, 5, 3), np.nan), "0 home-row fingertips are tracked"),
    (np.zeros((4, 3)), "rest_fingertips_cam must be"),
    ({"middle": np.zeros((5, 3))}, "unknown hand"),
])
def test_default_placement_errors(tips, message):
    with pytest.raises(ValueError, match=message):
        default_placement(DESK, make_cam2plane(DESK), LAYOUT, tips)


def test_default_placement_refuses_a_cam2plane_of_another_plane(rng):
    other = make_cam2plane(Plane(_unit([0, -0.6, -0.8]), 0.4))
    with pytest.raises(ValueError, match="cam2plane does not belong to plane"):
        default_placement(DESK, other, LAYOUT, np.zeros((2, 5, 3)))


# -- the calibration file -----------------------------------------------------------------------

def _calibration():
    return Calibration(Plane(DESK.normal, DESK.d, 0.71, 0.0011, 13000), make_cam2plane(DESK),
                       _true_placement(), "us-qwerty", "2024-05-01T10:00:00+00:00")


def test_calibration_round_trip(tmp_path):
    path = tmp_path / "sub" / "calibration.yaml"
    save_calibration(path, _calibration())
    loaded = load_calibration(str(path))
    original = _calibration()
    assert np.array_equal(loaded.cam2plane, original.cam2plane)
    assert np.array_equal(loaded.plane2layout, original.plane2layout)
    assert np.array_equal(loaded.plane.normal, original.plane.normal) and loaded.plane.d == original.plane.d
    assert loaded.plane.inlier_fraction == 0.71 and loaded.plane.n_inliers == 13000
    assert loaded.layout_name == "us-qwerty" and loaded.created == "2024-05-01T10:00:00+00:00"
    assert [p.name for p in path.parent.iterdir()] == ["calibration.yaml"]   # no temporary left
    assert plane_mod.calibration_summary(loaded)["camera_height_mm"] == pytest.approx(500.0)


def _write_variant(tmp_path, edit):
    """Save a good calibration, edit its YAML data, write it back; returns the path."""
    path = tmp_path / "calibration.yaml"
    save_calibration(path, _calibration())
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    return path


def _rotated(data, key, matrix):
    data[key] = matrix


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("cam2plane"), r"field 'cam2plane': missing"),
    (lambda d: d.pop("layout_name"), r"field 'layout_name': missing"),
    (lambda d: d["plane"].pop("d"), r"field 'plane.d': missing"),
    (lambda d: d.update(version=2), r"field 'version': 2 is not supported"),
    (lambda d: d.update(cam2plane=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), r"field 'cam2plane': not a 4x4 matrix"),
    (lambda d: d["cam2plane"][0].__setitem__(1, "x"), r"field 'cam2plane': expected 4 finite numbers"),
    (lambda d: d.update(cam2plane=(2.0 * np.eye(4) - np.diag([0, 0, 0, 1.0])).tolist()),
     r"field 'cam2plane': cam2plane is not rigid"),
    (lambda d: d.update(plane2layout=np.eye(4).tolist()),
     r"field 'plane2layout': plane2layout must rotate within the desk only"),
    (lambda d: d["plane"].update(d=0.4), r"field 'cam2plane': does not put the stored plane at height 0"),
    (lambda d: d["plane"].update(normal=[0.0, 0.0, 0.5]), r"field 'plane': normal must be a unit vector"),
    (lambda d: d.update(layout_name=""), r"field 'layout_name': must be a layout name"),
])
def test_load_calibration_errors_name_file_and_field(tmp_path, edit, message):
    path = _write_variant(tmp_path, edit)
    with pytest.raises(CalibrationError, match=message) as info:
        load_calibration(path)
    text = str(info.value)
    assert text.startswith(str(path)) and "\n" not in text
    assert isinstance(info.value, UserError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize("content, message", [
    (None, "calibration file not found"),
    ("version: 1\ncam2plane: [[1, 0\n", r"\(line \d+\): broken YAML"),
    ("- just\n- a list\n", "a calibration file is a mapping"),
])
def test_load_calibration_file_level_errors(tmp_path, content, message):
    path = tmp_path / "calibration.yaml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationError, match=message) as info:
        load_calibration(path)
    assert "\n" not in str(info.value)


def test_save_calibration_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "calibration.yaml"
    save_calibration(path, _calibration())
    before = path.read_bytes()

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plane_mod.os, "fsync", broken_fsync)
    with pytest.raises(CalibrationError, match="cannot write the calibration file: No space left on device"):
        save_calibration(path, Calibration(DESK, make_cam2plane(DESK), make_plane2layout([0, 0], 0.0),
                                           "de-qwertz"))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.yaml"]


def test_save_calibration_refuses_an_invalid_calibration_and_writes_nothing(tmp_path):
    path = tmp_path / "calibration.yaml"
    path.write_text("the user's old file\n")
    bad = Calibration(DESK, make_cam2plane(DESK) * 2.0, _true_placement(), "us-qwerty")
    with pytest.raises(CalibrationError, match="field 'cam2plane'"):
        save_calibration(path, bad)
    assert path.read_text() == "the user's old file\n"
    assert os.listdir(tmp_path) == ["calibration.yaml"]


def test_default_placement_with_the_shipped_us_qwerty_layout(rng):
    layout_mod = pytest.importorskip("vkeyboard.layout")
    layout = layout_mod.Layout.load("us-qwerty")
    cam2plane, truth = make_cam2plane(DESK), _true_placement()
    tips = np.full((2, 5, 3), np.nan)
    for hand, name in enumerate(("left", "right")):
        for finger, key in layout.home_keys(name).items():
            f = ("thumb", "index", "middle", "ring", "little").index(finger)
            xy = np.array(key.center) + rng.normal(0.0, 0.002, 2)
            tips[hand, f] = _layout_points_to_cam(cam2plane, truth, xy, 0.001)[0]
    placed = default_placement(DESK, cam2plane, layout, tips)
    touch = KeyPlane(cam2plane, placed, layout).touches(tips)
    codes = [[layout.keys[i].code if i >= 0 else None for i in hand] for hand in touch.key_index]
    assert codes[0][1:] == ["KEY_F", "KEY_D", "KEY_S", "KEY_A"]
    assert codes[1][1:] == ["KEY_J", "KEY_K", "KEY_L", "KEY_SEMICOLON"]
