"""HandModel: the skinned 30-DOF hand (skin + D-H skeleton + linear blend skinning + Jacobian).

    model = HandModel.load(side="right")
    q = model.rest_pose()                  # (30,)
    V = model.vertices(q)                  # (V, 3) metres, world frame
    J = model.jacobian(q, idx)             # (n, 3, 30), eq. 5, analytic

World frame: whatever frame the palm DOFs place the hand in (the trackers use the camera frame).
At q = rest_pose() the palm frame is the world frame.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from .anatomy import FINGERS, HandAnatomy, HandShape, default_anatomy
from . import kernels
from .mesh import vertex_normals
from .skeleton import BONE_NAMES, DOF_NAMES, LIMITS, N_BONES, N_DOF, Pose, Skeleton
from .skin import build_skin

# The step of finger_length_derivatives' difference quotients (exact: the skin is affine in a length).
_LENGTH_STEP = 0.1

SIDES = ("right", "left")
# (side, HandShape) -> the `length_directions` of models built so: every model made from one of
# them shares its entry, and so do two trackers' (or a worker's warm-up's and its track's).
_LENGTH_DIRS: dict = {}


@dataclass
class _Posed:
    """Cache of one pose's skinning transforms (the solvers call several methods per pose)."""

    q: np.ndarray
    pose: Pose
    G: np.ndarray  # (20, 4, 4) bone2world @ inv(bone2world at rest): eq. 1's M_i M_i0^-1
    G34: np.ndarray  # (20, 3, 4) its top three rows, contiguous
    V: np.ndarray | None = None  # (V, 3) the whole skin at this pose, once asked for


