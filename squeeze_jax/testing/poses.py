"""Pose builders for the tests, benchmarks and examples: transforms from rotations or
rotation vectors, random unit vectors, random joint configurations, a policy's start poses.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core import se3


def transform(R, t):
    """Transforms (..., 4, 4) from rotations (..., 3, 3) and translations (..., 3), float64."""
    out = np.tile(np.eye(4), np.shape(R)[:-2] + (1, 1))
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    return out


def rotvec_transform(rvec, t):
    """One transform (4, 4) from a rotation vector (3,) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rvec).as_matrix()
    T[:3, 3] = t
    return T


def unit_vectors(rng, n):
    """``n`` random unit vectors (n, 3), uniform on the sphere."""
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def random_joints(scene, n: int = 1000, seed: int = 1234):
    """``n`` random in-limit configurations (n, 6), float64 numpy, uniform in the limits."""
    rng = np.random.default_rng(seed)
    return rng.uniform(np.asarray(scene.q_low), np.asarray(scene.q_high), size=(n, 6))


def start_poses(policy):
    """Three start poses in the policy's episode box (pose6 x y z rx ry rz, m and rad)."""
    lo, hi = (np.asarray(x) for x in (policy.config.env.ranges.low, policy.config.env.ranges.high))
    frac = np.array(
        [
            [0.3, 0.4, 0.5, 0.3, 0.6, 0.5],
            [0.7, 0.2, 0.3, 0.6, 0.4, 0.2],
            [0.5, 0.8, 0.6, 0.2, 0.5, 0.8],
        ]
    )
    return np.asarray(se3.from_pose6(lo + frac * (hi - lo)), np.float64)
