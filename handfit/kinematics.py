"""Denavit-Hartenberg kinematics: the transform of one joint (eq. 2) and serial chains (eq. 3).

Every joint of the hand is a D-H joint: frame i is reached from frame i-1 by

    T_{i-1}^{i} = Rot_z(theta_i) . Trans_z(d_i) . Trans_x(a_i) . Rot_x(alpha_i)

and joint i acts along / about the z axis of frame i-1 (revolute: theta_i = theta0_i + q,
prismatic: d_i = d0_i + q). A chain's end frame is the product of its joint transforms (eq. 3).

Note on the paper's eq. 2: its last column prints `a cos(alpha), a sin(alpha)`; the standard D-H
matrix (Spong & Vidyasagar, the paper's reference [10]) has `a cos(theta), a sin(theta)`, which is
what Trans_z . Trans_x above produce and what we use.

Rather than typing D-H parameters by hand, `dh_from_axes` derives them from the joint axes of the
rest configuration (lines in space), with the usual common-normal construction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REVOLUTE = 0
PRISMATIC = 1


@dataclass(frozen=True)
class DHJoint:
    """One D-H joint: fixed parameters plus which of theta / d the joint variable drives.

    theta0, alpha: radians; d0, a: metres. kind: REVOLUTE or PRISMATIC.
    """

    theta0: float
    d0: float
    a: float
    alpha: float
    kind: int = REVOLUTE


def dh_matrices(theta: np.ndarray, d: np.ndarray, a: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Eq. 2 for many joints at once.

    theta, d, a, alpha: (n,) float64.
    Returns (n, 4, 4) float64, T_{i-1}^{i} for each joint.
    """
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    n = theta.shape[0]
    T = np.zeros((n, 4, 4))
    T[:, 0, 0] = ct
    T[:, 0, 1] = -st * ca
    T[:, 0, 2] = st * sa
    T[:, 0, 3] = a * ct
    T[:, 1, 0] = st
    T[:, 1, 1] = ct * ca
    T[:, 1, 2] = -ct * sa
    T[:, 1, 3] = a * st
    T[:, 2, 1] = sa
    T[:, 2, 2] = ca
    T[:, 2, 3] = d
    T[:, 3, 3] = 1.0
    return T


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _signed_angle(u: np.ndarray, v: np.ndarray, axis: np.ndarray) -> float:
    """Angle from u to v about axis (all unit, u and v perpendicular to axis), radians."""
    return float(np.arctan2(np.dot(np.cross(u, v), axis), np.dot(u, v)))


def dh_from_axes(base2world: np.ndarray, axes: list[tuple[np.ndarray, np.ndarray]],
                 kinds: list[int], end_point: np.ndarray) -> tuple[list[DHJoint], list[np.ndarray]]:
    """D-H parameters of a serial chain from its joint axes in the rest configuration.

    base2world: (4, 4) frame 0; its z axis is the axis of joint 1.
    axes: for joints 2..n, (point (3,), direction (3,)) of each joint's axis line, world frame.
    kinds: n entries, REVOLUTE / PRISMATIC, for joints 1..n.
    end_point: (3,) world; the end frame n sits there with z_n parallel to the last axis.
    Returns (joints, frames): the n DH joints and the rest frames 1..n as (4, 4) frame2world.

    Construction (the common normal between consecutive z axes):
    1. z_{i-1} and z_i not parallel: x_i along the common normal (z_{i-1} x z_i when the lines
       meet), origin_i where the normal meets z_i.
    2. parallel: origin_i at the given point on z_i (the joint centre), x_i along the component of
       (origin_i - origin_{i-1}) perpendicular to z_{i-1}, or x_{i-1} when that is zero.
    3. d_i, theta_i measured along / about z_{i-1}; a_i, alpha_i along / about x_i.
    """
    frames = []
    joints = []
    F = np.asarray(base2world, dtype=float)
    lines = [(np.asarray(p, float), _unit(np.asarray(z, float))) for p, z in axes]
    lines.append((np.asarray(end_point, float), None))
    for i, (p, z_next) in enumerate(lines):
        o, x, z = F[:3, 3], F[:3, 0], F[:3, 2]
        if z_next is None:
            z_next = z
        cross = np.cross(z, z_next)
        if np.linalg.norm(cross) > 1e-9:
            # 1. skew or intersecting lines: closest points o + t z, p + s z_next.
            w0 = o - p
            b = np.dot(z, z_next)
            denom = 1.0 - b * b
            t = (b * np.dot(z_next, w0) - np.dot(z, w0)) / denom
            s = (np.dot(z_next, w0) - b * np.dot(z, w0)) / denom
            c0, c1 = o + t * z, p + s * z_next
            gap = c1 - c0
            if np.linalg.norm(gap) > 1e-9:
                x_new = _unit(gap)
            else:
                x_new = _unit(cross)
                # Prefer x pointing along the chain (towards the next joint), for readable frames.
                nxt = lines[i + 1][0] if i + 1 < len(lines) else end_point
                if np.dot(x_new, nxt - c0) < 0:
                    x_new = -x_new
            origin = c1
            d = t
        else:
            # 2. parallel axes: origin at the joint centre given on the next axis.
            origin = p
            rel = p - o
            d = float(np.dot(rel, z))
            perp = rel - d * z
            x_new = _unit(perp) if np.linalg.norm(perp) > 1e-9 else x
        # 3. the D-H parameters.
        a = float(np.dot(origin - (o + d * z), x_new))
        theta = _signed_angle(x, x_new, z)
        alpha = _signed_angle(z, z_next, x_new)
        joints.append(DHJoint(theta0=theta, d0=float(d), a=a, alpha=alpha, kind=kinds[i]))
        F = F @ dh_matrices(np.array([theta]), np.array([d]), np.array([a]), np.array([alpha]))[0]
        frames.append(F)
    return joints, frames
