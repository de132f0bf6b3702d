"""Named hand poses (joint angles only; the palm DOFs stay at rest)."""
from __future__ import annotations

import numpy as np

from .anatomy import LONG_FINGERS

_CURL = {"mcp_flex": 1.45, "pip_flex": 1.75, "dip_flex": 1.0}
_THUMB_OVER = {"thumb_tm_abd": 1.0, "thumb_tm_twist": 0.7, "thumb_mcp_flex": 0.6, "thumb_ip_flex": 0.45}

NAMED_POSES: dict[str, dict[str, float]] = {
    # The skin's own pose: flat, fingers straight and together.
    "rest": {},
    "fist": {**{f"{f}_{j}": v for f in LONG_FINGERS for j, v in _CURL.items()}, **_THUMB_OVER},
    "spread": {"index_mcp_abd": 0.30, "middle_mcp_abd": 0.05, "ring_mcp_abd": -0.20,
               "little_mcp_abd": -0.40, "thumb_tm_abd": -0.10, "thumb_tm_twist": -0.2},
    "point": {**{f"{f}_{j}": v for f in LONG_FINGERS[1:] for j, v in _CURL.items()}, **_THUMB_OVER,
              "index_mcp_flex": 0.05, "index_pip_flex": 0.05},
}


def named_pose(model, name: str) -> np.ndarray:
    """(30,) the joint angles of a named pose (see NAMED_POSES) within the model's limits."""
    if name not in NAMED_POSES:
        raise ValueError(f"pose must be one of {', '.join(NAMED_POSES)}; got {name!r}")
    return model.clamp(model.pose_from(**NAMED_POSES[name]))
