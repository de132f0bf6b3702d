"""The key plane: the desk fitted in the camera frame, and the layout placed on it.

Frames (all metres, right-handed, 4x4 transforms named a2b map points of frame a into frame b):

- camera: x right, y down, z along the optical axis (the usual pinhole frame of `DepthFrame`).
- plane: z is the height above the desk, positive on the camera's side; the origin is the foot of
  the perpendicular from the camera centre (the desk point straight "below" the camera), so the
  camera centre is at (0, 0, d); x is the camera x axis projected into the desk (the camera y axis
  when x is nearly perpendicular to the desk), y = z x x.
- layout: origin at the top-left corner of the layout's bounding box, x along the rows to the
  right, y from the top row towards the typist, z = x x y, which points INTO the desk. The layout
  frame is therefore mirrored with respect to the plane frame's xy, and layout z = -height / scale.

`Plane(normal, d)` holds n . x + d = 0 in the camera frame with n of unit length pointing towards
the camera, i.e. n . (0 - p) > 0 for a desk point p, which is d > 0: d is the camera's height
above the desk. For a desk in front of a camera that looks at it, n_z < 0 (the same convention as
a sequence file's `gt_plane`).

`plane2layout` is a similarity inside the desk: an in-plane rotation, a translation and one scale
(1 for keys of real size); it maps the desk (plane z = 0) onto layout z = 0.

The calibration file (YAML) stores the plane with both transforms; `save_calibration` writes it
atomically and `load_calibration` refuses a damaged file with one line naming the file and field.
"""
from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import UserError

CALIBRATION_VERSION = 1

# The home row under resting fingers, (hand, finger) -> key code; hand 0 = left, 1 = right,
# fingers 0..4 = thumb..little. Thumbs are not used (they rest beside or on the space bar).
HOME_ROW_CODES: dict[tuple[int, int], str] = {
    (0, 4): "KEY_A", (0, 3): "KEY_S", (0, 2): "KEY_D", (0, 1): "KEY_F",
    (1, 1): "KEY_J", (1, 2): "KEY_K", (1, 3): "KEY_L", (1, 4): "KEY_SEMICOLON",
}
HANDS = ("left", "right")


class CalibrationError(UserError, ValueError):
    """A calibration file that cannot be used: one line naming the file, the field and what to do."""


# -- configuration -----------------------------------------------------------------------------

