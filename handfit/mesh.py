"""Triangle/quad mesh utilities: topology checks, orientation, normals, Catmull-Clark subdivision."""
from __future__ import annotations

from collections import deque

import numpy as np
import scipy.sparse as sp

from . import kernels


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


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals. vertices (V, 3), triangles (F, 3) counter-clockwise
    seen from outside. Returns (V, 3)."""
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    out = np.empty_like(V)
    kernels.vertex_normals(V, np.ascontiguousarray(triangles, dtype=np.int64), out)
    return out


def incident_faces(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """(V, max degree) int: the faces around each vertex, padded with -1 (at the end of a row)."""
    order = np.argsort(triangles.reshape(-1), kind="stable")
    owners = np.repeat(np.arange(len(triangles)), 3)[order]
    counts = np.bincount(triangles.reshape(-1), minlength=n_vertices)
    out = np.full((n_vertices, max(int(counts.max()), 1)), -1, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(order)) - np.repeat(starts, counts)
    out[np.repeat(np.arange(n_vertices), counts), slot] = owners
    return out


def nearest_facets(points: np.ndarray, vertex: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                   incident: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The facet a point near a flat-shaded surface lies on, found from a mesh vertex near it.

    points: (n, 3), each paired with a mesh vertex (n,) int; vertices: (V, 3); triangles: (F, 3);
    incident: `incident_faces` of the mesh. Among the faces around the paired vertex, the one
    whose centroid is nearest the point. Returns (face (n,) int, its unit normal (n, 3), the
    point's distance to it (n,)); the distance is that of the point's projection onto the
    facet's plane with its barycentric coordinates clipped to the triangle (exact inside it, a
    little long near a corner).
    """
    n = len(points)
    face, normal, dist = np.empty(n, dtype=np.int64), np.empty((n, 3)), np.empty(n)
    if n:
        kernels.nearest_facets(np.ascontiguousarray(points, dtype=np.float64), np.asarray(vertex, dtype=np.int64),
                               np.ascontiguousarray(vertices, dtype=np.float64),
                               np.ascontiguousarray(triangles, dtype=np.int64), incident, face, normal, dist)
    return face, normal, dist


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