class HandModel:
    """A skinned hand. Use `HandModel.load`; see the module docstring."""

    def __init__(self, side: str, shape: HandShape):
        if side not in SIDES:
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        self.side = side
        self.shape = shape
        anatomy = default_anatomy(shape)
        self._anatomy: HandAnatomy | None = anatomy
        self.skeleton = Skeleton(anatomy, mirror=(side == "left"))
        skin = build_skin(anatomy)
        mirror = np.array([-1.0, 1.0, 1.0]) if side == "left" else np.ones(3)
        # Rest skin in the palm frame (= world at the rest pose); a left hand is reflected and its
        # triangles reversed so that they still face outwards.
        self.rest_vertices = np.ascontiguousarray(skin.vertices * mirror, dtype=np.float64)
        self.faces = skin.triangles if side == "right" else skin.triangles[:, ::-1].copy()
        # (contiguous int64 / float64: the compiled skinning loops take them as they are)
        self.bone_index = np.ascontiguousarray(skin.bone_index, dtype=np.int64)
        self.bone_weight = np.ascontiguousarray(skin.bone_weight, dtype=np.float64)
        self.fingertip_index = skin.fingertip_index
        self.region = skin.region
        rest_pose = self.skeleton.forward(self.rest_pose())
        self._rest_inv = np.linalg.inv(rest_pose.bone2world)
        self._moves = np.ascontiguousarray(self.skeleton.depends, dtype=np.float64)  # (20, 30) bone moves with DOF
        self._all = np.arange(len(self.rest_vertices))
        self._width_dir: np.ndarray | None = None     # see width_direction
        self._length_dirs: dict = _LENGTH_DIRS.setdefault((side, shape), {})   # see length_directions
        self._cache: _Posed | None = None
        # `_fill_jacobian` relies on the DOF order: three translations, then rotations.
        assert not self.skeleton._is_rev_dof()[:3].any() and self.skeleton._is_rev_dof()[3:].all()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def load(cls, side: str = "right", shape: HandShape | dict | None = None) -> "HandModel":
        """The model for one hand. shape: HandShape, a dict of its fields, or None (default)."""
        if isinstance(shape, dict):
            try:
                shape = HandShape(**shape)
            except TypeError as exc:
                raise ValueError(f"shape: {exc}") from None
        elif shape is None:
            shape = HandShape()
        elif not isinstance(shape, HandShape):
            raise ValueError(f"shape must be a HandShape, a dict or None, got {type(shape).__name__}")
        return cls(side, shape)

    def with_shape(self, shape: HandShape) -> "HandModel":
        """The same hand with other shape parameters (same vertex order and faces)."""
        return HandModel(self.side, shape)

    @property
    def anatomy(self) -> HandAnatomy:
        """The parametric description of this hand's shape (see anatomy.default_anatomy)."""
        if self._anatomy is None:
            self._anatomy = default_anatomy(self.shape)
        return self._anatomy

    @property
    def width_direction(self) -> np.ndarray:
        """(V, 3) how far each rest vertex moves per unit of shape.width, palm frame (metres).

        The width scales the skin's cross-sections about the bones and leaves the skeleton and the
        skinning weights alone, and the skin is built from it by linear steps (rings of points
        about the bones, then subdivision): the rest skin is affine in the width, exactly. Built
        when first asked for (one more skin), shared by `with_width`'s models."""
        if self._width_dir is None:
            step = 0.1 if self.shape.width + 0.1 <= 2.0 else -0.1
            wider = default_anatomy(replace(self.shape, width=self.shape.width + step))
            mirror = np.array([-1.0, 1.0, 1.0]) if self.side == "left" else np.ones(3)
            self._width_dir = (build_skin(wider).vertices * mirror - self.rest_vertices) / step
        return self._width_dir

    @property
    def length_directions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """How the hand changes per unit of each finger's length factor (HandShape.finger_length,
        thumb to little): (rest vertices (5, V, 3) palm frame metres, the skeleton's D-H offsets
        d (5, 30) and lengths a (5, 30)).

        A length factor stretches the finger's three bones and leaves the rest alone; skeleton
        and skin are built from the bone lengths by linear steps, so both are affine in each
        factor, exactly (tests check it against models built afresh). Built when first asked for
        (five more skeletons and skins, about half a second), shared by the models `with_width`
        and `with_finger_length` make from this one."""
        if "dirs" not in self._length_dirs:
            mirror = np.array([-1.0, 1.0, 1.0]) if self.side == "left" else np.ones(3)
            rest_d0, rest_a = self.skeleton._d0, self.skeleton._a
            dV, dd, da = [], [], []
            for k in range(5):
                fl = list(self.shape.finger_length)
                step = 0.1 if fl[k] + 0.1 <= 2.0 else -0.1
                fl[k] += step
                an = default_anatomy(replace(self.shape, finger_length=tuple(fl)))
                sk = Skeleton(an, mirror=(self.side == "left"))
                dV.append((build_skin(an).vertices * mirror - self.rest_vertices) / step)
                dd.append((sk._d0 - rest_d0) / step)
                da.append((sk._a - rest_a) / step)
            self._length_dirs["dirs"] = (np.array(dV), np.array(dd), np.array(da))
        return self._length_dirs["dirs"]

    def with_finger_length(self, finger_length) -> "HandModel":
        """This hand with shape.finger_length = finger_length ((5,) factors, thumb to little),
        made from it without building a skin or a skeleton (see `length_directions`): the LM
        solver changes the lengths while it fits. The same model when they are its own."""
        fl = tuple(float(v) for v in finger_length)
        if fl == self.shape.finger_length:
            return self
        shape = replace(self.shape, finger_length=fl)     # (HandShape checks the range)
        dV, dd, da = self.length_directions
        delta = np.asarray(fl) - np.asarray(self.shape.finger_length)       # (5,)
        out = copy.copy(self)
        out.shape = shape
        out._anatomy = None
        out.rest_vertices = np.ascontiguousarray(self.rest_vertices + np.tensordot(delta, dV, axes=1))
        sk = copy.copy(self.skeleton)
        sk._d0 = self.skeleton._d0 + delta @ dd
        sk._a = self.skeleton._a + delta @ da
        args = list(self.skeleton._fk_args)
        args[2], args[3] = np.ascontiguousarray(sk._d0, dtype=np.float64), np.ascontiguousarray(sk._a, dtype=np.float64)
        sk._fk_args = tuple(args)
        out.skeleton = sk
        out._rest_inv = np.linalg.inv(sk.forward(out.rest_pose()).bone2world)
        out._cache = None
        return out

    def finger_length_derivatives(self, q, idx) -> np.ndarray:
        """(n, 3, 5) how the skinned vertices idx at pose q move per unit of each finger's length
        factor (thumb to little), world frame, unscaled.

        The skin at fixed joint angles is affine in each factor (`length_directions`), so one
        difference quotient per factor is the derivative, exactly. It is taken without making
        the five longer models (`with_finger_length`: a copy, a skeleton and its rest inverse
        each), which cost several times the rest while the LM fits the lengths:
        1. the skin at q;
        2. per factor k: the skeleton's D-H offsets and lengths moved by step * (dd_k, da_k),
           its forward kinematics at q and at rest, G_k = M(q) M(rest)^-1;
        3. the rest skin moved by step * dV_k, skinned with G_k, minus the skin of 1., over the step.
        M(rest)^-1 of 2. depends on the shape alone: it is made once per skeleton (`_lengthened_rest_inv`).
        """
        q = np.ascontiguousarray(self._check_q(q), dtype=np.float64)
        idx = self._check_idx(idx).astype(np.int64)
        dV = self.length_directions[0]
        base = np.empty((len(idx), 3))
        kernels.skin(self._posed(q).G34, self.bone_index, self.bone_weight, self.rest_vertices, idx, base)
        fk_args, rest_inv = self._lengthened_rest_inv()
        at_q = np.empty((N_BONES, 4, 4))
        axes, origins = np.empty((N_DOF, 3)), np.empty((N_DOF, 3))
        points = np.empty((len(self.skeleton._point_names), 3))
        x = np.empty((len(idx), 3))
        out = np.empty((len(idx), 3, 5))
        for k in range(5):
            kernels.forward_kinematics(q, *fk_args[k], at_q, axes, origins, points)
            G34 = np.ascontiguousarray((at_q @ rest_inv[k])[:, :3, :])
            kernels.skin(G34, self.bone_index, self.bone_weight, self.rest_vertices + _LENGTH_STEP * dV[k], idx, x)
            out[:, :, k] = (x - base) / _LENGTH_STEP
        return out

    def _lengthened_rest_inv(self):
        """For each finger k: the skeleton's forward-kinematics arguments with its D-H offsets and
        lengths moved by _LENGTH_STEP * (dd_k, da_k), and M(rest)^-1 of that skeleton (5 of
        (N_BONES, 4, 4)); made once per skeleton (a model made with another shape has its own)."""
        cached = getattr(self, "_lengthened", None)
        if cached is not None and cached[0] is self.skeleton:
            return cached[1], cached[2]
        _, dd, da = self.length_directions
        args = list(self.skeleton._fk_args)
        d0, a = args[2], args[3]
        rest = np.zeros(N_DOF)
        at_rest = np.empty((N_BONES, 4, 4))
        axes, origins = np.empty((N_DOF, 3)), np.empty((N_DOF, 3))
        points = np.empty((len(self.skeleton._point_names), 3))
        fk_args, rest_inv = [], []
        for k in range(5):
            args[2], args[3] = d0 + _LENGTH_STEP * dd[k], a + _LENGTH_STEP * da[k]
            fk_args.append(tuple(args))
            kernels.forward_kinematics(rest, *args, at_rest, axes, origins, points)
            rest_inv.append(np.linalg.inv(at_rest))
        self._lengthened = (self.skeleton, fk_args, rest_inv)
        return fk_args, rest_inv

    def with_width(self, width: float) -> "HandModel":
        """This hand with shape.width = width, made from it without building a skin (see
        `width_direction`): the solvers change the width while they fit. The same model when
        the width is its own."""
        width = float(width)
        if width == self.shape.width:
            return self
        shape = replace(self.shape, width=width)        # (HandShape checks the range)
        out = copy.copy(self)
        out.shape = shape
        out._anatomy = None                 # (built when asked for: the solvers never ask)
        out.rest_vertices = self.rest_vertices + (width - self.shape.width) * self.width_direction
        out._cache = None
        return out

    # -- the DOFs -------------------------------------------------------------------------------
    n_dof = N_DOF
    dof_names: tuple[str, ...] = DOF_NAMES
    bone_names: tuple[str, ...] = BONE_NAMES
    fingers: tuple[str, ...] = FINGERS

    @property
    def limits(self) -> np.ndarray:
        """(30, 2) float64 lower/upper limit per DOF, radians or metres."""
        return LIMITS.copy()

    def rest_pose(self) -> np.ndarray:
        """(30,) the pose the skin was generated in: flat hand, fingers straight, palm frame = world."""
        return np.zeros(N_DOF)

    def pose_from(self, **named: float) -> np.ndarray:
        """A (30,) pose from DOF names, e.g. pose_from(index_mcp_flex=0.5); others at rest."""
        q = self.rest_pose()
        for k, v in named.items():
            if k not in DOF_NAMES:
                raise ValueError(f"unknown DOF name {k!r}")
            q[DOF_NAMES.index(k)] = v
        return q

    @staticmethod
    def palm_transform(q) -> np.ndarray:
        """(4, 4) the rigid transform the six palm DOFs make: T(tx, ty, tz) Rz(rz) Ry(ry) Rx(rx).

        For a left hand the palm's base frame is this transform times the mirror diag(-1, 1, 1).
        """
        q = np.asarray(q, dtype=float)
        tx, ty, tz, rz, ry, rx = q[:6]
        cz, sz, cy, sy, cx, sx = np.cos(rz), np.sin(rz), np.cos(ry), np.sin(ry), np.cos(rx), np.sin(rx)
        T = np.eye(4)
        T[:3, :3] = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]]) @ \
            np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]]) @ np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
        T[:3, 3] = (tx, ty, tz)
        return T

    @staticmethod
    def with_palm_transform(q, palm2world: np.ndarray) -> np.ndarray:
        """q with its six palm DOFs set so that palm_transform(q) == palm2world (a rigid (4, 4))."""
        T = np.asarray(palm2world, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"palm2world must be (4, 4), got {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("palm2world must be a rigid transform (a rotation, no reflection)")
        out = np.array(q, dtype=float, copy=True)
        ry = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
        rz = np.arctan2(R[1, 0], R[0, 0])
        rx = np.arctan2(R[2, 1], R[2, 2])
        out[:6] = (*T[:3, 3], rz, ry, rx)
        return out

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """q clipped into the limits."""
        return np.clip(q, LIMITS[:, 0], LIMITS[:, 1])

    # -- posing ---------------------------------------------------------------------------------
    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (N_DOF,):
            raise ValueError(f"q must have shape (30,), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q must be finite")
        return q

    def _posed(self, q) -> _Posed:
        q = self._check_q(q)
        c = self._cache
        if c is not None and np.array_equal(c.q, q):
            return c
        pose = self.skeleton.forward(q)
        G = pose.bone2world @ self._rest_inv
        self._cache = _Posed(q=q.copy(), pose=pose, G=G, G34=np.ascontiguousarray(G[:, :3, :]))
        return self._cache

    def _check_idx(self, idx) -> np.ndarray:
        if idx is None:
            return np.arange(len(self.rest_vertices))
        idx = np.asarray(idx)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError("idx must be a 1-D integer array of vertex indices")
        if idx.size and (idx.min() < 0 or idx.max() >= len(self.rest_vertices)):
            raise ValueError(f"idx out of range 0..{len(self.rest_vertices) - 1}")
        return idx

    def points(self, q, idx=None) -> np.ndarray:
        """Skinned positions of the vertices idx (eq. 1). Returns (n, 3) metres, world frame.

        1. G_i = M_i M_i0^-1 for every bone (the pose's transform relative to the rest pose);
        2. v = sum_i w_i G_i v0 over the vertex's (at most four) bones (`kernels.skin`).
        """
        posed = self._posed(q)
        if idx is None:
            return self._skin(posed).copy()
        idx = self._check_idx(idx)
        if posed.V is not None:             # the whole skin is known at this pose already
            return posed.V.take(idx, axis=0)
        out = np.empty((len(idx), 3))
        kernels.skin(posed.G34, self.bone_index, self.bone_weight, self.rest_vertices, idx.astype(np.int64), out)
        return out

    def _skin(self, posed: _Posed) -> np.ndarray:
        """(V, 3) the whole skin at a posed cache entry (kept there; callers must not modify it).
        Eq. 1 as `points`, one compiled loop over the vertices."""
        if posed.V is None:
            posed.V = np.empty((len(self.rest_vertices), 3))
            kernels.skin(posed.G34, self.bone_index, self.bone_weight, self.rest_vertices, self._all, posed.V)
        return posed.V

    def vertices(self, q) -> np.ndarray:
        """(V, 3) the whole skin at pose q, metres, world frame."""
        return self.points(q, None)

    def normals(self, q) -> np.ndarray:
        """(V, 3) unit outward vertex normals at pose q."""
        return vertex_normals(self.vertices(q), self.faces)

    def fingertips(self, q) -> np.ndarray:
        """(5, 3) the fingertip pad points (where a finger touches a key), thumb to little."""
        return self.points(q, self.fingertip_index)

    def joints(self, q) -> dict[str, np.ndarray]:
        """Named joint centres at pose q: name -> (3,) metres (wrist, *_mcp, *_pip, ..., *_tip)."""
        return dict(self._posed(q).pose.points)

    def joint_index(self, name: str) -> int:
        """The row of joint centre `name` in `joint_positions` (see `joints`)."""
        names = self.skeleton.joint_names
        if name not in names:
            raise ValueError(f"unknown joint name {name!r}")
        return names.index(name)

    def joint_positions(self, q, idx) -> np.ndarray:
        """(n, 3) the joint centres idx (`joint_index` of their names) at pose q, metres."""
        return self._posed(q).pose.point_array[idx]

    def joint_jacobian(self, q, names) -> tuple[np.ndarray, np.ndarray]:
        """Positions and Jacobians of named joint centres (see `joints`).

        Returns (points (n, 3), J (n, 3, 30)): a joint centre moves rigidly with the DOFs of its
        chain before it (and the palm's), dx/dq_j = omega_j x (x - o_j) or omega_j.
        """
        posed = self._posed(q)
        pose = posed.pose
        P = np.array([pose.points[n] for n in names])
        dep = np.array([self.skeleton.joint_depends[n] for n in names])          # (n, 30)
        rel = P[:, None, :] - pose.origins[None]
        J = np.cross(pose.axes[None], rel)
        J[:, ~pose.is_revolute] = pose.axes[None, ~pose.is_revolute]
        J *= dep[:, :, None]
        return P, J.transpose(0, 2, 1)

    def bone_frames(self, q) -> np.ndarray:
        """(20, 4, 4) bone2world of every bone (order: bone_names)."""
        return self._posed(q).pose.bone2world.copy()

    def jacobian(self, q, idx=None) -> np.ndarray:
        """The model Jacobian L = dx/dq of eq. 5 at the vertices idx, analytic.

        Returns (n, 3, 30). For a skinned point x = sum_i w_i G_i v0 and a DOF j that moves the
        bones i in A_j: dx/dq_j = sum_{i in A_j} w_i (omega_j x (G_i v0 - o_j)) for a revolute DOF
        (world axis omega_j through o_j), sum_{i in A_j} w_i omega_j for a prismatic one.
        1. x_ik = G_i v0 for the point's four bones;
        2. D_kj = w_k [bone k moves with DOF j];
        3. S_j = sum_k D_kj x_k and W_j = sum_k D_kj;
        4. revolute: omega_j x (S_j - W_j o_j); prismatic: W_j omega_j.
        """
        posed = self._posed(q)
        idx = self._check_idx(idx)
        J = np.empty((len(idx), 3, N_DOF))
        self._fill_jacobian(posed, idx, J)
        return J

    def _fill_jacobian(self, posed: _Posed, idx: np.ndarray, J: np.ndarray, scale: float | None = None) -> None:
        """`jacobian` into J (n, 3, 30) (a view will do), its revolute columns times `scale` if
        given (the hand scaled about its wrist). idx unchecked: for the solvers' inner loops."""
        pose = posed.pose
        kernels.fill_jacobian(posed.G34, self.bone_index, self.bone_weight, self.rest_vertices, self._moves,
                              pose.axes, pose.origins, np.asarray(idx, dtype=np.int64),
                              1.0 if scale is None else float(scale), J)
