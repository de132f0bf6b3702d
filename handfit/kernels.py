"""Compiled inner loops (numba) of the model and the LM solver's iterations.

Each of these runs several times per LM iteration, on a few hundred to a thousand rows. Written
with numpy, each was a dozen array operations whose fixed cost (a few microseconds apiece) outweighed
the arithmetic; as one compiled loop each does its arithmetic once, without temporaries. The
numpy-level functions that call them (`HandModel._skin`, `mesh.vertex_normals`, ...) keep their
signatures and validation; these take trusted, contiguous arrays and write into `out` arrays.

Compiled on first use and cached on disk (numba's `cache=True`: next to this file, or in
$NUMBA_CACHE_DIR), so only the first process after an install pays for the compilation (a few
seconds). numba needs memory it may write and then execute; where a W^X policy forbids that
(systemd's MemoryDenyWriteExecute=yes) importing this module raises a PermissionError that says so.

Units as everywhere in handfit: metres, camera or world frame as the caller's arrays are.
"""
from __future__ import annotations

import numpy as np

try:
    import numba as nb
except OSError as exc:      # llvmlite's start-up check: the process may not make memory executable
    raise PermissionError(
        f"handfit's compiled fitter (numba) cannot run here: {exc.strerror or exc}; allow this process "
        "executable memory (for a systemd unit: MemoryDenyWriteExecute=no)") from None

# error_model="numpy": a division by zero gives inf/nan as numpy does, with no exception check
# in the loop; cache=True: compiled once per install, not per process.
_jit = nb.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _blend(G34, bone_index, bone_weight, v, x, y, z, translate):
    """sum_k w_k G_k [x, y, z, translate] over vertex v's bones (translate 1: a point, 0: a
    direction, which only the rotations carry)."""
    ox = oy = oz = 0.0
    for k in range(bone_index.shape[1]):
        w = bone_weight[v, k]
        if w == 0.0:
            continue
        g = G34[bone_index[v, k]]
        ox += w * (g[0, 0] * x + g[0, 1] * y + g[0, 2] * z + g[0, 3] * translate)
        oy += w * (g[1, 0] * x + g[1, 1] * y + g[1, 2] * z + g[1, 3] * translate)
        oz += w * (g[2, 0] * x + g[2, 1] * y + g[2, 2] * z + g[2, 3] * translate)
    return ox, oy, oz


@_jit
def skin(G34, bone_index, bone_weight, rest, idx, out):
    """Linear blend skinning (eq. 1) of the rest vertices idx.

    G34: (B, 3, 4) each bone's M_i M_i0^-1, top three rows; bone_index, bone_weight: (V, 4);
    rest: (V, 3) rest positions; idx: (n,) vertices. out: (n, 3), written:
    sum_k w_k G_k [v0; 1].
    """
    for r in range(idx.shape[0]):
        v = idx[r]
        out[r, 0], out[r, 1], out[r, 2] = _blend(G34, bone_index, bone_weight, v, rest[v, 0], rest[v, 1],
                                                 rest[v, 2], 1.0)


@_jit
def skin_directions(G34, bone_index, bone_weight, D, idx, out):
    """Rest-frame directions D (V, 3) carried along by the skinning at the vertices idx: the
    rotation parts only, sum_k w_k R_k d (how a skinned point moves when its rest point moves by
    d). out: (n, 3), written; other arguments as `skin`."""
    for r in range(idx.shape[0]):
        v = idx[r]
        out[r, 0], out[r, 1], out[r, 2] = _blend(G34, bone_index, bone_weight, v, D[v, 0], D[v, 1], D[v, 2], 0.0)


