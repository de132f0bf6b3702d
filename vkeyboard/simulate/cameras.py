"""Camera presets of the virtual typist: where the depth camera sits and what it looks like.

The simulation's world frame is the DESK frame: origin at the layout's top-left corner (on the
desk), x to the right along the key rows, y away from the typist (towards the top row and the
monitor), z up out of the desk. Metres.

Presets (both 640x480 at 30 frames per second with the intrinsics of an Intel RealSense SR305,
fx = fy = 476.007, cx = 313.683, cy = 242.755, as in ../shared/data/README.md):

- `top`: 0.45 m above the desk looking straight down on the centre of the keyboard's main block.
  The image is oriented as the typist sees the desk: the typist is at the BOTTOM of the image,
  the left hand on the image's LEFT, the top key row towards the image's top.
- `front`: on the monitor, beyond the keyboard, looking back down at it at 45 degrees from
  0.5 m away (the way a sensor clipped to a monitor would). Such a camera faces the typist, so in
  its image the typist is at the TOP, the keyboard's top row near the image's bottom, and the
  LEFT hand appears on the image's RIGHT (the image is not mirrored). Fingertips face the camera;
  the backs of the hands hide the palms.

`meta["camera"]` and `meta["camera_view"]` in a simulated file record which preset was used and
this orientation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PRESETS = ("top", "front")

# Intel RealSense SR305 depth intrinsics at 640x480 (../shared/data/README.md).
SR305_K = np.array([[476.007, 0.0, 313.683], [0.0, 476.007, 242.755], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraSettings:
    """Geometry of the presets and the per-sequence placement jitter.

    top_height_m: height of the `top` camera above the desk.
    front_distance_m, front_elevation_deg: the `front` camera's distance from the look-at point
        and how far below the horizontal it looks.
    front_target_back_m: the `front` camera aims this far towards the typist from the main
        block's centre (so that the hands, which lie towards the typist, are in view too).
    jitter_position_m, jitter_angle_deg: uniform placement noise per sequence (a camera is
        never mounted exactly), per axis.
    """

    top_height_m: float = 0.45
    front_distance_m: float = 0.50
    front_elevation_deg: float = 45.0
    front_target_back_m: float = 0.04
    jitter_position_m: float = 0.01
    jitter_angle_deg: float = 1.5


@dataclass(frozen=True)
class CameraRig:
    """A depth camera in the desk frame.

    name: the preset ("top" | "front"). K: (3, 3) float64 intrinsics. size: (H, W) pixels.
    fps: frames per second. cam2world: (4, 4) float64 rigid, camera frame (x right, y down,
    z forward) -> desk frame. view: how the image is oriented (typist_at, left_hand_on).
    """

    name: str
    K: np.ndarray
    size: tuple[int, int]
    fps: float
    cam2world: np.ndarray
    view: dict

    @property
    def world2cam(self) -> np.ndarray:
        """(4, 4) float64 desk frame -> camera frame."""
        return np.linalg.inv(self.cam2world)


def look_at(eye: np.ndarray, target: np.ndarray, image_down: np.ndarray) -> np.ndarray:
    """(4, 4) cam2world of a camera at `eye` looking at `target`, image rows along `image_down`.

    eye, target: (3,) desk frame metres; image_down: (3,) a direction that should point down
    the image (it is made perpendicular to the viewing direction).
    """
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    y = np.asarray(image_down, float) - np.dot(image_down, z) * z
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("image_down must not be parallel to the viewing direction")
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = np.cross(y, z), y, z, eye
    return T


def _rotation(axis_angles: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (Rodrigues)."""
    theta = float(np.linalg.norm(axis_angles))
    if theta < 1e-12:
        return np.eye(3)
    k = axis_angles / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def make_camera(name: str, block_center: np.ndarray, rng: np.random.Generator | None = None,
                size: tuple[int, int] = (480, 640), fps: float = 30.0,
                settings: CameraSettings = CameraSettings()) -> CameraRig:
    """The preset camera `name` for a keyboard whose main block is centred at `block_center`.

    block_center: (3,) desk frame metres (on the desk, z = 0). rng: jitters the placement by
    settings.jitter_* (None: the exact preset). size: (H, W); the SR305 intrinsics are scaled
    to it (a smaller image is the same camera binned). fps: frames per second.
    """
    if name not in PRESETS:
        raise ValueError(f"camera must be one of {', '.join(PRESETS)}, got {name!r}")
    H, W = size
    if H <= 0 or W <= 0:
        raise ValueError(f"size must be positive (H, W), got {size!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    c = np.asarray(block_center, dtype=float)
    if name == "top":
        eye = c + np.array([0.0, 0.0, settings.top_height_m])
        # Image down = towards the typist (-y): the typist is at the bottom, left hand on the left.
        cam2world = look_at(eye, c, np.array([0.0, -1.0, 0.0]))
        view = {"typist_at": "bottom", "left_hand_on": "left"}
    else:
        target = c + np.array([0.0, -settings.front_target_back_m, 0.0])
        el = np.deg2rad(settings.front_elevation_deg)
        eye = target + settings.front_distance_m * np.array([0.0, np.cos(el), np.sin(el)])
        # The camera faces the typist; image down is towards the desk below it (away from the
        # typist), so the typist is at the top and the left hand on the image's right.
        cam2world = look_at(eye, target, np.array([0.0, 0.0, -1.0]))
        view = {"typist_at": "top", "left_hand_on": "right"}
    if rng is not None:
        # Jitter: a small rotation about the camera centre and a small shift.
        d_angle = np.deg2rad(settings.jitter_angle_deg) * rng.uniform(-1, 1, 3)
        d_pos = settings.jitter_position_m * rng.uniform(-1, 1, 3)
        cam2world = cam2world.copy()
        cam2world[:3, :3] = _rotation(d_angle) @ cam2world[:3, :3]
        cam2world[:3, 3] += d_pos
    K = SR305_K.copy()
    K[0] *= W / 640.0
    K[1] *= H / 480.0
    return CameraRig(name=name, K=K, size=(int(H), int(W)), fps=float(fps), cam2world=cam2world, view=view)
