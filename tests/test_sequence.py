"""The sequence file: round trip, byte-for-byte reproducibility, validation messages, other tools' files."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from vkeyboard.sequence import DepthStack, Sequence, SequenceError, read_sequence, write_sequence

T, H, W = 6, 8, 12


def make_sequence(rng: np.random.Generator, with_gt: bool = True) -> Sequence:
    depth = rng.integers(0, 6000, size=(T, H, W), dtype=np.uint16)
    depth[:, 0, 0] = 0                                  # a pixel with no measurement
    seq = Sequence(
        depth_raw=depth, depth_unit_m=1e-4,
        K=np.array([[475.0, 0.0, 6.0], [0.0, 475.0, 4.0], [0.0, 0.0, 1.0]]),
        timestamps=np.arange(T) / 30.0 + 0.5,
        background_raw=rng.integers(1000, 6000, size=(H, W), dtype=np.uint16),
        text="Hello, world", layout="us-qwerty", meta={"seed": 7, "camera": "top"},
    )
    if with_gt:
        tips = rng.normal(size=(T, 2, 5, 3))
        tips[2, 0] = np.nan                             # left hand absent in frame 2
        seq.gt_pose = rng.normal(size=(T, 2, 30))
        seq.gt_fingertips = tips
        seq.gt_plane = np.array([0.0, -0.6, -0.8, 0.45])
        seq.gt_layout2cam = np.eye(4)
        seq.gt_events = [{"key": "KEY_H", "down_t": 0.52, "up_t": 0.6, "hand": "right", "finger": "index"}]
    return seq


def test_round_trip_keeps_every_key(tmp_path, rng):
    seq = make_sequence(rng)
    path = tmp_path / "seq.npz"
    write_sequence(path, seq)
    back = read_sequence(path)
    assert back.path == str(path)
    np.testing.assert_array_equal(back.depth_raw, seq.depth_raw)
    assert back.depth_raw.dtype == np.uint16
    assert back.depth_unit_m == pytest.approx(1e-4)
    np.testing.assert_array_equal(back.K, seq.K)
    np.testing.assert_array_equal(back.timestamps, seq.timestamps)
    np.testing.assert_array_equal(back.background_raw, seq.background_raw)
    np.testing.assert_array_equal(back.gt_pose, seq.gt_pose)
    np.testing.assert_array_equal(back.gt_fingertips, seq.gt_fingertips)   # NaN preserved
    np.testing.assert_array_equal(back.gt_plane, seq.gt_plane)
    np.testing.assert_array_equal(back.gt_layout2cam, seq.gt_layout2cam)
    assert back.gt_events == seq.gt_events
    assert (back.text, back.layout, back.meta) == ("Hello, world", "us-qwerty", {"seed": 7, "camera": "top"})
    # Metres: raw * unit, 0 stays 0.
    np.testing.assert_allclose(back.depth_m(1), seq.depth_raw[1] * 1e-4, rtol=1e-6)
    assert back.depth_m(1).dtype == np.float32 and back.depth_m(1)[0, 0] == 0
    frames = list(back.frames())
    assert [f.index for f in frames] == list(range(T))
    assert frames[3].timestamp == pytest.approx(seq.timestamps[3])
    np.testing.assert_allclose(back.background_m(), seq.background_raw * 1e-4, rtol=1e-6)


def test_plain_numpy_can_read_the_file(tmp_path, rng):
    seq = make_sequence(rng)
    write_sequence(tmp_path / "seq.npz", seq)
    with np.load(tmp_path / "seq.npz", allow_pickle=False) as npz:
        assert str(npz["text"]) == "Hello, world"
        assert json.loads(str(npz["gt_events"]))[0]["key"] == "KEY_H"
        assert npz["depth"].shape == (T, H, W)


def test_same_content_same_bytes(tmp_path, rng):
    seq = make_sequence(rng)
    write_sequence(tmp_path / "a.npz", seq)
    write_sequence(tmp_path / "b.npz", seq)
    first = (tmp_path / "a.npz").read_bytes()
    assert first == (tmp_path / "b.npz").read_bytes()
    # Read back (lazily) and written again: still the same bytes.
    write_sequence(tmp_path / "c.npz", read_sequence(tmp_path / "a.npz", mmap=True))
    assert (tmp_path / "c.npz").read_bytes() == first
    # And the zip entries carry no wall-clock time.
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_write_leaves_no_temporary_files(tmp_path, rng):
    write_sequence(tmp_path / "seq.npz", make_sequence(rng))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.npz"]


def test_lazy_depth_reads_frames_on_demand(tmp_path, rng):
    seq = make_sequence(rng)
    write_sequence(tmp_path / "seq.npz", seq)
    lazy = read_sequence(tmp_path / "seq.npz", mmap=True)
    assert isinstance(lazy.depth_raw, DepthStack)
    assert lazy.depth_raw.shape == (T, H, W) and len(lazy) == T
    for i in (0, 3, 1, 5, -1):                          # forwards, backwards, negative
        np.testing.assert_array_equal(lazy.depth_raw[i], seq.depth_raw[i])
    np.testing.assert_array_equal(np.asarray(lazy.depth_raw), seq.depth_raw)
    lazy.close()


def minimal_arrays(**overrides) -> dict:
    arrays = {
        "depth": np.ones((3, 4, 5), dtype=np.uint16),
        "depth_unit_m": np.array([0.001]),                       # 1-element, as some tools write it
        "K": np.array([[300, 0, 2], [0, 300, 1.5], [0, 0, 1]], dtype=np.float32),
        "timestamps": np.array([0.0, 0.033, 0.066]),
    }
    arrays.update(overrides)
    return {k: v for k, v in arrays.items() if v is not None}


def test_file_from_another_tool_loads(tmp_path):
    """Plain np.savez, float32 K, 1-element depth unit, text as a 0-d str array, no optional keys."""
    path = tmp_path / "other.npz"
    np.savez(path, **minimal_arrays(text=np.array("the quick brown fox")))
    seq = read_sequence(path)
    assert len(seq) == 3 and seq.depth_unit_m == pytest.approx(0.001)
    assert seq.K.dtype == np.float64 and seq.K[0, 0] == 300
    assert seq.text == "the quick brown fox"
    assert seq.background_raw is None and seq.gt_pose is None and seq.gt_events is None
    assert seq.meta == {} and seq.background_m() is None
    np.testing.assert_allclose(seq.depth_m(0), np.full((4, 5), 0.001), rtol=1e-6)
    # 0-d depth unit and compressed members load too.
    np.savez_compressed(path, **minimal_arrays(depth_unit_m=np.float64(0.0005)))
    assert read_sequence(path, mmap=True).depth_unit_m == pytest.approx(0.0005)


BAD_FILES = {
    "missing timestamps": (dict(timestamps=None), "timestamps", "missing"),
    "missing depth": (dict(depth=None), "depth", "missing"),
    "depth as float": (dict(depth=np.ones((3, 4, 5), dtype=np.float32)), "depth", "dtype float32"),
    "depth 2-D": (dict(depth=np.ones((4, 5), dtype=np.uint16)), "depth", "shape"),
    "T mismatch": (dict(timestamps=np.array([0.0, 0.1])), "timestamps", "2 entries but 'depth' has 3"),
    "time going back": (dict(timestamps=np.array([0.0, 0.2, 0.1])), "timestamps", "strictly increasing"),
    "K wrong shape": (dict(K=np.eye(4)), "K", "shape (4, 4)"),
    "unit not positive": (dict(depth_unit_m=np.array(0.0)), "depth_unit_m", "positive"),
    "background wrong size": (dict(background=np.ones((3, 3), dtype=np.uint16)), "background", "shape"),
    "fingertips wrong T": (dict(gt_fingertips=np.zeros((2, 2, 5, 3))), "gt_fingertips", "shape"),
    "events bad JSON": (dict(gt_events=np.array("[{not json")), "gt_events", "not valid JSON"),
    "event missing field": (dict(gt_events=np.array(json.dumps(
        [{"key": "KEY_A", "down_t": 0.1, "up_t": 0.2, "hand": "left"}]))), "gt_events", "missing field 'finger'"),
    "event bad hand": (dict(gt_events=np.array(json.dumps(
        [{"key": "KEY_A", "down_t": 0.1, "up_t": 0.2, "hand": "middle", "finger": "ring"}]))), "gt_events", "'hand'"),
    "meta bad JSON": (dict(meta=np.array("{'seed': 1}")), "meta", "not valid JSON"),
    "meta not an object": (dict(meta=np.array("[1, 2]")), "meta", "JSON object"),
    "text not a string": (dict(text=np.array([1, 2])), "text", "must be a string"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
@pytest.mark.parametrize("mmap", [False, True])
def test_malformed_file_names_file_and_key(tmp_path, case, mmap):
    overrides, key, problem = BAD_FILES[case]
    path = tmp_path / "bad.npz"
    np.savez(path, **minimal_arrays(**overrides))
    with pytest.raises(SequenceError) as info:
        read_sequence(path, mmap=mmap)
    message = str(info.value)
    assert str(path) in message and f"'{key}'" in message and problem in message
    assert "\n" not in message
    assert isinstance(info.value, ValueError)


def test_pickled_member_is_refused_not_unpickled(tmp_path):
    path = tmp_path / "pickle.npz"
    np.savez(path, **minimal_arrays(text=np.array([{"evil": 1}], dtype=object)))
    with pytest.raises(SequenceError, match=r"'text'.*unpickling"):
        read_sequence(path)


def test_not_a_zip_file(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"this is not a zip archive")
    with pytest.raises(SequenceError, match="not a readable sequence file"):
        read_sequence(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        read_sequence(tmp_path / "nope.npz")


def corrupt_depth_member(path) -> None:
    """Flip bytes in the middle of the compressed depth data (CRC or inflate then fails)."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("depth.npy")
    data = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    middle = start + info.compress_size // 2
    for k in range(middle, middle + 64):
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))