@_jit
def fill_jacobian(G34, bone_index, bone_weight, rest, moves, axes, origins, idx, scale, J):
    """The model Jacobian (eq. 5) at the vertices idx, into J.

    G34: (B, 3, 4); bone_index, bone_weight: (V, 4); rest: (V, 3); moves: (B, 30) 1.0 where the
    bone moves with the DOF, else 0.0; axes, origins: (30, 3) world axis and a point on it per
    DOF; idx: (n,) vertices; scale: factor of the revolute columns (the hand scaled about its
    wrist: 1.0 for the plain model).
    J: (n, 3, >=30) float64, columns 0-29 written:
    1. x_k = G_k [v0; 1] for the vertex's four bones;
    2. per DOF j, D_kj = w_k moves[bone k, j] and W_j = sum_k D_kj, the weight of the vertex's
       bones that move with it;
    3. translations (DOFs 0-2): W_j omega_j;
    4. rotations: omega_j x (S_j - W_j o_j), S_j = sum_k D_kj x_k.
    (The bone table, 20 x 30, rather than D per vertex: the loop then reads a few hundred bytes
    per vertex instead of a kilobyte, and a frame's Jacobians stay in the cache.)
    """
    nb_ = bone_index.shape[1]
    xk = np.empty((nb_, 3))
    D = np.empty(nb_)
    for r in range(idx.shape[0]):
        v = idx[r]
        x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
        for k in range(nb_):            # 1.
            g = G34[bone_index[v, k]]
            xk[k, 0] = g[0, 0] * x + g[0, 1] * y + g[0, 2] * z + g[0, 3]
            xk[k, 1] = g[1, 0] * x + g[1, 1] * y + g[1, 2] * z + g[1, 3]
            xk[k, 2] = g[2, 0] * x + g[2, 1] * y + g[2, 2] * z + g[2, 3]
        for j in range(moves.shape[1]):
            w = 0.0                     # 2.
            for k in range(nb_):
                D[k] = bone_weight[v, k] * moves[bone_index[v, k], j]
                w += D[k]
            if j < 3:                   # 3.
                J[r, 0, j] = w * axes[j, 0]
                J[r, 1, j] = w * axes[j, 1]
                J[r, 2, j] = w * axes[j, 2]
                continue
            if w == 0.0:
                J[r, 0, j] = 0.0
                J[r, 1, j] = 0.0
                J[r, 2, j] = 0.0
                continue
            sx = sy = sz = 0.0          # 4.
            for k in range(nb_):
                sx += D[k] * xk[k, 0]
                sy += D[k] * xk[k, 1]
                sz += D[k] * xk[k, 2]
            rx = sx - w * origins[j, 0]
            ry = sy - w * origins[j, 1]
            rz = sz - w * origins[j, 2]
            ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
            J[r, 0, j] = scale * (ay * rz - az * ry)
            J[r, 1, j] = scale * (az * rx - ax * rz)
            J[r, 2, j] = scale * (ax * ry - ay * rx)


@_jit
def vertex_normals(V, faces, out):
    """Area-weighted unit vertex normals. V: (n, 3); faces: (F, 3) counter-clockwise outside;
    out: (n, 3), written."""
    out[:] = 0.0
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1x, e1y, e1z = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
        e2x, e2y, e2z = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
        nx = e1y * e2z - e1z * e2y          # twice the area long: area weighting for free
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        for i in (a, b, c):
            out[i, 0] += nx
            out[i, 1] += ny
            out[i, 2] += nz
    for i in range(out.shape[0]):
        length = max(np.sqrt(out[i, 0] ** 2 + out[i, 1] ** 2 + out[i, 2] ** 2), 1e-12)
        out[i, 0] /= length
        out[i, 1] /= length
        out[i, 2] /= length


@_jit
def nearest_facets(points, vertex, V, faces, incident, face_out, normal_out, dist_out):
    """For points (n, 3) each paired with a mesh vertex (n,): the facet around that vertex whose
    centroid is nearest the point (the facet the point lies on, for a point near a flat-shaded
    surface), its unit normal, and the point's distance to it.

    V: (nv, 3); faces: (F, 3); incident: (nv, deg) faces around each vertex, padded with -1.
    face_out: (n,) int64; normal_out: (n, 3); dist_out: (n,), written. The distance is that of
    the point's projection onto the facet's plane with its barycentric coordinates clipped to the
    triangle: exact inside it, a little long near a corner.
    """
    for r in range(points.shape[0]):
        px, py, pz = points[r, 0], points[r, 1], points[r, 2]
        best, best_d = -1, np.inf
        for s in range(incident.shape[1]):
            f = incident[vertex[r], s]
            if f < 0:
                break
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            dx = (V[a, 0] + V[b, 0] + V[c, 0]) / 3.0 - px
            dy = (V[a, 1] + V[b, 1] + V[c, 1]) / 3.0 - py
            dz = (V[a, 2] + V[b, 2] + V[c, 2]) / 3.0 - pz
            d = dx * dx + dy * dy + dz * dz
            if d < best_d:
                best, best_d = f, d
        face_out[r] = best
        a, b, c = faces[best, 0], faces[best, 1], faces[best, 2]
        ax, ay, az = V[a, 0], V[a, 1], V[a, 2]
        e1x, e1y, e1z = V[b, 0] - ax, V[b, 1] - ay, V[b, 2] - az
        e2x, e2y, e2z = V[c, 0] - ax, V[c, 1] - ay, V[c, 2] - az
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        length = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        normal_out[r, 0], normal_out[r, 1], normal_out[r, 2] = nx / length, ny / length, nz / length
        wx, wy, wz = px - ax, py - ay, pz - az
        d11 = e1x * e1x + e1y * e1y + e1z * e1z
        d12 = e1x * e2x + e1y * e2y + e1z * e2z
        d22 = e2x * e2x + e2y * e2y + e2z * e2z
        w1 = wx * e1x + wy * e1y + wz * e1z
        w2 = wx * e2x + wy * e2y + wz * e2z
        det = max(d11 * d22 - d12 * d12, 1e-30)
        s_ = min(max((d22 * w1 - d12 * w2) / det, 0.0), 1.0)
        t_ = min(max((d11 * w2 - d12 * w1) / det, 0.0), 1.0)
        if s_ + t_ > 1.0:
            total = s_ + t_
            s_, t_ = s_ / total, t_ / total
        ox = wx - s_ * e1x - t_ * e2x
        oy = wy - s_ * e1y - t_ * e2y
        oz = wz - s_ * e1z - t_ * e2z
        dist_out[r] = np.sqrt(ox * ox + oy * oy + oz * oz)


