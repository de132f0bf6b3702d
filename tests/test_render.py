"""handfit.render: the z-buffer rasteriser against geometry we can compute by hand."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from handfit.render import RenderSettings, project, render, render_depth

K = np.array([[476.0, 0.0, 313.7], [0.0, 476.0, 242.8], [0.0, 0.0, 1.0]])
SIZE = (480, 640)


# ------------------------------------------------------------------------------------------------
# Test meshes: closed, outward-oriented (counter-clockwise seen from outside), world frame metres.


def icosphere(center, radius: float, subdivisions: int = 3):
    """vertices (V, 3), faces (F, 3) of a geodesic sphere."""
    t = (1 + 5 ** 0.5) / 2
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(v, float) / np.linalg.norm(v) for v in verts]
    for _ in range(subdivisions):
        midpoint = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in midpoint:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                midpoint[key] = len(verts) - 1
            return midpoint[key]

        new_faces = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    return np.array(verts) * radius + np.asarray(center, float), np.array(faces)


def box(center, size, n: int = 4):
    """A box with each face split into an n x n grid of quads (so faces have inner vertices)."""
    verts, faces = [], []
    half = np.asarray(size, float) / 2
    s = np.linspace(-1, 1, n + 1)
    for axis in range(3):
        for sign in (-1, 1):
            # Face normal = sign * e_axis; (e1, e2) chosen so e1 x e2 = normal (outward, CCW).
            e1 = np.eye(3)[(axis + 1) % 3]
            e2 = np.eye(3)[(axis + 2) % 3] * sign
            base = len(verts)
            for a in s:
                for b in s:
                    verts.append(sign * np.eye(3)[axis] + a * e1 + b * e2)
            for i in range(n):
                for j in range(n):
                    p, q, r, w = (base + i * (n + 1) + j, base + (i + 1) * (n + 1) + j,
                                  base + (i + 1) * (n + 1) + j + 1, base + i * (n + 1) + j + 1)
                    faces += [(p, q, r), (p, r, w)]
    verts = np.array(verts) * half + np.asarray(center, float)
    # Merge the duplicated edge vertices so the box is one closed surface.
    verts_r = np.round(verts, 9)
    uniq, inverse = np.unique(verts_r, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[np.array(faces)]


def cylinder(center, radius: float, height: float, n: int = 48, rings: int = 6):
    """A capped cylinder along world z, its side split into rings - 1 bands."""
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    heights = np.linspace(-height / 2, height / 2, rings)
    side = np.stack([np.broadcast_to(radius * np.cos(ang), (rings, n)),
                     np.broadcast_to(radius * np.sin(ang), (rings, n)),
                     np.broadcast_to(heights[:, None], (rings, n))], -1).reshape(-1, 3)
    verts = np.concatenate([side, [[0, 0, -height / 2], [0, 0, height / 2]]]) + np.asarray(center, float)
    bottom, top = rings * n, rings * n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        for r in range(rings - 1):
            a, b = r * n, (r + 1) * n
            faces += [(a + i, a + j, b + j), (a + i, b + j, b + i)]
        faces += [(bottom, j, i), (top, (rings - 1) * n + i, (rings - 1) * n + j)]
    return verts, np.array(faces)


def look_at(eye, target, up=(0, 0, 1)) -> np.ndarray:
    """world2cam for a camera at eye looking at target (camera x right, y down, z forward)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def to_cam(world2cam, pts):
    return pts @ world2cam[:3, :3].T + world2cam[:3, 3]


