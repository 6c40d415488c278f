"""Is a configuration usable? Joint limits, collisions, and the gripper in the camera's view.

Collisions use the MJCF's collision capsules and the pairs MuJoCo itself would test (same
contype/conaffinity, parent/child and exclude filters), with exact capsule-capsule and
capsule-plane distances, so ``min_distance`` equals ``mujoco.mj_geomDistance`` and a
configuration "collides" exactly when MuJoCo's ``mj_collision`` reports a contact.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from squeeze_jax.robot import camera, kinematics
from squeeze_jax.robot.scene import Scene

__all__ = [
    "Validity",
    "pair_distances",
    "min_distance",
    "in_view",
    "validity",
    "segment_distance",
]


def segment_distance(p1, q1, p2, q2):
    """Distance between segments [p1, q1] and [p2, q2] (..., 3) (Ericson, RTCD §5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    f = jnp.sum(d2 * r, -1)
    c = jnp.sum(d1 * r, -1)
    b = jnp.sum(d1 * d2, -1)
    eps = 1e-12
    a_s = jnp.maximum(a, eps)
    e_s = jnp.maximum(e, eps)
    denom = a * e - b * b
    s = jnp.where(
        denom > eps * a_s * e_s, jnp.clip((b * f - c * e) / jnp.maximum(denom, eps), 0, 1), 0.0
    )
    t = (b * s + f) / e_s
    s = jnp.where(
        t < 0, jnp.clip(-c / a_s, 0, 1), jnp.where(t > 1, jnp.clip((b - c) / a_s, 0, 1), s)
    )
    t = jnp.clip(t, 0, 1)
    # Degenerate segments (spheres are capsules of zero length): Ericson's special cases.
    deg1, deg2 = a <= eps, e <= eps
    s = jnp.where(deg2 & ~deg1, jnp.clip(-c / a_s, 0, 1), s)
    t = jnp.where(deg2, 0.0, t)
    s = jnp.where(deg1, 0.0, s)
    t = jnp.where(deg1 & ~deg2, jnp.clip(f / e_s, 0, 1), t)
    diff = (p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None])
    return jnp.sqrt(jnp.maximum(jnp.sum(diff * diff, -1), 0.0))


def capsules_R(scene: Scene, q):
    """Capsule endpoints in R, each (..., G, 3)."""
    Rs, ts = kinematics.joint_frames_unchecked(scene, q)
    R = jnp.take(Rs, scene.capsule_frame, axis=-3)  # (..., G, 3, 3)
    t = jnp.take(ts, scene.capsule_frame, axis=-2)  # (..., G, 3)
    a = jnp.einsum("...gij,gj->...gi", R, scene.capsule_a) + t
    b = jnp.einsum("...gij,gj->...gi", R, scene.capsule_b) + t
    return a, b


def _pair_distances(scene: Scene, q):
    a, b = capsules_R(scene, q)
    i, j = scene.capsule_pairs[:, 0], scene.capsule_pairs[:, 1]
    take = lambda x, idx: jnp.take(x, idx, axis=-2)  # noqa: E731
    d_cc = segment_distance(take(a, i), take(b, i), take(a, j), take(b, j))
    d_cc = d_cc - scene.capsule_radius[i] - scene.capsule_radius[j]
    k = scene.plane_capsules
    n, off = scene.plane_normal_R, scene.plane_offset
    h = jnp.minimum(take(a, k) @ n, take(b, k) @ n) - off
    d_cp = h - scene.capsule_radius[k]
    return d_cc, d_cp


def pair_distances(scene: Scene, q):
    """Signed distances (metres, < 0 = penetration) of every tested pair.

    Returns ``(capsule_pairs, table)``: (..., P) for ``scene.capsule_pairs`` and (..., Q)
    for ``scene.plane_capsules`` against the table plane.
    """
    q = kinematics.check_q(scene, q)
    return _pair_distances(scene, kinematics.sanitize_q(scene, q))


def _min_distance(scene: Scene, q):
    d_cc, d_cp = _pair_distances(scene, q)
    return jnp.minimum(jnp.min(d_cc, -1), jnp.min(d_cp, -1))


def min_distance(scene: Scene, q):
    """(...,) smallest signed clearance between arm capsules, and between arm and table."""
    q = kinematics.check_q(scene, q)
    return _min_distance(scene, kinematics.sanitize_q(scene, q))


def in_view_unchecked(scene: Scene, T_R_E, margin_px):
    T_C_E = scene.T_C_R @ T_R_E
    uv, z = camera.project_unchecked(scene.K, T_C_E, scene.keypoints_E)
    return jnp.all(camera.in_image(uv, z, scene.image_size, margin_px), -1)


def in_view(scene: Scene, T_R_E, *, margin_px: float = 10.0):
    """(...,) bool: all 9 gripper keypoints project inside the image, ``margin_px`` in."""
    from squeeze_jax.core.checks import check_transform

    T_R_E = check_transform("T_R_E", T_R_E)
    return in_view_unchecked(scene, T_R_E, margin_px)


class Validity(NamedTuple):
    valid: jnp.ndarray  # (...,) all of the below
    within_limits: jnp.ndarray
    collision_free: jnp.ndarray
    in_view: jnp.ndarray
    clearance: jnp.ndarray  # (...,) metres, min signed distance


def validity_unchecked(scene: Scene, q, clearance_m, margin_px):
    lim = kinematics.within_limits(scene, q)
    qs = kinematics.sanitize_q(scene, q)
    clearance = _min_distance(scene, qs)
    free = clearance > clearance_m
    view = in_view_unchecked(scene, kinematics.fk_unchecked(scene, qs), margin_px)
    return Validity(lim & free & view, lim, free, view, clearance)


def validity(scene: Scene, q, *, clearance_m: float = 0.0, margin_px: float = 10.0):
    """Check joints ``q`` (..., n): limits, no collision (clearance > ``clearance_m``) and the
    gripper inside the camera image. Returns a ``Validity`` of (...,) arrays.

    Unlike ``fk``, joints outside the limits are not an error here: they give
    ``within_limits = False`` (NaN/inf still raise at the boundary).
    """
    from squeeze_jax.core.checks import check_finite, check_shape

    q = check_shape("q", q, (scene.n_joints,))
    check_finite("q", q)
    return validity_unchecked(scene, jnp.asarray(q), clearance_m, margin_px)