@_jit
def _silhouette_at(dist, gu, gv, u0, v0, H, W, uu, vv):
    """`silhouette_lookup` at one pixel position (uu, vv): (distance, d/du, d/dv)."""
    if H > 0 and W > 0 and (uu < 0 or uu > W - 1 or vv < 0 or vv > H - 1):
        return 0.0, 0.0, 0.0
    h, w = dist.shape
    u = uu - u0
    v = vv - v0
    ui = min(max(int(np.rint(u)), 0), w - 1)
    vi = min(max(int(np.rint(v)), 0), h - 1)
    d = np.float64(dist[vi, ui])
    gx = np.float64(gu[vi, ui])
    gy = np.float64(gv[vi, ui])
    du = max(max(-u, u - (w - 1)), 0.0)
    dv = max(max(-v, v - (h - 1)), 0.0)
    if du > 0 or dv > 0:
        d += np.sqrt(du * du + dv * dv)
        gx = np.sign(u - (w - 1) / 2) if du > 0 else 0.0
        gy = np.sign(v - (h - 1) / 2) if dv > 0 else 0.0
    return d, gx, gy


@_jit
def silhouette_lookup(dist, gu, gv, u0, v0, H, W, uv, gradient, d_out, g_out):
    """The silhouette's distance (pixels) to the nearest hand pixel at pixel coordinates uv.

    dist, gu, gv: (h, w) float32 over the window starting at (u0, v0); H, W: the image size (0:
    unknown); uv: (n, 2). d_out: (n,); g_out: (n, 2), written when gradient. Outside the window
    the distance grows by the distance to the window (the gradient points outwards); beyond the
    image's border it is 0 (the camera saw nothing there either way).
    """
    for i in range(uv.shape[0]):
        d, gx, gy = _silhouette_at(dist, gu, gv, u0, v0, H, W, uv[i, 0], uv[i, 1])
        d_out[i] = d
        if gradient:
            g_out[i, 0] = gx
            g_out[i, 1] = gy


@_jit
def _background_at(flat, H, W, uu, vv):
    """The background depth at pixel position (uu, vv), 0 where unknown or outside the image.
    flat: (H*W + 1,) the image's rows, then a 0."""
    u = np.int64(np.rint(uu))
    v = np.int64(np.rint(vv))
    if u < 0 or u >= W or v < 0 or v >= H:
        return flat[H * W]
    return flat[v * W + u]


@_jit
def outside_terms(X, fx, fy, cx, cy, has_sil, dist, gu, gv, u0, v0, H, W, has_bg, bg_flat, bg_H, bg_W,
                  bg_threshold, desk_tolerance, sigma, huber, weight, rows, keep, dirs, r_out):
    """Residuals (metres) of the LM solver's silhouette and desk terms for skin points X (n, 3),
    camera frame, and their cost.

    - silhouette (has_sil; dist, gu, gv, u0, v0, H, W as `silhouette_lookup`): a point projecting
      off the hands' pixels, and not so near the desk that preprocessing would have cut it away
      (within bg_threshold of the background), costs its image distance to the nearest hand
      pixel in metres at its depth; dirs: d(r)/dx through the projection;
    - desk (has_bg; bg_flat, bg_H, bg_W as `_background_at`): a point more than desk_tolerance
      behind the background surface costs that depth; dirs: +z.
    The cost is 0.5 sum huber(r / sigma) weight (r / sigma)^2. rows: also write keep (k,) the
    points' indices (silhouette rows first, then desk rows), dirs (k, 3) and r_out (k,), into
    arrays of 2n rows. Returns (k, cost).
    """
    n = X.shape[0]
    k = 0
    cost = 0.0
    for stage in range(2):
        if (stage == 0 and not has_sil) or (stage == 1 and not has_bg):
            continue
        for i in range(n):
            x, y, z = X[i, 0], X[i, 1], X[i, 2]
            zc = max(z, 1e-3)                # as pixels_of: a point behind the camera stays finite
            uu = fx * x / zc + cx
            vv = fy * y / zc + cy
            bgz = _background_at(bg_flat, bg_H, bg_W, uu, vv) if has_bg else 0.0
            if stage == 0:
                if has_bg and bgz > 0 and z > bgz - bg_threshold:
                    continue
                d, gx, gy = _silhouette_at(dist, gu, gv, u0, v0, H, W, uu, vv)
                if not d > 0.5:
                    continue
                px2m = zc / fx
                r = d * px2m
                if rows:
                    dirs[k, 0] = gx * (fx / zc) * px2m
                    dirs[k, 1] = gy * (fy / zc) * px2m
                    dirs[k, 2] = (gx * (-fx * x / zc ** 2) + gy * (-fy * y / zc ** 2)) * px2m
            else:
                if not (bgz > 0 and z > bgz + desk_tolerance):
                    continue
                r = z - bgz - desk_tolerance
                if rows:
                    dirs[k, 0] = 0.0
                    dirs[k, 1] = 0.0
                    dirs[k, 2] = 1.0
            rn = r / sigma
            a = abs(rn)
            w = 1.0 if a <= huber else huber / max(a, 1e-12)
            cost += 0.5 * w * weight * rn * rn
            if rows:
                keep[k] = i
                r_out[k] = r
            k += 1
    return k, cost


