"""Point pairs: the nearest measurement to each model sample (paper, section 4.2).

Two matchers behind one protocol (`Matcher.query(samples) -> (idx, dist)`):

- `GridHash`, the paper's method. The measurements are projected pseudo-orthographically onto the
  camera's x-y plane (z is dropped) and binned into square cells holding about 30-50 measurements
  each; the cells act as a hash table. A model sample is projected the same way; its nearest
  neighbour is searched by brute force among the measurements of its own cell only. A sample that
  falls outside the hand region (an empty cell, or outside the grid) is first given the nearest
  boundary cell of the hand region, then searched among that cell's measurements. This is an
  approximation: the true nearest measurement may lie in a neighbouring cell. With
  `GridHashConfig(neighbours=True)` the 3x3 block of cells around the cell is searched instead;
  then the answer is exact whenever the sample lies in an occupied cell and the distance found is
  at most the cell side (anything outside the block is at least that far away in x-y alone).
  The default follows the paper (same cell only).
- `KDTreeMatcher`, scipy's cKDTree: the exact nearest neighbour, the reference.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class GridHashConfig:
    """Parameters of the grid hash.

    target_per_cell: the cell side is chosen from the point density so that an occupied cell
        holds about this many measurements (the paper: 30 to 50).
    cell_size_m: a fixed cell side in metres instead (None = from the density).
    neighbours: search the 3x3 block of cells around the sample's cell (False = the paper: the
        same cell only).
    density_oversampling: the density is estimated on a fine occupancy grid whose cells hold this
        many points on average over the bounding box (small enough that the hand region has no
        spurious holes, large enough to resolve its outline).
    """

    target_per_cell: float = 40.0
    cell_size_m: float | None = None
    neighbours: bool = False
    density_oversampling: float = 4.0

    def __post_init__(self) -> None:
        if not self.target_per_cell > 0:
            raise ValueError(f"GridHashConfig.target_per_cell must be > 0, got {self.target_per_cell!r}")
        if self.cell_size_m is not None and not self.cell_size_m > 0:
            raise ValueError(f"GridHashConfig.cell_size_m must be > 0 or None, got {self.cell_size_m!r}")
        if not self.density_oversampling > 0:
            raise ValueError(
                f"GridHashConfig.density_oversampling must be > 0, got {self.density_oversampling!r}")


@runtime_checkable
class Matcher(Protocol):
    """Nearest measurement to each sample.

    query(samples: (m, 3) float64, camera frame) -> (idx (m,) int64 into the matcher's points,
    dist (m,) float64 metres, the 3D distance to that point).
    """

    def query(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def check_points(name: str, points: np.ndarray, allow_empty: bool = False) -> np.ndarray:
    """points as (n, 3) float64, or ValueError naming the argument (bad shape, empty, not finite)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {points.shape}")
    if not allow_empty and points.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one point, got 0")
    if not np.isfinite(points).all():
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return points


