"""Another skinned hand mesh, retargeted onto our skeleton.

The fitter must be measured on data it was not made from, so the virtual typist can render a
skin that is not ours: for instance the MakeHuman hand (a CC0 mesh with its own bones and
weights). Retargeting binds that mesh to our skeleton:

1. map its bones onto ours by name (`MAKEHUMAN_BONES` for MakeHuman's rig);
2. build a canonical frame for every bone of both skeletons from joint positions (origin at the
   bone's head, y along the bone, z towards the back of the hand);
3. move every vertex into our rest pose bone by bone: v' = sum_b w_b C_b^ours A_b (C_b^theirs)^-1 v,
   where A_b stretches along the bone by our bone length over theirs and across it by the ratio
   of the two hands' knuckle spans (so their proportions of thickness are kept);
4. pose it with our skeleton by linear blend skinning, like our own skin.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .anatomy import LONG_FINGERS
from .mesh import quads_to_triangles
from .model import HandModel
from .skeleton import BONE_NAMES

MAKEHUMAN_BONES = {
    "wrist.R": "palm",
    "finger1-1.R": "thumb_metacarpal", "finger1-2.R": "thumb_proximal", "finger1-3.R": "thumb_distal",
    **{f"metacarpal{k}.R": f"{f}_metacarpal" for k, f in enumerate(LONG_FINGERS, start=1)},
    **{f"finger{k}-{j}.R": f"{f}_{b}" for k, f in enumerate(LONG_FINGERS, start=2)
       for j, b in enumerate(("proximal", "middle", "distal"), start=1)},
}


def _our_bone_ends(model: HandModel) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Head and tail of each of our bones at the rest pose (right-hand palm frame)."""
    j = model.joints(model.rest_pose())
    if model.side == "left":
        j = {k: v * np.array([-1.0, 1.0, 1.0]) for k, v in j.items()}
    ends = {"palm": (j["wrist"], j["middle_mcp"]),
            "thumb_metacarpal": (j["thumb_tm"], j["thumb_mcp"]),
            "thumb_proximal": (j["thumb_mcp"], j["thumb_ip"]),
            "thumb_distal": (j["thumb_ip"], j["thumb_tip"])}
    for f in LONG_FINGERS:
        ends[f"{f}_metacarpal"] = (j[f"{f}_cmc"], j[f"{f}_mcp"])
        ends[f"{f}_proximal"] = (j[f"{f}_mcp"], j[f"{f}_pip"])
        ends[f"{f}_middle"] = (j[f"{f}_pip"], j[f"{f}_dip"])
        ends[f"{f}_distal"] = (j[f"{f}_dip"], j[f"{f}_tip"])
    return ends


def _canonical_frame(head: np.ndarray, tail: np.ndarray, dorsal: np.ndarray) -> np.ndarray:
    """(4, 4) frame2world: origin head, y along the bone, z towards `dorsal`."""
    y = tail - head
    y = y / np.linalg.norm(y)
    z = dorsal - np.dot(dorsal, y) * y
    z /= np.linalg.norm(z)
    F = np.eye(4)
    F[:3, 0], F[:3, 1], F[:3, 2], F[:3, 3] = np.cross(y, z), y, z, head
    return F


def _dorsal(wrist, index_mcp, little_mcp) -> np.ndarray:
    """Back-of-hand normal of a right hand from three joints."""
    n = np.cross(little_mcp - wrist, index_mcp - wrist)
    return n / np.linalg.norm(n)