@_jit
def visible_mask_mesh(V, faces, nx, dist, fx, fy, cx, cy, cell_px, tolerance_m, min_facing, max_slope, out):
    """Which vertices the camera sees: facing it (n . x < -min_facing |x|), in front of it, and
    not behind the skin's nearest triangle in their coarse image cell (cell_px pixels square).
    The buffer is filled by rasterising the triangles at the cells' centres, not by the vertices
    alone: a surface's vertices lie a few pixels apart, farther than a cell, so a vertex-only
    buffer has holes through which hidden skin shows (a fingertip curled under its own finger,
    seen from above).

    V: (n, 3) camera frame; faces: (f, 3) int64; nx: (n,) n . x; dist: (n,) |x|; max_slope: the
    cap on tan(viewing angle) in the tolerance a sloped surface gets, since its depth changes
    within a cell: a vertex is seen when z <= zmin + tolerance_m + min(tan, max_slope) * r,
    r the cell's half diagonal in metres at the vertex. out: (n,) bool, written.
    """
    n = V.shape[0]
    gu = np.empty(n)
    gv = np.empty(n)
    front = np.empty(n, dtype=np.bool_)
    u_min = v_min = np.inf
    u_max = v_max = -np.inf
    inv = 1.0 / cell_px
    for i in range(n):
        z = V[i, 2]
        front[i] = z > 1e-3
        if front[i]:
            gu[i] = (fx * V[i, 0] / z + cx) * inv
            gv[i] = (fy * V[i, 1] / z + cy) * inv
            u_min, u_max = min(u_min, gu[i]), max(u_max, gu[i])
            v_min, v_max = min(v_min, gv[i]), max(v_max, gv[i])
        out[i] = front[i] and nx[i] < -min_facing * dist[i]
    if u_max < u_min:
        return
    cu0 = np.int64(np.floor(u_min))
    cv0 = np.int64(np.floor(v_min))
    wid = np.int64(np.floor(u_max)) - cu0 + 1
    hei = np.int64(np.floor(v_max)) - cv0 + 1
    zmin = np.full(wid * hei, np.inf)
    # 1. every vertex in its own cell (a triangle smaller than a cell covers no centre)
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        if front[i]:
            k = (np.int64(np.floor(gv[i])) - cv0) * wid + np.int64(np.floor(gu[i])) - cu0
            cell[i] = k
            zmin[k] = min(zmin[k], V[i, 2])
    # 2. every triangle that faces the camera, at the cell centres it covers, its depth
    #    interpolated on the image. (The skin is closed and its faces wind outwards, so a face
    #    turned away is never the nearest surface: projected, it winds the other way, area >= 0.)
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if not (front[a] and front[b] and front[c]):
            continue
        ua, va, ub, vb, uc, vc = gu[a], gv[a], gu[b], gv[b], gu[c], gv[c]
        area = (ub - ua) * (vc - va) - (uc - ua) * (vb - va)
        if area > -1e-12:
            continue
        i0 = max(np.int64(np.ceil(min(ua, ub, uc) - 0.5)), cu0)
        i1 = min(np.int64(np.floor(max(ua, ub, uc) - 0.5)), cu0 + wid - 1)
        j0 = max(np.int64(np.ceil(min(va, vb, vc) - 0.5)), cv0)
        j1 = min(np.int64(np.floor(max(va, vb, vc) - 0.5)), cv0 + hei - 1)
        if i1 < i0 or j1 < j0:
            continue
        ia = 1.0 / area
        # barycentric weights as linear functions of the centre (x, y): w = wx * x + wy * y + w_
        w0x, w0y = (vb - vc) * ia, (uc - ub) * ia
        w0_ = (ub * vc - uc * vb) * ia
        w1x, w1y = (vc - va) * ia, (ua - uc) * ia
        w1_ = (uc * va - ua * vc) * ia
        za, zb, zc = V[a, 2], V[b, 2], V[c, 2]
        for j in range(j0, j1 + 1):
            y = j + 0.5
            row = (j - cv0) * wid - cu0
            for i in range(i0, i1 + 1):
                x = i + 0.5
                w0 = w0x * x + w0y * y + w0_
                w1 = w1x * x + w1y * y + w1_
                w2 = 1.0 - w0 - w1
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    zf = w0 * za + w1 * zb + w2 * zc
                    if zf < zmin[row + i]:
                        zmin[row + i] = zf
    # 3. the test, with the slack a sloped surface needs
    half_diag = 0.7072 * cell_px
    for i in range(n):
        if out[i]:
            cosv = -nx[i] / dist[i]
            slope = max_slope
            if cosv > 0.0:
                slope = min(np.sqrt(max(1.0 - cosv * cosv, 0.0)) / cosv, max_slope)
            r = half_diag * V[i, 2] / fx
            out[i] = V[i, 2] <= zmin[cell[i]] + tolerance_m + slope * r


