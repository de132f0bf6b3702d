"""The sequence file: a depth video (recorded or simulated) with optional ground truth.

One `.npz` file (a zip of `.npy` members), readable by `numpy.load` and by any tool that
reads npz. Keys (all arrays C-ordered; `T` frames of `H x W` pixels):

    depth          (T, H, W) uint16   raw sensor units, 0 = no measurement
    depth_unit_m   scalar float       metres per raw unit (0.001 = 1 mm)
    K              (3, 3) float       pinhole intrinsics of the depth image
    timestamps     (T,) float         seconds, strictly increasing
    background     (H, W) uint16      optional: the scene without hands, raw units
    gt_pose        (T, 2, 30) float   optional: hand parameters, hand 0 = left, 1 = right
    gt_fingertips  (T, 2, 5, 3) float optional: metres, camera frame, thumb..little, NaN = absent
    gt_plane       (4,) float         optional: [nx, ny, nz, d], n.x + d = 0, n towards the camera
    gt_layout2cam  (4, 4) float       optional: layout frame -> camera frame
    gt_events      JSON string        optional: [{"key", "down_t", "up_t", "hand", "finger"}, ...]
    text, layout   string             optional: the phrase typed, the layout name
    meta           JSON string        optional: an object (seed, camera, device, date, ...)

`write_sequence` produces the same bytes for the same content (fixed zip timestamps, fixed
member order), so a seeded simulation can be compared byte for byte. `read_sequence`
validates every key and says, in one line, which file and key is missing or malformed.
"""
from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .errors import UserError
from .frames import DepthFrame

HANDS = ("left", "right")
FINGERS = ("thumb", "index", "middle", "ring", "little")
EVENT_FIELDS = ("key", "down_t", "up_t", "hand", "finger")
REQUIRED_KEYS = ("depth", "depth_unit_m", "K", "timestamps")
OPTIONAL_KEYS = ("background", "gt_pose", "gt_fingertips", "gt_plane", "gt_layout2cam",
                 "gt_events", "text", "layout", "meta")
# Member order in written files; fixed so that equal content gives equal bytes.
KEY_ORDER = REQUIRED_KEYS + OPTIONAL_KEYS

# The zip format cannot store times before 1980; any fixed value makes the bytes reproducible.
_ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
_ZIP_FILE_MODE = 0o644 << 16          # rw-r--r--, stored in the high bits of external_attr
_ZIP_CREATE_SYSTEM_UNIX = 3           # zipfile would write 0 on Windows: pin it
# Noisy depth barely compresses better at zlib's default level 6 but takes 4x longer than at 1
# (measured: 30 noisy 640x480 frames, 0.25 s vs 1.0 s, both about 37 % of the raw size).
_DEFLATE_LEVEL = 1
_READ_CHUNK_BYTES = 1 << 22           # skip-ahead reads in the lazy depth stack


class SequenceError(UserError, ValueError):
    """A sequence file is missing a key or holds a malformed one (one line: file, key, problem)."""