def pixel_rays(shape=SIZE, K=K):
    """(H, W, 3) camera-frame ray directions with z = 1 through each pixel centre."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)


# A camera 0.5 m from the origin, off-axis, looking at it (world2cam is not the identity).
EYE = np.array([0.18, -0.40, 0.25])
W2C = look_at(EYE, (0.0, 0.0, 0.0))


# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mesh", [icosphere((0.01, 0.02, 0.0), 0.05, 3),
                                  box((0.0, 0.0, 0.0), (0.09, 0.06, 0.04), 8),
                                  cylinder((0.0, 0.0, 0.0), 0.03, 0.08)],
                         ids=["sphere", "box", "cylinder"])
def test_visible_vertex_depth_matches_at_its_pixel(mesh):
    verts, faces = mesh
    result = render([mesh], K, W2C, SIZE)
    cam = to_cam(W2C, verts)
    # Visible: every triangle around the vertex faces the camera within 60 degrees (these
    # meshes are convex, so nothing else hides them).
    cos_view = np.full(len(verts), np.inf)
    normal = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    view = EYE - verts[faces[:, 0]]
    cos_face = (np.einsum("ij,ij->i", normal, view)
                / (np.linalg.norm(normal, axis=1) * np.linalg.norm(view, axis=1)))
    for c in range(3):
        np.minimum.at(cos_view, faces[:, c], cos_face)
    uv = project(cam, K)
    pix = np.rint(uv).astype(int)
    # Keep vertices whose pixel lies on the mesh away from its silhouette (box edges).
    inside = ndimage.binary_erosion(result.mesh_id == 0, iterations=2)
    visible = (cos_view > 0.5) & inside[pix[:, 1], pix[:, 0]]
    assert visible.sum() > 20
    rendered = result.depth[pix[visible, 1], pix[visible, 0]]
    # The pixel centre is up to 0.71 px from the vertex; on a surface at <= 60 degrees the depth
    # changes by at most tan(60) * that footprint, plus the facet's sag below the vertex.
    footprint = cam[visible, 2] / K[0, 0]
    tolerance = 0.71 * footprint * np.tan(np.radians(60)) + 2e-4
    assert np.all(np.abs(rendered - cam[visible, 2]) <= tolerance)
    # Where the vertex projects exactly onto a pixel, the match is much tighter: on average.
    assert np.median(np.abs(rendered - cam[visible, 2])) < 0.5e-3


def test_box_depth_is_exact_ray_plane_intersection_of_the_triangle_seen():
    verts, faces = box((0.0, 0.01, 0.0), (0.08, 0.05, 0.03), 2)
    result = render([(verts, faces)], K, W2C, SIZE)
    hit = result.mesh_id == 0
    assert hit.sum() > 1000
    assert np.all((result.face_id >= 0) == hit)
    cam = to_cam(W2C, verts)
    tri = cam[faces[result.face_id[hit]]]                     # (n, 3, 3) camera frame
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    rays = pixel_rays()[hit]
    # Exact depth where the pixel's ray meets that triangle's plane.
    z = np.einsum("ij,ij->i", normal, tri[:, 0]) / np.einsum("ij,ij->i", normal, rays)
    np.testing.assert_allclose(result.depth[hit], z, rtol=2e-6)
    # The triangle reported is front-facing and the hit point lies inside it.
    assert np.all(np.einsum("ij,ij->i", normal, tri[:, 0]) < 0)
    point = rays * z[:, None]
    for i in range(3):
        a, b = tri[:, i], tri[:, (i + 1) % 3]
        side = np.einsum("ij,ij->i", np.cross(b - a, point - a), normal)
        assert np.all(side >= -1e-12)


def test_plane_renders_the_analytic_depth_and_its_id():
    # A desk z = 0 seen obliquely from above: the far part of the image sees no desk (horizon).
    world2cam = look_at((0.0, -0.6, 0.25), (0.0, 0.0, 0.0))
    normal = np.array([0.0, 0.0, 2.0])                        # not unit: the renderer normalises
    result = render([], K, world2cam, SIZE, planes=[(normal, 0.0)])
    rays_world = pixel_rays() @ world2cam[:3, :3]              # camera -> world directions
    eye = -world2cam[:3, :3].T @ world2cam[:3, 3]
    t = -eye[2] / rays_world[..., 2]                           # ray parameter = camera z
    expected = np.where(t > 0, t, 0.0)
    assert (expected > 0).mean() > 0.5 and (expected == 0).mean() > 0.05
    np.testing.assert_allclose(result.depth, expected, rtol=2e-6)
    assert np.all(result.mesh_id[expected > 0] == 0)          # len(meshes) + 0
    assert np.all(result.mesh_id[expected == 0] == -1)
    assert np.all(result.face_id == -1)


def test_two_planes_show_the_nearer_one_per_pixel():
    world2cam = look_at((0.0, -0.6, 0.25), (0.0, 0.0, 0.0))
    desk, wall = (np.array([0.0, 0.0, 1.0]), 0.0), (np.array([0.0, -1.0, 0.0]), 0.1)  # z = 0, y = 0.1
    result = render([icosphere((0.0, 0.0, 0.05), 0.03, 2)], K, world2cam, SIZE, planes=[desk, wall])
    alone = [render_depth([], K, world2cam, SIZE, planes=[p]) for p in (desk, wall)]
    planes_seen = result.mesh_id >= 1
    stack = np.where(np.stack(alone) > 0, np.stack(alone), np.inf)
    np.testing.assert_array_equal(result.depth[planes_seen], stack.min(axis=0)[planes_seen])
    np.testing.assert_array_equal(result.mesh_id[planes_seen], 1 + stack.argmin(axis=0)[planes_seen])
    assert (result.mesh_id == 1).sum() > 1000 and (result.mesh_id == 2).sum() > 1000
    assert (result.mesh_id == 0).sum() > 500                  # the sphere in front of both


def test_nearer_mesh_wins_and_ids_follow_the_order_of_meshes():
    back = icosphere((0.0, 0.0, 0.0), 0.06, 3)
    front = icosphere(EYE * 0.3, 0.03, 3)              # between the camera and the back sphere
    desk = (np.array([0.0, 0.0, 1.0]), 0.08)                  # z = -0.08, behind both
    a = render([back, front], K, W2C, SIZE, planes=[desk])
    b = render([front, back], K, W2C, SIZE, planes=[desk])
    np.testing.assert_array_equal(a.depth, b.depth)
    both = (a.mesh_id == 1)
    assert both.sum() > 500
    np.testing.assert_array_equal(b.mesh_id == 0, both)
    # Where the front sphere is seen, it is nearer than the back sphere rendered alone.
    alone = render_depth([back], K, W2C, SIZE)
    overlap = both & (alone > 0)
    assert overlap.sum() > 500
    assert np.all(a.depth[overlap] < alone[overlap])
    # The desk shows only where neither sphere does; its id is len(meshes) + 0 = 2.
    assert np.all((a.mesh_id == 2) == ((a.depth > 0) & (alone == 0) & ~both))
    # Face ids are per mesh.
    assert a.face_id[a.mesh_id == 1].max() < len(front[1])
    assert a.face_id[a.mesh_id == 0].max() < len(back[1])


def test_closed_mesh_has_no_cracks():
    # Thousands of small triangles, front faces only (back faces would hide cracks): a pixel
    # inside the silhouette is always covered.
    verts, faces = icosphere((0.0, 0.0, 0.0), 0.08, 4)
    mask = render([(verts, faces)], K, W2C, SIZE, cull_backfaces=True).mesh_id == 0
    assert mask.sum() > 5000
    np.testing.assert_array_equal(ndimage.binary_fill_holes(mask), mask)


def test_pixel_aligned_grid_covers_exactly_its_rectangle():
    # Vertices projecting onto pixel centres: many centres lie exactly on shared edges, and
    # each must be drawn (edges inclusive), none outside.
    n, z, step = 41, 0.5, 3
    u, v = np.meshgrid(200.0 + step * np.arange(n), 100.0 + step * np.arange(n))
    verts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1],
                      np.full(u.shape, z)], -1).reshape(-1, 3)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            p = i * n + j  # alternate the diagonal so edges run both ways
            faces += ([(p, p + 1, p + n + 1), (p, p + n + 1, p + n)] if (i + j) % 2
                      else [(p, p + 1, p + n), (p + 1, p + n + 1, p + n)])
    mask = render([(verts, np.array(faces))], K, np.eye(4), SIZE).mesh_id == 0
    expected = np.zeros(SIZE, bool)
    expected[100:100 + step * (n - 1) + 1, 200:200 + step * (n - 1) + 1] = True
    np.testing.assert_array_equal(mask, expected)


def test_matches_brute_force_ray_casting_on_random_triangles():
    rng = np.random.default_rng(7)
    size = (40, 50)
    Ks = np.array([[60.0, 0.0, 24.5], [0.0, 60.0, 19.5], [0.0, 0.0, 1.0]])
    tri = rng.uniform([-0.3, -0.25, 0.4], [0.3, 0.25, 1.2], size=(30, 3, 3))
    verts = tri.reshape(-1, 3)
    faces = np.arange(len(verts)).reshape(-1, 3)
    result = render([(verts, faces)], Ks, np.eye(4), size)
    # Reference: Moller-Trumbore for every pixel ray against every triangle (camera = world).
    rays = pixel_rays(size, Ks).reshape(-1, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(rays[:, None], e2[None])
    det = np.einsum("ftk,tk->ft", pvec, e1)
    tvec = -tri[None, :, 0]
    a = np.einsum("ftk,ftk->ft", pvec, np.broadcast_to(tvec, pvec.shape)) / det
    qvec = np.cross(np.broadcast_to(tvec, pvec.shape), e1[None])
    b = np.einsum("ftk,fk->ft", qvec, rays) / det
    t = np.einsum("ftk,tk->ft", qvec, e2) / det                # camera z (rays have z = 1)
    margin = 1e-6                                               # leave exact edge ties out
    inside = (a > margin) & (b > margin) & (a + b < 1 - margin)
    near_edge = (a > -margin) & (b > -margin) & (a + b < 1 + margin) & ~inside
    z_ref = np.where(inside, t, np.inf).min(axis=1)
    tie = near_edge.any(axis=1)
    ok = ~tie
    depth = result.depth.reshape(-1)
    assert np.all((depth[ok] > 0) == np.isfinite(z_ref[ok]))
    hit = ok & np.isfinite(z_ref)
    assert hit.sum() > 300
    np.testing.assert_allclose(depth[hit], z_ref[hit], rtol=1e-5)
    winner = np.where(inside, t, np.inf).argmin(axis=1)
    np.testing.assert_array_equal(result.face_id.reshape(-1)[hit], winner[hit])


def test_backface_culling_gives_the_same_image_for_closed_meshes():
    meshes = [icosphere((0.0, 0.0, 0.0), 0.05, 3), box((0.05, 0.05, 0.05), (0.04, 0.04, 0.04), 3)]
    plain = render(meshes, K, W2C, SIZE)
    culled = render(meshes, K, W2C, SIZE, cull_backfaces=True)
    np.testing.assert_array_equal(plain.depth, culled.depth)
    np.testing.assert_array_equal(plain.mesh_id, culled.mesh_id)


def test_empty_scenes_give_zeros():
    for scene in ([], [icosphere((0.0, 0.0, 0.0), 0.05, 1)]):
        # The second: a sphere behind the camera.
        world2cam = look_at((0.0, 0.0, 0.5), (0.0, 0.0, 1.0), up=(0, 1, 0))
        result = render(scene, K, world2cam, SIZE)
        assert result.depth.shape == SIZE and result.depth.dtype == np.float32
        assert result.mesh_id.dtype == np.int16 and result.face_id.dtype == np.int32
        assert not result.depth.any()
        assert np.all(result.mesh_id == -1) and np.all(result.face_id == -1)


def test_triangles_crossing_the_near_plane_are_dropped():
    tri = np.array([[-0.1, -0.1, 0.5], [0.1, -0.1, 0.5], [0.0, 0.1, -0.1]])  # one corner behind
    faces = np.array([[0, 1, 2]])
    assert not render_depth([(tri, faces)], K, np.eye(4), SIZE).any()
    tri[2, 2] = 0.5
    assert render_depth([(tri, faces)], K, np.eye(4), SIZE).any()


def test_huge_triangles_are_drawn_in_batches():
    # A quad filling the image, 1 m away, with tiny batches: same picture.
    quad = np.array([[-2.0, -2.0, 1.0], [2.0, -2.0, 1.0], [2.0, 2.0, 1.0], [-2.0, 2.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    full = render_depth([(quad, faces)], K, np.eye(4), SIZE)
    small = render_depth([(quad, faces)], K, np.eye(4), SIZE,
                         settings=RenderSettings(max_pixels_per_batch=1000))
    np.testing.assert_allclose(full, 1.0, rtol=1e-6)
    np.testing.assert_array_equal(full, small)


def test_project_pixel_centre_convention():
    pts = np.array([[0.0, 0.0, 1.0], [-K[0, 2] / K[0, 0], -K[1, 2] / K[1, 1], 1.0], [0.0, 0.0, -1.0]])
    uv = project(pts * 2.0, K)
    np.testing.assert_allclose(uv[0], K[:2, 2])
    np.testing.assert_allclose(uv[1], [0.0, 0.0], atol=1e-12)  # the top-left pixel's centre
    assert np.all(np.isnan(uv[2]))


@pytest.mark.parametrize("kwargs, name", [
    (dict(K=np.eye(2)), "K"),
    (dict(K=np.array([[476.0, 0, 320], [0, -476.0, 240], [0, 0, 1]])), "K"),
    (dict(size=(480,)), "size"),
    (dict(size=(0, 640)), "size"),
    (dict(size=(480.5, 640)), "size"),
    (dict(world2cam=np.eye(3)), "world2cam"),
    (dict(world2cam=np.diag([2.0, 1, 1, 1])), "world2cam"),
    (dict(meshes=[(np.zeros((3, 2)), np.array([[0, 1, 2]]))]), "meshes[0]"),
    (dict(meshes=[(np.zeros((3, 3)), np.array([[0, 1, 3]]))]), "meshes[0]"),
    (dict(meshes=[(np.zeros((3, 3)), np.array([[0.0, 1, 2]]))]), "meshes[0]"),
    (dict(planes=[(np.zeros(3), 0.0)]), "planes[0]"),
    (dict(planes=[(np.ones(2), 0.0)]), "planes[0]"),
])
def test_bad_arguments_are_named(kwargs, name):
    args = dict(meshes=[], K=K, world2cam=np.eye(4), size=SIZE, planes=())
    args.update(kwargs)
    with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
        render(args["meshes"], args["K"], args["world2cam"], args["size"], args["planes"])
    with pytest.raises(ValueError, match="points_cam"):
        project(np.zeros((4, 2)), K)


# ------------------------------------------------------------------------------------------------
# vkeyboard.preview: what a person sees of a rendered depth image.


def test_depth_to_color_near_warm_far_cool_missing_black():
    from vkeyboard.preview import depth_to_color

    depth = render_depth([icosphere((0.0, 0.0, 0.0), 0.05, 3)], K, W2C, SIZE,
                         planes=[(np.array([0.0, 0.0, 1.0]), 0.2)])
    depth[:10] = 0.0
    img = depth_to_color(depth)
    assert img.shape == SIZE + (3,) and img.dtype == np.uint8
    assert not img[:10].any()                                   # missing: black
    near = np.unravel_index(np.argmin(np.where(depth > 0, depth, np.inf)), SIZE)
    far = np.unravel_index(np.argmax(depth), SIZE)
    b, g, r = img[near].astype(int)
    assert r > b                                                # near: warm
    b, g, r = img[far].astype(int)
    assert b > r                                                # far: cool
    with pytest.raises(ValueError, match="far"):
        depth_to_color(depth, near=0.6, far=0.4)


def test_write_depth_png_mm_round_trips_and_names_bad_paths(tmp_path):
    import cv2

    from vkeyboard.errors import UserError
    from vkeyboard.preview import write_depth_png_mm

    depth = np.zeros((4, 5), np.float32)
    depth[1, 2], depth[3, 4] = 0.4567, 70.0                     # 70 m does not fit: missing
    path = write_depth_png_mm(tmp_path / "d.png", depth)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[1, 2] == 457 and raw[3, 4] == 0 and raw.sum() == 457
    for bad in (tmp_path / "missing" / "d.png", tmp_path / "d.jpg"):
        with pytest.raises(UserError, match=str(bad)):
            write_depth_png_mm(bad, depth)


def test_write_png_writes_the_picture(tmp_path):
    import cv2

    from vkeyboard.errors import UserError
    from vkeyboard.preview import write_png

    img = np.zeros((6, 7, 3), np.uint8)
    img[2, 3] = (10, 20, 30)
    path = write_png(tmp_path / "p.png", img)
    np.testing.assert_array_equal(cv2.imread(str(path)), img)
    with pytest.raises(UserError, match="nowhere"):
        write_png(tmp_path / "nowhere" / "p.png", img)
    with pytest.raises(ValueError, match="img"):
        write_png(tmp_path / "q.png", img.astype(np.float32))


def test_overlay_helpers_draw_where_asked():
    from vkeyboard.preview import draw_points, draw_polyline

    img = np.zeros((50, 60, 3), np.uint8)
    draw_points(img, np.array([[10.0, 20.0], [np.nan, 3.0]]), (0, 255, 0), radius=2)
    assert img[20, 10, 1] > 200 and img[20, 10, 0] == 0
    assert not img[40:, 40:].any()
    draw_polyline(img, np.array([[30.0, 5.0], [55.0, 5.0], [55.0, 45.0]]), (255, 0, 0), closed=True)
    assert img[5, 40, 0] > 100 and img[25, 55, 0] > 100          # along both segments
    assert img[25, 42, 0] > 100                                  # the closing diagonal
    with pytest.raises(ValueError, match="pts_uv"):
        draw_points(img, np.zeros((3, 3)), (0, 0, 0))