@dataclass(frozen=True)
class PlaneFitConfig:
    """Every threshold of the desk fit.

    pixel_stride: use every n-th pixel in both directions of the depth image (640x480 with 4 gives
        19 200 points: plenty for a plane, and the fit takes milliseconds).
    min_depth_m, max_depth_m: depth values outside this range are not measurements.
    ransac_iterations: random 3-point hypotheses. The chance that none of them is three desk points
        is (1 - w^3)^iterations for a desk fraction w: with 400, below 1e-4 down to w = 0.3.
    ransac_max_points: hypotheses are scored on a random subset of this many points (the score only
        has to rank hypotheses; the final least squares uses every point).
    inlier_distance_m: a point within this distance of the plane is a desk point. About three times
        the structured-light noise at desk distance (1-2 mm at 0.5 m).
    refine_iterations: least squares on the inliers, reselect the inliers, repeat (stops early when
        the inlier set no longer changes).
    min_points: fewer valid points than this is no basis for a fit.
    min_inlier_fraction: a best plane carrying fewer of the points than this is not "the desk".
    min_sample_spacing_m: three sample points spanning a triangle smaller than about this side
        length define no reliable plane; such samples are skipped.
    """

    pixel_stride: int = 4
    min_depth_m: float = 0.1
    max_depth_m: float = 4.0
    ransac_iterations: int = 400
    ransac_max_points: int = 4000
    inlier_distance_m: float = 0.005
    refine_iterations: int = 3
    min_points: int = 100
    min_inlier_fraction: float = 0.2
    min_sample_spacing_m: float = 0.01

    def __post_init__(self):
        for name in ("pixel_stride", "ransac_iterations", "ransac_max_points", "refine_iterations",
                     "min_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.min_points < 3:
            raise ValueError(f"min_points must be at least 3 (a plane needs three points), got {self.min_points}")
        for name in ("min_depth_m", "max_depth_m", "inlier_distance_m", "min_sample_spacing_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.max_depth_m <= self.min_depth_m:
            raise ValueError(f"max_depth_m ({self.max_depth_m}) must exceed min_depth_m ({self.min_depth_m})")
        if not (0.0 < self.min_inlier_fraction <= 1.0):
            raise ValueError(f"min_inlier_fraction must be in (0, 1], got {self.min_inlier_fraction!r}")


@dataclass(frozen=True)
class CalibrationTolerances:
    """How far stored transforms may be from exact (hand-edited files carry a few decimals).

    rotation: max |R R^T - I| entry for cam2plane's rotation (and plane2layout's scaled rotation
        after dividing out its scale); also the bound for plane2layout's entries that must be 0.
    plane_agreement_m: cam2plane must put the stored plane at height 0: max disagreement of its
        z row with (normal, d), in metres (and unit-less for the normal's components).
    """

    rotation: float = 1e-4
    plane_agreement_m: float = 1e-4


DEFAULT_TOLERANCES = CalibrationTolerances()


# -- values ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plane:
    """The desk plane in the camera frame: normal . x + d = 0.

    normal: (3,) float64, unit length, camera frame, pointing towards the camera.
    d: metres, > 0: the camera centre's height above the plane.
    inlier_fraction: share of the fitted points within the inlier distance (NaN if not fitted).
    rms_residual_m: RMS distance of the inliers to the plane, metres (NaN if not fitted).
    n_inliers: number of inlier points of the fit (0 if not fitted).

    The constructor normalises (normal, d) and flips both if d < 0, so any scaling or sign of
    the same plane gives the same value; a plane through the camera centre (d = 0) is refused.
    """

    normal: np.ndarray
    d: float
    inlier_fraction: float = math.nan
    rms_residual_m: float = math.nan
    n_inliers: int = 0

    def __post_init__(self):
        normal = np.asarray(self.normal, dtype=np.float64)
        if normal.shape != (3,) or not np.all(np.isfinite(normal)):
            raise ValueError(f"normal must be 3 finite numbers, got {self.normal!r}")
        d = float(self.d)
        if not math.isfinite(d):
            raise ValueError(f"d must be a finite number of metres, got {self.d!r}")
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise ValueError("normal must not be the zero vector")
        normal, d = normal / length, d / length
        if d == 0.0:
            raise ValueError("d is 0: a plane through the camera centre cannot be the desk the camera sees")
        if d < 0:
            normal, d = -normal, -d
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "d", d)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Height of points above the plane (positive on the camera's side).

        points: (..., 3) camera frame, metres. Returns (...) float64 metres.
        """
        points = np.asarray(points, dtype=np.float64)
        if points.ndim < 1 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {points.shape}")
        return points @ self.normal + self.d

    def as_array(self) -> np.ndarray:
        """(4,) float64 [nx, ny, nz, d], the layout of a sequence file's `gt_plane`."""
        return np.array([*self.normal, self.d])

    @classmethod
    def from_array(cls, values) -> "Plane":
        """From (4,) [nx, ny, nz, d] (e.g. `gt_plane`), normalised and oriented towards the camera."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (4,):
            raise ValueError(f"values must be [nx, ny, nz, d] (shape (4,)), got shape {values.shape}")
        return cls(values[:3], float(values[3]))


@dataclass(frozen=True)
class Touch:
    """Where fingertips are with respect to the keys.

    xy_layout: (..., 2) float64 metres, layout frame (NaN where the fingertip is not tracked).
    height: (...) float64 metres above the desk, positive towards the camera (NaN: not tracked).
    key_index: (...) int64 index into `layout.keys` of the key under the fingertip, -1 outside
        every key or not tracked.
    """

    xy_layout: np.ndarray
    height: np.ndarray
    key_index: np.ndarray


@dataclass(frozen=True)
class Calibration:
    """What the calibration file holds.

    plane: the desk in the camera frame.
    cam2plane: (4, 4) float64 rigid transform, camera frame -> plane frame (see the module text).
    plane2layout: (4, 4) float64 similarity, plane frame -> layout frame.
    layout_name: the layout the placement was made for (e.g. "us-qwerty").
    created: ISO 8601 time the calibration was made (UTC by default).
    """

    plane: Plane
    cam2plane: np.ndarray
    plane2layout: np.ndarray
    layout_name: str
    created: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))


# -- fitting -----------------------------------------------------------------------------------

def _least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total least squares plane through (m, 3) points: (unit normal, d), unsigned orientation."""
    # 1. The plane passes through the centroid.
    centroid = points.mean(axis=0)
    # 2. Its normal is the direction of least spread: the last right singular vector.
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return normal, -float(normal @ centroid)


def fit_plane(points: np.ndarray, cfg: PlaneFitConfig | None = None,
              rng: np.random.Generator | None = None) -> Plane:
    """Fit the dominant plane of a point cloud: RANSAC, then least squares on the inliers.

    points: (n, 3) float64, camera frame, metres; all finite.
    cfg: thresholds (PlaneFitConfig()).
    rng: the random generator for the RANSAC samples (default_rng(0): the same cloud always gives
        the same plane).
    Returns the plane with its normal towards the camera, and its inlier statistics.
    Raises ValueError naming `points` when there are too few points or no plane carries enough.
    """
    cfg = cfg or PlaneFitConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite (drop invalid measurements first)")
    n = len(points)
    if n < cfg.min_points:
        raise ValueError(f"points: {n} points are too few for a plane fit (at least {cfg.min_points})")

    # 1. Score hypotheses on a random subset: ranking them needs no more.
    subset = points if n <= cfg.ransac_max_points else points[rng.choice(n, cfg.ransac_max_points, replace=False)]
    samples = rng.integers(0, len(subset), size=(cfg.ransac_iterations, 3))
    p0, p1, p2 = subset[samples[:, 0]], subset[samples[:, 1]], subset[samples[:, 2]]
    # 2. Each sample's plane: normal from the cross product (its length is twice the triangle's
    #    area, so small ones are degenerate samples: coincident or collinear points).
    cross = np.cross(p1 - p0, p2 - p0)
    length = np.linalg.norm(cross, axis=1)
    usable = length > cfg.min_sample_spacing_m ** 2
    if not np.any(usable):
        raise ValueError("points: all RANSAC samples were degenerate (points coincide or lie on a line)")
    normals = cross[usable] / length[usable, None]
    ds = -np.einsum("ij,ij->i", normals, p0[usable])
    # 3. Count inliers per hypothesis, in chunks to bound memory; the first best one wins.
    best_count, best = -1, 0
    chunk = 64
    for start in range(0, len(normals), chunk):
        dist = np.abs(subset @ normals[start:start + chunk].T + ds[start:start + chunk])
        counts = np.count_nonzero(dist < cfg.inlier_distance_m, axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), start + k
    normal, d = normals[best], float(ds[best])

    # 4. Refine: least squares on all inliers, reselect, until the inlier set settles.
    inliers = np.abs(points @ normal + d) < cfg.inlier_distance_m
    for _ in range(cfg.refine_iterations):
        if np.count_nonzero(inliers) < 3:
            break
        normal, d = _least_squares_plane(points[inliers])
        updated = np.abs(points @ normal + d) < cfg.inlier_distance_m
        if np.array_equal(updated, inliers):
            break
        inliers = updated
    n_inliers = int(np.count_nonzero(inliers))
    fraction = n_inliers / n
    if fraction < cfg.min_inlier_fraction or n_inliers < 3:
        raise ValueError(f"points: no plane found, the best one carries {100 * fraction:.0f} % of the "
                         f"points (at least {100 * cfg.min_inlier_fraction:.0f} % needed; is the desk in view?)")
    residual = points[inliers] @ normal + d
    # 5. Plane() orients the normal towards the camera (d > 0).
    return Plane(normal, d, inlier_fraction=fraction,
                 rms_residual_m=float(np.sqrt(np.mean(residual ** 2))), n_inliers=n_inliers)


def backproject(depth: np.ndarray, K: np.ndarray, stride: int = 1,
                min_depth_m: float = 0.0, max_depth_m: float = math.inf) -> np.ndarray:
    """The valid pixels of a depth image as camera-frame points.

    depth: (H, W) float metres, camera z; 0, NaN or out-of-range values are not measurements.
    K: (3, 3) pinhole intrinsics. stride: every stride-th pixel in both directions.
    Returns (n, 3) float64 camera frame, metres.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {depth.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be (3, 3) finite intrinsics with fx, fy > 0, got {K.tolist()}")
    # 1. Pixel grid (subsampled), pixel centres at integer coordinates as K expects.
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[::stride, ::stride].astype(np.float64)
    valid = np.isfinite(z) & (z > min_depth_m) & (z < max_depth_m)
    u, v, z = u[valid], v[valid], z[valid]
    # 2. Invert the pinhole projection u = fx x / z + cx (skew ignored: zero for depth sensors).
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def plane_from_depth(depth: np.ndarray, K: np.ndarray, cfg: PlaneFitConfig | None = None,
                     rng: np.random.Generator | None = None) -> Plane:
    """Fit the desk in a background reference frame (the desk with nothing on it).

    depth: (H, W) float32 metres, camera z, 0 = no measurement. K: (3, 3) intrinsics.
    The body or a monitor may be in view: they are RANSAC outliers as long as the desk is the
    largest plane. Raises ValueError naming `depth` when it has too few valid pixels.
    """
    cfg = cfg or PlaneFitConfig()
    points = backproject(depth, K, cfg.pixel_stride, cfg.min_depth_m, cfg.max_depth_m)
    if len(points) < cfg.min_points:
        raise ValueError(f"depth: only {len(points)} valid pixels (every {cfg.pixel_stride}th, between "
                         f"{cfg.min_depth_m} and {cfg.max_depth_m} m); the desk must be in view")
    return fit_plane(points, cfg, rng)


# -- frames ------------------------------------------------------------------------------------

def make_cam2plane(plane: Plane) -> np.ndarray:
    """The rigid transform camera frame -> plane frame (height above the desk as z).

    Returns (4, 4) float64. Plane points map to z = 0, the camera centre to (0, 0, plane.d).
    """
    if not isinstance(plane, Plane):
        raise ValueError(f"plane must be a Plane, got {type(plane).__name__}")
    n = plane.normal
    # 1. z axis: the normal, towards the camera, so z is the height above the desk.
    # 2. x axis: the camera x axis with its normal component removed. When the camera x axis is
    #    almost perpendicular to the desk (a camera rolled by 90 degrees) use the camera y axis.
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-3:
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x /= np.linalg.norm(x)
    # 3. y = z x x completes a right-handed frame.
    y = np.cross(n, x)
    R = np.stack([x, y, n])                  # rows: the plane axes in camera coordinates
    # 4. Origin: the foot of the perpendicular from the camera centre, -d n.
    origin = -plane.d * n
    cam2plane = np.eye(4)
    cam2plane[:3, :3] = R
    cam2plane[:3, 3] = -R @ origin
    return cam2plane


def make_plane2layout(origin_xy, angle_rad: float, scale: float = 1.0) -> np.ndarray:
    """The placement of the layout on the desk.

    origin_xy: (2,) metres, plane frame: where the layout's top-left corner lies on the desk.
    angle_rad: direction of the layout's x axis (along the rows) in the plane's xy, from plane x.
    scale: plane metres per layout metre (1: keys of real size).
    Returns (4, 4) float64 plane2layout. Because layout z = x x y points into the desk, the
    layout's y axis is (sin a, -cos a) in the plane and layout z = -height / scale.
    """
    origin_xy = np.asarray(origin_xy, dtype=np.float64)
    if origin_xy.shape != (2,) or not np.all(np.isfinite(origin_xy)):
        raise ValueError(f"origin_xy must be 2 finite numbers (metres), got {origin_xy!r}")
    if not math.isfinite(angle_rad):
        raise ValueError(f"angle_rad must be finite, got {angle_rad!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    # 1. The layout axes in plane coordinates, as columns: x_l = (c, s, 0), y_l = (s, -c, 0),
    #    z_l = (0, 0, -1). This matrix F is symmetric and orthogonal, so it is its own inverse.
    F = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    # 2. layout2plane: p = scale F q + o; inverted: q = F (p - o) / scale.
    origin = np.array([origin_xy[0], origin_xy[1], 0.0])
    plane2layout = np.eye(4)
    plane2layout[:3, :3] = F / scale
    plane2layout[:3, 3] = -(F @ origin) / scale
    return plane2layout


def placement_parameters(plane2layout: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The inverse of make_plane2layout: (origin_xy (2,) metres, angle_rad, scale)."""
    M = check_plane2layout(plane2layout)
    A = M[:3, :3]
    scale = 1.0 / float(np.linalg.norm(A[0, :2]))
    angle = math.atan2(A[0, 1], A[0, 0])
    origin = -scale * (A.T * scale) @ M[:3, 3]      # (F / scale)^-1 = scale F^T
    return origin[:2], angle, scale


def _as_transform(value, name: str) -> np.ndarray:
    try:
        matrix = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 4x4 matrix of numbers, got {str(value)[:60]}") from None
    if matrix.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must contain finite numbers only")
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: the last row must be 0 0 0 1, got {matrix[3].tolist()}")
    return matrix


def check_cam2plane(cam2plane, tol: CalibrationTolerances = DEFAULT_TOLERANCES) -> np.ndarray:
    """Validate a rigid 4x4 transform (rotation with det +1); returns it as float64."""
    M = _as_transform(cam2plane, "cam2plane")
    R = M[:3, :3]
    error = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if error > tol.rotation or np.linalg.det(R) < 0:
        raise ValueError(f"cam2plane is not rigid (its 3x3 part must be a rotation; off by {error:.2g})")
    return M


def check_plane2layout(plane2layout, tol: CalibrationTolerances = DEFAULT_TOLERANCES) -> np.ndarray:
    """Validate an in-plane similarity whose z flips the height into the desk; returns float64."""
    M = _as_transform(plane2layout, "plane2layout")
    A = M[:3, :3]
    inv_scale = float(np.linalg.norm(A[0]))
    if inv_scale < 1e-9:
        raise ValueError("plane2layout is not a similarity (zero scale)")
    Q = A / inv_scale
    error = float(np.max(np.abs(Q @ Q.T - np.eye(3))))
    if error > tol.rotation or np.linalg.det(Q) < 0:
        raise ValueError(f"plane2layout is not a rotation with one scale (off by {error:.2g})")
    # The desk must stay the desk: no tilt out of the plane, layout z = -height.
    off_plane = max(abs(A[0, 2]), abs(A[1, 2]), abs(A[2, 0]), abs(A[2, 1])) / inv_scale
    if off_plane > tol.rotation or A[2, 2] > 0:
        raise ValueError("plane2layout must rotate within the desk only and map height to -z "
                         "(layout z points into the desk)")
    if abs(M[2, 3]) > tol.plane_agreement_m:
        raise ValueError(f"plane2layout moves the desk off z = 0 (z offset {M[2, 3]:.3g} m)")
    return M


def plane2layout_from_layout2cam(cam2plane, layout2cam) -> np.ndarray:
    """plane2layout from a layout pose in the camera frame (e.g. a sequence's `gt_layout2cam`).

    cam2plane: (4, 4); layout2cam: (4, 4) layout frame -> camera frame. Returns (4, 4) float64,
    validated as a placement on the desk (raises ValueError if the layout is not on the plane).
    """
    C = check_cam2plane(cam2plane)
    L = _as_transform(layout2cam, "layout2cam")
    return check_plane2layout(np.linalg.inv(C @ L))


# -- the default placement ---------------------------------------------------------------------

def _rest_tips(rest_fingertips_cam) -> np.ndarray:
    """Resting fingertips as (2, 5, 3) float64 camera frame, NaN where absent."""
    tips = np.full((2, 5, 3), np.nan)
    if isinstance(rest_fingertips_cam, Mapping):
        for key, value in rest_fingertips_cam.items():
            hand = HANDS.index(key) if key in HANDS else key
            if hand not in (0, 1):
                raise ValueError(f"rest_fingertips_cam: unknown hand {key!r} (use 'left'/'right' or 0/1)")
            value = np.asarray(value, dtype=np.float64)
            if value.shape != (5, 3):
                raise ValueError(f"rest_fingertips_cam[{key!r}] must have shape (5, 3) (thumb..little), "
                                 f"got {value.shape}")
            tips[hand] = value
        return tips
    value = np.asarray(rest_fingertips_cam, dtype=np.float64)
    if value.shape == (10, 3):
        value = value.reshape(2, 5, 3)
    if value.shape != (2, 5, 3):
        raise ValueError("rest_fingertips_cam must be (2, 5, 3) or (10, 3) (left then right, thumb..little) "
                         f"or a dict hand -> (5, 3), got shape {value.shape}")
    return value.copy()


def _home_codes(layout) -> dict[tuple[int, int], str]:
    """(hand, finger) -> rest key code: the layout's own `home_keys` (a numeric pad has its own)
    when it has them, else the main block's A S D F / J K L ;. Thumbs are left out."""
    if not hasattr(layout, "home_keys"):
        return dict(HOME_ROW_CODES)
    fingers = ("thumb", "index", "middle", "ring", "little")
    codes = {}
    for hand, name in enumerate(HANDS):
        for finger_name, key in layout.home_keys(name).items():
            if finger_name != "thumb":
                codes[(hand, fingers.index(finger_name))] = key.code
    return codes


def default_placement(plane: Plane, cam2plane, layout, rest_fingertips_cam,
                      home_codes: Mapping[tuple[int, int], str] | None = None) -> np.ndarray:
    """Place the layout so its home row lies under the resting fingertips (scale 1).

    plane: the desk; cam2plane: (4, 4) from make_cam2plane(plane).
    layout: has `keys` (each with `code`, `x`, `y`, `w`, `h` in layout metres).
    rest_fingertips_cam: (2, 5, 3) or (10, 3) metres, camera frame, hand 0 = left, 1 = right,
        thumb..little, NaN rows for fingers not seen; or a dict "left"/"right" -> (5, 3).
    home_codes: (hand, finger) -> the key code that finger rests on; default: the layout's
        `home_keys` if it has them (A S D F / J K L ;, or 4 5 6 + on a numeric pad), else
        HOME_ROW_CODES.
    Returns plane2layout (4, 4): the rigid in-plane motion that best puts each resting home
    fingertip over its key's centre (least squares over the home fingers present), so the left
    index is over KEY_F and the right index over KEY_J.
    """
    C = check_cam2plane(cam2plane)
    if not isinstance(plane, Plane):
        raise ValueError(f"plane must be a Plane, got {type(plane).__name__}")
    if (np.abs(C[2, :3] - plane.normal).max() > DEFAULT_TOLERANCES.plane_agreement_m
            or abs(C[2, 3] - plane.d) > DEFAULT_TOLERANCES.plane_agreement_m):
        raise ValueError("cam2plane does not belong to plane (use make_cam2plane(plane))")
    tips = _rest_tips(rest_fingertips_cam)
    home_codes = _home_codes(layout) if home_codes is None else home_codes
    centres = {k.code: (k.x + k.w / 2.0, k.y + k.h / 2.0) for k in layout.keys}

    # 1. Pairs: the resting tip in the desk's xy, and its home key's centre in the layout's xy.
    desk_xy, key_xy = [], []
    for (hand, finger), code in home_codes.items():
        if code not in centres:
            raise ValueError(f"layout has no key {code} for the home row (pass home_codes for this layout)")
        tip = tips[hand, finger]
        if np.all(np.isfinite(tip)):
            desk_xy.append((C[:3, :3] @ tip + C[:3, 3])[:2])
            key_xy.append(centres[code])
    if len(desk_xy) < 2:
        raise ValueError(f"rest_fingertips_cam: {len(desk_xy)} home-row fingertips are tracked, "
                         "at least 2 are needed to place the layout")
    P, Q = np.array(desk_xy), np.array(key_xy)
    # 2. The layout is mirrored in the desk's xy (its z points into the desk): with
    #    Q' = (qx, -qy) the placement p = o + F q becomes a proper rotation p = o + Rot(a) Q'.
    Qm = Q * [1.0, -1.0]
    # 3. 2D Procrustes without scale: the angle from the centred cross and dot sums.
    Pc, Qc = P - P.mean(axis=0), Qm - Qm.mean(axis=0)
    angle = math.atan2(float(np.sum(Qc[:, 0] * Pc[:, 1] - Qc[:, 1] * Pc[:, 0])),
                       float(np.sum(Qc[:, 0] * Pc[:, 0] + Qc[:, 1] * Pc[:, 1])))
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    # 4. The translation matches the centroids; it is the plane position of the layout origin.
    origin = P.mean(axis=0) - rot @ Qm.mean(axis=0)
    return make_plane2layout(origin, angle, 1.0)


# -- the key plane -----------------------------------------------------------------------------

class KeyPlane:
    """Fingertips in the camera frame -> where they are over the keys.

    cam2plane: (4, 4) rigid, camera -> plane frame. plane2layout: (4, 4) similarity, plane ->
    layout frame. layout: has `keys` and a vectorised `key_index_at(xy (n, 2), snap_m) -> (n,) int`.
    key_snap_m: a fingertip on no key but this near one (metres, layout frame) is over that key:
    a thumb lands a few millimetres in front of the space bar as often as on it, and nothing
    else lies there (6 mm: a third of a key).
    """

    def __init__(self, cam2plane, plane2layout, layout, key_snap_m: float = 0.006):
        self.cam2plane = check_cam2plane(cam2plane)
        self.plane2layout = check_plane2layout(plane2layout)
        if not hasattr(layout, "key_index_at") or not hasattr(layout, "keys"):
            raise ValueError("layout must have `keys` and `key_index_at(xy)` (a vkeyboard.layout.Layout)")
        if not (np.isfinite(key_snap_m) and key_snap_m >= 0):
            raise ValueError(f"key_snap_m must be a distance >= 0 in metres, got {key_snap_m!r}")
        self.layout = layout
        self.key_snap_m = float(key_snap_m)
        self._cam2layout = self.plane2layout @ self.cam2plane

    @property
    def layout2cam(self) -> np.ndarray:
        """(4, 4) layout frame -> camera frame (for drawing the keyboard into an image)."""
        return np.linalg.inv(self._cam2layout)

    @classmethod
    def from_calibration(cls, calibration: Calibration, layout) -> "KeyPlane":
        return cls(calibration.cam2plane, calibration.plane2layout, layout)

    @classmethod
    def from_ground_truth(cls, gt_plane, gt_layout2cam, layout) -> "KeyPlane":
        """From a sequence file's `gt_plane` (4,) and `gt_layout2cam` (4, 4)."""
        cam2plane = make_cam2plane(Plane.from_array(gt_plane))
        return cls(cam2plane, plane2layout_from_layout2cam(cam2plane, gt_layout2cam), layout)

    def touches(self, fingertips_cam: np.ndarray) -> Touch:
        """fingertips_cam: (..., 3) metres, camera frame (NaN rows: not tracked) -> Touch (...)."""
        tips = np.asarray(fingertips_cam, dtype=np.float64)
        if tips.ndim < 1 or tips.shape[-1] != 3:
            raise ValueError(f"fingertips_cam must have shape (..., 3), got {tips.shape}")
        # 1. Height from the plane frame's z, the layout position from the layout frame's xy.
        height = tips @ self.cam2plane[2, :3] + self.cam2plane[2, 3]
        xy = tips @ self._cam2layout[:2, :3].T + self._cam2layout[:2, 3]
        # 2. The key under each tracked fingertip.
        key_index = np.full(height.shape, -1, dtype=np.int64)
        tracked = np.all(np.isfinite(tips), axis=-1)
        if np.any(tracked):
            key_index[tracked] = np.asarray(self.layout.key_index_at(xy[tracked], snap_m=self.key_snap_m),
                                            dtype=np.int64)
        return Touch(xy_layout=xy, height=height, key_index=key_index)


# -- the calibration file ----------------------------------------------------------------------

_FIX = "run the calibration again or fix the file"


def _validate_calibration(calib: Calibration, where: str, tol: CalibrationTolerances) -> None:
    """Raise CalibrationError "<where>: field '<name>': <problem> (<what to do>)" if unusable."""
    def fail(name: str, problem: str) -> CalibrationError:
        return CalibrationError(f"{where}: field '{name}': {problem} ({_FIX})")

    if not isinstance(calib.plane, Plane):
        raise fail("plane", "not a Plane")
    try:
        C = check_cam2plane(calib.cam2plane, tol)
    except ValueError as exc:
        raise fail("cam2plane", str(exc)) from None
    try:
        check_plane2layout(calib.plane2layout, tol)
    except ValueError as exc:
        raise fail("plane2layout", str(exc)) from None
    disagreement = max(float(np.abs(C[2, :3] - calib.plane.normal).max()), abs(C[2, 3] - calib.plane.d))
    if disagreement > tol.plane_agreement_m:
        raise fail("cam2plane", f"does not put the stored plane at height 0 (off by {disagreement:.2g})")
    if not isinstance(calib.layout_name, str) or not calib.layout_name:
        raise fail("layout_name", f"must be a layout name, got {calib.layout_name!r}")
    if not isinstance(calib.created, str):
        raise fail("created", f"must be a date string, got {calib.created!r}")


def _calibration_to_text(calib: Calibration) -> str:
    data = {
        "version": CALIBRATION_VERSION,
        "layout_name": calib.layout_name,
        "created": calib.created,
        "plane": {
            "normal": [float(v) for v in calib.plane.normal],
            "d": float(calib.plane.d),
            "inlier_fraction": float(calib.plane.inlier_fraction),
            "rms_residual_m": float(calib.plane.rms_residual_m),
            "n_inliers": int(calib.plane.n_inliers),
        },
        "cam2plane": np.asarray(calib.cam2plane, dtype=np.float64).tolist(),
        "plane2layout": np.asarray(calib.plane2layout, dtype=np.float64).tolist(),
    }
    header = ("# vkeyboard calibration: the desk plane in the camera frame and the layout's place on it.\n"
              "# cam2plane and plane2layout are 4x4 (metres); plane: n . x + d = 0, n towards the camera.\n")
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def save_calibration(path, calib: Calibration,
                     tol: CalibrationTolerances = DEFAULT_TOLERANCES) -> None:
    """Write the calibration file atomically: a temporary file beside it, then a rename.

    Validated first, so a file that load_calibration would refuse is never written; on any error
    the previous file at `path` is left as it was. Raises CalibrationError (one line).
    """
    path = Path(path)
    _validate_calibration(calib, str(path), tol)
    text = _calibration_to_text(calib)
    tmp_name = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            # The data must be on disk before the rename makes it the calibration.
            os.fsync(f.fileno())
        os.chmod(tmp_name, mode)
        os.replace(tmp_name, path)
        tmp_name = None
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write the calibration file: {exc.strerror or exc} "
                               "(check the directory's permissions and free space)") from None
    finally:
        if tmp_name is not None:
            try:
                os.unlink(tmp_name)
            except OSError:
                pass


def _number_list(value, where: str, name: str, length: int) -> list[float]:
    if (not isinstance(value, list) or len(value) != length
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)):
        raise CalibrationError(f"{where}: field '{name}': expected {length} finite numbers, "
                               f"got {str(value)[:60]} ({_FIX})")
    return [float(v) for v in value]