@dataclass
class RetargetedSkin:
    """A foreign skin bound to our skeleton (right-hand data; mirrored for a left model).

    rest_vertices: (V', 3) in our palm frame at our rest pose; faces: (F', 3);
    bone_index / bone_weight: (V', 4) into our bones.
    """

    model: HandModel
    rest_vertices: np.ndarray
    faces: np.ndarray
    bone_index: np.ndarray
    bone_weight: np.ndarray

    @classmethod
    def from_npz(cls, path: str | Path, model: HandModel) -> "RetargetedSkin":
        """Load a skinned hand in the MakeHuman export format (see ../shared/data/README.md).

        Keys: vertices_m (V, 3), quads (Q, 4) or triangles (F, 3), weights (V, B), bone_names (B,),
        bone_head_m / bone_tail_m (B, 3). Raises ValueError naming the file and the key.
        """
        path = Path(path)
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable .npz skin file ({exc})") from None
        need = ["vertices_m", "weights", "bone_names", "bone_head_m", "bone_tail_m"]
        for k in need:
            if k not in data:
                raise ValueError(f"{path}: skin file has no '{k}'")
        if "quads" not in data and "triangles" not in data:
            raise ValueError(f"{path}: skin file has neither 'quads' nor 'triangles'")
        names = [str(n) for n in data["bone_names"]]
        missing = [n for n in MAKEHUMAN_BONES if n not in names]
        if missing:
            raise ValueError(f"{path}: bone_names lacks {missing[0]} (expected MakeHuman's right-hand rig)")
        V = np.asarray(data["vertices_m"], dtype=float)
        W = np.asarray(data["weights"], dtype=float)
        heads = {n: np.asarray(h, float) for n, h in zip(names, data["bone_head_m"])}
        tails = {n: np.asarray(t, float) for n, t in zip(names, data["bone_tail_m"])}
        faces = (quads_to_triangles(np.asarray(data["quads"]), V) if "quads" in data
                 else np.asarray(data["triangles"], dtype=np.int64))
        return cls._bind(model, V, faces, W, names, heads, tails)

    @classmethod
    def _bind(cls, model, V, faces, W, names, heads, tails) -> "RetargetedSkin":
        # 1-2. canonical frames of their bones and ours.
        their_dorsal = _dorsal(heads["wrist.R"], heads["finger2-1.R"], heads["finger5-1.R"])
        right = HandModel.load("right", model.shape) if model.side == "left" else model
        ours = _our_bone_ends(right)
        our_dorsal = _dorsal(ours["palm"][0], ours["index_proximal"][0], ours["little_proximal"][0])
        their_span = np.linalg.norm(heads["finger2-1.R"] - heads["finger5-1.R"])
        our_span = np.linalg.norm(ours["index_proximal"][0] - ours["little_proximal"][0])
        across = our_span / their_span
        n_ours = len(BONE_NAMES)
        Wm = np.zeros((len(V), n_ours))
        moved = np.zeros((len(V), 3))
        Vh = np.concatenate([V, np.ones((len(V), 1))], axis=1)
        for theirs, mine in MAKEHUMAN_BONES.items():
            b = names.index(theirs)
            w = W[:, b]
            if not np.any(w > 0):
                continue
            h, t = heads[theirs], tails[theirs]
            if theirs == "wrist.R":      # their wrist bone is short: span the palm like ours
                t = heads["finger3-1.R"]
            Ct = _canonical_frame(h, t, their_dorsal)
            Co = _canonical_frame(*ours[mine], our_dorsal)
            along = np.linalg.norm(ours[mine][1] - ours[mine][0]) / np.linalg.norm(t - h)
            A = np.diag([across, along, across, 1.0])
            M = Co @ A @ np.linalg.inv(Ct)
            # 3. each bone's share of the vertex, moved by that bone.
            moved += w[:, None] * (Vh @ M.T)[:, :3]
            Wm[:, BONE_NAMES.index(mine)] += w
        total = Wm.sum(axis=1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError("skin has vertices with no weight on the mapped bones")
        moved /= total
        Wm /= total
        idx = np.argsort(-Wm, axis=1)[:, :4]
        wts = np.take_along_axis(Wm, idx, axis=1)
        wts /= wts.sum(axis=1, keepdims=True)
        # Faces outwards: normals should mostly point away from the bone they sit on.
        a, b_, c = (moved[faces[:, i]] for i in range(3))
        fn = np.cross(b_ - a, c - a)
        centre = (a + b_ + c) / 3.0
        if np.mean(np.einsum("ij,ij->i", fn, centre - moved.mean(0))) < 0:
            faces = faces[:, ::-1].copy()
        if model.side == "left":
            moved = moved * np.array([-1.0, 1.0, 1.0])
            faces = faces[:, ::-1].copy()
        return cls(model=model, rest_vertices=moved, faces=np.ascontiguousarray(faces),
                   bone_index=idx, bone_weight=wts)

    def vertices(self, q) -> np.ndarray:
        """(V', 3) the foreign skin at pose q of our skeleton (eq. 1), world frame."""
        G = self.model._posed(q).G[:, :3, :]                          # (20, 3, 4)
        B = np.einsum("nk,nkij->nij", self.bone_weight, G[self.bone_index])
        vh = np.concatenate([self.rest_vertices, np.ones((len(self.rest_vertices), 1))], axis=1)
        return np.einsum("nij,nj->ni", B, vh)
