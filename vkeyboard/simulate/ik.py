"""Fingertip inverse kinematics: finger joint angles that put the five pads on their targets.

The 24 finger DOFs (and, with free_palm, the palm's six, held near a prior pose) are solved so
that every pad reaches its target while the hand stays close to a natural preferred pose:

    minimise  sum_f w_f |x_f(q) - target_f|^2                     (pads on their targets)
            + sum_j lambda_j (q_j - q_pref_j)^2                   (natural posture, null space)
            + c sum_fingers (q_dip - k q_pip)^2                   (the DIP follows the PIP: tendon)

by damped Gauss-Newton (Levenberg-Marquardt) steps on the model's analytic Jacobian, warm-started
from the previous frame's solution, so that a few iterations per frame suffice.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handfit import HandModel

FINGER_DOF_START = 6          # q[:6] are the palm's DOFs, q[6:] the fingers'


@dataclass(frozen=True)
class IKSettings:
    """Weights and tolerances of the fingertip IK (one place for them).

    posture_weight: lambda per radian^2 pulling each finger DOF towards the preferred pose; small
        against the pad term (metres^2) so that reachable targets are met to ~0.01 mm.
    twist_weight: lambda for the metacarpal twists (they barely move in a real hand).
    dip_coupling_weight, dip_pip_ratio: the DIP flexes about `dip_pip_ratio` times the PIP.
    damping: Levenberg-Marquardt damping added to the normal equations' diagonal.
    palm_rotation_weight: lambda per radian^2 holding the palm's rotation at its prior when the
        palm is solved too (free_palm; its translation is held by palm_translation_weight).
    iterations: Gauss-Newton steps per frame (warm start).
    contact_iterations: at most this many steps on a frame where a pad must touch the plane.
    contact_tolerance_m: stop iterating a contact frame once every pad is this close.
    """

    posture_weight: float = 2e-6
    twist_weight: float = 2e-4
    dip_coupling_weight: float = 2e-5
    dip_pip_ratio: float = 0.65
    damping: float = 1e-7
    palm_rotation_weight: float = 1e-2
    iterations: int = 3
    contact_iterations: int = 25
    contact_tolerance_m: float = 1e-4


class FingertipIK:
    """Solves the finger DOFs of one hand model for five pad targets. See the module docstring."""

    def __init__(self, model: HandModel, settings: IKSettings = IKSettings()):
        self.model = model
        self.settings = settings
        names = model.dof_names
        n = model.n_dof - FINGER_DOF_START
        lam = np.full(n, settings.posture_weight)
        for j, name in enumerate(names[FINGER_DOF_START:]):
            if name.endswith("tm_twist") and not name.startswith("thumb"):
                lam[j] = settings.twist_weight
        self._posture = lam
        # The DIP-PIP coupling as a quadratic form C (n, n): sum (q_dip - k q_pip)^2 = q^T C q.
        C = np.zeros((n, n))
        for f in ("index", "middle", "ring", "little"):
            a = np.zeros(n)
            a[names.index(f"{f}_dip_flex") - FINGER_DOF_START] = 1.0
            a[names.index(f"{f}_pip_flex") - FINGER_DOF_START] = -settings.dip_pip_ratio
            C += settings.dip_coupling_weight * np.outer(a, a)
        self._coupling = C
        lim = model.limits[FINGER_DOF_START:]
        self._lo, self._hi = lim[:, 0], lim[:, 1]
        self._tips = np.asarray(model.fingertip_index)

    def solve(self, q_init: np.ndarray, targets: np.ndarray, weights: np.ndarray, q_pref: np.ndarray,
              iterations: int | None = None, tolerance_m: float = 0.0,
              free_palm: bool = False, palm_translation_weight: float = 0.0,
              palm_prior: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Finger DOFs for the pad targets, the palm DOFs taken from q_init (or solved too).

        q_init: (30,) float64 start pose (palm DOFs fixed, world frame); targets: (5, 3) float64
        world frame metres, thumb..little; weights: (5,) float64 >= 0 per pad; q_pref: (30,)
        the preferred posture (only its finger DOFs are used).
        iterations: Gauss-Newton steps (default settings.iterations); tolerance_m: stop early
        once every weighted pad is within this distance of its target. free_palm: also move the
        palm (translation held near q_init's by palm_translation_weight per m^2, default free;
        rotation by settings.palm_rotation_weight per rad^2); palm_prior: (30,) a pose whose
        palm DOFs the palm is held to (default q_init's).
        Returns (q (30,) float64, pad errors (5,) float64 metres).
        """
        q = np.array(q_init, dtype=np.float64)
        targets = np.asarray(targets, dtype=np.float64)
        weights = np.asarray(weights, dtype=np.float64)
        if q.shape != (self.model.n_dof,):
            raise ValueError(f"q_init must have shape (30,), got {q.shape}")
        if targets.shape != (5, 3):
            raise ValueError(f"targets must have shape (5, 3), got {targets.shape}")
        if weights.shape != (5,):
            raise ValueError(f"weights must have shape (5,), got {weights.shape}")
        n_iter = self.settings.iterations if iterations is None else int(iterations)
        first = 0 if free_palm else FINGER_DOF_START
        pref = np.asarray(q_pref, dtype=np.float64).copy()
        prior = q if palm_prior is None else np.asarray(palm_prior, dtype=np.float64)
        pref[:FINGER_DOF_START] = prior[:FINGER_DOF_START]
        pref = pref[first:]
        lam = self._posture
        C = self._coupling
        lo, hi = self._lo, self._hi
        if free_palm:
            lam = np.concatenate([[palm_translation_weight] * 3, [self.settings.palm_rotation_weight] * 3, lam])
            C = np.zeros((self.model.n_dof,) * 2)
            C[FINGER_DOF_START:, FINGER_DOF_START:] = self._coupling
            lo = np.concatenate([self.model.limits[:FINGER_DOF_START, 0], lo])
            hi = np.concatenate([self.model.limits[:FINGER_DOF_START, 1], hi])
        w3 = np.repeat(weights, 3)
        for _ in range(n_iter):
            # 1. pads and their Jacobian w.r.t. the solved DOFs: (15,) and (15, n).
            x = self.model.fingertips(q)
            err = x - targets
            if tolerance_m > 0 and np.all(np.linalg.norm(err, axis=1)[weights > 0] < tolerance_m):
                break
            J = self.model.jacobian(q, self._tips)[:, :, first:].reshape(15, -1)
            qf = q[first:]
            # 2. normal equations of the three terms, damped.
            A = (J.T * w3) @ J + np.diag(lam + self.settings.damping) + C
            g = (J.T * w3) @ err.ravel() + lam * (qf - pref) + C @ qf
            # 3. the step d minimises g.d + d^T A d / 2; joints it would push past their limits
            # stop at the limit and the others are solved again with those fixed (one active-set
            # round), so that e.g. the palm moves when a finger is at its abduction limit.
            d = -np.linalg.solve(A, g)
            new = np.clip(qf + d, lo, hi)
            fixed = new != qf + d
            if np.any(fixed) and not np.all(fixed):
                dc = new[fixed] - qf[fixed]
                free = ~fixed
                d_free = np.linalg.solve(A[np.ix_(free, free)], -g[free] - A[np.ix_(free, fixed)] @ dc)
                new = qf.copy()
                new[fixed] += dc
                new[free] = np.clip(qf[free] + d_free, lo[free], hi[free])
            q[first:] = new
        err = np.linalg.norm(self.model.fingertips(q) - targets, axis=1)
        return q, err
