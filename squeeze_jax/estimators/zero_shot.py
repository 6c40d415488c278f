"""The ``zero_shot`` family (FoundationPose-like): a smooth seeded SE(3) bias plus noise.

Needs the gripper in the image (a segmentation mask) as FoundationPose does. Registered as
``"zero_shot"``.
"""

from __future__ import annotations

import dataclasses

import jax

from squeeze_jax.estimators.base import DEG, Estimator, make_family
from squeeze_jax.estimators.fields import eval_field, fourier_field, se3_perturb, view_features
from squeeze_jax.estimators.registry import register
from squeeze_jax.robot import kinematics, validity
from squeeze_jax.robot.scene import Scene

__all__ = ["ZeroShotParams", "STEP_T", "STEP_R", "build"]

# The family's default action step sizes (paper IV-F2): metres, radians.
STEP_T, STEP_R = 0.002, 4.0 * DEG


@dataclasses.dataclass(frozen=True)
class ZeroShotParams:
    """FoundationPose-like: smooth SE(3) bias plus noise."""

    rot_bias_deg: float = 4.7  # rms per axis
    trans_bias_m: float = 0.0032  # rms per axis
    rot_sigma_deg: float = 0.5
    trans_sigma_m: float = 0.0005
    bias_length: float = 1.0
    bias_length_m: float = 0.5
    n_features: int = 16


def _measure_solve(seed: int, p: ZeroShotParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 6, p.n_features)

    def measure(key, scene: Scene, q):
        # Needs the gripper in the image (a segmentation mask) like FoundationPose.
        seen = validity.in_view_unchecked(scene, kinematics.fk_unchecked(scene, q), 0.0)
        return {"noise": jax.random.normal(key, (6,), scene.q_low.dtype), "seen": seen}

    def solve(scene: Scene, q, m):
        T_C_E = scene.T_C_R @ kinematics.fk_unchecked(scene, q)
        f = eval_field(field, view_features(T_C_E, p.bias_length, p.bias_length_m))
        n = m["noise"].astype(T_C_E.dtype)
        rot = p.rot_bias_deg * DEG * f[:3] + p.rot_sigma_deg * DEG * n[:3]
        trans = p.trans_bias_m * f[3:] + p.trans_sigma_m * n[3:]
        return se3_perturb(T_C_E, rot, trans), m["seen"]

    return measure, solve


def build(seed: int = 0, **params) -> Estimator:
    """The zero-shot estimator of network instance ``seed``; ``params`` override
    ``ZeroShotParams`` and ``step_t`` / ``step_r`` (use ``estimators.make("zero_shot")``)."""
    return make_family("zero_shot", ZeroShotParams, STEP_T, STEP_R, _measure_solve, seed, params)


register("zero_shot", build, family="zero_shot")
