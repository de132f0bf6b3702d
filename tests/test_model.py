"""The hand model: skin, D-H skeleton, skinning, Jacobian, mirroring, shape."""
from __future__ import annotations

import numpy as np
import pytest

from handfit import HandModel, HandShape
from handfit.kinematics import dh_matrices
from handfit.mesh import (incident_faces, is_closed_oriented, nearest_facets,
                          signed_volume)


@pytest.fixture(scope="module")
def right():
    return HandModel.load("right")


@pytest.fixture(scope="module")
def left():
    return HandModel.load("left")


def random_poses(model, rng, n):
    lim = model.limits.copy()
    lim[:3] = [-0.2, 0.2]        # translations: anywhere near the camera
    lim[3:6] = [-1.2, 1.2]       # rotations away from the Euler singularity
    return rng.uniform(lim[:, 0], lim[:, 1], size=(n, 30))


def test_api_shapes(right):
    q = right.rest_pose()
    assert right.n_dof == 30 and len(right.dof_names) == 30 and len(set(right.dof_names)) == 30
    assert right.limits.shape == (30, 2)
    V = right.vertices(q)
    assert V.shape == right.rest_vertices.shape and V.shape[1] == 3
    assert right.faces.shape[1] == 3
    assert right.points(q, np.array([0, 5])).shape == (2, 3)
    assert right.jacobian(q, np.array([0, 5, 7])).shape == (3, 3, 30)
    assert right.fingertips(q).shape == (5, 3)
    assert right.normals(q).shape == V.shape


def test_the_papers_dofs(right):
    names = right.dof_names
    assert names[:6] == ("palm_tx", "palm_ty", "palm_tz", "palm_rz", "palm_ry", "palm_rx")
    assert [n for n in names if n.startswith("thumb")] == [
        "thumb_tm_abd", "thumb_tm_twist", "thumb_mcp_flex", "thumb_ip_flex"]
    for f in ("index", "middle", "ring", "little"):
        assert [n for n in names if n.startswith(f)] == [
            f"{f}_tm_twist", f"{f}_mcp_abd", f"{f}_mcp_flex", f"{f}_pip_flex", f"{f}_dip_flex"]


def test_skin_is_a_closed_oriented_surface_of_the_papers_size(right):
    V, F = right.rest_vertices, right.faces
    assert 1000 <= len(V) <= 1200
    assert 2000 <= len(F) <= 2400
    assert is_closed_oriented(F)
    assert signed_volume(V, F) > 0           # normals point outwards
    # Euler characteristic 2: one closed genus-0 surface.
    n_edges = len(F) * 3 // 2
    assert len(V) - n_edges + len(F) == 2


def test_hand_size_is_anatomical(right):
    V = right.rest_vertices
    length = V[:, 1].max() - V[:, 1].min()     # wrist to middle fingertip
    assert 0.17 < length < 0.21
    knuckles = V[(V[:, 1] > 0.085) & (V[:, 1] < 0.095) & (right.region != 1)]  # thumb aside
    assert 0.07 < np.ptp(knuckles[:, 0]) < 0.10   # palm breadth at the knuckles ~ 8 cm
    # A finger at the middle phalanx: about 16-20 mm wide.
    mid = V[(right.region == 3) & (np.abs(V[:, 1] - 0.162) < 0.003)]
    assert 0.014 < np.ptp(mid[:, 0]) < 0.022


