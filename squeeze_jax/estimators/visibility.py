"""What a camera cannot see: points hidden by the arm's capsules or by the gripper itself.

Used by the keypoint and depth families to raise the noise of occluded keypoints and to
drop occluded depth points.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.robot import validity
from squeeze_jax.robot.scene import Scene

__all__ = ["arm_occluded", "gripper_capsules", "corner_self_hidden"]


def arm_occluded(scene: Scene, q, points_R, skip):
    """(N,) True where the ray from the camera to a point passes through an arm capsule."""
    a, b = validity.capsules_R(scene, q)  # (G, 3)
    o = scene.T_R_C[:3, 3]
    # Stop the ray 5 mm short of the point so the point's own surface does not count.
    d = points_R - o
    end = points_R - 0.005 * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    dist = validity.segment_distance(
        o[None, None, :], end[:, None, :], a[None, :, :], b[None, :, :]
    )  # (N, G)
    hit = (dist < scene.capsule_radius[None, :]) & ~skip[None, :]
    return jnp.any(hit, axis=-1)


def gripper_capsules(scene: Scene) -> np.ndarray:
    """Static mask of the capsules that belong to the gripper (the estimated object)."""
    return np.array([n.startswith("gripper") for n in scene.capsule_names], bool)


def corner_self_hidden(T_C_E, keypoints_E):
    """(9,) True for box corners whose three adjacent faces all face away from the camera.

    ``keypoints_E`` are the 8 corners of an axis-aligned box (index = 4 ix + 2 iy + iz)
    followed by the centroid; the centroid is a virtual point, never "hidden".
    """
    idx = np.arange(8)
    signs = np.stack([(idx >> 2) & 1, (idx >> 1) & 1, idx & 1], -1) * 2.0 - 1.0  # (8, 3)
    p_C = se3.transform_points_unchecked(T_C_E, keypoints_E[:8])  # (8, 3)
    # Face normal of axis j on the corner's side: sign_j * column j of R_C_E.
    signs = jnp.asarray(signs, T_C_E.dtype)
    n_C = signs[:, :, None] * T_C_E[:3, :3].T[None, :, :]  # (8, 3 faces, 3)
    facing = jnp.einsum("kfi,ki->kf", n_C, p_C) < 0
    hidden = ~jnp.any(facing, axis=-1)
    return jnp.concatenate([hidden, jnp.zeros((1,), bool)])
