"""Candidate tool poses for a calibration plan: drawn in a box, solved by IK, checked.

A candidate is a pose6 drawn uniformly in the cell's data box, solved by IK from the home
configuration (``robot.kinematics.ik_unchecked``) and kept only if it is

- **reachable**: IK converged within its tolerances and the joint limits;
- **collision-free**: ``robot.validity``'s capsule check (it equals MuJoCo's contacts);
- **in view**: the gripper's 9 keypoints project inside the image (``margin_px`` in);
- **target visible**: the target's points project inside the image, in front of the
  camera, the target's face turned to the camera by at most ``max_view_angle`` (its +z,
  OpenCV's ArUco convention, toward the camera) and its projected side at least
  ``min_side_px`` pixels long.

Everything is batched over the candidates and jittable (``n`` static); the flags are kept
apart so that a plan that finds too few candidates can say which check removed them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.robot import camera, kinematics, validity
from squeeze_jax.robot.sampling import sample_pose6

__all__ = ["Candidates", "draw_candidates_unchecked", "target_visible_unchecked"]


class Candidates(NamedTuple):
    pose6: jnp.ndarray  # (S, 6) the drawn pose6 of E in R
    q: jnp.ndarray  # (S, n) IK's joints
    T_R_E: jnp.ndarray  # (S, 4, 4) the pose reached (FK of q)
    reachable: jnp.ndarray  # (S,) IK converged within the limits
    collision_free: jnp.ndarray  # (S,)
    in_view: jnp.ndarray  # (S,) gripper keypoints inside the image
    target_visible: jnp.ndarray  # (S,) target inside the image and facing the camera
    valid: jnp.ndarray  # (S,) all four


def target_visible_unchecked(scene, T_R_E, T_E_A, points_A, margin_px, max_view_cos, min_side_px):
    """(S,) bool: the target (points ``points_A`` (N, 3) in its frame A, z out of its
    face, posed at ``T_E_A`` on the tool) is inside the image, faces the camera within
    ``arccos(max_view_cos)`` and spans at least ``min_side_px`` between its first two
    points."""
    T_C_A = scene.T_C_R @ T_R_E @ T_E_A
    uv, z = camera.project_unchecked(scene.K, T_C_A, points_A)
    inside = jnp.all(camera.in_image(uv, z, scene.image_size, margin_px), -1)
    # The face normal (A's +z, in C) against the direction from the target to the camera.
    n_C = T_C_A[..., :3, 2]
    to_cam = -T_C_A[..., :3, 3]
    cos = jnp.sum(n_C * to_cam, -1) / jnp.maximum(jnp.linalg.norm(to_cam, axis=-1), 1e-9)
    side = jnp.linalg.norm(uv[..., 1, :] - uv[..., 0, :], axis=-1)
    return inside & (cos >= max_view_cos) & (side >= min_side_px)


def draw_candidates_unchecked(
    scene,
    key,
    n: int,
    ranges,
    T_E_A,
    points_A,
    *,
    ik_iters: int,
    clearance_m,
    margin_px,
    max_view_cos,
    min_side_px,
) -> Candidates:
    """``n`` candidates in the box ``ranges`` (a ``PoseRanges`` of pose6, m and rad)."""
    dtype = scene.q_low.dtype
    pose6 = sample_pose6(key, (n,), ranges, dtype)
    T_cmd = jax.vmap(se3.from_pose6_unchecked)(pose6)
    q0 = jnp.broadcast_to(scene.q_home, (n, scene.n_joints))
    res = kinematics.ik_unchecked(scene, q0, T_cmd, ik_iters)
    v = validity.validity_unchecked(scene, res.q, clearance_m, margin_px)
    T = kinematics.fk_unchecked(scene, res.q)
    seen = target_visible_unchecked(scene, T, T_E_A, points_A, margin_px, max_view_cos, min_side_px)
    reach = res.ok & v.within_limits
    valid = reach & v.collision_free & v.in_view & seen
    return Candidates(pose6, res.q, T, reach, v.collision_free, v.in_view, seen, valid)
