"""handfit: a skinned 30-DOF hand model and the tools to fit it to depth.

Pure math on numpy/scipy: the generated skin, the Denavit-Hartenberg skeleton,
linear blend skinning, analytic Jacobians, depth rendering and sensor noise,
preprocessing of depth into points, correspondence search, solvers and metrics.
It knows nothing of keyboards, sensors or the daemon.
"""

from .anatomy import HandShape
from .model import HandModel

__all__ = ["HandModel", "HandShape"]
