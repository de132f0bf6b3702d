"""Depth rendering: a vectorised z-buffer triangle rasteriser for a pinhole camera.

Renders any number of triangle meshes plus infinite planes (the desk) into a depth image, with,
per pixel, which mesh (or plane) and which triangle is seen.

Conventions
- Camera frame: x right, y down, z forward (the viewing direction). `world2cam` maps world
  points into it. Depth is the camera z coordinate in metres (not the distance along the ray).
- Pixel convention: pixel (u, v) = (column, row) has its centre at integer coordinates, so a
  camera point (x, y, z) projects to u = fx*x/z + s*y/z + cx, v = fy*y/z + cy, and the top-left
  pixel's centre is (0, 0). A triangle covers a pixel when the pixel centre lies inside it or on
  its edges. Both triangles sharing an edge evaluate it bit-identically (every edge is walked from
  its end with the smaller v), so a closed mesh shows no cracks; the z-buffer resolves the overlap.
- Near plane: a triangle with any vertex nearer than `RenderSettings.near_m` (or behind the
  camera) is DROPPED, not clipped. Hands and desks are 0.2 m and more from the camera, so this only
  matters for meshes touching the camera. Planes are intersected analytically per pixel; only
  their points nearer than `near_m` are left out.
- Depth is perspective-correct: over a triangle 1/z is affine in pixel coordinates (the
  triangle's plane seen through the pinhole), so 1/z is interpolated linearly and inverted per
  pixel, clamped to the triangle's own depth range (thin slivers cannot extrapolate).

Method (vectorised over triangles, rows and pixels; no Python loop over triangles)
1. Transform all vertices into the camera frame and project them.
2. Per triangle: drop it if it crosses the near plane, is degenerate on screen, is culled as a
   back face (optional), or lies outside the image. Sort its corners by v (top, middle, bottom):
   its rows above the middle corner lie between the edges top-bottom and top-middle, the rest
   between top-bottom and middle-bottom (two "trapezoids" per triangle).
3. Scanlines: for every (trapezoid, pixel row) pair, the row's centre line crosses its two edges;
   the pixel centres between the crossings are covered. Only covered pixels are enumerated, so
   there is no per-pixel inside test.
4. Per covered pixel: 1/z interpolated along the span, then depth.
5. z-buffer: one `np.minimum.at` on int64 keys whose high 32 bits are the float32 depth's bit
   pattern (monotonic for positive floats) and whose low 32 bits are the global triangle id: the
   smallest key per pixel carries both the nearest depth and what was hit. The key buffer is a
   per-thread scratch array reused between calls and reset only where it was written (fresh
   memory is expensive: first touches cost about 0.35 ms per MB on the 2-core target machine).
6. Planes: per-pixel ray-plane intersection written straight into the output; covered mesh
   pixels then replace plane pixels that are farther.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RenderSettings:
    """Tolerances of the rasteriser (one place for them).

    near_m: triangles with a vertex nearer than this (camera z, metres) are dropped; plane points
        nearer than this are not drawn.
    edge_eps_px: a pixel centre up to this many pixels outside a triangle's edge still counts as
        covered (closes pinholes at shared vertices, where the two edges' rounding differs).
    min_screen_area_px2: triangles with a smaller projected area (pixels^2) are dropped as
        degenerate (they cover no pixel centre robustly).
    max_pixels_per_batch: upper bound on covered pixels evaluated in one vectorised batch
        (bounds the memory a huge triangle near the camera can take).
    """

    near_m: float = 1e-3
    edge_eps_px: float = 1e-7
    min_screen_area_px2: float = 1e-9
    max_pixels_per_batch: int = 1_000_000


@dataclass
class RenderResult:
    """What the camera sees at each pixel.

    depth: (H, W) float32 metres, camera-frame z; 0 where nothing is hit.
    mesh_id: (H, W) int16: index into `meshes`; len(meshes) + j where plane j is seen; -1 nothing.
    face_id: (H, W) int32: triangle index within its mesh; -1 for planes and for nothing.
    """

    depth: np.ndarray
    mesh_id: np.ndarray
    face_id: np.ndarray


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection of camera-frame points to pixel coordinates.

    points_cam: (n, 3) float, camera frame metres (x right, y down, z forward).
    K: (3, 3) intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
    Returns (n, 2) float64 (u, v), pixel centres at integer coordinates (u = fx*x/z + s*y/z + cx).
    Points with z <= 0 (at or behind the camera) do not project and give NaN.
    """
    K = _check_K(K)
    pts = np.asarray(points_cam, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_cam must have shape (n, 3), got {pts.shape}")
    z = pts[:, 2]
    inv_z = np.full(len(pts), np.nan)
    np.divide(1.0, z, out=inv_z, where=z > 0)
    x = pts[:, 0] * inv_z
    y = pts[:, 1] * inv_z
    uv = np.empty((len(pts), 2))
    uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    uv[:, 1] = K[1, 1] * y + K[1, 2]
    return uv


def render(meshes, K, world2cam, size=(480, 640), planes=(), *,
           cull_backfaces: bool = False, settings: RenderSettings = RenderSettings()) -> RenderResult:
    """Rasterise meshes and planes into depth, mesh id and face id images.

    meshes: sequence of (vertices, faces): vertices (V, 3) float, world frame metres;
        faces (F, 3) int vertex indices.
    K: (3, 3) float pinhole intrinsics (see `project`).
    world2cam: (4, 4) float rigid transform, world frame -> camera frame.
    size: (H, W) image size in pixels.
    planes: sequence of (normal (3,), d), world frame: the points x with normal . x + d = 0;
        infinite, seen from both sides.
    cull_backfaces: skip triangles facing away from the camera. Correct (and faster) only for
        closed, consistently outward-oriented meshes seen from outside; off by default.
    settings: tolerances (RenderSettings).
    Returns a RenderResult: (H, W) depth float32 metres, mesh_id int16, face_id int32.
    """
    return _render(meshes, K, world2cam, size, planes, cull_backfaces, settings, want_ids=True)


def render_depth(meshes, K, world2cam, size=(480, 640), planes=(), *,
                 cull_backfaces: bool = False, settings: RenderSettings = RenderSettings()) -> np.ndarray:
    """The depth image only, (H, W) float32 metres, 0 where nothing is hit (faster than `render`)."""
    return _render(meshes, K, world2cam, size, planes, cull_backfaces, settings, want_ids=False).depth


def _render(meshes, K, world2cam, size, planes, cull_backfaces, settings, want_ids) -> RenderResult:
    K = _check_K(K)
    world2cam = _check_world2cam(world2cam)
    H, W = _check_size(size)
    mesh_list = _check_meshes(meshes)
    plane_list = _check_planes(planes)
    n_meshes = len(mesh_list)
    if n_meshes + len(plane_list) > np.iinfo(np.int16).max:
        raise ValueError(f"meshes and planes: at most {np.iinfo(np.int16).max} in total, "
                         f"got {n_meshes} + {len(plane_list)}")
    face_offsets = np.zeros(n_meshes + 1, dtype=np.int64)
    face_offsets[1:] = np.cumsum([len(f) for _, f in mesh_list])
    n_tri = int(face_offsets[-1])
    if n_tri >= 2**31 - 1:
        raise ValueError(f"meshes: too many triangles in total ({n_tri})")

    # 6a. Planes first, straight into the output: the nearest plane per pixel.
    depth = mesh_id = None
    R, t = world2cam[:3, :3], world2cam[:3, 3]
    for j, (normal, d) in enumerate(plane_list):
        # World plane n.x + d = 0 in the camera frame: n_c = R n, d_c = d - n_c . t.
        n_cam = R @ normal
        z = _plane_depth(n_cam, d - n_cam @ t, K, H, W)
        seen = z >= settings.near_m
        seen &= z < np.inf
        if depth is None:
            np.copyto(z, np.float32(0.0), where=~seen)
            depth = z
            if want_ids:
                mesh_id = np.where(seen, np.int16(n_meshes), np.int16(-1))
        else:
            seen &= (depth == 0) | (z < depth)
            np.copyto(depth, z, where=seen)
            if want_ids:
                np.copyto(mesh_id, np.int16(n_meshes + j), where=seen)
    if depth is None:
        depth = np.zeros((H, W), dtype=np.float32)
        mesh_id = np.full((H, W), -1, dtype=np.int16) if want_ids else None
    face_id = np.full((H, W), -1, dtype=np.int32) if want_ids else None

    # 1-5. Triangles through the z-buffer, then 6b: merged where nearer than the planes.
    if n_tri:
        pixel, key = _rasterise(mesh_list, K, world2cam, H, W, cull_backfaces, settings)
        if len(pixel):
            mesh_depth = (key >> 32).astype(np.int32).view(np.float32)
            flat_depth = depth.reshape(-1)
            current = flat_depth[pixel]
            nearer = (current == 0) | (mesh_depth < current)
            pixel = pixel[nearer]
            flat_depth[pixel] = mesh_depth[nearer]
            if want_ids:
                gid = (key[nearer] & 0xFFFFFFFF).astype(np.intp)
                # Global triangle id -> (mesh, triangle within the mesh), by lookup tables.
                n_faces = np.diff(face_offsets)
                mesh_of_tri = np.repeat(np.arange(n_meshes, dtype=np.int16), n_faces)
                face_of_tri = (np.arange(n_tri) - np.repeat(face_offsets[:-1], n_faces)).astype(np.int32)
                mesh_id.reshape(-1)[pixel] = mesh_of_tri[gid]
                face_id.reshape(-1)[pixel] = face_of_tri[gid]
    return RenderResult(depth=depth, mesh_id=mesh_id, face_id=face_id)


def _plane_depth(n_cam, d_cam, K, H, W) -> np.ndarray:
    """Camera z where each pixel's ray meets the plane n_cam . x + d_cam = 0 (camera frame).

    Returns (H, W) float32 metres; +-inf or NaN where the ray is parallel, negative where the
    plane is behind the camera.
    """
    # The ray through pixel (u, v) is r = (rx, ry, 1) with ry = (v - cy)/fy and
    # rx = (u - cx - s*ry)/fx; the ray point z*r is on the plane when z (n . r) + d = 0, and
    # n . r = A u + B v + C is affine, so it is evaluated by broadcasting a row and a column.
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    A = n_cam[0] / fx
    B = (n_cam[1] - n_cam[0] * s / fx) / fy
    C = n_cam[2] - A * cx - B * cy
    z = np.empty((H, W), dtype=np.float32)
    np.add((A * np.arange(W))[None, :].astype(np.float32),
           (B * np.arange(H) + C)[:, None].astype(np.float32), out=z)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(np.float32(-d_cam), z, out=z)
    return z


# ----------------------------------------------------------------------------------------------
# Rasterisation of the triangles

_scratch = threading.local()


def _key_buffer(n_pixels: int) -> np.ndarray:
    """The per-thread z-buffer, (n_pixels,) int64, all _EMPTY_KEY; callers restore the entries
    they write before returning (or drop the buffer on an error)."""
    buf = getattr(_scratch, "keys", None)
    if buf is None or len(buf) != n_pixels:
        buf = np.full(n_pixels, _EMPTY_KEY, dtype=np.int64)
        _scratch.keys = buf
    return buf


# Larger than every real key: the depth bits of +inf.
_EMPTY_KEY = np.int64(np.array(np.inf, dtype=np.float32).view(np.int32)) << 32


def _rasterise(mesh_list, K, world2cam, H, W, cull_backfaces, settings):
    """Steps 1-5 for all meshes at once.

    Returns pixel (n,) int32 flat pixel indices (row-major, with repeats) and key (n,) int64 the
    resolved z-buffer key there: (float32 depth bits << 32) | global triangle id, triangles
    numbered through the meshes in order.
    """
    # 1. One vertex/face soup in the camera frame.
    R, t = world2cam[:3, :3], world2cam[:3, 3]
    verts_cam, faces_all, v_offset = [], [], 0
    for verts, faces in mesh_list:
        verts_cam.append(verts @ R.T + t)
        faces_all.append(faces + v_offset)
        v_offset += len(verts)
    pts = np.concatenate(verts_cam)            # (V, 3) float64, camera frame metres
    faces = np.concatenate(faces_all)          # (F, 3) int64 into pts
    tri_id = np.arange(len(faces), dtype=np.int64)

    # 2a. Near plane: drop triangles with a vertex too near or behind the camera.
    keep = np.all(pts[faces, 2] >= settings.near_m, axis=1)
    if cull_backfaces:
        # A triangle faces the camera when its outward normal points back toward the camera
        # centre (the origin): n . p0 < 0.
        p0, p1, p2 = pts[faces[:, 0]], pts[faces[:, 1]], pts[faces[:, 2]]
        keep &= np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), p0) < 0
    faces, tri_id = faces[keep], tri_id[keep]

    # 2b. Screen coordinates and 1/z of the corners, sorted by v: columns top, middle, bottom.
    safe_z = np.where(pts[:, 2] > 0, pts[:, 2], 1.0)
    u_v = (K[0, 0] * pts[:, 0] + K[0, 1] * pts[:, 1]) / safe_z + K[0, 2]
    v_v = K[1, 1] * pts[:, 1] / safe_z + K[1, 2]
    faces = _sort_corners_by_v(faces, v_v)
    u = [u_v[faces[:, c]] for c in range(3)]   # 3 x (F,) pixels
    v = [v_v[faces[:, c]] for c in range(3)]
    iz = [1.0 / safe_z[faces[:, c]] for c in range(3)]  # 1/metres

    # 2c. Twice the screen area (degenerate triangles cover no pixel centre robustly) and
    # visibility in the image.
    du1, dv1 = u[1] - u[0], v[1] - v[0]
    du2, dv2 = u[2] - u[0], v[2] - v[0]
    area2 = du1 * dv2 - du2 * dv1
    keep = ((np.abs(area2) > 2.0 * settings.min_screen_area_px2) & (v[2] >= 0) & (v[0] <= H - 1)
            & (np.maximum(np.maximum(u[0], u[1]), u[2]) >= 0)
            & (np.minimum(np.minimum(u[0], u[1]), u[2]) <= W - 1))
    if not np.any(keep):
        return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int64)
    u, v, iz = ([x[keep] for x in arr] for arr in (u, v, iz))
    tri_id, area2 = tri_id[keep], area2[keep]
    du1, dv1, du2, dv2 = du1[keep], dv1[keep], du2[keep], dv2[keep]

    # 4 (per triangle). 1/z is affine on screen, 1/z = iz_c + gu u + gv v; the gradient solves
    # [du1 dv1; du2 dv2] (gu, gv) = (iz1 - iz0, iz2 - iz0), by Cramer's rule.
    diz1, diz2 = iz[1] - iz[0], iz[2] - iz[0]
    grad_u = (diz1 * dv2 - diz2 * dv1) / area2
    grad_v = (du1 * diz2 - du2 * diz1) / area2
    iz_c = iz[0] - grad_u * u[0] - grad_v * v[0]
    iz_lo = np.minimum(np.minimum(iz[0], iz[1]), iz[2]).astype(np.float32)
    iz_hi = np.maximum(np.maximum(iz[0], iz[1]), iz[2]).astype(np.float32)

    # 3a. Edges as (u and v at the lower end, du/dv), walked from the end with the smaller v, so
    # both triangles sharing an edge compute identical crossings. A horizontal edge gets slope
    # 0: it only meets a row through its own ends.
    def edge(a, b):
        dv = v[b] - v[a]
        slope = np.zeros(len(dv))
        np.divide(u[b] - u[a], dv, out=slope, where=dv > 0)
        return u[a], v[a], slope

    # Trapezoid 0 of each triangle: rows with v < v_middle, between the long edge (top-bottom)
    # and top-middle; trapezoid 1: rows with v >= v_middle, between the long edge and
    # middle-bottom. Per-trapezoid arrays are (2F,): all trapezoids 0, then all trapezoids 1.
    def both(x0, x1=None):
        return np.concatenate([x0, x0 if x1 is None else x1])

    first_row = np.maximum(both(np.ceil(v[0]), np.ceil(v[1])), 0).astype(np.int64)
    last_row = np.minimum(both(np.ceil(v[1]) - 1, np.floor(v[2])), H - 1).astype(np.int64)
    n_rows = np.maximum(last_row - first_row + 1, 0)
    edge_a = [both(x) for x in edge(0, 2)]                                # long edge
    edge_b = [both(x0, x1) for x0, x1 in zip(edge(0, 1), edge(1, 2))]      # short edges

    # 3b. One entry per (trapezoid, row); per-trapezoid values are spread by np.repeat.
    def per_row(x):
        return np.repeat(x, n_rows)

    row = np.arange(int(n_rows.sum()), dtype=np.float64)
    row -= per_row((np.cumsum(n_rows) - n_rows - first_row).astype(np.float64))

    # 3c. The row's centre line crosses the two edges; the covered pixel centres lie between.
    x_a, x_b = (per_row(u0) + (row - per_row(v0)) * per_row(slope) for u0, v0, slope in (edge_a, edge_b))
    col_lo = np.minimum(x_a, x_b)
    col_lo -= settings.edge_eps_px
    np.ceil(col_lo, out=col_lo)
    np.maximum(col_lo, 0.0, out=col_lo)
    col_hi = np.maximum(x_a, x_b, out=x_a)
    col_hi += settings.edge_eps_px
    np.floor(col_hi, out=col_hi)
    np.minimum(col_hi, W - 1.0, out=col_hi)
    span_f = np.subtract(col_hi, col_lo, out=col_hi)
    span_f += 1.0
    np.maximum(span_f, 0.0, out=span_f)
    span = span_f.astype(np.int64)             # 0 where the row misses the image or trapezoid

    # 4 (per span). 1/z at the span's first pixel; along the span it changes by gu per pixel.
    trap_grad_u = both(grad_u)
    iz_first = per_row(both(iz_c)) + per_row(trap_grad_u) * col_lo + per_row(both(grad_v)) * row
    start_pixel = (row * W + col_lo).astype(np.int64)
    spans = _Spans(span, start_pixel, iz_first.astype(np.float32),
                   per_row(trap_grad_u.astype(np.float32)), per_row(both(iz_lo)),
                   per_row(both(iz_hi)), per_row(both(tri_id)))

    # 3d + 5. Batches of whole spans, at most max_pixels_per_batch pixels (longer spans alone).
    keys = _key_buffer(H * W)
    try:
        pixels = []
        ends = np.cumsum(span)
        first = 0
        while first < len(span):
            base = ends[first - 1] if first else 0
            stop = max(int(np.searchsorted(ends, base + settings.max_pixels_per_batch, side="right")),
                       first + 1)
            pixels.append(_draw_spans(keys, spans.slice(first, stop)))
            first = stop
        pixel = np.concatenate(pixels) if pixels else np.zeros(0, dtype=np.int32)
        key = keys[pixel]
        keys[pixel] = _EMPTY_KEY               # restore the scratch buffer for the next call
    except BaseException:
        _scratch.keys = None                   # half-written: never reuse it
        raise
    return pixel, key