class KDTreeMatcher:
    """Exact nearest neighbours by scipy's cKDTree.

    points: (n, 3) float64, camera frame, metres: the measurements.
    """

    def __init__(self, points: np.ndarray) -> None:
        self.points = check_points("points", points)
        self._tree = cKDTree(self.points)

    def query(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """samples: (m, 3) float64 camera frame -> (idx (m,) int64, dist (m,) float64 metres)."""
        samples = check_points("samples", samples, allow_empty=True)
        dist, idx = self._tree.query(samples, k=1)
        return np.asarray(idx, dtype=np.int64), np.asarray(dist, dtype=np.float64)


class GridHash:
    """The paper's grid hash over the measurements' x-y projection (see the module docstring).

    points: (n, 3) float64, camera frame, metres: the measurements (one hand).
    """

    def __init__(self, points: np.ndarray, cfg: GridHashConfig | None = None) -> None:
        self.cfg = cfg or GridHashConfig()
        self.points = check_points("points", points)
        n = self.points.shape[0]
        # Contiguous coordinate columns: reductions and gathers on them are several times faster
        # than on strided views of the (n, 3) array.
        x = np.ascontiguousarray(self.points[:, 0])
        y = np.ascontiguousarray(self.points[:, 1])

        # 1. The cell side from the density: the area the hand covers in x-y, estimated on a fine
        # occupancy grid, holds n points; a cell of side s then holds n s^2 / area.
        lo = np.array([x.min(), y.min()])
        extent = np.maximum(np.array([x.max(), y.max()]) - lo, 1e-9)
        if self.cfg.cell_size_m is not None:
            side = float(self.cfg.cell_size_m)
        else:
            fine = max(float(np.sqrt(self.cfg.density_oversampling * extent[0] * extent[1] / n)), 1e-9)
            fny = int(extent[1] // fine) + 1
            # x - lo >= 0, so truncation is floor (and much faster than the float // operator).
            fine_flat = ((x - lo[0]) * (1 / fine)).astype(np.int64) * fny + ((y - lo[1]) * (1 / fine)).astype(np.int64)
            occupied = np.zeros((int(extent[0] // fine) + 1) * fny, bool)
            occupied[fine_flat] = True
            area = max(float(np.count_nonzero(occupied)) * fine * fine, 1e-18)
            side = float(np.sqrt(self.cfg.target_per_cell * area / n))
        self.cell_size = side
        self.origin = lo

        # 2. The hash: points sorted by flat cell index (row-major: cell (i, j) -> i * ny + j), with
        # start offsets; the measurements of cell c are sorted[start[c]:start[c + 1]].
        self.shape = (int(extent[0] // side) + 1, int(extent[1] // side) + 1)
        nx, ny = self.shape
        ci = np.minimum(((x - lo[0]) * (1 / side)).astype(np.int64), nx - 1)
        cj = np.minimum(((y - lo[1]) * (1 / side)).astype(np.int64), ny - 1)
        flat = ci * ny + cj
        # Small keys sort by radix sort (linear time) when they fit in 16 bits.
        keys = flat.astype(np.uint16) if nx * ny <= np.iinfo(np.uint16).max else flat
        self._order = np.argsort(keys, kind="stable")
        # float32 copies relative to a local origin (so rounding stays ~1e-8 m), with a sentinel
        # point far away at index n, so padded candidate slots need no mask (their distance is
        # huge); the distance to the chosen point is recomputed in float64.
        self._local = np.array([lo[0], lo[1], float(self.points[:, 2].min())])
        self._cols = []
        for k, col in enumerate((x, y, self.points[:, 2])):
            c32 = np.empty(n + 1, np.float32)
            c32[:n] = col[self._order] - self._local[k]
            c32[n] = 1e9
            self._cols.append(c32)
        self._counts = np.bincount(flat, minlength=nx * ny)
        self._start = np.zeros(nx * ny + 1, np.int64)
        np.cumsum(self._counts, out=self._start[1:])

        # 3. Boundary cells: occupied cells with an empty 4-neighbour (or at the grid's edge); the
        # nearest occupied cell to any point outside the region is one of them.
        occ = (self._counts > 0).reshape(nx, ny)
        pad = np.zeros((nx + 2, ny + 2), bool)
        pad[1:-1, 1:-1] = occ
        interior = occ & pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
        bi, bj = np.nonzero(occ & ~interior)
        self._boundary_flat = bi * ny + bj
        self._boundary_tree = cKDTree(lo + (np.stack([bi, bj], axis=1) + 0.5) * side)

    @property
    def mean_per_cell(self) -> float:
        """The mean number of measurements in an occupied cell."""
        return float(self.points.shape[0] / np.count_nonzero(self._counts))

    def _cells(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The flat cell index of each sample's x-y projection, and whether that cell is occupied."""
        nx, ny = self.shape
        cells = np.floor((samples[:, :2] - self.origin) / self.cell_size).astype(np.int64)
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
        flat = np.where(inside, cells[:, 0] * ny + cells[:, 1], 0)
        return flat, inside & (self._counts[flat] > 0)

    def in_region(self, samples: np.ndarray) -> np.ndarray:
        """(m,) bool: whether each sample ((m, 3) camera frame) projects into an occupied cell,
        i.e. inside the hand region (the others are matched in the nearest boundary cell)."""
        samples = check_points("samples", samples, allow_empty=True)
        return self._cells(samples)[1]

    def query(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """samples: (m, 3) float64 camera frame -> (idx (m,) int64 into points, dist (m,) metres)."""
        samples = check_points("samples", samples, allow_empty=True)
        m = samples.shape[0]
        if m == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        nx, ny = self.shape

        # 1. Project onto x-y and find each sample's cell.
        flat, occupied = self._cells(samples)
        empty = ~occupied

        # 2. Outside the hand region: the nearest boundary cell instead.
        if empty.any():
            _, k = self._boundary_tree.query(samples[empty, :2], k=1)
            flat[empty] = self._boundary_flat[k]

        # 3. Candidate ranges in the sorted points. The cells (i, j-1), (i, j), (i, j+1) are
        # consecutive in the row-major order, so a 3x3 block is three contiguous ranges.
        i, j = flat // ny, flat % ny
        if self.cfg.neighbours:
            rows = i[:, None] + np.array([-1, 0, 1])[None, :]                 # (m, 3)
            row_ok = (rows >= 0) & (rows < nx)
            rows = np.clip(rows, 0, nx - 1)
            j0 = np.maximum(j - 1, 0)[:, None]
            j1 = np.minimum(j + 1, ny - 1)[:, None]
            begin = self._start[rows * ny + j0]
            end = np.where(row_ok, self._start[rows * ny + j1 + 1], begin)
        else:
            begin = self._start[flat][:, None]                                 # (m, 1)
            end = self._start[flat + 1][:, None]

        # 4. Brute force within the ranges, padded to the longest one with the sentinel point.
        n = self.points.shape[0]
        length = end - begin
        offs = np.arange(int(length.max()))
        cand = np.where(offs[None, None, :] < length[:, :, None], begin[:, :, None] + offs, n)
        cand = cand.reshape(m, -1)                                             # (m, r * width)
        s32 = (samples - self._local).astype(np.float32)
        d2 = np.zeros(cand.shape, np.float32)
        for k, col in enumerate(self._cols):
            d = np.take(col, cand)      # 1D gathers of contiguous columns: the fast path
            d -= s32[:, k:k + 1]
            d *= d
            d2 += d
        best = cand[np.arange(m), np.argmin(d2, axis=1)]
        idx = self._order[best]
        dist = np.linalg.norm(self.points[idx] - samples, axis=1)
        return idx.astype(np.int64), dist


def make_matcher(points: np.ndarray, kind: Literal["grid", "kdtree"] = "grid",
                 cfg: GridHashConfig | None = None) -> Matcher:
    """A matcher over points ((n, 3) float64 camera frame): "grid" (the paper) or "kdtree" (exact)."""
    if kind == "grid":
        return GridHash(points, cfg)
    if kind == "kdtree":
        return KDTreeMatcher(points)
    raise ValueError(f"kind must be 'grid' or 'kdtree', got {kind!r}")
