"""The table of the four jitted families, in the paper's order.

``FAMILIES[name] = (params class, default step_t [m], default step_r [rad])`` (paper
IV-F2) for "keypoint", "depth", "zero_shot" and "marker"; each family lives in its own
module (``estimators.keypoint``, ...), where it registers its builder.
"""

from __future__ import annotations

from squeeze_jax.estimators import depth, keypoint, marker, zero_shot

__all__ = ["FAMILIES"]

FAMILIES = {
    # name: (params class, default delta_t [m], default delta_r [rad]) -- paper IV-F2.
    "keypoint": (keypoint.KeypointParams, keypoint.STEP_T, keypoint.STEP_R),
    "depth": (depth.DepthParams, depth.STEP_T, depth.STEP_R),
    "zero_shot": (zero_shot.ZeroShotParams, zero_shot.STEP_T, zero_shot.STEP_R),
    "marker": (marker.MarkerParams, marker.STEP_T, marker.STEP_R),
}
