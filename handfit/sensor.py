"""A structured-light depth sensor model, applied to a clean (rendered) depth image.

What a structured-light camera (Kinect v1, RealSense SR300/SR305 class) does to the true depth,
in the order applied by `apply_sensor`:

1. Range limits: surfaces nearer than min_range_m or farther than max_range_m are not measured.
2. Depth discontinuities: where the depth jumps between neighbouring pixels by more than
   edge_jump_m (or a neighbour has no depth), the projected pattern is broken up (the projector's
   shadow, mixed pixels); pixels within edge_band_px of the jump, on both sides, are missing
   with probability edge_dropout_prob each, which gives the ragged silhouettes of real frames.
3. Grazing angles: where the surface normal is more than grazing_angle_rad from the viewing ray,
   the pattern is too stretched to decode: missing. The normal comes from the clean depth's
   gradients, each the smaller of the one-sided differences, so the pixels beside a
   discontinuity are judged by their own surface, not by the jump.
4. Speckle: isolated missing pixels (speckle_prob per pixel) and small round holes (hole_prob
   per pixel as hole centres, radius hole_radius_px).
5. Axial noise: Gaussian with standard deviation sigma(z) = sigma_z_at_1m * z**2 (z in metres).
   Structured light triangulates depth from disparity, z = f b / d; a disparity error of fixed
   size maps to a depth error growing with z**2. Published figures for Kinect-class sensors
   are about 1-2 mm at 0.5 m (Khoshelham & Elberink 2012; Nguyen et al. 2012); the "default"
   preset takes 1.5 mm (6 mm at 1 m), "high" 3 mm.
6. Quantisation: the sensor reports a disparity on a fixed sub-pixel grid, i.e. 1/z is
   quantised. With a depth step of quant_step_at_1m at 1 m, 1/z is rounded to multiples of
   quant_step_at_1m (in 1/m), so the depth step at z is quant_step_at_1m * z**2.

Missing pixels are 0, as in every DepthFrame. Preset "none" is the identity (no range limits
either): the output equals the input.
"""
from __future__ import annotations

import math
import numbers
import threading
from dataclasses import dataclass, fields

import cv2
import numpy as np

_PRESET_NAMES = ("none", "default", "high")


