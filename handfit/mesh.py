"""Triangle/quad mesh utilities: topology checks, orientation, normals, Catmull-Clark subdivision."""
from __future__ import annotations

from collections import deque

import numpy as np
import scipy.sparse as sp


def edges_of(faces: np.ndarray) -> np.ndarray:
    """Directed edges of polygons. faces: (F, k) int. Returns (F*k, 2) int, (a, b) per face side."""
    return np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)


def is_closed_oriented(faces: np.ndarray) -> bool:
    """True if every undirected edge is shared by exactly two faces that traverse it oppositely."""
    e = edges_of(faces)
    directed = {tuple(x) for x in e.tolist()}
    if len(directed) != len(e):
        return False
    return all((b, a) in directed for a, b in directed)


def orient_consistently(faces: np.ndarray) -> np.ndarray:
    """Flip faces so that neighbours traverse shared edges in opposite directions (BFS).

    faces: (F, k) int of a connected, orientable manifold. Returns a new (F, k) array.
    """
    faces = faces.copy()
    owner: dict[tuple[int, int], list[int]] = {}
    for fi, f in enumerate(faces.tolist()):
        for a, b in zip(f, f[1:] + f[:1]):
            owner.setdefault((min(a, b), max(a, b)), []).append(fi)
    done = np.zeros(len(faces), dtype=bool)
    done[0] = True
    queue = deque([0])
    while queue:
        fi = queue.popleft()
        f = faces[fi].tolist()
        for a, b in zip(f, f[1:] + f[:1]):
            for gj in owner[(min(a, b), max(a, b))]:
                if done[gj]:
                    continue
                g = faces[gj].tolist()
                # The neighbour must contain (b, a); if it contains (a, b) it is flipped.
                if any(x == a and y == b for x, y in zip(g, g[1:] + g[:1])):
                    faces[gj] = faces[gj][::-1]
                done[gj] = True
                queue.append(gj)
    return faces


def signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh; positive when the faces point outwards."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def vertex_face_matrix(n_vertices: int, triangles: np.ndarray) -> sp.csr_matrix:
    """(V, F) sparse incidence: summing face normals into vertex normals is one product."""
    rows = triangles.reshape(-1)
    cols = np.repeat(np.arange(len(triangles)), 3)
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, len(triangles)))


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray, incidence: sp.csr_matrix | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals. vertices (V, 3), triangles (F, 3). Returns (V, 3)."""
    # Face normals, twice the area long (area weighting for free); each coordinate computed on
    # its own contiguous row (the same arithmetic as np.cross, several times quicker).
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = _corner_coordinates(vertices, triangles)
    e1x, e1y, e1z = bx - ax, by - ay, bz - az
    e2x, e2y, e2z = cx - ax, cy - ay, cz - az
    fn = np.stack([e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x], axis=1)
    if incidence is None:
        incidence = vertex_face_matrix(len(vertices), triangles)
    n = incidence @ fn
    length = np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])
    return n / np.maximum(length, 1e-12)[:, None]


def face_centroids(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(F, 3) the mean of each triangle's corners. vertices (V, 3), triangles (F, 3)."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = _corner_coordinates(vertices, triangles)
    return np.stack([(ax + bx + cx) / 3.0, (ay + by + cy) / 3.0, (az + bz + cz) / 3.0], axis=1)


def _corner_coordinates(vertices: np.ndarray, triangles: np.ndarray):
    """((x, y, z) of corner 0, of corner 1, of corner 2), each (F,) contiguous."""
    coords = np.ascontiguousarray(vertices.T)
    corners = np.ascontiguousarray(triangles.T)
    # (np.take: the same elements as fancy indexing, quicker)
    return [[coords[k].take(corners[i]) for k in range(3)] for i in range(3)]


def face_normals(corners: np.ndarray) -> np.ndarray:
    """(F, 3) (b - a) x (c - a) of triangles given by their corners (F, 3, 3): outward for
    counter-clockwise corners, twice the area long. The cross product written out: the same
    arithmetic as np.cross, without its overhead on small trailing axes."""
    a = corners[:, 0]
    e1 = corners[:, 1] - a
    e2 = corners[:, 2] - a
    fn = np.empty_like(e1)
    fn[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    fn[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    fn[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return fn


def incident_faces(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """(V, max degree) int: the faces around each vertex, padded with -1."""
    order = np.argsort(triangles.reshape(-1), kind="stable")
    owners = np.repeat(np.arange(len(triangles)), 3)[order]
    counts = np.bincount(triangles.reshape(-1), minlength=n_vertices)
    out = np.full((n_vertices, max(int(counts.max()), 1)), -1, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(order)) - np.repeat(starts, counts)
    out[np.repeat(np.arange(n_vertices), counts), slot] = owners
    return out


def nearest_incident_face(points: np.ndarray, vertex: np.ndarray, centroids: np.ndarray,
                          incident: np.ndarray) -> np.ndarray:
    """For points (n, 3) each paired with a mesh vertex (n,), the face around that vertex whose
    centroid (centroids: (F, 3)) is nearest the point, (n,) int: the facet the point lies on, for
    a point near a flat-shaded surface. incident: `incident_faces` of the mesh."""
    cand = incident.take(vertex, axis=0)                                 # (n, deg)
    diff = centroids.take(np.maximum(cand, 0), axis=0) - points[:, None]  # (n, deg, 3)
    d = np.einsum("ndk,ndk->nd", diff, diff)
    d[cand < 0] = np.inf
    return cand[np.arange(len(cand)), np.argmin(d, axis=1)]


def distance_to_triangles(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance (n,) from points (n, 3) to triangles (a, b, c each (n, 3)), approximately: the
    point's projection onto the triangle's plane with its barycentric coordinates clipped to the
    triangle (exact inside it, a little long near a corner)."""
    e1, e2, w = b - a, c - a, points - a
    d11, d12, d22 = (np.einsum("ij,ij->i", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    w1, w2 = np.einsum("ij,ij->i", w, e1), np.einsum("ij,ij->i", w, e2)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-30)
    s = np.clip((d22 * w1 - d12 * w2) / det, 0.0, 1.0)
    t = np.clip((d11 * w2 - d12 * w1) / det, 0.0, 1.0)
    over = s + t > 1.0
    s[over], t[over] = s[over] / (s[over] + t[over]), t[over] / (s[over] + t[over])
    off = w - s[:, None] * e1 - t[:, None] * e2
    x, y, z = off.T
    return np.sqrt(x * x + y * y + z * z)        # np.linalg.norm(off, axis=1), quicker


def catmull_clark(quads: np.ndarray, n_vertices: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """One level of Catmull-Clark subdivision of a closed quad mesh, as a linear operator.

    quads: (F, 4) int, consistently oriented. Returns (S, new_quads): S is a (V', V) sparse matrix
    with fine = S @ coarse for positions or any per-vertex data (skinning weights included), and
    new_quads (4F, 4) int. New vertices are ordered [moved originals (V), edge points (E),
    face points (F)].

    1. face point = mean of the face's four corners;
    2. edge point = mean of the edge's two ends and the two adjacent face points;
    3. moved vertex = (mean adjacent face point + 2 * mean incident edge midpoint + (n - 3) * v) / n.
    """
    F = len(quads)
    V = n_vertices
    und = np.sort(edges_of(quads), axis=1)
    edges, edge_of_side = np.unique(und, axis=0, return_inverse=True)
    edge_of_side = edge_of_side.reshape(F, 4)
    E = len(edges)
    # 1. face points.
    Mf = sp.csr_matrix((np.full(4 * F, 0.25), (np.repeat(np.arange(F), 4), quads.reshape(-1))), shape=(F, V))
    # 2. edge points: each edge has two faces.
    ef = sp.csr_matrix((np.ones(4 * F), (edge_of_side.reshape(-1), np.repeat(np.arange(F), 4))), shape=(E, F))
    Me_v = sp.csr_matrix((np.full(2 * E, 0.25), (np.repeat(np.arange(E), 2), edges.reshape(-1))), shape=(E, V))
    Me = Me_v + 0.25 * (ef @ Mf)
    # 3. moved originals.
    vf = sp.csr_matrix((np.ones(4 * F), (quads.reshape(-1), np.repeat(np.arange(F), 4))), shape=(V, F))
    ve = sp.csr_matrix((np.ones(2 * E), (edges.reshape(-1), np.repeat(np.arange(E), 2))), shape=(V, E))
    valence = np.asarray(ve.sum(axis=1)).ravel()
    if np.any(valence < 3):
        raise ValueError("catmull_clark: quads must form a closed mesh (a vertex has valence < 3)")
    inv_n = sp.diags(1.0 / valence)
    mid = sp.csr_matrix((np.full(2 * E, 0.5), (np.repeat(np.arange(E), 2), edges.reshape(-1))), shape=(E, V))
    Mv = inv_n @ (inv_n @ (vf @ Mf) + 2.0 * inv_n @ (ve @ mid) + sp.diags(valence - 3.0))
    S = sp.vstack([Mv, Me, Mf]).tocsr()
    # New faces: corner, next edge point, face point, previous edge point.
    fidx = V + E + np.arange(F)
    new = []
    for i in range(4):
        new.append(np.stack([quads[:, i], V + edge_of_side[:, i], fidx, V + edge_of_side[:, (i - 1) % 4]], axis=1))
    return S, np.concatenate(new, axis=0)


def quads_to_triangles(quads: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Split each quad along its shorter diagonal. Returns (2F, 3) int, orientation kept."""
    a, b, c, d = (quads[:, i] for i in range(4))
    ac = np.linalg.norm(vertices[a] - vertices[c], axis=1)
    bd = np.linalg.norm(vertices[b] - vertices[d], axis=1)
    use_ac = ac <= bd
    t1 = np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([t1, t2], axis=0)
