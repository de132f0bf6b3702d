"""The paper's method (`solver="pmf"`): simplified physics-based model fitting, faithfully.

Figure 6 of the paper, with its numbers:
- outer loop: draw 500 model samples stochastically (section 4.1) from the camera-facing side;
- inner loop (at most 30 iterations on one sample set):
  1. pair every sample s with its nearest measurement s' by the grid hash (section 4.2);
  2. forces from the squared distance f(s) = ||s - s'||^2 (eq. 8): the force on s is
     -grad f / 2 = s' - s;
  3. generalised force through the Jacobian, q_hat = sum_s L^T f(s) (eq. 9), with a unit
     damping matrix so that q_dot = f_q (eq. 7);
  4. Euler step q(t+1) = q(t) + lambda q_hat (eq. 10, Delta t folded into the scale lambda):
     if the total squared distance went down, the update is kept and lambda doubles; otherwise
     it is rejected and lambda halves;
- 300 iterations in all; every frame starts from the previous frame's result.
The paper redraws samples every l iterations, l "dependent on some measure of the fitting error
and the parameter variation"; we redraw when the inner loop has run its 30 iterations or lambda
has fallen so far that the sample set is exhausted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .correspond import GridHash, GridHashConfig, KDTreeMatcher
from .fitdata import HandData, visible_vertices
from .lm import FitResult
from .mesh import vertex_normals
from .model import HandModel


@dataclass(frozen=True)
class PMFConfig:
    samples: int = 500
    inner_iterations: int = 30
    total_iterations: int = 300
    lambda0: float = 1e-3
    lambda_min: float = 1e-9
    matcher: str = "grid"        # the paper's grid hash; "kdtree" for the exact reference


class PMFSolver:
    def __init__(self, model: HandModel, cfg: PMFConfig | None = None, grid_cfg: GridHashConfig | None = None):
        self.model = model
        self.cfg = cfg or PMFConfig()
        self.grid_cfg = grid_cfg
        lim = model.limits
        self._lo, self._hi = lim[:, 0], lim[:, 1]

    def solve(self, data: HandData, q0: np.ndarray, K: np.ndarray, rng: np.random.Generator, *,
              q_prev: np.ndarray | None = None, scale: float = 1.0, estimate_scale: bool = False,
              iterations: int | None = None, record_history: bool = False) -> FitResult:
        """Fit; `scale` is used as given (the paper has no shape estimation)."""
        c = self.cfg
        m = self.model
        matcher = (GridHash(data.points, self.grid_cfg) if c.matcher == "grid" else KDTreeMatcher(data.points))
        q = m.clamp(np.asarray(q0, dtype=float))
        t0 = q[:3].copy()
        total = c.total_iterations if iterations is None else iterations
        lam = c.lambda0
        done = 0
        history = []

        def pts(qq, idx):
            return scale * (m.points(qq, idx) - qq[:3]) + qq[:3]

        def vis_now(qq):
            V1 = m.vertices(qq)
            V = scale * (V1 - qq[:3]) + qq[:3]
            return visible_vertices(V, vertex_normals(V1, m.faces), K, m.faces), V

        while done < total:
            # Outer loop: a new stochastic sample set from the camera-facing side.
            vis, V = vis_now(q)
            if record_history:
                history.append(float(np.mean(data.tree.query(V[vis])[0])))
            if len(vis) == 0:
                break
            samples = rng.choice(vis, min(c.samples, len(vis)), replace=len(vis) < c.samples)
            x = pts(q, samples)
            idx, dist = matcher.query(x)
            energy = float(np.sum(dist ** 2))
            inner = 0
            while inner < c.inner_iterations and done < total:
                inner += 1
                done += 1
                f = data.points[idx] - x                         # eq. 8's force on each sample
                J = m.jacobian(q, samples)
                J[:, :, 3:] *= scale
                q_hat = np.einsum("nij,ni->j", J, f)             # eq. 9
                q_try = np.clip(q + lam * q_hat, self._lo, self._hi)   # eq. 10
                x_try = pts(q_try, samples)
                idx_try, dist_try = matcher.query(x_try)
                e_try = float(np.sum(dist_try ** 2))
                if e_try < energy:
                    q, x, idx, energy = q_try, x_try, idx_try, e_try
                    lam *= 2.0
                else:
                    lam *= 0.5
                    if lam < c.lambda_min:
                        lam = c.lambda0
                        break
                if record_history and done % 10 == 0:
                    vis_h, Vh = vis_now(q)
                    history.append(float(np.mean(data.tree.query(Vh[vis_h])[0])))
        vis, V = vis_now(q)
        residual = float(np.mean(data.tree.query(V[vis])[0])) if len(vis) else float("inf")
        if record_history:
            history.append(residual)
        d1 = data.tree.query(V[vis])[0] if len(vis) else np.array([np.inf])
        return FitResult(q=q, scale=scale, residual_m=residual, iterations=done, history=history,
                         m2d_inliers=float(np.mean(d1 < 0.008)), d2m_inliers=float("nan"))