def _sort_corners_by_v(faces, v_vertex) -> np.ndarray:
    """faces (F, 3) int with each row's corners reordered by increasing v (three compare-swaps)."""
    f = faces.copy()
    for a, b in ((0, 1), (1, 2), (0, 1)):
        swap = v_vertex[f[:, a]] > v_vertex[f[:, b]]
        f[swap, a], f[swap, b] = f[swap, b], f[swap, a]
    return f


@dataclass
class _Spans:
    """Horizontal runs of covered pixels, one per (trapezoid, row); all arrays (m,).

    length: int64 pixels (0 for none); start_pixel: int64 flat index of the first pixel;
    iz_first: float32 1/z (1/metres) there; iz_step: float32 change of 1/z per pixel;
    iz_lo, iz_hi: float32 the triangle's 1/z range; ids: int64 global triangle ids.
    """

    length: np.ndarray
    start_pixel: np.ndarray
    iz_first: np.ndarray
    iz_step: np.ndarray
    iz_lo: np.ndarray
    iz_hi: np.ndarray
    ids: np.ndarray

    def slice(self, first: int, stop: int) -> "_Spans":
        return _Spans(*(x[first:stop] for x in vars(self).values()))


def _draw_spans(keys, spans: _Spans) -> np.ndarray:
    """Steps 4-5 for a batch of spans; returns the (n,) int32 flat pixel indices written.

    keys: (H*W,) int64 z-buffer, updated in place (np.minimum.at).
    """
    length = spans.length
    # Offset of every pixel along its span: 0, 1, ..., length-1 for each span in turn. (int32
    # and float32 per pixel: half the memory traffic; pixel and triangle counts fit.)
    k = np.arange(int(length.sum()), dtype=np.int32)
    k -= np.repeat((np.cumsum(length) - length).astype(np.int32), length)
    pixel = np.repeat(spans.start_pixel.astype(np.int32), length)
    pixel += k
    # 1/z along the span, clamped to the triangle's range (an end may lie up to edge_eps_px
    # outside a sliver whose gradient is huge), then the depth.
    inv_z = np.repeat(spans.iz_step, length)
    inv_z *= k
    inv_z += np.repeat(spans.iz_first, length)
    np.maximum(inv_z, np.repeat(spans.iz_lo, length), out=inv_z)
    np.minimum(inv_z, np.repeat(spans.iz_hi, length), out=inv_z)
    depth = np.divide(np.float32(1.0), inv_z, out=inv_z)
    key = depth.view(np.int32).astype(np.int64)
    key <<= 32
    key |= np.repeat(spans.ids.astype(np.int32), length)
    np.minimum.at(keys, pixel, key)
    return pixel


