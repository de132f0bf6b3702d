"""What both solvers fit to: one hand's measurements with normals, and the model's visible side.

- `HandData`: the measured points of one hand (camera frame), their surface normals estimated
  from the depth image, and an exact nearest-neighbour index over them.
- `visible_vertices`: the skin vertices the camera can see at a pose: facing the camera and not
  hidden behind other parts of the hand (a coarse z-buffer of the skin's triangles). Only these
  can have a measurement; pairing a hidden fingertip with the surface in front of it would pull
  it to the wrong place.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from scipy.spatial import cKDTree

from . import kernels
from .nearest import MEASUREMENT_CELL_M, PointGrid


def pixels_of(X: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame points -> (n, 2) pixel coordinates (u, v); depths clamped to >= 1 mm
    so points at or behind the camera cannot divide by zero."""
    z = np.maximum(X[:, 2], 1e-3)
    return np.stack([K[0, 0] * X[:, 0] / z + K[0, 2], K[1, 1] * X[:, 1] / z + K[1, 2]], axis=1)


@dataclass
class Silhouette:
    """Where the image shows a hand: the distance (pixels) from each pixel to the nearest hand pixel.

    dist: (h, w) float32 over a window of the image starting at pixel (u0, v0); gu, gv: its
    gradient (pixels per pixel). Outside the window the distance is extrapolated from its border.
    """

    dist: np.ndarray
    gu: np.ndarray
    gv: np.ndarray
    u0: int
    v0: int
    image_size: tuple[int, int] = (0, 0)     # (H, W); beyond the image nothing is known

    @classmethod
    def from_mask(cls, mask: np.ndarray, margin: int = 40, grow_px: int = 2) -> "Silhouette":
        """mask: (H, W) bool, every hand pixel of the frame (all hands: a point hidden behind the
        other hand is not outside the silhouette). grow_px: the mask is grown by this much first,
        because a structured-light sensor loses a band of pixels along a depth edge; without it
        the term would push the model inside the true outline (and shrink the hand)."""
        if grow_px > 0:
            mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=grow_px) > 0
        H, W = mask.shape
        # the hand pixels' bounding box (cv2.boundingRect: np.nonzero's extremes, quicker)
        bu, bv, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask, dtype=bool).view(np.uint8))
        if bw == 0:
            raise ValueError("mask must contain at least one hand pixel")
        u0, u1 = max(bu - margin, 0), min(bu + bw + margin, W)
        v0, v1 = max(bv - margin, 0), min(bv + bh + margin, H)
        win = (~mask[v0:v1, u0:u1]).astype(np.uint8)
        dist = cv2.distanceTransform(win, cv2.DIST_L2, 3)
        gv, gu = np.gradient(dist)
        return cls(dist=dist, gu=gu.astype(np.float32), gv=gv.astype(np.float32), u0=u0, v0=v0,
                   image_size=(H, W))

    def lookup(self, uv: np.ndarray, gradient: bool = True):
        """(n, 2) pixel coordinates -> distance (n,) and gradient (n, 2), pixels (gradient=False:
        the distance alone, and None)."""
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        d = np.empty(len(uv))
        g = np.empty((len(uv), 2)) if gradient else np.empty((0, 2))
        H, W = self.image_size
        kernels.silhouette_lookup(self.dist, self.gu, self.gv, self.u0, self.v0, H, W, uv, gradient, d, g)
        return d, (g if gradient else None)


@dataclass
class Background:
    """The static reference frame: what the camera sees without hands (the desk).

    depth: (H, W) float32 metres, 0 where unknown. threshold_m: preprocessing's background
    difference threshold: a skin point nearer the background than this is cut away with the
    background (a fingertip on the desk), so it can have no measurement and no silhouette.
    """

    depth: np.ndarray
    threshold_m: float

    def __post_init__(self) -> None:
        # Fill the sensor's small holes (speckle dropouts) from their neighbours: a hole would
        # otherwise count as "no desk here" and a fingertip on the desk would look out of place.
        d = np.asarray(self.depth, dtype=np.float32)
        for _ in range(4):
            holes = d <= 0
            if not holes.any():
                break
            grown = cv2.dilate(d, np.ones((3, 3), np.uint8))
            d = np.where(holes, grown, d)
        self.depth = d
        # The image flat in float64 (exactly the float32 values) with a 0 after its last pixel,
        # which stands in for every pixel outside the image: `at` is then one take.
        self._flat = np.append(d.ravel().astype(np.float64), 0.0)

    def at(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) pixel coordinates -> (n,) background depth (0 = unknown or outside the image)."""
        H, W = self.depth.shape
        u = np.rint(uv[:, 0]).astype(np.int64)
        v = np.rint(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        return self._flat.take(np.where(inside, v * W + u, H * W))

    def observable(self, X: np.ndarray, K: np.ndarray, uv: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) camera-frame points -> (n,) bool: far enough in front of the background.
        uv: their pixels_of(X, K), when the caller has them already."""
        bg = self.at(pixels_of(X, K) if uv is None else uv)
        return (bg <= 0) | (X[:, 2] < bg - self.threshold_m)


