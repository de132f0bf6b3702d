"""The desk scene: the desk plane, the layout lying on it, the camera, and the ground-truth transforms.

Frames (see cameras.py): the desk frame (world of the simulation: x right, y away from the
typist, z up, origin at the layout's top-left corner); the layout frame (x right, y towards the
typist, z = x × y into the desk, origin at the top-left corner of the layout's bounding box);
the camera frame (x right, y down, z forward).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..layout import Key, Layout
from .cameras import CameraRig

# layout -> desk: same origin and x; the layout's y (towards the typist) is the desk's -y, and
# its z (into the desk) the desk's -z. A rotation by pi about x, so still right-handed.
LAYOUT2WORLD = np.diag([1.0, -1.0, -1.0, 1.0])
DESK_NORMAL_WORLD = np.array([0.0, 0.0, 1.0])   # up, towards every camera above the desk


@dataclass(frozen=True)
class Scene:
    """A layout on the desk plane z = 0 seen by one camera."""

    layout: Layout
    camera: CameraRig

    @property
    def layout2world(self) -> np.ndarray:
        """(4, 4) float64 layout frame -> desk frame."""
        return LAYOUT2WORLD.copy()

    @property
    def world2cam(self) -> np.ndarray:
        """(4, 4) float64 desk frame -> camera frame."""
        return self.camera.world2cam

    @property
    def layout2cam(self) -> np.ndarray:
        """(4, 4) float64 layout frame -> camera frame (the file's gt_layout2cam)."""
        return self.world2cam @ LAYOUT2WORLD

    @property
    def desk_plane_world(self) -> tuple[np.ndarray, float]:
        """(normal (3,), d): the desk n.x + d = 0 in the desk frame, n up."""
        return DESK_NORMAL_WORLD.copy(), 0.0

    @property
    def plane_cam(self) -> np.ndarray:
        """(4,) float64 [nx, ny, nz, d] of the desk in the camera frame, n towards the camera.

        A world plane n.x + d = 0 maps to n_c = R n, d_c = d - n_c.t for x_c = R x + t.
        """
        T = self.world2cam
        n_c = T[:3, :3] @ DESK_NORMAL_WORLD
        d_c = 0.0 - n_c @ T[:3, 3]
        return np.array([*n_c, d_c])

    def layout_to_world(self, xy: np.ndarray) -> np.ndarray:
        """Points on the desk: xy (n, 2) metres layout frame -> (n, 3) desk frame (z = 0)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.stack([xy[:, 0], -xy[:, 1], np.zeros(len(xy))], axis=1)

    def world_to_layout(self, p: np.ndarray) -> np.ndarray:
        """(n, 3) desk frame -> (n, 2) layout frame xy (the height is dropped)."""
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        return np.stack([p[:, 0], -p[:, 1]], axis=1)

    def key_center_world(self, key: Key) -> np.ndarray:
        """(3,) the key's centre on the desk, desk frame."""
        return self.layout_to_world(np.array(key.center))[0]


def main_block_center(layout: Layout) -> np.ndarray:
    """(3,) desk-frame centre of the layout's bounding box on the desk (every shipped layout is
    one block: the ANSI/ISO main block, or a numeric pad)."""
    w, h = layout.size_m
    return np.array([0.5 * w, -0.5 * h, 0.0])