def test_skinning_weights(right):
    assert right.bone_index.shape[1] <= 4
    np.testing.assert_allclose(right.bone_weight.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(right.bone_weight >= 0)


def test_rest_pose_within_limits_and_reproduces_rest_skin(right):
    q = right.rest_pose()
    lim = right.limits
    assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
    np.testing.assert_allclose(right.vertices(q), right.rest_vertices, atol=1e-12)


def test_dh_matrix_is_rigid():
    T = dh_matrices(np.array([0.3, -1.0]), np.array([0.1, 0.0]), np.array([0.02, 0.04]), np.array([np.pi / 2, 0.2]))
    for M in T:
        R = M[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
    # Rot_z(theta) Trans_x(a): the origin moves by a along the rotated x axis.
    np.testing.assert_allclose(T[0][:3, 3], [0.02 * np.cos(0.3), 0.02 * np.sin(0.3), 0.1])


@pytest.mark.parametrize("side", ["right", "left"])
def test_forward_kinematics_is_the_product_of_each_chains_dh_matrices(side, right, left):
    """The compiled forward kinematics against eq. 3 written out: each chain's mount times its
    joints' D-H matrices (eq. 2), the fingers from the palm's base frame."""
    from handfit.kinematics import REVOLUTE
    model = right if side == "right" else left
    sk = model.skeleton
    rng = np.random.default_rng(3)
    for q in random_poses(model, rng, 5):
        pose = sk.forward(q)

        def frames(chain, base):
            out = [base]
            for joint, dof in zip(chain.joints, chain.dofs):
                rev = joint.kind == REVOLUTE
                T = dh_matrices(np.array([joint.theta0 + (q[dof] if rev else 0.0)]),
                                np.array([joint.d0 + (0.0 if rev else q[dof])]),
                                np.array([joint.a]), np.array([joint.alpha]))[0]
                out.append(out[-1] @ T)
            return out

        palm2world = frames(sk.chains[0], sk.chains[0].mount)[-1] @ sk.palm_tool @ sk.S
        assert np.allclose(pose.bone2world[0], palm2world, atol=1e-12)
        for chain in sk.chains[1:]:
            F = frames(chain, palm2world @ chain.mount)
            for k, bone in chain.bone_at_frame.items():
                assert np.allclose(pose.bone2world[bone], F[k], atol=1e-12)
            for k, name in chain.point_names.items():
                assert np.allclose(pose.points[name], F[k][:3, 3], atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_central_differences(side, right, left):
    model = right if side == "right" else left
    rng = np.random.default_rng(7)
    eps = 1e-6
    worst = 0.0
    for q in random_poses(model, rng, 20):
        idx = rng.choice(len(model.rest_vertices), 40, replace=False)
        J = model.jacobian(q, idx)
        Jn = np.empty_like(J)
        for j in range(30):
            dq = np.zeros(30)
            dq[j] = eps
            Jn[:, :, j] = (model.points(q + dq, idx) - model.points(q - dq, idx)) / (2 * eps)
        worst = max(worst, np.abs(J - Jn).max() / np.abs(Jn).max())
    assert worst < 1e-5


def test_flexion_curls_towards_the_palm(right):
    tip0 = right.fingertips(right.rest_pose())[1]
    tip = right.fingertips(right.pose_from(index_mcp_flex=0.8, index_pip_flex=0.8))[1]
    assert tip[2] < tip0[2] - 0.03          # palm side is -z in the palm frame
    spread = right.fingertips(right.pose_from(index_mcp_abd=0.3))[1]
    assert spread[0] < tip0[0] - 0.01       # abduction > 0 turns towards the thumb (-x)


def test_left_hand_is_the_mirror_image(right, left):
    assert left.dof_names == right.dof_names
    np.testing.assert_array_equal(left.limits, right.limits)
    rng = np.random.default_rng(3)
    S = np.array([-1.0, 1.0, 1.0])
    for q in random_poses(right, rng, 5):
        q[:6] = 0.0                          # the palm at the origin: mirror the local pose
        np.testing.assert_allclose(left.vertices(q), right.vertices(q) * S, atol=1e-12)
    assert signed_volume(left.rest_vertices, left.faces) > 0
    # A left thumb is on the +x side of its palm.
    assert left.fingertips(left.rest_pose())[0][0] > 0 > right.fingertips(right.rest_pose())[0][0]


def test_global_pose_moves_the_whole_hand(right):
    q = right.rest_pose()
    q[:3] = [0.1, -0.05, 0.45]
    np.testing.assert_allclose(right.vertices(q), right.rest_vertices + [0.1, -0.05, 0.45], atol=1e-12)
    q = right.pose_from(palm_rz=np.pi / 2)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(right.vertices(q), right.rest_vertices @ R.T, atol=1e-12)


def test_shape_scale_changes_bone_lengths_and_skin_together():
    base = HandModel.load("right")
    big = HandModel.load("right", shape=HandShape(scale=1.1))
    jb, jg = base.joints(base.rest_pose()), big.joints(big.rest_pose())
    seg = lambda j: np.linalg.norm(j["index_pip"] - j["index_mcp"])
    assert np.isclose(seg(jg) / seg(jb), 1.1)
    assert big.rest_vertices.shape == base.rest_vertices.shape
    np.testing.assert_array_equal(big.faces, base.faces)
    ratio = np.ptp(big.rest_vertices[:, 1]) / np.ptp(base.rest_vertices[:, 1])
    assert ratio == pytest.approx(1.1, rel=0.02)
    long_index = HandModel.load("right", shape={"finger_length": (1, 1.05, 1, 1, 1)})
    jl = long_index.joints(long_index.rest_pose())
    assert np.isclose(seg(jl) / seg(jb), 1.05)
    assert np.isclose(np.linalg.norm(jl["middle_pip"] - jl["middle_mcp"]),
                      np.linalg.norm(jb["middle_pip"] - jb["middle_mcp"]))
    wide = HandModel.load("right", shape=HandShape(width=1.1))
    assert np.ptp(wide.rest_vertices[:, 0]) > np.ptp(base.rest_vertices[:, 0])


def test_fingertips_are_on_the_pads(right):
    q = right.rest_pose()
    tips = right.fingertips(q)
    joints = right.joints(q)
    for f, name in enumerate(right.fingers):
        dip = joints[f"{name}_ip"] if name == "thumb" else joints[f"{name}_dip"]
        end = joints[f"{name}_tip"]
        # between the last joint and the tip, on the skin
        t = np.dot(tips[f] - dip, end - dip) / np.dot(end - dip, end - dip)
        assert 0.4 < t < 1.0
    # long fingers: the pad is on the palm side of the finger axis
    for f in range(1, 5):
        assert tips[f][2] < -0.003


def test_input_validation(right):
    with pytest.raises(ValueError, match="side"):
        HandModel.load("middle")
    with pytest.raises(ValueError, match=r"q must have shape \(30,\)"):
        right.vertices(np.zeros(29))
    with pytest.raises(ValueError, match="idx out of range"):
        right.points(right.rest_pose(), np.array([10**6]))
    with pytest.raises(ValueError, match="shape.scale"):
        HandShape(scale=5.0)
    with pytest.raises(ValueError, match="unknown DOF name"):
        right.pose_from(wrist_flex=1.0)


def test_palm_transform_round_trip(right):
    q = right.pose_from(palm_rz=0.3, palm_ry=-0.4, palm_rx=2.7, palm_tx=0.1, palm_tz=0.5)
    T = right.palm_transform(q)
    np.testing.assert_allclose(right.bone_frames(q)[0], T, atol=1e-12)
    q2 = right.with_palm_transform(right.rest_pose(), T)
    np.testing.assert_allclose(right.palm_transform(q2), T, atol=1e-12)
    with pytest.raises(ValueError, match="palm2world must be a rigid"):
        right.with_palm_transform(right.rest_pose(), np.diag([-1.0, 1, 1, 1]))


def test_joint_jacobian_matches_differences(right):
    rng = np.random.default_rng(11)
    names = ["index_pip", "middle_tip", "thumb_ip", "wrist"]
    for q in random_poses(right, rng, 3):
        P, J = right.joint_jacobian(q, names)
        for j in range(30):
            dq = np.zeros(30)
            dq[j] = 1e-6
            a = np.array([right.joints(q + dq)[n] for n in names])
            b = np.array([right.joints(q - dq)[n] for n in names])
            np.testing.assert_allclose(J[:, :, j], (a - b) / 2e-6, atol=1e-7)


def test_incident_faces_and_the_facet_a_surface_point_lies_on(right):
    inc = incident_faces(len(right.rest_vertices), right.faces)
    # every face is listed at each of its three corners, and nothing else is
    for v in (0, 100, 700):
        listed = set(inc[v][inc[v] >= 0].tolist())
        assert listed == set(np.flatnonzero((right.faces == v).any(axis=1)).tolist())
    # points on random facets: their facet is found from a corner, and they lie on the surface
    rng = np.random.default_rng(0)
    V = right.vertices(right.rest_pose())
    faces = rng.choice(len(right.faces), 200)
    b = rng.dirichlet([4.0, 4.0, 4.0], 200)          # well inside their triangles
    tri = V[right.faces[faces]]
    P = np.einsum("nk,nkj->nj", b, tri)
    corner = right.faces[faces, np.argmax(b, axis=1)]
    found, normal, dist = nearest_facets(P, corner, V, right.faces, inc)
    assert np.mean(found == faces) > 0.9
    hit = found == faces
    assert np.allclose(dist[hit], 0.0, atol=1e-12)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.allclose(normal[hit], (fn / np.linalg.norm(fn, axis=1, keepdims=True))[hit])
    # off the surface: the distance along the normal inside, to the nearest edge or corner outside
    one = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    P = np.array([[0.2, 0.2, 0.5], [2.0, 0.0, 0.0], [-1.0, -1.0, 0.0]])
    found, normal, dist = nearest_facets(P, np.zeros(3, int), one, np.array([[0, 1, 2]]), np.array([[0], [0], [0]]))
    assert found.tolist() == [0, 0, 0]
    assert np.allclose(normal, [0.0, 0.0, 1.0])
    assert dist == pytest.approx([0.5, 1.0, np.sqrt(2)])


def test_skin_cached_per_pose_is_the_same_whatever_the_call_order_and_safe_to_modify():
    """The whole skin is cached per pose for the solvers: a point set asked for before or after
    the whole skin, and joint positions by index or by name, agree exactly; modifying a returned
    array changes nothing the model returns later."""
    rng = np.random.default_rng(7)
    idx = np.sort(rng.choice(1000, 200, replace=False))
    for q in random_poses(HandModel.load("left"), rng, 3):
        first, second = HandModel.load("left"), HandModel.load("left")
        before = first.points(q, idx)                   # computed for these vertices only
        whole = second.vertices(q)
        assert np.array_equal(before, whole[idx]) and np.array_equal(before, second.points(q, idx))
        whole[:] = 0.0                                  # the caller's copy, not the cache
        before[:] = 0.0
        assert np.array_equal(first.vertices(q), second.vertices(q))
        assert np.array_equal(first.points(q, idx), second.vertices(q)[idx])
        J = first.jacobian(q, idx)
        assert np.array_equal(J[::7], first.jacobian(q, idx[::7]))
        names = list(first.joints(q))
        rows = [first.joint_index(n) for n in names]
        assert np.array_equal(first.joint_positions(q, rows), np.array([first.joints(q)[n] for n in names]))
    with pytest.raises(ValueError, match="joint"):
        first.joint_index("sixth_finger_tip")


@pytest.mark.parametrize("side", ["right", "left"])
def test_a_hand_with_other_finger_lengths_made_from_this_one_is_the_hand_built_afresh(side):
    """The fitter changes the finger lengths while it fits (`with_finger_length`, from the
    affine `length_directions`): the skin, joints and fingertips at any pose are those of the
    model built with those lengths, also after a change of width."""
    lengths = (1.04, 0.96, 1.03, 0.95, 1.06)
    made = HandModel.load(side, HandShape(width=1.05)).with_finger_length(lengths).with_width(0.95)
    built = HandModel.load(side, HandShape(width=0.95, finger_length=lengths))
    q = built.pose_from(index_mcp_flex=0.5, middle_pip_flex=0.8, ring_dip_flex=0.4, thumb_mcp_flex=0.3,
                        little_mcp_abd=0.1, palm_tz=0.4, palm_rx=0.3)
    assert made.shape == built.shape
    assert np.allclose(made.vertices(q), built.vertices(q), atol=1e-12)
    assert np.allclose(made.fingertips(q), built.fingertips(q), atol=1e-12)
    assert made.joints(q).keys() == built.joints(q).keys()
    assert all(np.allclose(made.joints(q)[k], built.joints(q)[k], atol=1e-12) for k in built.joints(q))
    # the lengths moved the fingers (and only the long fingers' and thumb's skin)
    plain = HandModel.load(side, HandShape(width=0.95))
    assert np.abs(made.fingertips(q) - plain.fingertips(q)).max() > 0.002
    with pytest.raises(ValueError, match="finger_length"):
        plain.with_finger_length((1.0, 1.0, 1.0, 1.0, 3.0))


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_skins_derivative_in_each_finger_length_is_the_difference_of_hands_built_afresh(side):
    """`finger_length_derivatives` (the LM's finger-length columns, without making the five
    longer models) against hands built with each finger a little longer: the skin is affine
    in each length, so the two agree to rounding."""
    lengths = (1.02, 0.97, 1.04, 0.99, 1.01)
    m = HandModel.load(side, HandShape(width=0.95)).with_finger_length(lengths)
    q = m.pose_from(index_mcp_flex=0.5, middle_pip_flex=0.8, ring_dip_flex=0.4, thumb_mcp_flex=0.3,
                    palm_tz=0.4, palm_rx=0.3, palm_rz=-0.5)
    idx = np.arange(0, len(m.rest_vertices), 4)
    D = m.finger_length_derivatives(q, idx)
    assert D.shape == (len(idx), 3, 5)
    for k in range(5):
        longer = list(lengths)
        longer[k] += 0.05
        built = HandModel.load(side, HandShape(width=0.95, finger_length=tuple(longer)))
        d = (built.points(q, idx) - m.points(q, idx)) / 0.05
        assert np.abs(d).max() > 0.05                   # (the finger moves: about its length)
        np.testing.assert_allclose(D[:, :, k], d, atol=1e-9)
    with pytest.raises(ValueError, match="idx out of range"):
        m.finger_length_derivatives(q, np.array([len(m.rest_vertices)]))
