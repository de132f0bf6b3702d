"""Preprocessing: from one depth image to the measured points of at most two hands.

The paper (section 4) subtracts a static reference frame and smooths the range data with a 3x3
Gaussian "to remove the spurious outliers near the rim of the hand and to reduce the 3D measurement
noise". This module does that and the parts the paper leaves implicit:

1. foreground: pixels nearer than the reference frame by more than a threshold, or, without a
   reference frame (a real sensor with a body behind the hand), the nearest blob: pixels within a
   depth band behind the nearest valid depth;
2. a depth-continuity condition: of two neighbours more than a jump apart the farther is removed,
   so a hand in front of the body is no longer connected to it;
3. flying pixels (depth far from the 3x3 median, the mixed pixels a structured-light sensor
   produces at a depth edge) and the 1-pixel rim are removed;
4. connected regions (4-connected); regions smaller than the speckle size are dropped;
5. at most two hands: the largest regions above the minimum hand area (or, in nearest-blob mode,
   the nearest plausible one), the forearm cut off (nearest-blob mode); a single region holding
   two touching hands is split; regions are matched to the previous frame's tracks (nearest
   centroid) so that track ids and left/right labels persist;
6. the 3x3 Gaussian, as a normalised convolution restricted to each hand's own pixels, so that
   missing pixels (zeros), the other hand and the body never bleed into a hand's depth;
7. back-projection into camera-frame points, x = (u - cx) z / fx, y = (v - cy) z / fy.

The Gaussian comes after segmentation here (the paper applies it first) because only then can it
be restricted to one surface; on a single smooth surface the two orders give the same depth.

Left and right: with two hands the one on the image's left is "left" (in the `top` and `front`
camera presets the typist sits at the bottom of the image, so the left hand is on the image's left;
`PreprocessConfig.left_is_image_left=False` flips this for a camera facing the typist). A single hand
keeps the label of the track it continues; a new single hand is labelled by which half of the image
its centroid is in. The tracker knows better once it has fitted the model and can override a label
with `Preprocessor.set_label`; the override persists for that track.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal

import cv2
import numpy as np
from scipy.spatial import cKDTree

HandLabel = Literal["left", "right"]


@dataclass(frozen=True)
class PreprocessConfig:
    """All thresholds of preprocessing (metres, pixels).

    z_min_m, z_max_m: the range of depths treated as measurements at all.
    background_threshold_m: a pixel is foreground where it is nearer than the reference frame by
        more than this (structured-light noise is ~1-2 mm at 0.5 m, twice that in the difference
        of two noisy frames; a finger is ~15 mm thick).
    weak_threshold_m, weak_window_px: hysteresis for what lies just above the desk. A pixel whose
        difference from the reference frame, averaged over the near-desk pixels of its
        weak_window_px window, exceeds weak_threshold_m is weak foreground, kept where it touches
        the (strong) foreground. The average brings the noise of the difference under a millimetre,
        so the last millimetres of a fingertip on the desk, invisible at background_threshold_m,
        are measured; a patch of desk noise is not connected to a hand and stays out.
        weak_window_px = 0 turns this off.
    observable_margin_m: a surface this much nearer than the reference frame than the threshold
        in force (weak or strong) is measured for certain; nearer the desk it may have been cut
        away. The fitter treats skin within threshold + margin of the desk as unobservable
        (`Observation.background_band_m`).
    gaussian_sigma_px: sigma of the paper's 3x3 Gaussian window.
    speckle_min_pixels: connected regions smaller than this are speckle and removed.
    flying_jump_m: a pixel whose depth differs from its 3x3 median by more than this is a flying
        (mixed) pixel and removed.
    rim_erosion_px: the rim of the foreground eroded by this many pixels (0 = none), in
        nearest-blob mode (a real sensor's mixed pixels at a depth edge).
    rim_erosion_with_background_px: the same with a reference frame. 0 by default: the flying-pixel
        test already removes mixed pixels there, and every pixel of outline lost biases the fit
        (the fitter's silhouette allows for the sensor's own edge losses, not for more).
    continuity_jump_m: 4-neighbours whose depths differ by more than this are not connected.
    nearest_percentile: without a reference frame, the nearest depth is this percentile of the
        valid depths (robust against a few stray pixels).
    nearest_band_m: without a reference frame, the foreground is [z_near, z_near + band]: a hand's
        depth extent.
    nearest_max_hands: how many blobs the nearest-blob mode returns (1: a body behind the hand
        would otherwise yield a second "hand").
    region_near_percentile: in nearest-blob mode, regions are ranked by this percentile of their
        depths (the nearest region is the hand; a few stray near pixels on the body do not count).
    forearm_cut: where to cut the forearm off a hand region: "nearest" (default: only in
        nearest-blob mode, i.e. a real sensor with the arm in view), "always" or "off". It is not
        the default with a reference frame because four fingers held together (typing, seen from
        above) can look as thick as a forearm.
    forearm_search_ratio: the palm is the largest inscribed circle of the region (radius r, from
        the distance transform, in metres); the parts of the region farther than this times r from
        the palm centre are the candidate fingers and forearm.
    forearm_min_thickness_ratio: the thickest candidate part is the forearm if its inscribed
        radius is at least this times r (a finger's is much smaller).
    wrist_cut_ratio: the forearm is cut off by a plane perpendicular to the direction palm centre
        -> forearm, at this times r from the palm centre.
    palm_radius_min_m, palm_radius_max_m, border_max_pixels: in nearest-blob mode a region is a
        plausible hand when its palm radius (above) is in this range and at most this many of its
        pixels (after the forearm cut) lie on the image border; plausible regions rank before
        implausible ones (the body's lower torso can be nearer than the hand, and is wide and cut
        by the border; stray fragments are thin).
    min_hand_pixels: regions smaller than this (before and after the forearm cut) are not hands.
    attach_distance_m: a region that is not one of the hands but comes this close (3D, nearest
        points) to one is a part of a hand: a thumb or finger in front of (or behind) the palm is
        cut off by the depth jump at its outline, and, dropped, would leave the fitter with no
        data for it (the fingertip then goes where the model guesses).
    attach_margin_m: such a part joins its nearest hand only if the other hand is at least this
        much farther away; else (two thumbs side by side over the space bar) it is passed on as
        `Observation.loose` for the tracker, whose fitted hands know whose finger it is.
    neck_cut_px: with two hands near each other (within attach_distance_m), each hand region is
        eroded by this many pixels (0 = never), and a part that then comes apart from the rest is
        cut off at its neck: a finger of the other hand touching this one only at its tip (the
        right thumb's tip on the left thumb's over the space bar, its base cut from its own palm by
        the depth jump at its outline). Such a part is passed on as loose when the other hand comes
        within attach_distance_m (the neck says nothing about whose finger it is: it touches the
        region it was cut from by construction); else it stays with its region.
    max_hands: at most this many hands per frame (1 or 2).
    split_width_m: a single region wider than this in x (camera frame) holds two touching hands
        and is split in two.
    track_gate_m: a region continues a previous track only if the centroids are this close.
    split_margin_m: a region is split along the previous tracks only if both previous centroids
        lie within its bounding box grown by this margin.
    left_is_image_left: with two hands, the one with the smaller image u is "left".
    stride: back-project every stride-th pixel in u and v (1 = all pixels); masks stay full.
        2 by default: about 5,000 points a hand at 45 cm, a quarter of the work for the fitter
        and still several measurements per skin vertex.
    """

    z_min_m: float = 0.1
    z_max_m: float = 3.0
    background_threshold_m: float = 0.005
    weak_threshold_m: float = 0.002
    weak_window_px: int = 5
    observable_margin_m: float = 0.002
    gaussian_sigma_px: float = 0.85
    speckle_min_pixels: int = 60
    flying_jump_m: float = 0.012
    rim_erosion_px: int = 1
    rim_erosion_with_background_px: int = 0
    continuity_jump_m: float = 0.02
    nearest_percentile: float = 0.5
    nearest_band_m: float = 0.14
    nearest_max_hands: int = 1
    region_near_percentile: float = 5.0
    forearm_cut: Literal["off", "nearest", "always"] = "nearest"
    forearm_search_ratio: float = 1.8
    forearm_min_thickness_ratio: float = 0.5
    wrist_cut_ratio: float = 1.1
    palm_radius_min_m: float = 0.02
    palm_radius_max_m: float = 0.055
    border_max_pixels: int = 30
    min_hand_pixels: int = 800
    attach_distance_m: float = 0.04
    attach_margin_m: float = 0.015
    neck_cut_px: int = 1
    max_hands: int = 2
    split_width_m: float = 0.17
    track_gate_m: float = 0.15
    split_margin_m: float = 0.03
    left_is_image_left: bool = True
    stride: int = 2

    def __post_init__(self) -> None:
        positive = ("z_max_m", "background_threshold_m", "weak_threshold_m", "gaussian_sigma_px", "flying_jump_m",
                    "continuity_jump_m", "nearest_band_m", "split_width_m", "track_gate_m",
                    "forearm_search_ratio", "forearm_min_thickness_ratio", "wrist_cut_ratio")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in positive and not value > 0:
                raise ValueError(f"PreprocessConfig.{f.name} must be > 0, got {value!r}")
        if not 0 <= self.z_min_m < self.z_max_m:
            raise ValueError(f"PreprocessConfig.z_min_m must be in [0, z_max_m), got {self.z_min_m!r}")
        if not 0 <= self.nearest_percentile < 100:
            raise ValueError(
                f"PreprocessConfig.nearest_percentile must be in [0, 100), got {self.nearest_percentile!r}")
        if not 0 <= self.region_near_percentile <= 100:
            raise ValueError(f"PreprocessConfig.region_near_percentile must be in [0, 100], "
                             f"got {self.region_near_percentile!r}")
        if self.forearm_cut not in ("off", "nearest", "always"):
            raise ValueError(f"PreprocessConfig.forearm_cut must be 'off', 'nearest' or 'always', "
                             f"got {self.forearm_cut!r}")
        if not 0 < self.palm_radius_min_m < self.palm_radius_max_m:
            raise ValueError(f"PreprocessConfig.palm_radius_min_m must be in (0, palm_radius_max_m), "
                             f"got {self.palm_radius_min_m!r}")
        if self.max_hands not in (1, 2):
            raise ValueError(f"PreprocessConfig.max_hands must be 1 or 2, got {self.max_hands!r}")
        if self.nearest_max_hands not in (1, 2):
            raise ValueError(
                f"PreprocessConfig.nearest_max_hands must be 1 or 2, got {self.nearest_max_hands!r}")
        for name in ("speckle_min_pixels", "min_hand_pixels", "rim_erosion_px", "rim_erosion_with_background_px", "stride",
                     "border_max_pixels", "weak_window_px", "neck_cut_px"):
            value = getattr(self, name)
            lowest = 1 if name == "stride" else 0
            if int(value) != value or value < lowest:
                raise ValueError(f"PreprocessConfig.{name} must be an integer >= {lowest}, got {value!r}")
        if self.weak_threshold_m >= self.background_threshold_m:
            raise ValueError(f"PreprocessConfig.weak_threshold_m ({self.weak_threshold_m}) must be below "
                             f"background_threshold_m ({self.background_threshold_m})")
        if self.observable_margin_m < 0:
            raise ValueError(f"PreprocessConfig.observable_margin_m must be >= 0, got {self.observable_margin_m!r}")
        if self.split_margin_m < 0:
            raise ValueError(f"PreprocessConfig.split_margin_m must be >= 0, got {self.split_margin_m!r}")


@dataclass
class HandObservation:
    """The measurements of one hand in one frame.

    label: "left" or "right" (see the module docstring for the rule; the tracker may override).
    points: (n, 3) float64, camera frame, metres (filtered depth, back-projected).
    pixels: (n, 2) int64, the (u, v) image pixel of each point (u = column, v = row).
    mask: (H, W) bool, every pixel of the hand (points may be a stride-subsample of it).
    bbox: (u0, v0, width, height) int pixels of the mask.
    track_id: stable across frames while the hand stays in view; a new id for a new hand.
    """

    label: HandLabel
    points: np.ndarray
    pixels: np.ndarray
    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    track_id: int

    @property
    def centroid(self) -> np.ndarray:
        """(3,) float64 camera frame: the mean of the points."""
        return self.points.mean(axis=0)


@dataclass
class Observation:
    """What flows from preprocessing to the tracker for one frame.

    hands: at most two, sorted left before right.
    depth_filtered: (H, W) float32 metres, 0 outside the kept hands: the Gaussian-filtered depth.
    K: (3, 3) float64 intrinsics the points were back-projected with.
    mode: "background" (reference-frame subtraction) or "nearest" (nearest blob in a depth band).
    background_band_m: skin nearer the reference frame than this may have been cut away with it
        (the threshold in force plus PreprocessConfig.observable_margin_m): the fitter expects no
        measurement there.
    loose_points: (m, 3) float64 camera frame, loose_pixels: (m, 2) int64: parts of a hand that
        could be either hand's: not connected to either hand region and near both
        (PreprocessConfig.attach_margin_m), or hanging on one by a neck and near the other
        (PreprocessConfig.neck_cut_px). They are in depth_filtered too.
    """

    hands: list[HandObservation]
    depth_filtered: np.ndarray
    K: np.ndarray
    mode: Literal["background", "nearest"] = "background"
    background_band_m: float = 0.007
    loose_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    loose_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    def hand(self, label: HandLabel) -> HandObservation | None:
        """The hand with this label, or None."""
        return next((h for h in self.hands if h.label == label), None)


@dataclass
class _Track:
    track_id: int
    label: HandLabel
    centroid: np.ndarray  # (3,) camera frame, metres


@dataclass
class _Region:
    """A candidate hand: its pixels (row, column index arrays) and raw depths."""

    v: np.ndarray
    u: np.ndarray
    z: np.ndarray
    xyz: np.ndarray = field(init=False)  # (n, 3) camera frame, unfiltered: for centroids and splits

    def back_project(self, K: np.ndarray) -> None:
        self.xyz = back_project(self.u, self.v, self.z, K)

    @property
    def centroid(self) -> np.ndarray:
        # The mean of xyz, as xyz.mean(axis=0) computes it (numpy adds the rows of an (n, 3) array
        # one after the other, which is each column's running sum), at half its cost.
        return np.array([np.cumsum(self.xyz[:, k])[-1] for k in range(3)]) / len(self.xyz)

    def subset(self, keep: np.ndarray) -> "_Region":
        part = _Region(self.v[keep], self.u[keep], self.z[keep])
        part.xyz = np.compress(keep, self.xyz, axis=0)  # = xyz[keep], several times faster for (n, 3)
        return part


def back_project(u: np.ndarray, v: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels and depths to camera-frame points.

    u, v: (n,) pixel column and row; z: (n,) metres; K: (3, 3) intrinsics.
    Returns (n, 3) float64, camera frame, metres: x = (u - cx) z / fx, y = (v - cy) z / fy.
    """
    K = _check_K(K)
    z = np.asarray(z, dtype=np.float64)
    x = (np.asarray(u, dtype=np.float64) - K[0, 2]) * z / K[0, 0]
    y = (np.asarray(v, dtype=np.float64) - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=-1)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (n, 3) metres to (n, 2) float64 pixel coordinates (u, v)."""
    K = _check_K(K)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    z = points[:, 2]
    return np.stack([K[0, 0] * points[:, 0] / z + K[0, 2], K[1, 1] * points[:, 1] / z + K[1, 2]], axis=-1)


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must have positive focal lengths fx, fy, got {K[0, 0]}, {K[1, 1]}")
    return K


def _check_depth(name: str, depth: np.ndarray, shape: tuple[int, int] | None = None) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{name} must be a 2D (H, W) array of metres, got shape {depth.shape}")
    if shape is not None and depth.shape != shape:
        raise ValueError(f"{name} must have the depth image's shape {shape}, got {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"{name} must be float metres (got dtype {depth.dtype}); convert raw units first")
    # NaN and inf fail every range comparison below, so they count as missing without a copy.
    return depth.astype(np.float32, copy=False)


def normalized_gaussian(depth: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """The 3x3 Gaussian over the pixels of mask only (a normalised convolution).

    depth: (H, W) float32 metres; mask: (H, W) bool. Each output pixel is the Gaussian-weighted mean
    of the masked pixels of its 3x3 window, so zeros and pixels of other surfaces do not pull it.
    Returns (H, W) float32, 0 outside the mask.
    """
    mask_u8 = np.asarray(mask, dtype=bool).view(np.uint8)
    # (cv2.copyTo with a mask zeroes the rest: np.where's result, at a fraction of its cost.)
    num = cv2.GaussianBlur(cv2.copyTo(np.asarray(depth, dtype=np.float32), mask_u8), (3, 3), sigma_px,
                           borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(mask_u8.astype(np.float32), (3, 3), sigma_px, borderType=cv2.BORDER_CONSTANT)
    # On the mask den > 0 (the centre weight is the window's largest), so the quotient is only
    # needed there; cv2.divide's value where den = 0 is discarded by the masked copy.
    return cv2.copyTo(cv2.divide(num, den), mask_u8)


class Preprocessor:
    """Depth images to hand observations, frame after frame (it keeps the tracks between frames)."""

    def __init__(self, cfg: PreprocessConfig | None = None) -> None:
        self.cfg = cfg or PreprocessConfig()
        self._tracks: list[_Track] = []
        self._next_id = 0

    def reset(self) -> None:
        """Forget the tracks (a new sequence starts)."""
        self._tracks = []
        self._next_id = 0

    def set_label(self, track_id: int, label: HandLabel) -> None:
        """Override the left/right label of a track (the tracker knows better after fitting)."""
        if label not in ("left", "right"):
            raise ValueError(f"label must be 'left' or 'right', got {label!r}")
        for t in self._tracks:
            if t.track_id == track_id:
                t.label = label
                return
        raise ValueError(f"track_id {track_id} is not a current track")

    # ----------------------------------------------------------------------------------------
    def process(self, depth: np.ndarray, K: np.ndarray, background: np.ndarray | None = None,
                cut_necks: bool = True) -> Observation:
        """One frame.

        depth: (H, W) float32 metres, 0 (or NaN) = no measurement.
        K: (3, 3) float64 pinhole intrinsics.
        background: (H, W) float metres, the static reference frame (0 = no measurement there),
            or None for the nearest-blob mode.
        cut_necks: look for parts hanging on a hand by a neck (PreprocessConfig.neck_cut_px).
            A tracker that reassigns the measurements by its fitted hands
            (Tracker.assigns_by_model) has no need of it: it decides such parts the same way.
        """
        cfg = self.cfg
        depth = _check_depth("depth", depth)
        K = _check_K(K)
        if background is not None:
            background = _check_depth("background", background, depth.shape)
        valid = (depth > cfg.z_min_m) & (depth < cfg.z_max_m)

        # 1. Foreground.
        if background is not None:
            mode = "background"
            bg_valid, bg_unknown, bg_near = self._background_terms(background)
            # Where the reference frame has no measurement, anything valid may be a hand.
            fg = valid & (bg_unknown | (depth < bg_near))
            if cfg.weak_window_px > 0:
                fg = _grow_into_weak(fg, depth, background, valid & bg_valid, cfg)
        else:
            mode = "nearest"
            fg = valid.copy()
            if valid.any():
                z_near = float(np.percentile(depth[valid], cfg.nearest_percentile))
                fg &= depth <= z_near + cfg.nearest_band_m

        # Steps 2-3 work on the foreground's bounding box only (a hand is a small part of a frame);
        # a 2-pixel margin keeps the 3x3 windows at the box's edge unchanged.
        bu, bv, bw, bh = cv2.boundingRect(fg.view(np.uint8))
        v0, u0 = max(bv - 2, 0), max(bu - 2, 0)
        box = (slice(v0, min(bv + bh + 2, depth.shape[0])), slice(u0, min(bu + bw + 2, depth.shape[1])))
        fg_box, depth_box = fg[box], depth[box]

        # 2. Depth discontinuities: between two foreground 4-neighbours more than a jump apart,
        # the farther pixel goes, so the nearer surface (the hand in front of the body) keeps its
        # own boundary intact and the surfaces are no longer connected.
        fg_box = fg_box & ~_far_side_of_jumps(depth_box, fg_box, cfg.continuity_jump_m)

        # 3. Flying pixels and the rim. Zeros outside the foreground enter the median on purpose:
        # a pixel with mostly empty neighbours has median 0 and goes too (an isolated rim pixel).
        z_fg = cv2.copyTo(depth_box, fg_box.view(np.uint8))  # zeros outside the foreground
        median = cv2.medianBlur(z_fg, 3)
        fg_box = fg_box & (cv2.absdiff(z_fg, median) <= cfg.flying_jump_m)
        erosion = cfg.rim_erosion_px if mode == "nearest" else cfg.rim_erosion_with_background_px
        if erosion > 0:
            size = 2 * erosion + 1
            fg_box = cv2.erode(fg_box.view(np.uint8), np.ones((size, size), np.uint8),
                               borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)

        # 4. Regions (4-connected, so no diagonal step leaks across a cut); speckle dropped.
        regions = self._regions(depth_box, fg_box, offset=(v0, u0)) if fg_box.size else []
        for r in regions:
            r.back_project(K)

        # 5. At most two hands, forearms cut, split if touching, matched to the tracks.
        cut = cfg.forearm_cut == "always" or cfg.forearm_cut == mode
        fragments = [r for r in regions if r.z.size < cfg.min_hand_pixels]
        regions = [r for r in regions if r.z.size >= cfg.min_hand_pixels]
        if mode == "background":
            regions.sort(key=lambda r: -r.z.size)
            limit = cfg.max_hands
            fragments += regions[limit:]
            regions = [self._cut_forearm(r, K)[0] if cut else r for r in regions[:limit]]
        else:
            # Plausible hands first, then the nearest (see PreprocessConfig.palm_radius_min_m).
            ranked = []
            for r in regions:
                r_cut, palm_r = self._cut_forearm(r, K, cut=cut)
                on_border = int(np.count_nonzero((r_cut.u <= 0) | (r_cut.u >= depth.shape[1] - 1)
                                                 | (r_cut.v <= 0) | (r_cut.v >= depth.shape[0] - 1)))
                plausible = (cfg.palm_radius_min_m <= palm_r <= cfg.palm_radius_max_m
                             and on_border <= cfg.border_max_pixels)
                near = float(np.percentile(r.z, cfg.region_near_percentile))
                ranked.append((not plausible, near, len(ranked), r_cut))
            ranked.sort(key=lambda item: item[:3])
            limit = min(cfg.max_hands, cfg.nearest_max_hands)
            regions = [item[3] for item in ranked[:limit]]
        regions = [r for r in regions if r.z.size >= cfg.min_hand_pixels]
        regions, necked = self._cut_necks(regions) if cut_necks else (regions, [])
        regions, loose = self._attach(regions, fragments)
        loose = necked + loose
        if limit == 2 and len(regions) == 1:
            regions = self._split(regions[0], K)
        labelled = self._track(regions, K)

        # 6. The Gaussian per hand (and per loose part), 7. back-projection.
        depth_filtered = np.zeros(depth.shape, np.float32)
        hands = []
        for region, track_id, label in labelled:
            points, pixels, mask, bbox = self._filter(region, depth, depth_filtered, K)
            hands.append(HandObservation(label=label, points=points, pixels=pixels, mask=mask, bbox=bbox,
                                         track_id=track_id))
        hands.sort(key=lambda hnd: 0 if hnd.label == "left" else 1)
        loose_parts = [self._filter(r, depth, depth_filtered, K)[:2] for r in loose]
        threshold = cfg.weak_threshold_m if cfg.weak_window_px > 0 else cfg.background_threshold_m
        obs = Observation(hands=hands, depth_filtered=depth_filtered, K=K, mode=mode,
                          background_band_m=threshold + cfg.observable_margin_m)
        if loose_parts:
            obs.loose_points = np.concatenate([p for p, _ in loose_parts])
            obs.loose_pixels = np.concatenate([u for _, u in loose_parts])
        return obs

    def _background_terms(self, background: np.ndarray):
        """(measured, not measured, background - background_threshold_m) of the reference frame:
        it is the same array frame after frame, so they are computed once for it (the array is
        kept with them, so its id can not be reused by another)."""
        cached = getattr(self, "_bg_terms", None)
        if cached is None or cached[0] is not background:
            cfg = self.cfg
            bg_valid = (background > cfg.z_min_m) & (background < cfg.z_max_m)
            cached = self._bg_terms = (background, bg_valid, ~bg_valid, background - cfg.background_threshold_m)
        return cached[1:]

    def _filter(self, region: _Region, depth: np.ndarray, depth_filtered: np.ndarray, K: np.ndarray):
        """The paper's Gaussian on one region's pixels, written into depth_filtered (H, W), and the
        region's back-projected points: returns (points (n, 3), pixels (n, 2) int64 (u, v),
        mask (H, W) bool, bbox (u0, v0, width, height))."""
        cfg = self.cfg
        h, w = depth.shape
        mask = np.zeros((h, w), bool)
        mask[region.v, region.u] = True
        v0, v1 = int(region.v.min()), int(region.v.max()) + 1
        u0, u1 = int(region.u.min()), int(region.u.max()) + 1
        # A one-pixel margin so the crop's border does not change the 3x3 window.
        a0, a1, b0, b1 = max(v0 - 1, 0), min(v1 + 1, h), max(u0 - 1, 0), min(u1 + 1, w)
        crop = normalized_gaussian(depth[a0:a1, b0:b1], mask[a0:a1, b0:b1], cfg.gaussian_sigma_px)
        np.copyto(depth_filtered[a0:a1, b0:b1], crop, where=mask[a0:a1, b0:b1])
        if cfg.stride & (cfg.stride - 1) == 0:
            keep = ((region.u | region.v) & (cfg.stride - 1)) == 0  # a power of 2: both divisible, without %
        else:
            keep = (region.u % cfg.stride == 0) & (region.v % cfg.stride == 0)
        u, v = region.u[keep], region.v[keep]
        points = back_project(u, v, depth_filtered[v, u], K)
        return points, np.stack([u, v], axis=1).astype(np.int64, copy=False), mask, (u0, v0, u1 - u0, v1 - v0)

    # ----------------------------------------------------------------------------------------
    def _regions(self, depth: np.ndarray, fg: np.ndarray, offset: tuple[int, int]) -> list[_Region]:
        """The 4-connected regions of fg.

        depth, fg: (h, w) crops of the frame whose top-left pixel is offset = (v0, u0).
        Returns regions of at least speckle_min_pixels (smaller ones are speckle), in full-frame
        pixel coordinates; those under min_hand_pixels can only be parts of a hand (see _attach).
        """
        cfg = self.cfg
        # Labels only (OpenCV's statistics cost four times the labelling: they visit every pixel);
        # the labels are connectedComponentsWithStats' (the same algorithm), the areas are counted
        # on the foreground pixels alone, and each region's pixels are listed in raster order.
        n, labels = cv2.connectedComponents(fg.view(np.uint8), connectivity=4)
        index = np.flatnonzero(fg)  # raster order (np.nonzero is slower on 2D arrays)
        label_of = labels.ravel()[index]
        area = np.bincount(label_of, minlength=n)
        regions = []
        smallest = max(cfg.speckle_min_pixels, 1)
        for k in np.flatnonzero(area >= smallest):
            if k == 0:
                continue  # the background label (it has no foreground pixels)
            vv, uu = np.divmod(index[label_of == k], fg.shape[1])
            regions.append(_Region(vv + offset[0], uu + offset[1], depth[vv, uu]))
        return regions

    def _cut_necks(self, hands: list[_Region]) -> tuple[list[_Region], list[_Region]]:
        """(hands, loose): with two hands near each other, each without the parts that hang on
        it by a neck and come within attach_distance_m of the other hand
        (PreprocessConfig.neck_cut_px), and those parts. A hand with no such part comes back
        as it was."""
        cfg = self.cfg
        if len(hands) != 2 or cfg.neck_cut_px <= 0 or cfg.attach_distance_m <= 0:
            return hands, []
        boxes = [_box(h) for h in hands]
        if _box_gap(boxes[0], boxes[1]) > cfg.attach_distance_m:
            return hands, []  # far apart: nothing of one can be the other's
        size = 2 * cfg.neck_cut_px + 1
        kernel = np.ones((size, size), np.uint8)
        out, loose = [], []
        for index, region in enumerate(hands):
            # 1. The region's mask in its bounding box (with a margin for the erosion), eroded.
            v0, u0 = int(region.v.min()) - 1, int(region.u.min()) - 1
            height, width = int(region.v.max()) - v0 + 2, int(region.u.max()) - u0 + 2
            flat = (region.v - v0) * width + (region.u - u0)  # each pixel's index in the box
            mask = np.zeros(height * width, np.uint8)
            mask[flat] = 1
            core = cv2.erode(mask.reshape(height, width), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
            n, labels = cv2.connectedComponents(core, connectivity=4, ltype=cv2.CV_16U)
            if n <= 2:
                out.append(region)  # nothing hangs on a neck (the usual case)
                continue
            # 2. Every pixel of the region to a part of the core: its own, or (a rim pixel the
            # erosion removed) its neighbour's; one no part reaches stays with the largest part.
            grown = cv2.dilate(labels, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
            part_of = np.where(labels > 0, labels, grown).ravel().take(flat).astype(np.intp)
            area = np.bincount(part_of, minlength=n)
            main = int(np.argmax(area[1:])) + 1
            # 3. The parts the other hand comes near are cut off (too small to be a finger: a
            # corner the erosion pinched off, which stays).
            cut = np.zeros(n, bool)
            for k in np.flatnonzero(area >= max(cfg.speckle_min_pixels, 1)):
                if k == 0 or k == main:
                    continue
                piece = region.subset(part_of == k)
                # Near by their boxes (a bound from below on their points' distance, at a
                # fraction of its cost): a part in doubt goes to the tracker, which can tell.
                if _box_gap(_box(piece), boxes[1 - index]) <= cfg.attach_distance_m:
                    cut[k] = True
                    loose.append(piece)
            out.append(region.subset(~cut.take(part_of)) if cut.any() else region)
        return out, loose

    def _attach(self, hands: list[_Region], fragments: list[_Region]) -> tuple[list[_Region], list[_Region]]:
        """(hands, loose): each hand joined by the fragments that belong to it (see
        PreprocessConfig.attach_distance_m and attach_margin_m), and the fragments near both.

        Fragments are compared on every 4th point of each hand (a hand has thousands; the
        distance is needed to a centimetre, not to a pixel).
        """
        cfg = self.cfg
        if not hands or not fragments or cfg.attach_distance_m <= 0:
            return hands, []
        bound = cfg.attach_distance_m + cfg.attach_margin_m
        samples = [h.xyz[::4] for h in hands]
        boxes = [_box(h) for h in hands]
        joined: list[list[_Region]] = [[h] for h in hands]
        loose = []
        for frag in fragments:
            query = frag.xyz[::4]
            d = np.array([_nearest_distance(query, samples[i], boxes[i], bound) for i in range(len(hands))])
            order = np.argsort(d)
            if d[order[0]] > cfg.attach_distance_m:
                continue                                  # not a part of either hand
            if len(d) > 1 and d[order[1]] - d[order[0]] < cfg.attach_margin_m:
                loose.append(frag)
            else:
                joined[int(order[0])].append(frag)
        out = []
        for parts in joined:
            if len(parts) == 1:
                out.append(parts[0])
                continue
            merged = _Region(*(np.concatenate([getattr(p, a) for p in parts]) for a in ("v", "u", "z")))
            merged.xyz = np.concatenate([p.xyz for p in parts])
            out.append(merged)
        return out, loose

    def _cut_forearm(self, region: _Region, K: np.ndarray, cut: bool = True) -> tuple[_Region, float]:
        """The region without the forearm, and its palm radius in metres.

        The region comes back unchanged when cut is False or no part is thick enough to be a
        forearm.
        """
        cfg = self.cfg
        # 1. The region as a small mask with a 1-pixel empty border (the distance transform
        # measures the distance to the nearest pixel outside the region).
        v0, u0 = int(region.v.min()) - 1, int(region.u.min()) - 1
        vv, uu = region.v - v0, region.u - u0
        mask = np.zeros((int(vv.max()) + 2, int(uu.max()) + 2), np.uint8)
        mask[vv, uu] = 1
        # 2. The palm: the largest inscribed circle, in metres (a pixel spans z / fx metres).
        radius_m = cv2.distanceTransform(mask, cv2.DIST_L2, 5)[vv, uu] * region.z / K[0, 0]
        c = int(np.argmax(radius_m))
        palm_r, centre = float(radius_m[c]), region.xyz[c]
        if not cut:
            return region, palm_r
        # 3. The parts beyond the palm: fingers, thumb, forearm.
        offset = region.xyz - centre
        # |offset| as np.linalg.norm(offset, axis=1) computes it (the squares summed x, y, z in
        # order), on the columns: a third of its cost.
        ox, oy, oz = offset[:, 0], offset[:, 1], offset[:, 2]
        far = np.sqrt((ox * ox + oy * oy) + oz * oz) > cfg.forearm_search_ratio * palm_r
        if not far.any():
            return region, palm_r
        far_mask = np.zeros_like(mask)
        far_mask[vv[far], uu[far]] = 1
        _, parts = cv2.connectedComponents(far_mask, connectivity=8)
        part_of = parts[vv, uu]
        thickness = np.zeros(int(part_of.max()) + 1)
        np.maximum.at(thickness, part_of[far], radius_m[far])
        arm = int(np.argmax(thickness))
        if thickness[arm] < cfg.forearm_min_thickness_ratio * palm_r:
            return region, palm_r  # no forearm in view: only thin parts (fingers) beyond the palm
        # 4. Cut perpendicular to the palm -> forearm direction, then keep the part holding the palm.
        direction = np.compress(part_of == arm, offset, axis=0).mean(axis=0)  # = offset[part_of == arm]
        direction /= np.linalg.norm(direction)
        keep = offset @ direction <= cfg.wrist_cut_ratio * palm_r
        keep_mask = np.zeros_like(mask)
        keep_mask[vv[keep], uu[keep]] = 1
        _, pieces = cv2.connectedComponents(keep_mask, connectivity=8)
        keep &= pieces[vv, uu] == pieces[vv[c], uu[c]]
        return region.subset(keep), palm_r

    def _split(self, region: _Region, K: np.ndarray) -> list[_Region]:
        """One region that may hold two touching hands: one or two regions.

        Split along the previous frame's two tracks when both of their centroids lie on this
        region (two hands that moved together); else split in x (Otsu on the camera-frame x) when
        the region is wider than one hand can be. Each part must still be a hand's size.
        """
        cfg = self.cfg
        # x and y as contiguous columns: the (n, 3) array's strided columns make every pass slower.
        x, y = np.ascontiguousarray(region.xyz[:, 0]), np.ascontiguousarray(region.xyz[:, 1])
        parts = None
        if len(self._tracks) == 2:
            lo = np.array([x.min(), y.min()]) - cfg.split_margin_m
            hi = np.array([x.max(), y.max()]) + cfg.split_margin_m
            seeds = np.array([t.centroid[:2] for t in self._tracks])
            if np.all((seeds >= lo) & (seeds <= hi)):
                # 2-means in the x-y plane started from the previous centroids (a few Lloyd steps:
                # the hands move little between frames).
                # The means are found on every 8th point (the same result to well under a
                # millimetre, at an eighth of the cost); every point is then assigned once.
                xs, ys = x[::8], y[::8]
                for _ in range(5):
                    side = _second_is_nearer(xs, ys, seeds)
                    if side.all() or not side.any():
                        break
                    seeds = np.array([_mean_in_order(xs[~side], ys[~side]), _mean_in_order(xs[side], ys[side])])
                side = _second_is_nearer(x, y, seeds)
                parts = [~side, side]
        if parts is None:
            lo, hi = np.percentile(x, [1, 99])
            if hi - lo > cfg.split_width_m:
                t = _otsu_threshold(x)
                parts = [x <= t, x > t]
        if parts is None or min(int(p.sum()) for p in parts) < cfg.min_hand_pixels:
            return [region]
        return [region.subset(p) for p in parts]

    def _track(self, regions: list[_Region], K: np.ndarray) -> list[tuple[_Region, int, HandLabel]]:
        """Match regions to the previous tracks, give ids and labels, and update the tracks."""
        cfg = self.cfg
        cents = [r.centroid for r in regions]
        # Greedy nearest-centroid matching within the gate (at most 2 x 2 pairs).
        pairs = sorted(((float(np.linalg.norm(c - t.centroid)), i, j)
                        for i, c in enumerate(cents) for j, t in enumerate(self._tracks)))
        match: dict[int, _Track] = {}
        used: set[int] = set()
        for d, i, j in pairs:
            if d <= cfg.track_gate_m and i not in match and j not in used:
                match[i] = self._tracks[j]
                used.add(j)

        ids = []
        for i in range(len(regions)):
            if i in match:
                ids.append(match[i].track_id)
            else:
                ids.append(self._next_id)
                self._next_id += 1

        u_mean = [float(r.u.mean()) for r in regions]
        labels: list[HandLabel]
        if len(regions) == 2:
            if len(match) == 2 and match[0].label != match[1].label:
                labels = [match[0].label, match[1].label]
            else:
                first_is_left = (u_mean[0] < u_mean[1]) == cfg.left_is_image_left
                labels = ["left", "right"] if first_is_left else ["right", "left"]
        elif len(regions) == 1:
            if 0 in match:
                labels = [match[0].label]
            else:
                on_left = (u_mean[0] < K[0, 2]) == cfg.left_is_image_left
                labels = ["left" if on_left else "right"]
        else:
            labels = []

        self._tracks = [_Track(ids[i], labels[i], cents[i]) for i in range(len(regions))]
        return [(regions[i], ids[i], labels[i]) for i in range(len(regions))]


def _box(region: _Region) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)) camera frame: a box holding every point of the region, from its pixel
    box and depth range (no pass over its points).

    x / z = (u - cx) / fx grows with u, so the slopes of the pixels at the smallest and largest u
    bound every point's; x lies between those slopes times the nearest and farthest depth (y
    likewise with v).
    """
    z_lo, z_hi = float(region.z.min()), float(region.z.max())
    lo, hi = np.empty(3), np.empty(3)
    for k, pix in ((0, region.u), (1, region.v)):
        i_lo, i_hi = int(np.argmin(pix)), int(np.argmax(pix))
        s_lo = region.xyz[i_lo, k] / region.xyz[i_lo, 2]
        s_hi = region.xyz[i_hi, k] / region.xyz[i_hi, 2]
        ends = (s_lo * z_lo, s_lo * z_hi, s_hi * z_lo, s_hi * z_hi)
        lo[k], hi[k] = min(ends), max(ends)
    lo[2], hi[2] = z_lo, z_hi
    return lo, hi


def _box_gap(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """The distance between two boxes (lo (3,), hi (3,)): 0 where they overlap."""
    gap = np.maximum(np.maximum(a[0] - b[1], b[0] - a[1]), 0.0)
    return float(np.sqrt(gap @ gap))


def _nearest_distance(query: np.ndarray, points: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                      bound: float) -> float:
    """The smallest distance from query (m, 3) to points (n, 3) inside box (their _box), or inf
    when it is beyond bound.

    The boxes' distance bounds every pair's from below: beyond the bound (with a nanometre to
    spare for rounding) there is nothing to search. Only the points within the bound of the
    query's box can be nearest: a tree on those alone (unbalanced and not compact: half the
    building time, the same distance).
    """
    lo, hi = query.min(axis=0), query.max(axis=0)
    if _box_gap((lo, hi), box) > bound + 1e-9:
        return np.inf
    a, b = lo - bound, hi + bound
    near = np.ones(len(points), bool)
    for k in range(3):
        column = points[:, k]
        near &= (column >= a[k]) & (column <= b[k])
    if not near.any():
        return np.inf
    tree = cKDTree(points.compress(near, axis=0), balanced_tree=False, compact_nodes=False)
    return float(tree.query(query, distance_upper_bound=bound)[0].min())


def _grow_into_weak(fg: np.ndarray, depth: np.ndarray, background: np.ndarray, both_valid: np.ndarray,
                    cfg: PreprocessConfig) -> np.ndarray:
    """fg (H, W) bool grown by the weak foreground connected to it (PreprocessConfig.weak_*).

    depth, background: (H, W) float32 metres; both_valid: (H, W) bool, both measured.
    """
    if not fg.any():
        return fg
    # Only around the foreground: a fingertip's last millimetres touch the rest of the finger.
    pad = 4 * cfg.weak_window_px
    bu, bv, bw, bh = cv2.boundingRect(fg.view(np.uint8))
    box = (slice(max(bv - pad, 0), min(bv + bh + pad, fg.shape[0])),
           slice(max(bu - pad, 0), min(bu + bw + pad, fg.shape[1])))
    fg_box = fg[box]
    # The difference to the reference frame; it is read only where both are measured (near below),
    # so the pixels with no measurement need not be zeroed first.
    diff = background[box] - depth[box]
    # 1. The difference averaged over the near-desk pixels of each window (the hand's own
    #    pixels, far in front of the desk, would otherwise spill weak foreground all around it).
    near = np.abs(diff) < cfg.background_threshold_m
    near &= both_valid[box]
    near &= ~fg_box
    k = (cfg.weak_window_px, cfg.weak_window_px)
    # The window sums: of the difference on the near pixels (float32) and the count of near pixels
    # (an integer, exact in uint8 up to a 15 x 15 window, in a third of the float32 filter's time).
    # (cv2.copyTo with a mask zeroes the rest, also where the difference is NaN.)
    near_u8 = near.view(np.uint8)
    num = cv2.boxFilter(cv2.copyTo(diff, near_u8), -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(near_u8, _window_count_dtype(cfg), k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    # A near pixel counts itself, so den >= 1 wherever the mean is used; elsewhere cv2.divide's
    # 0 / 0 is masked out below (and, unlike numpy's, does not warn).
    mean = cv2.divide(num, den, dtype=cv2.CV_32F)
    weak = mean > cfg.weak_threshold_m
    weak &= near
    weak &= diff > 0.5 * cfg.weak_threshold_m
    if not weak.any():
        return fg
    # 2. Hysteresis: weak pixels count only in a 4-connected region holding strong foreground.
    #    A weak pixel is connected to the foreground exactly when its region of weak pixels alone
    #    touches a foreground pixel (the path's weak part ends next to the first foreground pixel),
    #    so only the few weak pixels are labelled, on their own bounding box.
    vw, uw = np.divmod(np.flatnonzero(weak), weak.shape[1])  # (np.nonzero is slower on 2D arrays)
    a0, b0 = int(vw.min()), int(uw.min())
    n, labels = cv2.connectedComponents(weak[a0:int(vw.max()) + 1, b0:int(uw.max()) + 1].view(np.uint8),
                                        connectivity=4)
    label_of = labels[vw - a0, uw - b0]
    touches = np.zeros(vw.shape, bool)
    hh, ww = fg_box.shape
    for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        v, u = vw + dv, uw + du
        inside = (v >= 0) & (v < hh) & (u >= 0) & (u < ww)
        touches[inside] |= fg_box[v[inside], u[inside]]
    keep = np.zeros(n, bool)
    keep[label_of[touches]] = True
    kept = keep[label_of]
    out = fg.copy()
    out[box][vw[kept], uw[kept]] = True
    return out


def _window_count_dtype(cfg: PreprocessConfig) -> int:
    """The OpenCV depth that holds a count of pixels in a weak_window_px window exactly."""
    return cv2.CV_8U if cfg.weak_window_px ** 2 <= 255 else cv2.CV_32F


def _far_side_of_jumps(depth: np.ndarray, fg: np.ndarray, jump_m: float) -> np.ndarray:
    """(h, w) bool: the farther pixel of every pair of foreground 4-neighbours more than jump_m apart.

    A pixel is the farther one of such a pair exactly when its depth minus the smallest depth of
    its foreground 4-neighbours exceeds jump_m (rounding is monotone, so the largest difference is
    the difference to the smallest depth); non-foreground pixels are set far away so they are never
    the nearer one, and the image border replicates the pixel itself (a difference of 0).
    """
    z = cv2.copyTo(depth, fg.view(np.uint8), np.full(fg.shape, _FAR_AWAY_M, np.float32))
    nearest = cv2.erode(z, _CROSS, borderType=cv2.BORDER_REPLICATE)
    far = (z - nearest) > jump_m
    far &= fg
    return far


# A depth beyond any measurement (metres), and the 4-neighbourhood (with its centre, harmless: a pixel
# does not jump from itself).
_FAR_AWAY_M = 1.0e9
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _second_is_nearer(x: np.ndarray, y: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(n,) bool: the point (x, y) is nearer seeds[1] than seeds[0] (squared distances in the plane,
    summed x then y: the same numbers as summing an (n, 2) array's rows)."""
    return (x - seeds[0, 0]) ** 2 + (y - seeds[0, 1]) ** 2 > (x - seeds[1, 0]) ** 2 + (y - seeds[1, 1]) ** 2


def _mean_in_order(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(2,) the mean of the points (x, y), summed in order: the same numbers as the mean over the
    rows of an (n, 2) array (numpy adds the rows one after the other; a 1D sum would add in pairs)."""
    return np.array([np.cumsum(x)[-1], np.cumsum(y)[-1]]) / len(x)


def _otsu_threshold(x: np.ndarray, bins: int = 128) -> float:
    """The threshold on 1D values x that minimises the within-class variance (Otsu)."""
    hist, edges = np.histogram(x, bins=bins)
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    m0 = s0 / np.maximum(w0, 1)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1)
    between = w0 * w1 * (m0 - m1) ** 2  # maximal where the within-class variance is minimal
    return float(edges[1:][np.argmax(between[:-1])])
