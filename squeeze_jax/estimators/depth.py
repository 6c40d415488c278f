"""The ``depth`` family (DenseFusion-like): depth points along camera rays, registration.

The visible model points are measured along their camera rays with depth noise whose bias
grows with incidence angle and distance, then registered to the model
(``geometry.register``); the network's regression bias is a smooth seeded SE(3) field on
top. Registered as ``"depth"``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from squeeze_jax import geometry
from squeeze_jax.core import se3
from squeeze_jax.estimators.base import DEG, Estimator, make_family
from squeeze_jax.estimators.fields import eval_field, fourier_field, se3_perturb, view_features
from squeeze_jax.estimators.registry import register
from squeeze_jax.estimators.visibility import arm_occluded, gripper_capsules
from squeeze_jax.robot import camera, kinematics
from squeeze_jax.robot.scene import Scene

__all__ = ["DepthParams", "STEP_T", "STEP_R", "build"]

# The family's default action step sizes (paper IV-F2): metres, radians.
STEP_T, STEP_R = 0.002, 2.0 * DEG


@dataclasses.dataclass(frozen=True)
class DepthParams:
    """DenseFusion-like depth measurement + registration."""

    depth_sigma_m: float = 0.0007  # depth noise std at 1 m, normal incidence
    depth_bias_m: float = 0.0004  # depth bias at 1 m, normal incidence
    incidence_gain: float = 4.0  # bias and noise grow by (1 + gain (1 - cos theta))
    min_cos_incidence: float = 0.1  # grazing surfaces are not measured
    min_points: int = 20
    rot_bias_deg: float = 0.62  # rms per axis of the regression's rotation bias field
    trans_bias_m: float = 0.0004  # rms per axis of its translation bias field
    bias_length: float = 0.5
    bias_length_m: float = 0.3
    n_features: int = 32


def _measure_solve(seed: int, p: DepthParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 6, p.n_features)

    def measure(key, scene: Scene, q):
        skip = jnp.asarray(gripper_capsules(scene))
        T_R_E = kinematics.fk_unchecked(scene, q)
        T_C_E = scene.T_C_R @ T_R_E
        p_C = se3.transform_points_unchecked(T_C_E, scene.points_E)  # (M, 3)
        n_C = scene.normals_E @ T_C_E[:3, :3].T
        rng = jnp.linalg.norm(p_C, axis=-1)
        cos_inc = -jnp.sum(n_C * p_C, -1) / rng
        uv, z = camera.project_unchecked(scene.K, T_C_E, scene.points_E)
        occluded = arm_occluded(
            scene, q, se3.transform_points_unchecked(T_R_E, scene.points_E), skip
        )
        visible = (cos_inc > p.min_cos_incidence) & ~occluded
        visible = visible & camera.in_image(uv, z, scene.image_size)
        grow = (1.0 + p.incidence_gain * (1.0 - cos_inc)) * z**2  # z in metres, at 1 m -> 1
        dz = p.depth_bias_m * grow + p.depth_sigma_m * grow * jax.random.normal(
            key, z.shape, z.dtype
        )
        p_hat = p_C * ((z + dz) / jnp.maximum(z, 1e-6))[:, None]
        return {"points_C": p_hat, "weights": visible.astype(z.dtype)}

    def solve(scene: Scene, q, m):
        T_reg, ok = geometry.register(scene.points_E, m["points_C"], weights=m["weights"])
        # The network's regression bias depends on how it sees the gripper (true view).
        T_C_E = scene.T_C_R @ kinematics.fk_unchecked(scene, q)
        f = eval_field(field, view_features(T_C_E, p.bias_length, p.bias_length_m))
        T_hat = se3_perturb(T_reg, p.rot_bias_deg * DEG * f[:3], p.trans_bias_m * f[3:])
        return T_hat, ok & (jnp.sum(m["weights"]) >= p.min_points)

    return measure, solve


def build(seed: int = 0, **params) -> Estimator:
    """The depth estimator of network instance ``seed``; ``params`` override
    ``DepthParams`` and ``step_t`` / ``step_r`` (use ``estimators.make("depth")``)."""
    return make_family("depth", DepthParams, STEP_T, STEP_R, _measure_solve, seed, params)


register("depth", build, family="depth")