@_jit
def _matmul4(A, B, out):
    """out = A @ B for (4, 4) matrices (out must not alias A or B)."""
    for i in range(4):
        for j in range(4):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]


@_jit
def forward_kinematics(q, dof_of_joint, theta0, d0, a, cos_alpha, sin_alpha, is_rev, palm_mount, n_palm,
                       palm_tool, mounts, step_t, finger_dof, finger_bone, finger_point, sign,
                       bones, axes, origins, points):
    """Forward kinematics of the D-H skeleton (eq. 2 per joint, eq. 3 per chain) at pose q (30,).

    The joints are numbered chain by chain, the palm's n_palm first. dof_of_joint, theta0, d0, a,
    cos_alpha, sin_alpha, is_rev: (nj,) per joint; palm_mount: (4, 4) the palm chain's frame 0;
    palm_tool: (4, 4) palm frame -> the palm's base frame (mirror included); mounts: (5, 4, 4) each
    finger chain's frame 0 in the palm's base frame; step_t: (steps, 5) the joint that step j of
    chain c multiplies by, nj for the identity; finger_dof / finger_bone: (3, m) rows (index,
    frame, chain): DOF (or bone) index <- that chain's frame; finger_point: (2, m) (frame, chain)
    of joint centres 1..; sign: -1 for a mirrored (left) hand, whose frames turn rotations the
    other way. Written: bones (20, 4, 4) bone2world, axes and origins (30, 3) per DOF, points
    (m + 1, 3) the wrist then the named joint centres.
    """
    nj = dof_of_joint.shape[0]
    T = np.zeros((nj + 1, 4, 4))
    for k in range(nj):                 # 1. every joint's D-H transform
        qj = q[dof_of_joint[k]]
        theta = theta0[k] + qj if is_rev[k] else theta0[k]
        d = d0[k] if is_rev[k] else d0[k] + qj
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = cos_alpha[k], sin_alpha[k]
        T[k, 0, 0], T[k, 0, 1], T[k, 0, 2], T[k, 0, 3] = ct, -st * ca, st * sa, a[k] * ct
        T[k, 1, 0], T[k, 1, 1], T[k, 1, 2], T[k, 1, 3] = st, ct * ca, -ct * sa, a[k] * st
        T[k, 2, 1], T[k, 2, 2], T[k, 2, 3] = sa, ca, d
        T[k, 3, 3] = 1.0
    for i in range(4):
        T[nj, i, i] = 1.0
    # 2. the palm chain in the world, then the palm's base frame.
    F = palm_mount.copy()
    tmp = np.empty((4, 4))
    for k in range(n_palm):
        dof = dof_of_joint[k]
        for i in range(3):
            axes[dof, i] = F[i, 2]
            origins[dof, i] = F[i, 3]
        _matmul4(F, T[k], tmp)
        F[:] = tmp
    palm2world = np.empty((4, 4))
    _matmul4(F, palm_tool, palm2world)
    bones[0] = palm2world
    # 3. the finger chains from the palm's base frame: frames[k, c] is chain c's D-H frame k.
    n_steps, n_chains = step_t.shape
    frames = np.empty((n_steps + 1, n_chains, 4, 4))
    for c in range(n_chains):
        _matmul4(palm2world, mounts[c], frames[0, c])
        for j in range(n_steps):
            _matmul4(frames[j, c], T[step_t[j, c]], frames[j + 1, c])
    for r in range(finger_dof.shape[1]):
        dof, k, c = finger_dof[0, r], finger_dof[1, r], finger_dof[2, r]
        for i in range(3):
            axes[dof, i] = sign * frames[k, c, i, 2]
            origins[dof, i] = frames[k, c, i, 3]
    for r in range(finger_bone.shape[1]):
        bones[finger_bone[0, r]] = frames[finger_bone[1, r], finger_bone[2, r]]
    for i in range(3):
        points[0, i] = palm2world[i, 3]
    for r in range(finger_point.shape[1]):
        k, c = finger_point[0, r], finger_point[1, r]
        for i in range(3):
            points[r + 1, i] = frames[k, c, i, 3]