# ----------------------------------------------------------------------------------------------
# Input validation (messages name the argument)


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a (3, 3) intrinsics matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K must be finite")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: focal lengths fx, fy must be positive, got {K[0, 0]}, {K[1, 1]}")
    if not np.allclose(K[1:, 0], 0) or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError("K must have the pinhole form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return K


def _check_world2cam(world2cam) -> np.ndarray:
    T = np.asarray(world2cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"world2cam must be a (4, 4) transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("world2cam must be finite")
    R = T[:3, :3]
    if (not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6)
            or np.linalg.det(R) < 0):
        raise ValueError("world2cam must be a rigid transform (rotation and translation, last row 0 0 0 1)")
    return T


def _check_size(size) -> tuple[int, int]:
    try:
        H, W = size
    except (TypeError, ValueError):
        raise ValueError(f"size must be (H, W), got {size!r}") from None
    if (not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in (H, W))
            or H <= 0 or W <= 0):
        raise ValueError(f"size must be two positive integers (H, W), got {size!r}")
    if H * W >= 2**31:
        raise ValueError(f"size too large: {size!r}")
    return int(H), int(W)


def _check_meshes(meshes) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for i, mesh in enumerate(meshes):
        try:
            verts, faces = mesh
        except (TypeError, ValueError):
            raise ValueError(f"meshes[{i}] must be a (vertices, faces) pair") from None
        verts = np.asarray(verts, dtype=np.float64)
        faces = np.asarray(faces)
        if verts.ndim != 2 or verts.shape[1] != 3:
            raise ValueError(f"meshes[{i}] vertices must have shape (V, 3), got {verts.shape}")
        if not np.all(np.isfinite(verts)):
            raise ValueError(f"meshes[{i}] vertices must be finite")
        if faces.size == 0:
            faces = faces.reshape(0, 3)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"meshes[{i}] faces must be an integer array of shape (F, 3), "
                             f"got {faces.dtype} {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise ValueError(f"meshes[{i}] faces index vertices outside 0..{len(verts) - 1}")
        out.append((verts, faces.astype(np.int64)))
    return out


def _check_planes(planes) -> list[tuple[np.ndarray, float]]:
    out = []
    for j, plane in enumerate(planes):
        try:
            normal, d = plane
            normal = np.asarray(normal, dtype=np.float64)
            d = float(d)
        except (TypeError, ValueError):
            raise ValueError(f"planes[{j}] must be a (normal (3,), d) pair") from None
        if normal.shape != (3,) or not np.all(np.isfinite(normal)) or not np.isfinite(d):
            raise ValueError(f"planes[{j}] normal must be a finite (3,) vector and d finite")
        length = np.linalg.norm(normal)
        if length < 1e-12:
            raise ValueError(f"planes[{j}] normal must not be zero")
        out.append((normal / length, d / length))
    return out
