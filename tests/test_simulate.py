"""The virtual typist: ground truth that spells the text, pads on their keys, depth that agrees."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from handfit import HandModel
from vkeyboard.cli import main
from vkeyboard.layout import Layout
from vkeyboard.sequence import read_sequence, write_sequence
from vkeyboard.simulate import SyntheticSource, VirtualTypist
from vkeyboard.simulate.motion import FINGERS

SMALL = (120, 160)        # the same camera binned: fast to render, same geometry
TEXT = "Hi Bo; ok!"       # capitals on both shifts, a shifted symbol, the little fingers, space


@pytest.fixture(scope="module")
def front() -> VirtualTypist:
    return VirtualTypist(text=TEXT, seed=2, camera="front", noise="none")


@pytest.fixture(scope="module")
def idle() -> VirtualTypist:
    # Seed 3 draws hovering, resting and leaving/entering segments within 6 s.
    return VirtualTypist(idle_s=6.0, seed=3, camera="top", noise="none", size=SMALL)


def _key_events(events):
    """(code, down) pairs in time order (a release before a press at the same instant)."""
    flat = [(e["down_t"], 1, e["key"]) for e in events] + [(e["up_t"], 0, e["key"]) for e in events]
    return [(code, bool(down)) for _, down, code in sorted(flat)]


def test_events_spell_the_text_with_the_shifts_held(front):
    layout = Layout.load("us-qwerty")
    events = front.events
    assert layout.text_for_events(_key_events(events)) == TEXT
    # Each capital or '!' is struck while the other hand's little finger holds its shift.
    shifts = [e for e in events if e["key"] in ("KEY_LEFTSHIFT", "KEY_RIGHTSHIFT")]
    assert {e["key"] for e in shifts} == {"KEY_LEFTSHIFT", "KEY_RIGHTSHIFT"}
    assert all(e["finger"] == "little" for e in shifts)
    for e in events:
        if e["key"] in ("KEY_H", "KEY_B", "KEY_1"):
            held = [s for s in shifts if s["down_t"] < e["down_t"] < s["up_t"]]
            assert len(held) == 1 and held[0]["hand"] != e["hand"]


def test_pad_on_the_plane_and_inside_its_key_while_down(front):
    layout = Layout.load("us-qwerty")
    n, d = front.scene.plane_cam[:3], front.scene.plane_cam[3]
    cam2layout = np.linalg.inv(front.scene.layout2cam)
    tips = front.gt_fingertips
    for e in front.events:
        # The key goes down on a frame: that frame sees the contact, and so do the next ones
        # until the key-up (at least two frames at 30 fps).
        frames = np.flatnonzero((front.timestamps >= e["down_t"] - 1e-9) & (front.timestamps <= e["up_t"]))
        assert len(frames) >= 2 and abs(front.timestamps[frames[0]] - e["down_t"]) < 1e-6
        hand = ("left", "right").index(e["hand"])
        pad = tips[frames, hand, FINGERS.index(e["finger"])]                 # (n, 3) camera frame
        assert np.all(np.abs(pad @ n + d) < 0.001), e
        xy = pad @ cam2layout[:3, :3].T + cam2layout[:3, 3]
        key = layout.key(e["key"])
        assert all(key.contains(x, y) for x, y, _ in xy), e


def test_gt_pose_is_in_the_camera_frame(front):
    # The model posed by gt_pose (camera frame) puts its pads where gt_fingertips says.
    for hand, side in enumerate(("left", "right")):
        model = front.models[side]
        for k in (0, front.n_frames // 2, front.n_frames - 1):
            tips = model.fingertips(front.gt_pose[k, hand])
            assert np.allclose(tips, front.gt_fingertips[k, hand], atol=1e-6)


def test_rendered_depth_agrees_with_visible_fingertips(front):
    # The depth at a fingertip's pixel is the fingertip's depth wherever the pad itself is what
    # the camera sees there (noise "none": only the 0.125 mm raw unit). Pads are on the fingers'
    # undersides: from the front camera mostly the thumbs' are in view, from the top none.
    K = front.K
    diffs = []
    for k in range(0, front.n_frames, 4):
        result = front.render_clean(k)
        depth = front.depth_m(k)                       # the frame as the file stores it
        for hand, side in enumerate(("left", "right")):
            faces = front.surfaces[side].faces
            pad_vertex = front.surfaces[side].pad_index
            for f in range(5):
                p = front.gt_fingertips[k, hand, f]
                u = int(round(K[0, 0] * p[0] / p[2] + K[0, 2]))
                v = int(round(K[1, 1] * p[1] / p[2] + K[1, 2]))
                if not (0 <= u < depth.shape[1] and 0 <= v < depth.shape[0]):
                    continue
                # Visible: the triangle seen at that pixel is one of the pad vertex's own.
                if result.mesh_id[v, u] == hand and pad_vertex[f] in faces[result.face_id[v, u]]:
                    diffs.append(depth[v, u] - p[2])
    assert len(diffs) >= 10
    # Within half a pixel of the pad on a steep surface: a few millimetres at most.
    assert np.max(np.abs(diffs)) < 0.005 and np.median(np.abs(diffs)) < 0.0025


def test_plane_and_layout_transforms(front):
    n, d = front.scene.plane_cam[:3], front.scene.plane_cam[3]
    assert np.isclose(np.linalg.norm(n), 1.0) and d > 0          # the camera is on n's side
    T = front.scene.layout2cam
    corners = np.array([[0, 0, 0], [0.28, 0.09, 0]]) @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(corners @ n + d, 0.0, atol=1e-9)           # the layout lies on the desk
    assert T[:3, 2] @ n < -0.99                                   # layout z points into the desk


@pytest.mark.parametrize("camera, left_on_left, typist_at_bottom", [("top", True, True), ("front", False, False)])
def test_camera_presets_orient_the_image_as_documented(camera, left_on_left, typist_at_bottom):
    ty = VirtualTypist(text="a", seed=0, camera=camera, noise="none", size=SMALL)
    K = ty.K
    uv = lambda p: (K[0, 0] * p[..., 0] / p[..., 2] + K[0, 2], K[1, 1] * p[..., 1] / p[..., 2] + K[1, 2])
    u_tips, v_tips = uv(ty.gt_fingertips[0])                      # (2, 5)
    wrists = np.array([HandModel.palm_transform(ty.gt_pose[0, h])[:3, 3] for h in range(2)])
    _, v_wrists = uv(wrists)
    assert (u_tips[0].mean() < u_tips[1].mean()) == left_on_left
    assert (v_wrists.mean() > v_tips.mean()) == typist_at_bottom
    assert ty.meta["camera_view"]["left_hand_on"] == ("left" if left_on_left else "right")
    assert 460 < ty.K[0, 0] * 640 / SMALL[1] < 600                # a real 640x480 depth camera


def test_hand_shapes_vary_by_seed_within_bounds(front):
    shapes = front.meta["hand_shape"]
    for side in ("left", "right"):
        assert 0.9 <= shapes[side]["scale"] <= 1.1
        assert all(0.95 <= v <= 1.05 for v in shapes[side]["finger_length"])
    other = VirtualTypist(text="a", seed=7, noise="none", size=SMALL).meta["hand_shape"]
    assert other != shapes


def test_idle_has_no_presses_and_no_lingering_touch(idle):
    assert idle.events == []
    kinds = {s["kind"] for segs in idle.meta["idle_segments"].values() for s in segs}
    assert kinds == {"hover", "rest", "away"}
    low = idle.pads_world[..., 2] < 0.003                          # (T, 2, 5); NaN (absent) is False
    for hand, side in enumerate(("left", "right")):
        for seg in idle.meta["idle_segments"][side]:
            sel = (idle.timestamps >= seg["t0"]) & (idle.timestamps < seg["t1"])
            if seg["kind"] == "rest":
                # Resting: the whole hand lies on the plane, never one finger alone.
                n_low = low[sel, hand].sum(axis=1)
                assert np.any(n_low == 5)
                partial = (n_low > 0) & (n_low < 4)              # landing or lifting off
                assert partial.sum() <= 4 and not np.any(partial[1:] & partial[:-1] & np.roll(partial, -1)[1:])
            else:
                # Hovering, leaving, entering: no pad near the plane for more than a brief touch.
                run = np.zeros(5, int)
                for frame in low[sel, hand]:
                    run = np.where(frame, run + 1, 0)
                    assert run.max() <= 2, seg
    away = [s for s in idle.meta["idle_segments"]["left"] + idle.meta["idle_segments"]["right"]
            if s["kind"] == "away"]
    assert away and np.any(np.isnan(idle.gt_fingertips))       # an absent hand has no fingertips


def test_same_seed_same_bytes(tmp_path):
    files = []
    for name in ("a", "b"):
        ty = VirtualTypist(text="ab", seed=4, size=(48, 64))
        write_sequence(tmp_path / f"{name}.npz", ty.to_sequence())
        files.append((tmp_path / f"{name}.npz").read_bytes())
    assert files[0] == files[1]
    meta = json.loads(str(np.load(tmp_path / "a.npz")["meta"]))
    assert meta["seed"] == 4 and "date" not in meta


def test_synthetic_source_yields_frames_with_ground_truth():
    from vkeyboard.sources import open_source

    source = open_source("synthetic", text="ab", seed=1, size=(48, 64))
    assert isinstance(source, SyntheticSource)
    with source:
        frames = list(source)
    assert len(frames) == len(source) == len(source.ground_truth.timestamps)
    assert np.all(np.diff([f.timestamp for f in frames]) > 0)
    assert frames[0].depth.shape == (48, 64) and frames[0].depth.dtype == np.float32
    assert source.background_m.shape == (48, 64) and np.all(source.background_m >= 0)
    assert [e["key"] for e in source.ground_truth.events] == ["KEY_A", "KEY_B"]
    # The hands are nearer than the desk somewhere in every frame.
    assert all(np.any((f.depth > 0) & (f.depth < source.background_m - 0.01)) for f in frames)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="text"):
        VirtualTypist(text="naïve", size=SMALL)
    with pytest.raises(ValueError, match="wpm"):
        VirtualTypist(text="a", wpm=0, size=SMALL)
    with pytest.raises(ValueError, match="camera"):
        VirtualTypist(text="a", camera="side", size=SMALL)
    with pytest.raises(ValueError, match="noise"):
        VirtualTypist(text="a", noise="loud", size=SMALL)
    with pytest.raises(ValueError, match="seed"):
        VirtualTypist(text="a", seed=-1, size=SMALL)


def test_cli_simulate_then_preview(tmp_path, capsys):
    out = tmp_path / "seq.npz"
    assert main(["simulate", "--text", "ok", "--out", str(out), "--seed", "3", "--camera", "front",
                 "--size", "60x80"]) == 0
    seq = read_sequence(out)
    assert seq.text == "ok" and seq.meta["camera"] == "front" and seq.image_shape == (60, 80)
    assert main(["preview", str(out), "--out", str(tmp_path / "png"), "--every", "20"]) == 0
    pngs = sorted((tmp_path / "png").glob("frame_*.png"))
    assert len(pngs) == len(range(0, len(seq), 20)) and all(p.stat().st_size > 0 for p in pngs)
    assert main(["simulate", "--text", "ok", "--out", str(tmp_path / "x.txt")]) == 2
    assert "--out" in capsys.readouterr().err


def test_skin_renders_the_makehuman_hand_with_its_pads_on_the_keys():
    skin = shared_path("makehuman-hand", "right_hand.npz")
    ty = VirtualTypist(text="ok", seed=1, noise="none", skin=skin, size=SMALL)
    n, d = ty.scene.plane_cam[:3], ty.scene.plane_cam[3]
    for e in ty.events:
        k = int(round(e["down_t"] * ty.fps))
        pad = ty.gt_fingertips[k, ("left", "right").index(e["hand"]), FINGERS.index(e["finger"])]
        assert abs(pad @ n + d) < 0.001
    assert ty.surfaces["right"].faces.shape != HandModel.load("right").faces.shape
    assert np.any(ty.render_clean(k).mesh_id[ty.render_clean(k).mesh_id >= 0] < 2)