def _matrix4(data: Mapping, where: str, name: str) -> np.ndarray:
    value = data[name]
    if not (isinstance(value, list) and len(value) == 4 and all(isinstance(r, list) and len(r) == 4 for r in value)):
        raise CalibrationError(f"{where}: field '{name}': not a 4x4 matrix (4 rows of 4 numbers) ({_FIX})")
    return np.array([_number_list(row, where, name, 4) for row in value])


def load_calibration(path, tol: CalibrationTolerances = DEFAULT_TOLERANCES) -> Calibration:
    """Read and validate a calibration file written by save_calibration.

    Raises CalibrationError (a UserError and ValueError) with one line naming the file and the
    field: missing file, broken YAML, missing field, wrong version, not 4x4, not rigid, plane and
    cam2plane disagreeing.
    """
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(f"{where}: calibration file not found (run the calibration, or fix "
                               "calibration.path)") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise CalibrationError(f"{where}: cannot read the calibration file: {reason}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        problem = str(getattr(exc, "problem", None) or "not valid YAML").replace("\n", " ")
        raise CalibrationError(f"{where}{line}: broken YAML in the calibration file: {problem} ({_FIX})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{where}: a calibration file is a mapping with version, plane, cam2plane, "
                               f"plane2layout, layout_name ({_FIX})")
    for name in ("version", "plane", "cam2plane", "plane2layout", "layout_name"):
        if name not in data:
            raise CalibrationError(f"{where}: field '{name}': missing ({_FIX})")
    version = data["version"]
    if version != CALIBRATION_VERSION or isinstance(version, bool):
        raise CalibrationError(f"{where}: field 'version': {version!r} is not supported, this vkeyboard "
                               f"reads version {CALIBRATION_VERSION} (run the calibration again)")
    plane_data = data["plane"]
    if not isinstance(plane_data, dict):
        raise CalibrationError(f"{where}: field 'plane': expected a mapping with normal and d ({_FIX})")
    for name in ("normal", "d"):
        if name not in plane_data:
            raise CalibrationError(f"{where}: field 'plane.{name}': missing ({_FIX})")
    normal = _number_list(plane_data["normal"], where, "plane.normal", 3)
    d = _number_list([plane_data["d"]], where, "plane.d", 1)[0]
    stats = {}
    for name, kind in (("inlier_fraction", float), ("rms_residual_m", float), ("n_inliers", int)):
        value = plane_data.get(name)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CalibrationError(f"{where}: field 'plane.{name}': expected a number, got {value!r} ({_FIX})")
        stats[name] = kind(value)
    try:
        plane = Plane(np.array(normal), d, **stats)
    except ValueError as exc:
        raise CalibrationError(f"{where}: field 'plane': {exc} ({_FIX})") from None
    if abs(np.linalg.norm(normal) - 1.0) > tol.rotation or d <= 0:
        raise CalibrationError(f"{where}: field 'plane': normal must be a unit vector towards the camera "
                               f"(d > 0) ({_FIX})")
    created = data.get("created", "")
    if isinstance(created, datetime):       # an unquoted timestamp in a hand-edited file
        created = created.isoformat()
    calib = Calibration(plane=plane, cam2plane=_matrix4(data, where, "cam2plane"),
                        plane2layout=_matrix4(data, where, "plane2layout"),
                        layout_name=data["layout_name"], created=created if created is not None else "")
    _validate_calibration(calib, where, tol)
    return calib


def calibration_summary(calib: Calibration) -> dict[str, Any]:
    """Figures a person checks after calibrating: camera height, tilt, placement (mm, degrees)."""
    origin, angle, scale = placement_parameters(calib.plane2layout)
    tilt = math.degrees(math.acos(min(1.0, abs(float(calib.plane.normal[2])))))
    return {
        "camera_height_mm": 1000.0 * calib.plane.d,
        "camera_tilt_deg": tilt,
        "plane_rms_mm": 1000.0 * calib.plane.rms_residual_m,
        "inlier_fraction": calib.plane.inlier_fraction,
        "layout_origin_mm": (1000.0 * origin).tolist(),
        "layout_angle_deg": math.degrees(angle),
        "layout_scale": scale,
        "layout_name": calib.layout_name,
    }
