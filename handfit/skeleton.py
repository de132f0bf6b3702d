"""The hand's skeleton: six serial D-H chains (palm + five phalange links), 30 DOF.

Chain 0 is the palm: three prismatic and three revolute D-H joints that place the palm's base
frame (at the wrist) in the world. Chains 1..5 are the thumb and the four long fingers, each
mounted on the palm's base frame:

    thumb:  TM abduction, TM twist, MCP flexion, IP flexion                 (4 DOF)
    finger: TM twist, MCP abduction, MCP flexion, PIP flexion, DIP flexion  (5 DOF each)

Sign conventions (the same for the left hand, which is the mirror image): flexion > 0 curls
towards the palm; MCP abduction > 0 turns the finger towards the thumb; thumb TM abduction > 0
lifts the thumb out of the palm plane towards the palm side.

A left hand is the right hand reflected in its palm's y-z plane: the reflection sits between the
palm chain (world motion, same meaning for both hands) and the finger chains.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .anatomy import LONG_FINGERS, HandAnatomy
from .kinematics import PRISMATIC, REVOLUTE, DHJoint, dh_from_axes

PALM_DOFS = ("palm_tx", "palm_ty", "palm_tz", "palm_rz", "palm_ry", "palm_rx")
THUMB_DOFS = ("thumb_tm_abd", "thumb_tm_twist", "thumb_mcp_flex", "thumb_ip_flex")
FINGER_DOF_SUFFIXES = ("tm_twist", "mcp_abd", "mcp_flex", "pip_flex", "dip_flex")
DOF_NAMES: tuple[str, ...] = (
    PALM_DOFS + THUMB_DOFS
    + tuple(f"{f}_{s}" for f in LONG_FINGERS for s in FINGER_DOF_SUFFIXES)
)
N_DOF = len(DOF_NAMES)
assert N_DOF == 30

_deg = np.deg2rad
# Anatomical limits, radians (metres for translations). Finger flexion and thumb ranges follow
# the joint ranges of Intel's articulated hand (../shared/data/intel-hand-model: MCP -5..100,
# PIP -5..100, DIP -5..90 degrees, abduction about +-10..20) widened slightly to the clinical
# active ranges; the finger TM twist (metacarpal rotation) is small by nature.
_LIMITS = {
    "palm_tx": (-3.0, 3.0), "palm_ty": (-3.0, 3.0), "palm_tz": (-3.0, 3.0),
    "palm_rz": (-np.pi, np.pi), "palm_ry": (-np.pi, np.pi), "palm_rx": (-np.pi, np.pi),
    "thumb_tm_abd": (_deg(-15), _deg(75)), "thumb_tm_twist": (_deg(-30), _deg(50)),
    "thumb_mcp_flex": (_deg(-10), _deg(65)), "thumb_ip_flex": (_deg(-20), _deg(85)),
}
_TWIST = {"index": 10, "middle": 5, "ring": 10, "little": 15}
_ABD = {"index": (-20, 20), "middle": (-15, 15), "ring": (-15, 15), "little": (-25, 20)}
for _f in LONG_FINGERS:
    _LIMITS[f"{_f}_tm_twist"] = (_deg(-_TWIST[_f]), _deg(_TWIST[_f]))
    _LIMITS[f"{_f}_mcp_abd"] = tuple(_deg(v) for v in _ABD[_f])
    _LIMITS[f"{_f}_mcp_flex"] = (_deg(-20), _deg(95))
    _LIMITS[f"{_f}_pip_flex"] = (_deg(-5), _deg(110))
    _LIMITS[f"{_f}_dip_flex"] = (_deg(-10), _deg(90))
LIMITS = np.array([_LIMITS[n] for n in DOF_NAMES], dtype=float)

# Rigid bones that carry skin. Each is a D-H frame of one chain.
BONE_NAMES: tuple[str, ...] = (
    ("palm", "thumb_metacarpal", "thumb_proximal", "thumb_distal")
    + tuple(f"{f}_{b}" for f in LONG_FINGERS for b in ("metacarpal", "proximal", "middle", "distal"))
)
N_BONES = len(BONE_NAMES)


def _frame(origin: np.ndarray, z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """A right-handed (4, 4) frame2world with the given z axis and x as close to x_hint as possible."""
    z = z / np.linalg.norm(z)
    x = x_hint - np.dot(x_hint, z) * z
    x /= np.linalg.norm(x)
    F = np.eye(4)
    F[:3, 0], F[:3, 1], F[:3, 2], F[:3, 3] = x, np.cross(z, x), z, origin
    return F


@dataclass
class Chain:
    """One serial chain. mount: (4, 4) frame 0 in the palm frame (world for the palm chain)."""

    name: str
    mount: np.ndarray
    joints: list[DHJoint]
    dofs: np.ndarray             # (n,) indices into q
    bone_at_frame: dict[int, int]  # D-H frame k (1-based) -> bone index
    point_names: dict[int, str]    # D-H frame k (0 = mount) -> joint name for reports


class Skeleton:
    """The 30-DOF D-H skeleton of one hand, built from an anatomy.

    mirror: True for a left hand (reflection x -> -x in the palm frame).
    """

    def __init__(self, anatomy: HandAnatomy, mirror: bool = False):
        self.mirror = bool(mirror)
        self.chains: list[Chain] = []
        self._build_palm()
        self._build_thumb(anatomy)
        for f, name in enumerate(LONG_FINGERS):
            self._build_finger(anatomy, name)
        self._flatten()

    # -- construction -------------------------------------------------------------------------
    def _build_palm(self) -> None:
        # Prismatic joints along world x, y, z, then the rotations z, y', x'' (intrinsic Euler).
        ex, ey, ez = np.eye(3)
        o = np.zeros(3)
        base = np.eye(4)
        base[:3, 0], base[:3, 1], base[:3, 2] = ey, ez, ex   # frame 0: z along world x
        joints, frames = dh_from_axes(
            base, [(o, ey), (o, ez), (o, ez), (o, ey), (o, ex)],
            [PRISMATIC, PRISMATIC, PRISMATIC, REVOLUTE, REVOLUTE, REVOLUTE], o)
        # Tool transform: the palm's base frame equals the world frame at q = 0.
        self.palm_tool = np.linalg.inv(frames[-1])
        self.chains.append(Chain("palm", base, joints, np.arange(6), {}, {}))

    def _build_thumb(self, an: HandAnatomy) -> None:
        th = an.thumb
        e = th.direction
        palmar = np.array([0.0, 0.0, -1.0])
        pp = palmar - np.dot(palmar, e) * e
        pp /= np.linalg.norm(pp)
        abd_axis = np.cross(e, pp)             # rotating e about it by + moves e towards palmar
        flex_axis = np.cross(e, th.pad_normal)  # rotating e about it by + moves e towards the pad
        L = th.lengths
        mcp = th.tm + L[0] * e
        ip = mcp + L[1] * e
        tip = ip + L[2] * e
        mount = _frame(th.tm, abd_axis, e)
        joints, _ = dh_from_axes(mount, [(th.tm, e), (mcp, flex_axis), (ip, flex_axis)],
                                 [REVOLUTE] * 4, tip)
        dofs = np.array([DOF_NAMES.index(n) for n in THUMB_DOFS])
        bones = {2: BONE_NAMES.index("thumb_metacarpal"), 3: BONE_NAMES.index("thumb_proximal"),
                 4: BONE_NAMES.index("thumb_distal")}
        names = {0: "thumb_tm", 2: "thumb_mcp", 3: "thumb_ip", 4: "thumb_tip"}
        self.chains.append(Chain("thumb", mount, joints, dofs, bones, names))

    def _build_finger(self, an: HandAnatomy, name: str) -> None:
        fa = an.fingers[name]
        u = fa.direction
        n = np.array([0.0, 0.0, 1.0])
        flex_axis = np.cross(n, u)
        flex_axis /= np.linalg.norm(flex_axis)
        L = fa.lengths
        pip = fa.mcp + L[0] * u
        dip = pip + L[1] * u
        tip = dip + L[2] * u
        meta = fa.mcp - fa.cmc
        mount = _frame(fa.cmc, meta, np.cross(n, meta))
        joints, _ = dh_from_axes(mount, [(fa.mcp, n), (fa.mcp, flex_axis), (pip, flex_axis), (dip, flex_axis)],
                                 [REVOLUTE] * 5, tip)
        dofs = np.array([DOF_NAMES.index(f"{name}_{s}") for s in FINGER_DOF_SUFFIXES])
        bones = {1: BONE_NAMES.index(f"{name}_metacarpal"), 3: BONE_NAMES.index(f"{name}_proximal"),
                 4: BONE_NAMES.index(f"{name}_middle"), 5: BONE_NAMES.index(f"{name}_distal")}
        names = {0: f"{name}_cmc", 1: f"{name}_mcp", 3: f"{name}_pip", 4: f"{name}_dip", 5: f"{name}_tip"}
        self.chains.append(Chain(name, mount, joints, dofs, bones, names))

    def _flatten(self) -> None:
        """Arrays for the vectorised forward kinematics and the bone/DOF dependency matrix."""
        js = [(c, j, d) for c in self.chains for j, d in zip(c.joints, c.dofs)]
        order = np.array([d for _, _, d in js])
        self._dof_of_joint = order
        self._theta0 = np.array([j.theta0 for _, j, _ in js])
        self._d0 = np.array([j.d0 for _, j, _ in js])
        self._a = np.array([j.a for _, j, _ in js])
        self._alpha = np.array([j.alpha for _, j, _ in js])
        self._is_rev = np.array([j.kind == REVOLUTE for _, j, _ in js])
        # depends[b, j]: bone b moves with DOF j (the palm's DOFs move every bone).
        self.depends = np.zeros((N_BONES, N_DOF), dtype=bool)
        self.depends[:, :6] = True
        for c in self.chains[1:]:
            for k, b in c.bone_at_frame.items():
                self.depends[b, c.dofs[:k]] = True
        self.joint_names = ["wrist"] + [nm for c in self.chains for _, nm in sorted(c.point_names.items())]
        # joint_depends[name]: (30,) bool, the DOFs that move that joint centre.
        self.joint_depends = {"wrist": np.arange(N_DOF) < 6}
        for c in self.chains[1:]:
            for k, nm in c.point_names.items():
                dep = np.arange(N_DOF) < 6
                dep[c.dofs[:k]] = True
                self.joint_depends[nm] = dep
        self.S = np.diag([-1.0, 1.0, 1.0, 1.0]) if self.mirror else np.eye(4)
        self._batch_fingers()

    def _batch_fingers(self) -> None:
        """Index arrays that let `forward` walk the five finger chains side by side.

        Step j of the walk multiplies every chain's frame by its j-th joint transform; the thumb,
        one joint shorter, multiplies by the identity in its last step (exact: x*1 + 0*y = x).
        frames[k, c] is then chain c's D-H frame k (0 = the mount).
        """
        fingers = self.chains[1:]
        n_steps = max(len(c.joints) for c in fingers)
        first = len(self.chains[0].joints)
        identity = sum(len(c.joints) for c in self.chains)      # an extra slot after the 30 joints
        step_t = np.full((n_steps, len(fingers)), identity)
        dof_k, dof_c, dof_i = [], [], []
        k = first
        for ci, c in enumerate(fingers):
            for j, d in enumerate(c.dofs):
                step_t[j, ci] = k
                k += 1
                dof_k.append(j)
                dof_c.append(ci)
                dof_i.append(d)
        self._step_t = step_t
        self._mounts = np.array([c.mount for c in fingers])
        self._finger_dof = (np.array(dof_i), np.array(dof_k), np.array(dof_c))
        bone_i, bone_k, bone_c = [], [], []
        for ci, c in enumerate(fingers):
            for kk, b in c.bone_at_frame.items():
                bone_i.append(b)
                bone_k.append(kk)
                bone_c.append(ci)
        self._finger_bone = (np.array(bone_i), np.array(bone_k), np.array(bone_c))
        # Joint centres chain by chain (wrist first, then each chain's frames in order): the
        # key order of Pose.points.
        names, pk, pc = [], [], []
        for ci, c in enumerate(fingers):
            for kk in sorted(c.point_names):
                names.append(c.point_names[kk])
                pk.append(kk)
                pc.append(ci)
        self._point_names = ["wrist"] + names
        self._finger_point = (np.array(pk), np.array(pc))
        self._is_rev_dofs = self._is_rev_dof()
        self._cos_alpha, self._sin_alpha = np.cos(self._alpha), np.sin(self._alpha)
        palm = self.chains[0]
        as_int = lambda *rows: np.ascontiguousarray(np.array(rows, dtype=np.int64))
        # `kernels.forward_kinematics`' arguments before q, contiguous and typed once
        self._fk_args = (
            self._dof_of_joint.astype(np.int64), self._theta0.astype(np.float64), self._d0.astype(np.float64),
            self._a.astype(np.float64), self._cos_alpha, self._sin_alpha, self._is_rev.copy(),
            np.ascontiguousarray(palm.mount, dtype=np.float64), len(palm.dofs),
            np.ascontiguousarray(self.palm_tool @ self.S), np.ascontiguousarray(self._mounts, dtype=np.float64),
            np.ascontiguousarray(self._step_t, dtype=np.int64), as_int(*self._finger_dof), as_int(*self._finger_bone),
            as_int(*self._finger_point), -1.0 if self.mirror else 1.0)

    # -- forward kinematics --------------------------------------------------------------------
    def forward(self, q: np.ndarray) -> "Pose":
        """Forward kinematics (eq. 3 per chain) at pose q: (30,) float64.

        Returns a Pose with bone2world (20, 4, 4), the world axis and origin of every DOF
        (30, 3) each, and named joint positions.
        """
        q = np.ascontiguousarray(q, dtype=np.float64)
        bones = np.empty((N_BONES, 4, 4))
        axes = np.empty((N_DOF, 3))
        origins = np.empty((N_DOF, 3))
        P = np.empty((len(self._point_names), 3))
        kernels.forward_kinematics(q, *self._fk_args, bones, axes, origins, P)
        return Pose(bone2world=bones, axes=axes, origins=origins, is_revolute=self._is_rev_dofs.copy(),
                    point_array=P, point_names=self._point_names)

    def _is_rev_dof(self) -> np.ndarray:
        out = np.ones(N_DOF, dtype=bool)
        out[:3] = False
        return out


@dataclass
class Pose:
    """Result of forward kinematics.

    bone2world: (20, 4, 4); axes: (30, 3) unit world direction of each DOF's axis (revolute) or
    of its translation (prismatic), sign included so that d(point)/dq = axis x (point - origin);
    origins: (30, 3) a point on each axis; is_revolute: (30,) bool; point_array: (n, 3) the
    named joint positions, in the order of point_names; points: joint name -> (3,), the same
    (built when first asked for: the solvers' inner loops read point_array).
    """

    bone2world: np.ndarray
    axes: np.ndarray
    origins: np.ndarray
    is_revolute: np.ndarray
    point_array: np.ndarray
    point_names: list[str]
    _points: dict[str, np.ndarray] | None = None

    @property
    def points(self) -> dict[str, np.ndarray]:
        if self._points is None:
            self._points = dict(zip(self.point_names, self.point_array))
        return self._points
