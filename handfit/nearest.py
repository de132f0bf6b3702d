"""Exact nearest neighbours among a fixed set of 3D points, by a uniform grid of cubic cells.

The LM solver pairs a few hundred points with their nearest partner several times per frame: model
vertices with the hand's measurements (an index built once per frame), measurements with the
visible model vertices (an index built once per step). scipy's cKDTree answers the same queries
exactly, but its fixed cost per query call and per point (a tree walk in generic code) was a fifth
of the solver's time; on a hand's surface, whose points fill a thin shell, a grid finds a point's
neighbour in the one to three rings of cells around it, and building it is one counting sort.

The answers are exact, not approximate (unlike the paper's image-plane grid hash in
`correspond`): the rings are searched until no unsearched cell can hold a nearer point, however far
that is. Ties between equally near points go to the lower index.
"""
from __future__ import annotations

import numpy as np

from . import kernels


# Cell edges that suit a hand's points: a neighbour within a ring or two, and a grid small enough
# to stay in the cache. (Measured on the LM's recorded solves, replayed: 7 and 14 mm were 5 %
# quicker than 5 and 10 mm, and 10 and 20 mm no quicker; the answers are the same for any cell.)
MEASUREMENT_CELL_M = 0.007      # a structured-light sensor's measurements: 1-2 mm apart
VERTEX_CELL_M = 0.014           # the model's skin vertices: about 5 mm apart


class PointGrid:
    """points: (n, 3) float64, any frame (metres); cell_m: the cells' edge.

    A good cell holds a handful of points and a query's neighbour lies within a ring or two
    (`MEASUREMENT_CELL_M`, `VERTEX_CELL_M`). The grid is capped at `max_cells` cells per axis
    (larger cells for spread-out points), which bounds its memory and a far query's search.
    """

    max_cells = 64

    def __init__(self, points: np.ndarray, cell_m: float = MEASUREMENT_CELL_M):
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"points must be (n, 3) with n >= 1, got {points.shape}")
        if not cell_m > 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m}")
        lo, hi = np.empty(3), np.empty(3)
        if not kernels.bounds(points, lo, hi):
            raise ValueError("points must be finite (no NaN or inf)")
        self.points = points
        self.cell = float(max(cell_m, float(np.max(hi - lo)) / self.max_cells * (1 + 1e-9)))
        self.lo = lo
        self.dims = tuple(int(d) for d in np.floor((hi - lo) / self.cell).astype(np.int64) + 1)
        nx, ny, nz = self.dims
        self.start = np.empty(nx * ny * nz + 1, dtype=np.int64)
        self.order = np.empty(len(points), dtype=np.int64)
        kernels.grid_build(points, lo, 1.0 / self.cell, nx, ny, nz, self.start, self.order)

    def __len__(self) -> int:
        return len(self.points)

    def query(self, X: np.ndarray, distance_upper_bound: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """X: (m, 3) float64, the points' frame -> (dist (m,) metres, idx (m,) int64) of each row's
        nearest point; none nearer than distance_upper_bound: inf and len(self) (as cKDTree.query)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"X must be (m, 3), got {X.shape}")
        dist = np.empty(len(X))
        idx = np.empty(len(X), dtype=np.int64)
        nx, ny, nz = self.dims
        kernels.grid_query(self.points, self.order, self.start, self.lo, self.cell, nx, ny, nz, X,
                           float(distance_upper_bound), dist, idx)
        return dist, idx
