"""The whole keyboard end to end: simulated depth -> fitter -> key plane -> presses -> text."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vkeyboard.cli import main
from vkeyboard.evaluation import character_error_rate, levenshtein, match_presses
from vkeyboard.events import KeyEvent
from vkeyboard.layout import Layout
from vkeyboard.sequence import read_sequence, write_sequence
from vkeyboard.simulate import VirtualTypist


@pytest.fixture(scope="module")
def typed_front(tmp_path_factory):
    """Two home-row strokes seen by a camera on the monitor (the product's usual setup)."""
    path = tmp_path_factory.mktemp("seq") / "jf.npz"
    write_sequence(path, VirtualTypist(text="jf", seed=3, camera="front").to_sequence())
    return path


@pytest.fixture(scope="module")
def idle(tmp_path_factory):
    path = tmp_path_factory.mktemp("seq") / "idle.npz"
    write_sequence(path, VirtualTypist(idle_s=4.0, seed=2, camera="front").to_sequence())
    return path


def run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_levenshtein_and_cer():
    assert levenshtein("kitten", "sitting") == 3
    assert character_error_rate("hello", "hello") == 0.0
    assert character_error_rate("helo", "hello") == pytest.approx(0.2)
    assert character_error_rate("x", "") == 1.0          # nothing to type: every character is an error


def test_press_matching_is_by_key_and_contact_time():
    gt = [{"key": "KEY_J", "down_t": 1.0, "up_t": 1.08}, {"key": "KEY_F", "down_t": 1.3, "up_t": 1.38}]
    downs = [KeyEvent("KEY_J", True, 1.02), KeyEvent("KEY_D", True, 1.3), KeyEvent("KEY_F", True, 2.0)]
    pairs, false, missed = match_presses(downs, gt)
    assert pairs == [(0, 0)] and false == [1, 2] and missed == [1]


def test_detector_on_ground_truth_types_the_text(capsys, typed_front):
    res = run_json(capsys, ["eval", str(typed_front), "--from-gt", "--json"])
    assert res["typed_text"] == "jf"
    assert res["cer"] == 0.0 and res["press_precision"] == 1.0 and res["press_recall"] == 1.0
    assert res["latency_ms_median"] < 40.0          # within a frame of the touch-down


def test_idle_hands_type_nothing_from_ground_truth(capsys, idle):
    res = run_json(capsys, ["eval", str(idle), "--from-gt", "--json"])
    assert res["typed_text"] == "" and res["false_presses"] == 0 and res["cer"] == 0.0


def test_depth_to_text_end_to_end(capsys, typed_front):
    """The fitter from depth alone: both strokes recognised as the right keys."""
    res = run_json(capsys, ["eval", str(typed_front), "--json"])
    assert res["source"] == "depth"
    assert res["press_recall"] == 1.0
    assert res["typed_text"].replace(" ", "").startswith("jf")
    assert res["fps"] > 0


def test_fit_reports_its_figures(capsys, typed_front):
    res = run_json(capsys, ["fit", str(typed_front), "--json", "--frames", "20"])
    assert res["frames"] == 20 and res["solver"] == "lm" and res["lost_frames"] == 0
    assert res["residual_mm_mean"] < 3.0
    assert res["fingertip_err_mm_mean"] < 10.0
    # the fitting alone is part of the frame's time, which includes the preprocessing
    assert 0 < res["fit_ms_per_frame_median"] < res["ms_per_frame_median"]


def test_service_replay_to_a_recording_releases_every_key(tmp_path, typed_front):
    rec = tmp_path / "keys.jsonl"
    cfg = tmp_path / "config.yaml"
    cfg.write_text("version: 1\ndaemon:\n  lock_file: %s\n  control_socket: %s\n"
                   % (tmp_path / "lock", tmp_path / "control.sock"))
    code = main(["run", "--source", f"replay:{typed_front}", "--sink", f"record:{rec}", "--fast",
                 "--config", str(cfg)])
    assert code == 0
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    downs = [x["code"] for x in lines if x["down"]]
    ups = [x["code"] for x in lines if not x["down"]]
    assert "KEY_J" in downs and "KEY_F" in downs
    assert sorted(downs) == sorted(ups)               # nothing left pressed


def test_demo_runs_on_its_embedded_default(capsys, monkeypatch):
    # The full default sentence takes a while; the same code path on a short one.
    assert main(["demo", "--text", "jf"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("typed: ") and "CER" in out and "fps" in out


def test_eval_rejects_a_file_without_ground_truth(tmp_path, capsys, typed_front):
    seq = read_sequence(typed_front)
    seq.gt_fingertips = seq.gt_events = seq.gt_pose = None
    bare = tmp_path / "bare.npz"
    write_sequence(bare, seq)
    assert main(["eval", str(bare), "--from-gt", "--json"]) == 2
    assert "needs gt_fingertips" in capsys.readouterr().err


def test_the_tracker_knows_which_way_the_typists_hands_face():
    """From the keyboard's placement, calibrated or found from the resting hands: the fingers
    along the desk, away from the typist, the back of the hand up (a hand fitted the other way
    round or turned over is then lost, not typed with)."""
    from handfit.model import HandModel
    from vkeyboard.pipeline import Pipeline
    from vkeyboard.plane import KeyPlane

    lay = Layout.load("us-qwerty")

    def faces_as_the_hands_do(cfg, seq):
        for h in range(2):
            palm2cam = HandModel.palm_transform(seq.gt_pose[0, h])
            assert float(np.array(cfg.fingers_forward) @ palm2cam[:3, 1]) > 0.95
            assert float(np.array(cfg.desk_up) @ palm2cam[:3, 2]) > 0.95

    for camera in ("front", "top"):
        seq = VirtualTypist(text="fj", seed=3, camera=camera).to_sequence()
        kp = KeyPlane.from_ground_truth(seq.gt_plane, seq.gt_layout2cam, lay)
        pipe = Pipeline(lay, seq.K, background=seq.background_m(), keyplane=kp)
        try:
            faces_as_the_hands_do(pipe.tracker.cfg, seq)
        finally:
            pipe.tracker.close()
        # Without a calibration: known once the resting hands have placed the keyboard.
        pipe = Pipeline(lay, seq.K, background=seq.background_m())
        try:
            assert pipe.tracker.cfg.fingers_forward is None and pipe.tracker.cfg.desk_up is None
            tips, conf = seq.gt_fingertips[0], np.ones(2)
            for t in (0.0, 0.1, 0.1 + pipe.placement_cfg.placement_s):
                pipe._try_placement(t, tips, conf)
            assert pipe.placed
            faces_as_the_hands_do(pipe.tracker.cfg, seq)
            assert pipe.tracker.tracks["right"].cfg == pipe.tracker.cfg
        finally:
            pipe.tracker.close()