class DepthStack:
    """The `depth` member read one frame at a time, without loading the file into memory.

    Behaves as a read-only (T, H, W) uint16 array for `len`, `shape`, `dtype`, `ndim`,
    integer indexing (`stack[i]` -> (H, W) uint16) and `np.asarray(stack)`. A compressed
    member cannot be memory-mapped, so frames are decompressed on demand; reading frames in
    order costs one pass over the file, going backwards restarts the pass.
    A frame that cannot be read (corrupt or truncated member) raises `SequenceError`.
    """

    ndim = 3

    def __init__(self, path: str, member: str, shape: tuple[int, int, int], dtype: np.dtype):
        self.path = path
        self.member = member
        self.shape = tuple(int(n) for n in shape)
        self.dtype = np.dtype(np.uint16)
        self.file_dtype = np.dtype(dtype)          # may be big-endian in other tools' files
        self._frame_bytes = self.shape[1] * self.shape[2] * self.file_dtype.itemsize
        self._zip: zipfile.ZipFile | None = None
        self._fp = None
        self._next = 0                               # index of the frame the stream is at

    def __len__(self) -> int:
        return self.shape[0]

    def _fail(self, i: int, reason: str) -> SequenceError:
        return SequenceError(f"{self.path}: key 'depth' frame {i} of {self.shape[0]} is unreadable "
                             f"({reason}); the file is damaged: record or simulate it again")

    def _rewind(self) -> None:
        """(Re)open the member and position the stream at frame 0 (just after the .npy header)."""
        self.close()
        self._zip = zipfile.ZipFile(self.path)
        self._fp = self._zip.open(self.member)
        version = np.lib.format.read_magic(self._fp)
        if version == (1, 0):
            np.lib.format.read_array_header_1_0(self._fp)
        else:
            np.lib.format.read_array_header_2_0(self._fp)
        self._next = 0

    def _read(self, n_bytes: int, i: int) -> bytes:
        try:
            data = self._fp.read(n_bytes)
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
            raise self._fail(i, str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
        if len(data) != n_bytes:
            raise self._fail(i, f"the member ends after {self._next} frames")
        return data

    def __getitem__(self, i) -> np.ndarray:
        if not isinstance(i, (int, np.integer)):
            raise TypeError("DepthStack supports integer indexing only (read frames one at a time)")
        t = int(i) + self.shape[0] if i < 0 else int(i)
        if not 0 <= t < self.shape[0]:
            raise IndexError(f"frame {i} out of range for {self.shape[0]} frames")
        try:
            if self._fp is None or t < self._next:
                self._rewind()          # also after a failed read: the stream state is unknown
            # 1. Skip forward to frame t in bounded chunks (random access is rare: replay is in order).
            to_skip = (t - self._next) * self._frame_bytes
            while to_skip > 0:
                chunk = min(to_skip, _READ_CHUNK_BYTES)
                self._read(chunk, t)
                to_skip -= chunk
            self._next = t
            # 2. Read and decode exactly one frame.
            data = self._read(self._frame_bytes, t)
        except SequenceError:
            self.close()
            raise
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
            # Reopening failed: the file changed on disk or its member header is damaged.
            self.close()
            raise self._fail(t, str(exc) or type(exc).__name__) from exc
        self._next = t + 1
        frame = np.frombuffer(data, dtype=self.file_dtype).reshape(self.shape[1], self.shape[2])
        return frame.astype(np.uint16, copy=True)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = np.empty(self.shape, dtype=np.uint16)
        for t in range(self.shape[0]):
            out[t] = self[t]
        return out if dtype is None else out.astype(dtype)

    def close(self) -> None:
        if self._fp is not None:
            self._fp.close()
        if self._zip is not None:
            self._zip.close()
        self._fp = None
        self._zip = None


@dataclass
class Sequence:
    """A depth video with its intrinsics, clock, background and optional ground truth.

    depth_raw: (T, H, W) uint16 raw units (an ndarray, or a `DepthStack` when read lazily).
    depth_unit_m: metres per raw unit.
    K: (3, 3) float64 intrinsics.  timestamps: (T,) float64 seconds, strictly increasing.
    background_raw: (H, W) uint16 raw units, the scene without hands, or None.
    gt_pose: (T, 2, 30) float64 | None.  gt_fingertips: (T, 2, 5, 3) float64 metres, camera frame.
    gt_plane: (4,) float64 [nx, ny, nz, d].  gt_layout2cam: (4, 4) float64.
    gt_events: list of {"key", "down_t", "up_t", "hand", "finger"} dicts | None.
    text, layout: str | None.  meta: dict (JSON-serialisable).  path: the file it came from.
    """

    depth_raw: np.ndarray | DepthStack
    depth_unit_m: float
    K: np.ndarray
    timestamps: np.ndarray
    background_raw: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
    gt_fingertips: np.ndarray | None = None
    gt_plane: np.ndarray | None = None
    gt_layout2cam: np.ndarray | None = None
    gt_events: list[dict] | None = None
    text: str | None = None
    layout: str | None = None
    meta: dict = field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return int(len(self.timestamps))

    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of every depth frame."""
        return int(self.depth_raw.shape[1]), int(self.depth_raw.shape[2])

    def depth_m(self, i: int) -> np.ndarray:
        """Frame i as (H, W) float32 metres, 0 where there is no measurement."""
        if not isinstance(i, (int, np.integer)) or not -len(self) <= i < len(self):
            raise ValueError(f"i must be a frame index in [0, {len(self)}), got {i!r}")
        return self.depth_raw[int(i)].astype(np.float32) * np.float32(self.depth_unit_m)

    def background_m(self) -> np.ndarray | None:
        """The background as (H, W) float32 metres (0 = no measurement), or None if absent."""
        if self.background_raw is None:
            return None
        return self.background_raw.astype(np.float32) * np.float32(self.depth_unit_m)

    def frames(self) -> Iterator[DepthFrame]:
        """Every frame as a DepthFrame (depth in metres, the file's K and timestamps)."""
        K = np.asarray(self.K, dtype=np.float64)
        for i in range(len(self)):
            yield DepthFrame(depth=self.depth_m(i), K=K, timestamp=float(self.timestamps[i]), index=i)

    def close(self) -> None:
        """Release the file handle of a lazily read depth stack (no-op otherwise)."""
        if isinstance(self.depth_raw, DepthStack):
            self.depth_raw.close()


# ---------------------------------------------------------------------------------------------
# Validation (shared by reading and writing): each check names the file and the key.


class _Checker:
    def __init__(self, where: str):
        self.where = where

    def fail(self, key: str, problem: str) -> SequenceError:
        return SequenceError(f"{self.where}: key '{key}' {problem}")

    def array(self, key: str, value: Any, shape: tuple, kinds: str, what: str) -> np.ndarray:
        """value as an ndarray of the given shape (None = any length) and dtype kinds."""
        arr = np.asarray(value)
        if arr.dtype.kind not in kinds:
            raise self.fail(key, f"has dtype {arr.dtype}, expected {what}")
        if arr.ndim != len(shape) or any(want is not None and got != want
                                         for got, want in zip(arr.shape, shape)):
            expected = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise self.fail(key, f"has shape {arr.shape}, expected {expected}")
        return arr

    def finite(self, key: str, arr: np.ndarray) -> None:
        if not np.all(np.isfinite(arr)):
            raise self.fail(key, "contains NaN or infinite values")

    def string(self, key: str, value: Any) -> str:
        if isinstance(value, str):
            return value
        arr = np.asarray(value)
        if arr.size != 1 or arr.dtype.kind not in "US":
            raise self.fail(key, f"must be a string (a 0-d str array), got dtype {arr.dtype} "
                                 f"shape {arr.shape}")
        item = arr.reshape(-1)[0]
        if isinstance(item, bytes):
            try:
                return item.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise self.fail(key, f"is not UTF-8 text ({exc})") from exc
        return str(item)

    def json_text(self, key: str, value: Any) -> Any:
        text = self.string(key, value)
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise self.fail(key, f"is not valid JSON ({exc})") from exc

    def events(self, key: str, events: Any) -> list[dict]:
        if not isinstance(events, list):
            raise self.fail(key, f"must be a JSON list of events, got {type(events).__name__}")
        for n, event in enumerate(events):
            if not isinstance(event, dict):
                raise self.fail(key, f"event {n} is a {type(event).__name__}, expected an object")
            for name in EVENT_FIELDS:
                if name not in event:
                    raise self.fail(key, f"event {n} is missing field '{name}'")
            if not isinstance(event["key"], str) or not event["key"]:
                raise self.fail(key, f"event {n} field 'key' must be a key name like \"KEY_A\"")
            for name in ("down_t", "up_t"):
                t = event[name]
                if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
                    raise self.fail(key, f"event {n} field '{name}' must be a finite number of seconds")
            if event["up_t"] < event["down_t"]:
                raise self.fail(key, f"event {n} has up_t {event['up_t']} before down_t {event['down_t']}")
            if event["hand"] not in HANDS:
                raise self.fail(key, f"event {n} field 'hand' is {event['hand']!r}, expected one of {HANDS}")
            if event["finger"] not in FINGERS:
                raise self.fail(key, f"event {n} field 'finger' is {event['finger']!r}, "
                                     f"expected one of {FINGERS}")
        return events


def _validated(values: dict[str, Any], where: str, depth_shape: tuple, depth_dtype: np.dtype,
               depth: np.ndarray | DepthStack) -> Sequence:
    """Check every key of `values` (raw member contents or dataclass fields) and build a Sequence.

    depth_shape/depth_dtype describe the depth stack so that a lazily read one is validated
    from its header, without decompressing it.
    """
    c = _Checker(where)
    for key in REQUIRED_KEYS:
        if values.get(key) is None:
            raise SequenceError(f"{where}: key '{key}' is missing (a sequence file needs "
                                f"{', '.join(REQUIRED_KEYS)})")
    # 1. Depth stack: (T, H, W) uint16, at least one frame.
    if len(depth_shape) != 3:
        raise c.fail("depth", f"has shape {tuple(depth_shape)}, expected (T, H, W)")
    if depth_dtype.kind != "u" or depth_dtype.itemsize != 2:
        raise c.fail("depth", f"has dtype {depth_dtype}, expected uint16 raw units")
    n_frames, height, width = (int(n) for n in depth_shape)
    if n_frames < 1 or height < 1 or width < 1:
        raise c.fail("depth", f"has shape {tuple(depth_shape)}: no frames or empty images")
    # 2. Depth unit: a positive scalar (0-d or 1-element, as other tools write it).
    unit = np.asarray(values["depth_unit_m"])
    if unit.dtype.kind not in "fiu" or unit.size != 1:
        raise c.fail("depth_unit_m", f"must be one number (metres per unit), got dtype {unit.dtype} "
                                     f"shape {unit.shape}")
    depth_unit_m = float(unit.reshape(-1)[0])
    if not math.isfinite(depth_unit_m) or depth_unit_m <= 0:
        raise c.fail("depth_unit_m", f"must be positive metres per unit, got {depth_unit_m}")
    # 3. Intrinsics and clock.
    K = c.array("K", values["K"], (3, 3), "fiu", "a float (3, 3) matrix").astype(np.float64)
    c.finite("K", K)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise c.fail("K", f"has non-positive focal lengths fx={K[0, 0]}, fy={K[1, 1]}")
    timestamps = c.array("timestamps", values["timestamps"], (None,), "fiu",
                         "float seconds").astype(np.float64)
    if len(timestamps) != n_frames:
        raise c.fail("timestamps", f"has {len(timestamps)} entries but 'depth' has {n_frames} frames")
    c.finite("timestamps", timestamps)
    if n_frames > 1 and not np.all(np.diff(timestamps) > 0):
        first = int(np.argmax(np.diff(timestamps) <= 0))
        raise c.fail("timestamps", f"must be strictly increasing (entry {first + 1} is "
                                   f"{timestamps[first + 1]} after {timestamps[first]})")
    # 4. Optional arrays.
    background = None
    if values.get("background") is not None:
        background = c.array("background", values["background"], (height, width), "u",
                             f"uint16 raw units of shape ({height}, {width})")
        if background.dtype.itemsize != 2:
            raise c.fail("background", f"has dtype {background.dtype}, expected uint16 raw units")
        background = background.astype(np.uint16)
    gt = {}
    for key, shape in (("gt_pose", (n_frames, 2, 30)), ("gt_fingertips", (n_frames, 2, 5, 3)),
                       ("gt_plane", (4,)), ("gt_layout2cam", (4, 4))):
        if values.get(key) is None:
            gt[key] = None
            continue
        arr = c.array(key, values[key], shape, "fiu", "float").astype(np.float64)
        if key != "gt_fingertips":          # fingertips use NaN for an absent hand
            c.finite(key, arr)
        gt[key] = arr
    # 5. Text members.
    events = None
    if values.get("gt_events") is not None:
        raw = values["gt_events"]
        events = c.events("gt_events", raw if isinstance(raw, list) else c.json_text("gt_events", raw))
    text = c.string("text", values["text"]) if values.get("text") is not None else None
    layout = c.string("layout", values["layout"]) if values.get("layout") is not None else None
    meta: dict = {}
    if values.get("meta") is not None:
        raw = values["meta"]
        meta = raw if isinstance(raw, dict) else c.json_text("meta", raw)
        if not isinstance(meta, dict):
            raise c.fail("meta", f"must be a JSON object, got {type(meta).__name__}")
    return Sequence(depth_raw=depth, depth_unit_m=depth_unit_m, K=K, timestamps=timestamps,
                    background_raw=background, gt_pose=gt["gt_pose"],
                    gt_fingertips=gt["gt_fingertips"], gt_plane=gt["gt_plane"],
                    gt_layout2cam=gt["gt_layout2cam"], gt_events=events, text=text,
                    layout=layout, meta=meta)


# ---------------------------------------------------------------------------------------------
# Reading


def read_sequence(path: str | os.PathLike, *, mmap: bool = False) -> Sequence:
    """Read and validate a sequence file.

    path: the .npz file. mmap: if True, `depth_raw` is a `DepthStack` that decompresses frames
    on demand (for long recordings and replay); otherwise the whole stack is loaded.
    Never unpickles (allow_pickle=False). Raises SequenceError (one line: file, key, problem)
    and FileNotFoundError for a missing file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"sequence file {path} does not exist")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise SequenceError(f"{path}: not a readable sequence file ({exc}); is it truncated or "
                            f"not an .npz?") from exc
    with zf:
        members = {name[:-4] if name.endswith(".npy") else name: name for name in zf.namelist()}
        values: dict[str, Any] = {}
        depth = None
        for key in KEY_ORDER:
            if key not in members:
                continue
            if key == "depth" and mmap:
                depth = _open_depth_stack(zf, path, members[key])
                continue
            values[key] = _read_member(zf, path, key, members[key])
        if "depth" in values:
            depth = values["depth"]
    if depth is None:
        raise SequenceError(f"{path}: key 'depth' is missing (a sequence file needs "
                            f"{', '.join(REQUIRED_KEYS)})")
    values["depth"] = depth
    try:
        # A lazy stack converts to native uint16 on read: validate the dtype stored in the file.
        stored_dtype = np.dtype(getattr(depth, "file_dtype", depth.dtype))
        seq = _validated(values, path, tuple(depth.shape), stored_dtype, depth)
    except SequenceError:
        if isinstance(depth, DepthStack):
            depth.close()
        raise
    if isinstance(depth, np.ndarray) and depth.dtype != np.uint16:
        seq.depth_raw = depth.astype(np.uint16)      # e.g. a big-endian '>u2' stack
    seq.path = path
    return seq


def _read_member(zf: zipfile.ZipFile, path: str, key: str, member: str) -> np.ndarray:
    try:
        with zf.open(member) as fp:
            return np.lib.format.read_array(fp, allow_pickle=False)
    except ValueError as exc:          # object arrays (would need pickle) or a bad .npy header
        raise SequenceError(f"{path}: key '{key}' cannot be read without unpickling or has a bad "
                            f"header ({str(exc).splitlines()[0]})") from exc
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        raise SequenceError(f"{path}: key '{key}' is unreadable ({exc}); the file is damaged") from exc


def _open_depth_stack(zf: zipfile.ZipFile, path: str, member: str) -> DepthStack | np.ndarray:
    """Read the depth member's .npy header; frames are read later, on demand."""
    try:
        with zf.open(member) as fp:
            version = np.lib.format.read_magic(fp)
            if version == (1, 0):
                shape, fortran_order, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, fortran_order, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                fortran_order, shape, dtype = True, None, None   # rare: load it whole below
    except (ValueError, zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        raise SequenceError(f"{path}: key 'depth' has an unreadable header ({exc})") from exc
    if fortran_order:                  # frames are not contiguous: fall back to a full read
        return np.ascontiguousarray(_read_member(zf, path, "depth", member))
    if dtype.hasobject:
        raise SequenceError(f"{path}: key 'depth' has dtype {dtype}, expected uint16 raw units")
    if len(shape) != 3:                # let validation report the shape, without allocating it
        return _HeaderOnly(tuple(shape), dtype)
    return DepthStack(path, member, shape, dtype)


@dataclass(frozen=True)
class _HeaderOnly:
    """Shape and dtype of a member whose data is never read (it fails validation)."""

    shape: tuple
    dtype: np.dtype


# ---------------------------------------------------------------------------------------------
# Writing


def _json_default(value: Any) -> Any:
    """numpy scalars/arrays in meta or events become plain JSON numbers and lists."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"value of type {type(value).__name__} is not JSON-serialisable")


def _to_json(key: str, value: Any, where: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, ensure_ascii=False, allow_nan=False,
                          default=_json_default)
    except (TypeError, ValueError) as exc:
        raise SequenceError(f"{where}: key '{key}' cannot be stored as JSON ({exc})") from exc


def _zip_info(key: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = _ZIP_FILE_MODE
    info.create_system = _ZIP_CREATE_SYSTEM_UNIX
    # ZipInfo's level is public (compress_level) from Python 3.13, private before.
    if hasattr(type(info), "compress_level"):
        info.compress_level = _DEFLATE_LEVEL
    else:
        info._compresslevel = _DEFLATE_LEVEL
    return info


def write_sequence(path: str | os.PathLike, seq: Sequence) -> None:
    """Write `seq` to `path` (.npz, deflate-compressed), validated, atomically, reproducibly.

    The same content always gives the same bytes. The file appears only when complete (written
    to a temporary file beside it, then renamed), so an interrupted write leaves no half file.
    Overwrites an existing file: callers that must not (e.g. `vkeyboard record`) check first.
    Raises SequenceError (a ValueError) naming the key if `seq` is malformed.
    """
    path = Path(os.fspath(path))
    where = f"{path} (writing)"
    values = {
        "depth": seq.depth_raw, "depth_unit_m": seq.depth_unit_m, "K": seq.K,
        "timestamps": seq.timestamps, "background": seq.background_raw, "gt_pose": seq.gt_pose,
        "gt_fingertips": seq.gt_fingertips, "gt_plane": seq.gt_plane,
        "gt_layout2cam": seq.gt_layout2cam, "gt_events": seq.gt_events, "text": seq.text,
        "layout": seq.layout, "meta": seq.meta if seq.meta else None,
    }
    depth = seq.depth_raw
    if not hasattr(depth, "shape") or not hasattr(depth, "dtype"):
        depth = np.asarray(depth)
    clean = _validated(values, where, tuple(depth.shape), np.dtype(depth.dtype), depth)
    # 1. Serialise every member to the dtype the format documents.
    members: dict[str, np.ndarray] = {
        "depth_unit_m": np.asarray(clean.depth_unit_m, dtype=np.float64),
        "K": clean.K.astype(np.float64),
        "timestamps": clean.timestamps.astype(np.float64),
    }
    if clean.background_raw is not None:
        members["background"] = clean.background_raw.astype(np.uint16)
    for key in ("gt_pose", "gt_fingertips", "gt_plane", "gt_layout2cam"):
        if getattr(clean, key) is not None:
            members[key] = getattr(clean, key).astype(np.float64)
    if clean.gt_events is not None:
        members["gt_events"] = np.asarray(_to_json("gt_events", clean.gt_events, where))
    for key in ("text", "layout"):
        if getattr(clean, key) is not None:
            members[key] = np.asarray(getattr(clean, key))
    if seq.meta:
        members["meta"] = np.asarray(_to_json("meta", clean.meta, where))
    # 2. Write to a temporary file beside the target, then rename over it.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f, zipfile.ZipFile(f, "w", allowZip64=True) as zf:
            for key in KEY_ORDER:
                if key == "depth":
                    _write_depth(zf, depth)
                elif key in members:
                    arr = members[key]
                    with zf.open(_zip_info(key), "w", force_zip64=arr.nbytes > 1 << 30) as out:
                        np.lib.format.write_array(out, arr, allow_pickle=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_depth(zf: zipfile.ZipFile, depth: np.ndarray | DepthStack) -> None:
    """The (T, H, W) uint16 stack, streamed frame by frame (a DepthStack is never loaded whole)."""
    n_frames, height, width = (int(n) for n in depth.shape)
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype("<u2")), "fortran_order": False,
              "shape": (n_frames, height, width)}
    n_bytes = n_frames * height * width * 2
    info = _zip_info("depth")
    with zf.open(info, "w", force_zip64=n_bytes > 1 << 30) as out:
        np.lib.format.write_array_header_1_0(out, header)
        for t in range(n_frames):
            out.write(np.ascontiguousarray(depth[t], dtype="<u2").tobytes())