@dataclass
class HandData:
    """points: (n, 3) float64 camera frame metres; normals: (n, 3) unit, towards the camera;
    silhouette: where the image shows hands (None: no silhouette term); tree and grid: exact
    nearest-neighbour indexes over the points (the grid answers the LM solver's many small queries
    quicker)."""

    points: np.ndarray
    normals: np.ndarray
    silhouette: Silhouette | None = None
    background: Background | None = None
    boundary: np.ndarray | None = None      # (n,) bool: the point lies on the outline of the data
    image_size: tuple[int, int] | None = None   # (H, W) of the depth image the points came from

    @cached_property
    def tree(self) -> cKDTree:
        # (built when first asked for: the LM solver's pairs come from the grid, which needs the
        # tree only for the rare point far from every measurement; sliding-midpoint splits are
        # quicker to build and, on a hand's points, to query too)
        return cKDTree(self.points, balanced_tree=False)

    @cached_property
    def grid(self) -> PointGrid:
        return PointGrid(self.points, cell_m=MEASUREMENT_CELL_M)

    def nearest(self, X: np.ndarray, search_m: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
        """The nearest measurement of each point of X (n, 3), exactly: (dist (n,) metres, idx (n,)).
        The grid answers the points within search_m of the data (a fitted hand's, nearly all of
        them); the tree the rest, whose ring search through empty cells would be the slower."""
        d, j = self.grid.query(X, search_m)
        far = np.flatnonzero(j == len(self.points))
        if len(far):
            d[far], j[far] = self.tree.query(np.asarray(X).take(far, axis=0))
        return d, j

    def in_image(self, X: np.ndarray, K: np.ndarray, margin_px: float = 2.0,
                 uv: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) camera-frame points -> (n,) bool: projecting inside the image (True if unknown).
        uv: their pixels_of(X, K), when the caller has them already.

        A skin point that leaves the picture can have no measurement; pairing it with the
        nearest measurement at the image's edge would drag the hand into the picture.
        """
        if self.image_size is None:
            return np.ones(len(X), dtype=bool)
        H, W = self.image_size
        u, v = (pixels_of(X, K) if uv is None else uv).T
        return (u >= margin_px) & (u <= W - 1 - margin_px) & (v >= margin_px) & (v <= H - 1 - margin_px)

    @classmethod
    def from_points(cls, points: np.ndarray, normals: np.ndarray | None = None) -> "HandData":
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
            raise ValueError(f"points must be (n, 3) with n >= 10, got {points.shape}")
        if normals is None:
            normals = _normals_by_neighbours(points)
        return cls(points=points, normals=normals)

    @classmethod
    def from_depth(cls, points: np.ndarray, pixels: np.ndarray, depth: np.ndarray, K: np.ndarray,
                   silhouette: Silhouette | None = None, background: Background | None = None) -> "HandData":
        """Normals from the filtered depth image around each point's pixel.

        points: (n, 3) camera frame; pixels: (n, 2) int (u, v); depth: (H, W) float32 metres.
        """
        normals = depth_normals(pixels, depth, K, step=3)
        # Outline points: the sensor loses the last pixels before a depth edge, so the nearest
        # measurement to a model point beyond the outline is not its true partner.
        # Two 3 x 3 erosions read 2 pixels around a point: on the points' bounding box grown by
        # that much the eroded image is the whole image's at every point.
        H, W = depth.shape
        u, v = pixels[:, 0], pixels[:, 1]
        u0, v0 = max(int(u.min()) - 2, 0), max(int(v.min()) - 2, 0)
        valid = (depth[v0:min(int(v.max()) + 3, H), u0:min(int(u.max()) + 3, W)] > 0).astype(np.uint8)
        inner = cv2.erode(valid, np.ones((3, 3), np.uint8), iterations=2)
        boundary = inner[v - v0, u - u0] == 0
        bad = ~np.isfinite(normals).all(axis=1)
        if np.any(bad):
            normals[bad] = -points[bad] / np.linalg.norm(points[bad], axis=1, keepdims=True)
        return cls(points=np.asarray(points, float), normals=normals, silhouette=silhouette, background=background,
                   boundary=boundary, image_size=depth.shape)


def depth_normals(pixels: np.ndarray, depth: np.ndarray, K: np.ndarray, step: int = 2) -> np.ndarray:
    """(n, 3) unit normals towards the camera from central differences of the depth image.

    A neighbour with no depth (0) or across a depth jump is replaced by the centre pixel, so edge
    pixels get one-sided differences; where neither side helps the normal is NaN.
    """
    H, W = depth.shape
    u = pixels[:, 0].astype(np.int64)
    v = pixels[:, 1].astype(np.int64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    flat = depth.ravel()
    # Every point and difference as its three coordinate arrays (the same arithmetic as on (n, 3)
    # rows, np.cross and np.linalg.norm included, without their overhead); a neighbour along u
    # shares the centre's v and the other way round, so those are clamped and offset once.
    # (np.minimum / np.maximum and one flat np.take: np.clip and depth[vv, uu], quicker)
    uc = np.minimum(np.maximum(u, 0), W - 1)
    vc = np.minimum(np.maximum(v, 0), H - 1)
    row = vc * W
    du_c, dv_c = uc - cx, vc - cy
    zc = flat.take(row + uc).astype(np.float64)
    c = (du_c * zc / fx, dv_c * zc / fy, zc)
    diffs = []
    for along_u in (True, False):
        ends = []
        for shift in (step, -step):
            if along_u:
                uu = np.minimum(np.maximum(u + shift, 0), W - 1)
                z = flat.take(row + uu).astype(np.float64)
                p = ((uu - cx) * z / fx, dv_c * z / fy, z)
            else:
                vv = np.minimum(np.maximum(v + shift, 0), H - 1)
                z = flat.take(vv * W + uc).astype(np.float64)
                p = (du_c * z / fx, (vv - cy) * z / fy, z)
            ok = (z > 0) & (np.abs(z - zc) < 0.01)
            ends.append([np.where(ok, pk, ck) for pk, ck in zip(p, c)])
        a, b = ends
        diffs.append([ak - bk for ak, bk in zip(a, b)])
    (x0, y0, z0), (x1, y1, z1) = diffs
    nx = y0 * z1 - z0 * y1
    ny = z0 * x1 - x0 * z1
    nz = x0 * y1 - y0 * x1
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    good = norm > 1e-12
    den = np.maximum(norm, 1e-12)
    n = np.empty((len(u), 3))
    for k, comp in enumerate((nx, ny, nz)):
        n[:, k] = np.where(good, comp / den, np.nan)
    flip = np.einsum("ij,ij->i", n, np.stack(c, axis=1)) > 0
    np.negative(n, out=n, where=flip[:, None])      # (n[flip] *= -1, without the gather and scatter)
    return n


def _normals_by_neighbours(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Normals by PCA of the k nearest neighbours (no depth image at hand), towards the camera."""
    tree = cKDTree(points)
    _, nb = tree.query(points, k=min(k, len(points)))
    P = points[nb] - points[nb].mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", P, P)
    _, vec = np.linalg.eigh(C)
    n = vec[:, :, 0]
    flip = np.einsum("ij,ij->i", n, points) > 0
    n[flip] *= -1
    return n


def visible_vertices(V: np.ndarray, N: np.ndarray, K: np.ndarray, faces: np.ndarray, cell_px: float = 2.5,
                     tolerance_m: float = 0.003, min_facing: float = 0.15, max_slope: float = 3.0,
                     with_facing: bool = False):
    """Indices of the vertices the camera sees.

    V: (n, 3) vertices, camera frame; N: (n, 3) their normals; K: (3, 3); faces: (f, 3) the
    skin's triangles (closed, wound outwards).
    1. facing the camera, not at a grazing angle: n . (-x / |x|) > min_facing (camera at the
       origin; grazing surface is where a sensor measures nothing);
    2. not hidden: within tolerance_m of the nearest skin in the same coarse image cell (cell_px
       pixels square; the triangles rasterised at the cells' centres), plus the depth a surface
       tilted by angle a changes by within a cell (min(tan a, max_slope) times its half diagonal).
       The vertices alone would not do as the buffer: they lie several pixels apart, so a
       fingertip curled under its finger showed through the gaps (seen from above, nine in ten
       hidden vertices passed for visible).
    Returns (k,) int; with_facing: also (n,) n . x and (n,) |x| of every vertex (step 1's terms,
    which the LM solver needs again).
    """
    nx = np.einsum("ij,ij->i", N, V)
    dist = np.linalg.norm(V, axis=1)
    seen = np.empty(len(V), dtype=bool)
    kernels.visible_mask_mesh(np.ascontiguousarray(V, dtype=np.float64), _faces64(faces),
                              np.ascontiguousarray(nx, dtype=np.float64), np.ascontiguousarray(dist, dtype=np.float64),
                              float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), float(cell_px),
                              float(tolerance_m), float(min_facing), float(max_slope), seen)
    vis = np.flatnonzero(seen)
    return (vis, nx, dist) if with_facing else vis


def _faces64(faces: np.ndarray) -> np.ndarray:
    """faces as the kernel takes them, (f, 3) contiguous int64 (the model's already are)."""
    if faces.dtype == np.int64 and faces.flags.c_contiguous:
        return faces
    return np.ascontiguousarray(faces, dtype=np.int64)