@_jit
def bounds(points, lo, hi):
    """Written: lo, hi (3,) the per-axis minimum and maximum of points (n, 3), n >= 1. Returns
    False if a coordinate is not finite."""
    for a in range(3):
        lo[a] = hi[a] = points[0, a]
    finite = True
    for i in range(points.shape[0]):
        for a in range(3):
            x = points[i, a]
            if not np.isfinite(x):
                finite = False
            if x < lo[a]:
                lo[a] = x
            if x > hi[a]:
                hi[a] = x
    return finite


@_jit
def grid_build(points, lo, inv_cell, nx, ny, nz, start, order):
    """A counting sort of points (n, 3) into a uniform grid of nx * ny * nz cells (cell c =
    (ix ny + iy) nz + iz, ix = floor((x - lo) inv_cell), clamped into the grid).
    Written: start (nx ny nz + 1,): cell c holds order[start[c]:start[c + 1]]; order (n,)."""
    n = points.shape[0]
    cell = np.empty(n, np.int64)
    start[:] = 0
    for i in range(n):
        ix = min(max(int(np.floor((points[i, 0] - lo[0]) * inv_cell)), 0), nx - 1)
        iy = min(max(int(np.floor((points[i, 1] - lo[1]) * inv_cell)), 0), ny - 1)
        iz = min(max(int(np.floor((points[i, 2] - lo[2]) * inv_cell)), 0), nz - 1)
        c = (ix * ny + iy) * nz + iz
        cell[i] = c
        start[c + 1] += 1
    for c in range(nx * ny * nz):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    for i in range(n):          # in index order within each cell
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1