@dataclass(frozen=True)
class SensorNoise:
    """All parameters of the sensor model, SI units (metres, radians, probabilities in [0, 1]).

    sigma_z_at_1m: axial noise std at 1 m (metres); sigma(z) = sigma_z_at_1m * z**2.
    quant_step_at_1m: depth quantisation step at 1 m (metres); the step at z is this * z**2
        (1/z rounded to multiples of quant_step_at_1m per metre). 0 disables it.
    edge_jump_m: a depth difference between 8-neighbours above this is a discontinuity.
    edge_band_px: pixels within this distance (pixels, Chebyshev) of a discontinuity may drop;
        0 disables discontinuity dropout.
    edge_dropout_prob: probability that a pixel in that band is missing.
    grazing_angle_rad: pixels whose surface normal is more than this from the viewing ray are
        missing; pi/2 disables it.
    min_range_m, max_range_m: the measured depth range; outside it there is no measurement.
    speckle_prob: probability of an isolated missing pixel.
    hole_prob: per-pixel probability of a hole centre; hole_radius_px: the holes' radius.
    """

    sigma_z_at_1m: float = 0.006
    quant_step_at_1m: float = 0.002
    edge_jump_m: float = 0.01
    edge_band_px: int = 1
    edge_dropout_prob: float = 0.5
    grazing_angle_rad: float = math.radians(78.0)
    min_range_m: float = 0.2
    max_range_m: float = 1.5
    speckle_prob: float = 0.001
    hole_prob: float = 0.00005
    hole_radius_px: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, numbers.Real) or isinstance(value, bool) or math.isnan(value):
                raise ValueError(f"SensorNoise.{f.name} must be a number, got {value!r}")
            if value < 0:
                raise ValueError(f"SensorNoise.{f.name} must not be negative, got {value!r}")
        for name in ("edge_dropout_prob", "speckle_prob", "hole_prob"):
            if getattr(self, name) > 1:
                raise ValueError(f"SensorNoise.{name} is a probability in [0, 1], "
                                 f"got {getattr(self, name)!r}")
        for name in ("edge_band_px", "hole_radius_px"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ValueError(f"SensorNoise.{name} must be a whole number of pixels, "
                                 f"got {getattr(self, name)!r}")
        if not 0 < self.grazing_angle_rad <= math.pi / 2:
            raise ValueError(f"SensorNoise.grazing_angle_rad must be in (0, pi/2], "
                             f"got {self.grazing_angle_rad!r}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(f"SensorNoise.min_range_m ({self.min_range_m}) must be below "
                             f"max_range_m ({self.max_range_m})")

    @classmethod
    def preset(cls, name: str) -> "SensorNoise":
        """A named parameter set: "none" (identity), "default" (a good structured-light camera at
        hand distance, ~1.5 mm axial noise at 0.5 m) or "high" (a noisier, older sensor)."""
        if name == "none":
            return cls(sigma_z_at_1m=0.0, quant_step_at_1m=0.0, edge_band_px=0, edge_dropout_prob=0.0,
                       grazing_angle_rad=math.pi / 2, min_range_m=0.0, max_range_m=math.inf,
                       speckle_prob=0.0, hole_prob=0.0, hole_radius_px=0)
        if name == "default":
            return cls()
        if name == "high":
            return cls(sigma_z_at_1m=0.012, quant_step_at_1m=0.003, edge_band_px=2, edge_dropout_prob=0.6,
                       grazing_angle_rad=math.radians(70.0), speckle_prob=0.004, hole_prob=0.0002,
                       hole_radius_px=3)
        raise ValueError(f"unknown sensor noise preset {name!r}; choose one of: {', '.join(_PRESET_NAMES)}")

    @property
    def is_identity(self) -> bool:
        """True when the model changes nothing (every effect disabled, unlimited range)."""
        return (self.sigma_z_at_1m == 0 and self.quant_step_at_1m == 0
                and (self.edge_band_px == 0 or self.edge_dropout_prob == 0)
                and self.grazing_angle_rad >= math.pi / 2 and self.min_range_m == 0
                and self.max_range_m == math.inf and self.speckle_prob == 0
                and self.hole_prob == 0)


def apply_sensor(depth: np.ndarray, K: np.ndarray, noise: SensorNoise,
                 rng: np.random.Generator) -> np.ndarray:
    """What the sensor would measure of the clean depth image.

    depth: (H, W) float metres, camera-frame z, 0 where nothing is there (e.g. a render).
    K: (3, 3) pinhole intrinsics of the image (for surface normals; skew is ignored there).
    noise: the model's parameters. rng: the random stream (same seed, same output).
    Returns (H, W) float32 metres, 0 where the sensor has no measurement. The input is not changed.
    """
    z = _check_depth(depth)
    K = _check_K(K)
    if not isinstance(noise, SensorNoise):
        raise ValueError(f"noise must be a SensorNoise, got {type(noise).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if noise.is_identity:
        return z.copy()
    H, W = z.shape
    valid = z > 0

    # 1. Range limits (on the true depth).
    keep = valid & (z >= noise.min_range_m) & (z <= noise.max_range_m)

    # 2. Discontinuities: a jump to some 8-neighbour (a missing neighbour, 0, counts as one).
    if noise.edge_band_px > 0 and noise.edge_dropout_prob > 0:
        square = np.ones((3, 3), np.uint8)
        jump_up = cv2.dilate(z, square, dst=_scratch("a", (H, W)), borderType=cv2.BORDER_REPLICATE)
        cv2.subtract(jump_up, z, dst=jump_up)
        jump_down = cv2.erode(z, square, dst=_scratch("b", (H, W)), borderType=cv2.BORDER_REPLICATE)
        cv2.subtract(z, jump_down, dst=jump_down)
        cv2.max(jump_up, jump_down, dst=jump_up)
        edge = jump_up > noise.edge_jump_m
        edge &= valid
        if noise.edge_band_px > 1:
            band = np.ones((2 * noise.edge_band_px - 1,) * 2, np.uint8)
            edge = cv2.dilate(edge.view(np.uint8), band).view(bool) & valid
        candidates = np.flatnonzero(edge & keep)
        dropped = candidates[rng.random(len(candidates)) < noise.edge_dropout_prob]
        keep.reshape(-1)[dropped] = False

    # 3. Grazing angles (the clean surface's normal against the viewing ray).
    if noise.grazing_angle_rad < math.pi / 2:
        keep &= ~_grazing(z, K, noise.grazing_angle_rad)

    # 4. Speckle and small holes.
    n_pixels = H * W
    if noise.speckle_prob > 0:
        specks = rng.integers(0, n_pixels, rng.binomial(n_pixels, noise.speckle_prob))
        keep.reshape(-1)[specks] = False
    if noise.hole_prob > 0:
        centres = rng.integers(0, n_pixels, rng.binomial(n_pixels, noise.hole_prob))
        if len(centres) and noise.hole_radius_px > 0:
            holes = np.zeros((H, W), np.uint8)
            holes.reshape(-1)[centres] = 1
            size = 2 * noise.hole_radius_px + 1
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
            keep &= cv2.dilate(holes, disc) == 0
        else:
            keep.reshape(-1)[centres] = False

    # 5. Axial noise growing with z**2 (computed on the whole image, kept where measured).
    out = np.copy(z)
    if noise.sigma_z_at_1m > 0:
        offset = _standard_normal((H, W), rng, _scratch("a", (H, W)))
        offset *= z
        offset *= z
        offset *= np.float32(noise.sigma_z_at_1m)
        out += offset

    # 6. Disparity quantisation: 1/z rounded to multiples of quant_step_at_1m (per metre).
    if noise.quant_step_at_1m > 0:
        step = np.float32(noise.quant_step_at_1m)
        np.maximum(out, np.float32(1e-6), out=out)
        out *= step
        np.divide(np.float32(1.0), out, out=out)
        np.rint(out, out=out)
        np.maximum(out, np.float32(1.0), out=out)
        out *= step
        np.divide(np.float32(1.0), out, out=out)
    np.copyto(out, np.float32(0.0), where=~keep)
    return out


_scratch_store = threading.local()


def _scratch(name: str, shape, dtype=np.float32) -> np.ndarray:
    """A per-thread working array reused between calls (contents undefined). Fresh frame-sized
    memory costs more than the arithmetic on it (first-touch page faults)."""
    store = getattr(_scratch_store, "arrays", None)
    if store is None:
        store = _scratch_store.arrays = {}
    buf = store.get(name)
    if buf is None or buf.shape != tuple(shape) or buf.dtype != dtype:
        buf = store[name] = np.empty(shape, dtype=dtype)
    return buf


def _standard_normal(shape, rng: np.random.Generator, out: np.ndarray) -> np.ndarray:
    """Independent N(0, 1) float32 samples by the Box-Muller transform of rng's uniforms (several
    times faster than rng.standard_normal at frame size; exact, not an approximation).

    out: float32 array of `shape`, filled and returned.
    """
    n = int(np.prod(shape))
    half = (n + 1) // 2
    flat = out.reshape(-1)
    radius = _scratch("box_muller_radius", (half,))
    angle = _scratch("box_muller_angle", (half,))
    # Two uniforms give two normals: sqrt(-2 ln u1) (cos, sin)(2 pi u2).
    rng.random(half, dtype=np.float32, out=radius)
    np.subtract(np.float32(1.0), radius, out=radius)      # (0, 1]: the log stays finite
    np.log(radius, out=radius)
    radius *= np.float32(-2.0)
    np.sqrt(radius, out=radius)
    rng.random(half, dtype=np.float32, out=angle)
    angle *= np.float32(2.0 * math.pi)
    np.cos(angle[: n - half], out=flat[half:])
    flat[half:] *= radius[: n - half]
    np.sin(angle, out=angle)
    np.multiply(angle, radius, out=flat[:half])
    return out


def _grazing(z: np.ndarray, K: np.ndarray, max_angle: float) -> np.ndarray:
    """(H, W) bool: the surface normal is more than max_angle from the viewing ray.

    With r = ((u - cx)/fx, (v - cy)/fy, 1) the ray and P = z r the surface point, the normal
    dP/du x dP/dv is parallel to n = (-gu, -gv, gu rx + gv ry + z), gu = fx dz/du, gv = fy dz/dv,
    and n . r = z, so cos(angle) = z / (|n| |r|).
    """
    H, W = z.shape
    fx, cx, fy, cy = K[0, 0], K[0, 2], K[1, 1], K[1, 2]
    gu = _one_sided_gradient(z, axis=1, out=_scratch("gu", (H, W)))
    gu *= np.float32(fx)
    gv = _one_sided_gradient(z, axis=0, out=_scratch("gv", (H, W)))
    gv *= np.float32(fy)
    rx = ((np.arange(W, dtype=np.float32) - np.float32(cx)) / np.float32(fx))[None, :]
    ry = ((np.arange(H, dtype=np.float32) - np.float32(cy)) / np.float32(fy))[:, None]
    n_z = np.multiply(gu, rx, out=_scratch("a", (H, W)))
    work = np.multiply(gv, ry, out=_scratch("b", (H, W)))
    n_z += work
    n_z += z
    n_sq = np.multiply(n_z, n_z, out=n_z)
    n_sq += np.multiply(gu, gu, out=work)
    n_sq += np.multiply(gv, gv, out=work)
    # cos(angle) < cos_max  <=>  z^2 < cos_max^2 |n|^2 |r|^2  (z > 0).
    cos_sq = np.float32(math.cos(max_angle) ** 2)
    r_sq = np.add(rx * rx * cos_sq, ry * ry * cos_sq + cos_sq, out=work)
    n_sq *= r_sq
    return np.multiply(z, z, out=work) < n_sq


def _one_sided_gradient(z: np.ndarray, axis: int, out: np.ndarray) -> np.ndarray:
    """dz per pixel along axis: of the backward and forward differences the smaller in size.

    A pixel beside a depth discontinuity (or a missing neighbour) takes its derivative from its
    smooth side, so edges do not look like steep surfaces; a steep surface is steep both ways.
    z: (H, W) float32; axis 1 along rows (u), 0 along columns (v); out: (H, W) float32, returned.
    """
    n = z.shape[axis]

    def take(a, start, stop):  # a[start:stop] along axis
        return a[:, start:stop] if axis == 1 else a[start:stop]

    shape = (z.shape[0], n + 1) if axis == 1 else (n + 1, z.shape[1])
    # diff[j] = z[j] - z[j-1] along axis; the two borders get a huge value so the inner side wins.
    diff = _scratch(f"diff{axis}", shape)
    np.subtract(take(z, 1, n), take(z, 0, n - 1), out=take(diff, 1, n))
    take(diff, 0, 1)[...] = np.float32(1e9)
    take(diff, n, n + 1)[...] = np.float32(1e9)
    size = np.abs(diff, out=_scratch(f"absdiff{axis}", shape))
    np.copyto(out, take(diff, 1, n + 1))                                   # forward
    np.copyto(out, take(diff, 0, n), where=take(size, 0, n) < take(size, 1, n + 1))  # or backward
    return out


def to_raw(depth_m: np.ndarray, depth_unit_m: float) -> np.ndarray:
    """Metres to a sensor's raw 16-bit depth: round(depth / unit); 0 (missing) stays 0.

    depth_m: (H, W) float metres, 0 = missing. depth_unit_m: metres per raw count (> 0), e.g.
    0.001 for millimetres, 0.000125 for the SR305. Depths that do not fit in uint16 (or are
    negative or not finite) become 0, missing, rather than a wrong saturated value.
    Returns (H, W) uint16.
    """
    unit = _check_unit(depth_unit_m)
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth_m must be an (H, W) image, got shape {d.shape}")
    with np.errstate(invalid="ignore"):
        counts = np.round(d / unit)
        fits = np.isfinite(counts) & (counts >= 0) & (counts <= np.iinfo(np.uint16).max)
    return np.where(fits, counts, 0).astype(np.uint16)


def from_raw(raw: np.ndarray, depth_unit_m: float) -> np.ndarray:
    """A raw 16-bit depth image to metres: raw * unit, float32; 0 stays 0 (missing).

    raw: (H, W) unsigned integer counts. depth_unit_m: metres per count (> 0).
    """
    unit = _check_unit(depth_unit_m)
    r = np.asarray(raw)
    if r.ndim != 2 or not np.issubdtype(r.dtype, np.integer):
        raise ValueError(f"raw must be an (H, W) integer image, got {r.dtype} {r.shape}")
    return (r.astype(np.float64) * unit).astype(np.float32)


def _check_unit(depth_unit_m) -> float:
    try:
        unit = float(depth_unit_m)
    except (TypeError, ValueError):
        raise ValueError(f"depth_unit_m must be a positive number of metres, got {depth_unit_m!r}") from None
    if not (unit > 0 and math.isfinite(unit)):
        raise ValueError(f"depth_unit_m must be a positive number of metres, got {depth_unit_m!r}")
    return unit


def _check_depth(depth) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth must be an (H, W) image, got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth must be float metres, got {d.dtype} (convert raw counts with from_raw)")
    d = d.astype(np.float32, copy=False)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("depth must be finite and non-negative (0 = missing)")
    return d


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite (3, 3) intrinsics matrix with positive fx, fy, "
                         f"got shape {K.shape}")
    return K
