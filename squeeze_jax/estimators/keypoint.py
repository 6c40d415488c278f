"""The ``keypoint`` family (DOPE-like): projected box keypoints with a seeded bias, then PnP.

The 8 corners and the centroid of the gripper's box are projected with the intrinsics; each
gets a smooth, seeded pixel bias (the network's systematic error, a random Fourier field
over viewing direction and distance) plus noise that grows when the keypoint is hidden by
the gripper itself or by an arm link (ray tests against the arm's capsules); then a real
PnP solve (``geometry.pnp``). Registered as ``"keypoint"``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from squeeze_jax import geometry
from squeeze_jax.core import se3
from squeeze_jax.estimators.base import DEG, Estimator, make_family
from squeeze_jax.estimators.fields import eval_field, fourier_field, view_features
from squeeze_jax.estimators.registry import register
from squeeze_jax.estimators.visibility import arm_occluded, corner_self_hidden, gripper_capsules
from squeeze_jax.robot import camera, kinematics
from squeeze_jax.robot.scene import Scene

__all__ = ["KeypointParams", "STEP_T", "STEP_R", "build"]

# The family's default action step sizes (paper IV-F2): metres, radians.
STEP_T, STEP_R = 0.002, 1.0 * DEG


@dataclasses.dataclass(frozen=True)
class KeypointParams:
    """DOPE-like keypoints + PnP. Pixels are at 640x480."""

    sigma_px: float = 1.8  # noise std of a visible keypoint
    occluded_sigma_px: float = 5.0  # extra noise std of a self- or arm-occluded keypoint
    bias_px: float = 4.5  # rms of the systematic bias field per keypoint and axis
    bias_length: float = 0.5  # correlation length of the field over view direction (rad)
    bias_length_m: float = 0.3  # ... and over camera distance (m)
    n_features: int = 32
    pnp_iters: int = 5  # LM iterations (converged: 5, 10 and 40 agree to 1e-5 px rms)
    max_rms_px: float = 30.0  # PnP fails above this reprojection rms


def _measure_solve(seed: int, p: KeypointParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 9 * 2, p.n_features)

    def measure(key, scene: Scene, q):
        skip = jnp.asarray(gripper_capsules(scene))
        T_R_E = kinematics.fk_unchecked(scene, q)
        T_C_E = scene.T_C_R @ T_R_E
        kp = scene.keypoints_E
        uv, z = camera.project_unchecked(scene.K, T_C_E, kp)
        occluded = corner_self_hidden(T_C_E, kp) | arm_occluded(
            scene, q, se3.transform_points_unchecked(T_R_E, kp), skip
        )
        x = view_features(T_C_E, p.bias_length, p.bias_length_m)
        bias = p.bias_px * eval_field(field, x).reshape(9, 2)
        sigma = p.sigma_px + p.occluded_sigma_px * occluded.astype(uv.dtype)
        uv_hat = uv + bias + sigma[:, None] * jax.random.normal(key, uv.shape, uv.dtype)
        seen = camera.in_image(uv_hat, z, scene.image_size)
        return {"uv": uv_hat, "weights": seen.astype(uv.dtype), "occluded": occluded}

    def solve(scene: Scene, q, m):
        del q
        T_hat, ok = geometry.pnp(
            scene.K,
            scene.keypoints_E,
            m["uv"],
            weights=m["weights"],
            iters=p.pnp_iters,
            max_rms_px=p.max_rms_px,
            fast=True,
        )
        return T_hat, ok & (jnp.sum(m["weights"]) >= 6)

    return measure, solve


def build(seed: int = 0, **params) -> Estimator:
    """The keypoint estimator of network instance ``seed``; ``params`` override
    ``KeypointParams`` and ``step_t`` / ``step_r`` (use ``estimators.make("keypoint")``)."""
    return make_family("keypoint", KeypointParams, STEP_T, STEP_R, _measure_solve, seed, params)


register("keypoint", build, family="keypoint")