@_jit
def _scan_cell(points, order, start, c, x, y, z, best, bi):
    n = points.shape[0]
    for j in range(start[c], start[c + 1]):
        p = order[j]
        dx = x - points[p, 0]
        dy = y - points[p, 1]
        dz = z - points[p, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best or (d2 == best and p < bi < n):
            best, bi = d2, p
    return best, bi


@_jit
def _gap(f, i):
    """How far (in cells) grid coordinate f lies outside cell i's extent [i, i + 1]."""
    if f < i:
        return i - f
    if f > i + 1:
        return f - (i + 1)
    return 0.0


@_jit
def grid_query(points, order, start, lo, cell, nx, ny, nz, X, bound, dist, idx):
    """Exact nearest neighbour of each row of X (m, 3) among points, by `grid_build`'s grid:
    the cells around X's cell ring by ring (ring k: Chebyshev distance k in cells), until no
    unsearched cell can hold a nearer point. Ties go to the lower index. Written: dist (m,) and
    idx (m,); none within bound: inf and n (as scipy's cKDTree.query)."""
    n = points.shape[0]
    for r in range(X.shape[0]):
        x, y, z = X[r, 0], X[r, 1], X[r, 2]
        fx, fy, fz = (x - lo[0]) / cell, (y - lo[1]) / cell, (z - lo[2]) / cell
        cx, cy, cz = int(np.floor(fx)), int(np.floor(fy)), int(np.floor(fz))
        best, bi = bound * bound, n
        # the first ring that reaches the grid, and the one that covers it all
        k0 = max(0, cx - (nx - 1), -cx, cy - (ny - 1), -cy, cz - (nz - 1), -cz)
        k1 = max(cx, nx - 1 - cx, cy, ny - 1 - cy, cz, nz - 1 - cz)
        for k in range(k0, k1 + 1):
            if k > 0:
                # every point of ring k or beyond is at least this far away, along some axis
                lb = min(cx + k - fx, fx - cx + k - 1, cy + k - fy, fy - cy + k - 1,
                         cz + k - fz, fz - cz + k - 1) * cell
                if lb * lb > best:
                    break
            for ix in range(max(cx - k, 0), min(cx + k, nx - 1) + 1):
                edge_x = ix == cx - k or ix == cx + k
                gx = _gap(fx, ix) * cell
                gx *= gx
                if gx > best:           # (a cell's box further than the best so far: skipped)
                    continue
                for iy in range(max(cy - k, 0), min(cy + k, ny - 1) + 1):
                    gy = _gap(fy, iy) * cell
                    gy = gx + gy * gy
                    if gy > best:
                        continue
                    base = (ix * ny + iy) * nz
                    if edge_x or iy == cy - k or iy == cy + k:
                        for iz in range(max(cz - k, 0), min(cz + k, nz - 1) + 1):
                            gz = _gap(fz, iz) * cell
                            if gy + gz * gz <= best:
                                best, bi = _scan_cell(points, order, start, base + iz, x, y, z, best, bi)
                    else:
                        for iz in (cz - k, cz + k):
                            if 0 <= iz < nz and (k > 0 or iz == cz - k):
                                gz = _gap(fz, iz) * cell
                                if gy + gz * gz <= best:
                                    best, bi = _scan_cell(points, order, start, base + iz, x, y, z, best, bi)
        if bi == n:
            dist[r], idx[r] = np.inf, n
        else:
            dist[r], idx[r] = np.sqrt(best), bi


@_jit
def prior_terms(q, q_prev, has_prev, temporal_w, twist, twist_sigma, dip, pip, dip_ratio, dip_sigma,
                joints, coll_a, coll_b, coll_min, coll_sigma, s, s0, scale_sigma, w, w0, width_sigma, n,
                g, D, dist):
    """The LM solver's prior residuals at pose q (30,), scale s and width w: their cost, and
    their gradient added into g (n,) (n: 30, 31 with the scale, 32 with the width too).

    - temporal: (q - q_prev) temporal_w (30,), when has_prev;
    - twist: q[twist] / twist_sigma;
    - DIP-PIP coupling: (q[dip] - dip_ratio q[pip]) / dip_sigma;
    - collisions: for each pair i, joints[coll_a[i]] and joints[coll_b[i]] ((m, 3) joint centres at
      scale 1, scaled here about the wrist q[:3]) closer than coll_min s cost
      ((coll_min s - |d|) / coll_sigma)^2 / 2; their gradient needs the joint Jacobian, which
      the caller adds from D (pairs, 3) (the offsets a - b) and dist (pairs,) (|d|), written;
    - scale (s - s0) / scale_sigma and width (w - w0) / width_sigma, for n >= 31 and n >= 32.
    """
    cost = 0.0
    if has_prev:
        for i in range(30):
            r = (q[i] - q_prev[i]) * temporal_w[i]
            cost += 0.5 * r * r
            g[i] += temporal_w[i] * r
    for k in twist:
        r = q[k] / twist_sigma
        cost += 0.5 * r * r
        g[k] += r / twist_sigma
    kd = 1.0 / dip_sigma
    kp = -dip_ratio * kd
    for j in range(dip.shape[0]):
        r = (q[dip[j]] - dip_ratio * q[pip[j]]) / dip_sigma
        cost += 0.5 * r * r
        g[dip[j]] += kd * r
        g[pip[j]] += kp * r
    for i in range(coll_a.shape[0]):
        a, b = coll_a[i], coll_b[i]
        d2 = 0.0
        for x in range(3):
            # (s (a - t) + t) - (s (b - t) + t), as the scaled points' difference
            D[i, x] = (s * (joints[a, x] - q[x]) + q[x]) - (s * (joints[b, x] - q[x]) + q[x])
            d2 += D[i, x] * D[i, x]
        dist[i] = np.sqrt(d2)
        gap = coll_min * s - dist[i]
        if gap > 0.0:
            r = gap / coll_sigma
            cost += 0.5 * r * r
    if n >= 31:
        r = (s - s0) / scale_sigma
        cost += 0.5 * r * r
        g[30] += r / scale_sigma
    if n >= 32:
        r = (w - w0) / width_sigma
        cost += 0.5 * r * r
        g[31] += r / width_sigma
    return cost


@_jit
def normal_equations(J, row_of, nrm, a_p, b_p, dp, dn, H, g):
    """The pairs' Gauss-Newton normal equations, H = sum_p J_p^T W_p J_p and g = sum_p J_p^T W_p d_p
    with W_p = a_p I + b_p n_p n_p^T (a pair's isotropic and along-normal weights), from J (v, 3, n)
    the Jacobian at the paired vertices, row_of (p,) each pair's row of J, nrm (p, 3) its unit
    normal, a_p, b_p (p,), dp (p, 3) its offset and dn (p,) = n_p . dp. H (n, n), g (n,): written.

    1. per vertex, its pairs' weights summed into one symmetric 3x3 W_v and its offsets into
       r_v = sum_p W_p d_p (a vertex has one to a dozen pairs);
    2. per vertex, H += J_v^T W_v J_v and g += J_v^T r_v over the columns J_v moves at all: a
       fingertip's vertex moves with the palm, its finger and the shape, a dozen of the 32
       columns, so this is several times fewer products than the dense J^T W J.
    """
    nv, _, n = J.shape
    W = np.zeros((nv, 6))           # xx, xy, xz, yy, yz, zz
    r = np.zeros((nv, 3))
    for p in range(row_of.shape[0]):        # 1.
        v = row_of[p]
        a, b = a_p[p], b_p[p]
        nx, ny, nz = nrm[p, 0], nrm[p, 1], nrm[p, 2]
        W[v, 0] += a + b * nx * nx
        W[v, 1] += b * nx * ny
        W[v, 2] += b * nx * nz
        W[v, 3] += a + b * ny * ny
        W[v, 4] += b * ny * nz
        W[v, 5] += a + b * nz * nz
        bd = b * dn[p]
        r[v, 0] += a * dp[p, 0] + bd * nx
        r[v, 1] += a * dp[p, 1] + bd * ny
        r[v, 2] += a * dp[p, 2] + bd * nz
    for i in range(n):
        g[i] = 0.0
        for j in range(n):
            H[i, j] = 0.0
    cols = np.empty(n, dtype=np.int64)
    T = np.empty((n, 3))            # W_v J_v, column by column
    for v in range(nv):                     # 2.
        k = 0
        for j in range(n):
            if J[v, 0, j] != 0.0 or J[v, 1, j] != 0.0 or J[v, 2, j] != 0.0:
                cols[k] = j
                k += 1
        for t in range(k):
            j = cols[t]
            x, y, z = J[v, 0, j], J[v, 1, j], J[v, 2, j]
            T[t, 0] = W[v, 0] * x + W[v, 1] * y + W[v, 2] * z
            T[t, 1] = W[v, 1] * x + W[v, 3] * y + W[v, 4] * z
            T[t, 2] = W[v, 2] * x + W[v, 4] * y + W[v, 5] * z
            g[j] += x * r[v, 0] + y * r[v, 1] + z * r[v, 2]
        for t in range(k):
            j = cols[t]
            x, y, z = J[v, 0, j], J[v, 1, j], J[v, 2, j]
            for u in range(t, k):
                H[j, cols[u]] += x * T[u, 0] + y * T[u, 1] + z * T[u, 2]
    for i in range(n):                      # (cols ascend: the upper triangle was summed)
        for j in range(i):
            H[i, j] = H[j, i]


@_jit
def damped_solve(H, d, g, L, out):
    """out = -(H + diag(d))^-1 g by Cholesky, for H (n, n) symmetric positive semi-definite (a
    Gauss-Newton matrix) and d (n,) > 0 (the damping): the matrix is then positive definite.
    L (n, n): scratch. Returns False, out unwritten, if a pivot is not positive (H was not
    semi-definite, or not finite): the caller falls back to a general solver. numpy's general
    solver costs ten times more for these 32 x 32 systems, in its fixed cost per call."""
    n = H.shape[0]
    for j in range(n):                      # L L^T = H + diag(d), column by column
        s = H[j, j] + d[j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        ljj = np.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    for i in range(n):                      # L y = -g
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):          # L^T x = y
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@_jit
def pair_cost(V, idx, target, nrm, tp, wp, inv_sigma):
    """0.5 sum_p wp_p (tp_p |d_p|^2 + (1 - tp_p) (n_p . d_p)^2), d_p = (V[idx_p] - target_p) inv_sigma:
    the LM solver's pair cost at a trial pose (V (v, 3) its skin; idx (p,) the pairs' vertices;
    target, nrm (p, 3); tp, wp (p,) tangent and robust weights, kept from the linearisation)."""
    cost = 0.0
    for p in range(idx.shape[0]):
        v = idx[p]
        dx = (V[v, 0] - target[p, 0]) * inv_sigma
        dy = (V[v, 1] - target[p, 1]) * inv_sigma
        dz = (V[v, 2] - target[p, 2]) * inv_sigma
        dn = nrm[p, 0] * dx + nrm[p, 1] * dy + nrm[p, 2] * dz
        t = tp[p]
        cost += wp[p] * (t * (dx * dx + dy * dy + dz * dz) + (1.0 - t) * dn * dn)
    return 0.5 * cost


@_jit
def scale_about(V, tx, ty, tz, s, out):
    """out = s (V - t) + t for V (n, 3): points scaled by s about t (the LM solver's hand scale,
    about the wrist), without numpy's three temporaries."""
    for i in range(V.shape[0]):
        out[i, 0] = s * (V[i, 0] - tx) + tx
        out[i, 1] = s * (V[i, 1] - ty) + ty
        out[i, 2] = s * (V[i, 2] - tz) + tz