def test_corrupt_member_is_reported(tmp_path, rng):
    path = tmp_path / "seq.npz"
    write_sequence(path, make_sequence(rng))
    corrupt_depth_member(path)
    with pytest.raises(SequenceError, match=r"'depth'.*(unreadable|damaged)"):
        read_sequence(path)


def test_write_rejects_malformed_sequence_naming_key(tmp_path, rng):
    seq = make_sequence(rng)
    seq.timestamps = seq.timestamps[::-1].copy()
    with pytest.raises(ValueError, match=r"'timestamps'.*strictly increasing"):
        write_sequence(tmp_path / "x.npz", seq)
    seq = make_sequence(rng)
    seq.gt_events = [{"key": "KEY_A", "down_t": 0.2, "up_t": 0.1, "hand": "left", "finger": "ring"}]
    with pytest.raises(ValueError, match=r"'gt_events'.*before down_t"):
        write_sequence(tmp_path / "x.npz", seq)
    seq = make_sequence(rng)
    seq.meta = {"when": object()}
    with pytest.raises(ValueError, match=r"'meta'.*JSON"):
        write_sequence(tmp_path / "x.npz", seq)
    assert not list(tmp_path.iterdir())                 # nothing half-written


def test_numpy_values_in_meta_are_stored_as_json(tmp_path, rng):
    seq = make_sequence(rng, with_gt=False)
    seq.meta = {"seed": np.int64(3), "scale": np.float32(1.5), "lengths": np.array([1, 2])}
    write_sequence(tmp_path / "m.npz", seq)
    assert read_sequence(tmp_path / "m.npz").meta == {"seed": 3, "scale": 1.5, "lengths": [1, 2]}


def test_depth_m_validates_index(rng):
    seq = make_sequence(rng)
    with pytest.raises(ValueError, match="i must be a frame index"):
        seq.depth_m(T)
