"""Checking a compiled cell: the camera sees the gripper and the marker over the episode
box, and IK reaches the box (``check_cell``).

"The camera sees it" means every point inside the image (10 px in), at a distance a camera
resolves (``VIEW_DEPTH``) and large enough in the image for an estimator
(``MIN_APPARENT_PX``); each refusal is a ``CellError`` naming the field to change.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.robot.cell_file import Cell, cell_error, target_pose_given
from squeeze_jax.robot.scene import Scene

__all__ = ["MIN_APPARENT_PX", "VIEW_DEPTH", "check_cell"]

# What "the camera sees it" means in check_cell: every point inside the image (10 px in),
# at a distance a camera resolves, and large enough in the image for an estimator.
MIN_APPARENT_PX = 20.0  # px across: an ArUco 4x4 marker is 6 cells, ~3 px a cell
VIEW_DEPTH = (0.05, 20.0)  # m, camera to gripper / marker


def _marker_corners_M(side):
    """(4, 3) corners of the marker's black square in its frame M (m)."""
    h = side / 2
    return jnp.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def _seen(sc: Scene, T_C_X, points_X, margin_px):
    """(...,) bool, (...,) px, (...,) m: every point inside the image ``margin_px`` in, at
    a depth in ``VIEW_DEPTH``, and the points spanning ``MIN_APPARENT_PX`` or more (their
    larger extent in pixels); the extent and the median depth."""
    from squeeze_jax.robot import camera

    uv, z = camera.project_unchecked(sc.K, T_C_X, points_X)
    inside = jnp.all(camera.in_image(uv, z, sc.image_size, margin_px), -1)
    near = jnp.all((z >= VIEW_DEPTH[0]) & (z <= VIEW_DEPTH[1]), -1)
    extent = jnp.max(jnp.max(uv, -2) - jnp.min(uv, -2), -1)
    return inside & near & (extent >= MIN_APPARENT_PX), extent, jnp.median(z, -1)


@jax.jit
def _check_poses(sc: Scene, p6, margin_px):
    """The per-pose measures of ``check_cell`` for pose6 samples ``p6`` (n, 6); one
    compilation per scene structure (the scene is an argument, not a closure)."""
    from squeeze_jax.core import se3
    from squeeze_jax.robot import kinematics, validity

    n = p6.shape[0]
    T_R_E = se3.from_pose6_unchecked(p6)
    T_C_E = sc.T_C_R @ T_R_E
    view = validity.in_view_unchecked(sc, T_R_E, margin_px)
    grip, grip_px, grip_z = _seen(sc, T_C_E, sc.keypoints_E, margin_px)
    T_C_M = T_C_E @ se3.inverse_unchecked(sc.T_6_E) @ sc.T_6_M
    corners = _marker_corners_M(sc.marker_side).astype(sc.K.dtype)
    mark, mark_px, mark_z = _seen(sc, T_C_M, corners, margin_px)
    res = kinematics.ik_unchecked(sc, jnp.broadcast_to(sc.q_home, (n, sc.n_joints)), T_R_E, 30)
    v = validity.validity_unchecked(sc, res.q, 0.0, margin_px)
    return dict(
        in_view=view,
        gripper_seen=grip,
        gripper_px=grip_px,
        gripper_m=grip_z,
        marker_seen=mark,
        marker_px=mark_px,
        marker_m=mark_z,
        reachable=res.ok,
        valid=res.ok & v.valid & grip,
    )


def check_cell(
    cell: Cell,
    *,
    n: int = 256,
    seed: int = 0,
    where: str = "cell",
    min_view: float = 0.5,
    min_reach: float = 0.9,
) -> dict:
    """Check that the camera sees the episode box and that IK reaches it.

    ``n`` poses are drawn from the episode box (a fixed ``seed``: this is a property of the
    cell, not of a run). The camera *sees* the gripper at a pose when its 9 keypoints
    project inside the image (10 px in), lie 5 cm to 20 m in front of the camera and span
    20 px or more (``MIN_APPARENT_PX``; a gripper 1000 m away projects inside the image
    as a dot, which the env's ``in_view`` alone would count); the same for the marker's
    4 corners. Returned (shares of the ``n`` poses, medians over them):

    - ``in_view``: the env's test at reset (keypoints inside the image);
    - ``gripper_seen``, ``marker_seen``; ``gripper_px``, ``marker_px`` (px across) and
      ``gripper_m``, ``marker_m`` (m from the camera);
    - ``reachable``: IK reaches the pose from home (30 iterations, 0.1 mm, 0.05°);
    - ``valid``: reachable, collision free, in view and seen.

    Raises a ``CellError`` naming ``ranges.episode`` if fewer than ``min_reach`` are
    reachable, ``camera.pose`` if the gripper is seen at fewer than ``min_view``, and
    ``target.pose`` (``target`` if the file gives no pose) if the marker is.
    """
    from squeeze_jax.robot.sampling import sample_pose6

    sc = cell.scene
    if sc.kinematics == "chain":
        sc = sc.replace(mj_model=None)  # the chain needs no MjModel: one compile per arm
    p6 = sample_pose6(jax.random.PRNGKey(seed), (n,), cell.ranges, sc.q_low.dtype)
    m = {k: np.asarray(v) for k, v in _check_poses(sc, p6, 10.0).items()}
    out = {"n": n}
    for k in ("in_view", "gripper_seen", "marker_seen", "reachable", "valid"):
        out[k] = float(np.mean(m[k]))
    for k in ("gripper_px", "marker_px", "gripper_m", "marker_m"):
        out[k] = round(float(np.median(m[k])), 3)
    reach, valid = out["reachable"], out["valid"]
    if reach < min_reach:
        raise cell_error(
            where,
            "ranges.episode",
            f"IK from home reaches {100 * reach:.0f} % of "
            f"the box's poses (need >= {100 * min_reach:.0f} %); shrink the box, move "
            "it into the arm's reach, or change home",
        )
    for what, field in (
        ("gripper", "camera.pose"),
        ("marker", "target.pose" if target_pose_given(cell.spec) else "target"),
    ):
        share = out[f"{what}_seen"]
        if share >= min_view:
            continue
        px, dist = out[f"{what}_px"], out[f"{what}_m"]
        hint = (
            "; is camera.pose or target.pose in millimetres?"
            if dist > VIEW_DEPTH[1] or px < MIN_APPARENT_PX
            else "; point the camera at the box or move the box"
        )
        raise cell_error(
            where,
            field,
            f"the camera sees the {what} at {100 * share:.0f} % of the episode box's poses "
            f"(need >= {100 * min_view:.0f} %: inside the image, {VIEW_DEPTH[0]:g} to "
            f"{VIEW_DEPTH[1]:g} m away, >= {MIN_APPARENT_PX:g} px across); its median "
            f"distance is {dist:.4g} m and its median size {px:.3g} px{hint}",
        )
    if valid < 0.05:
        raise cell_error(
            where,
            "ranges.episode",
            f"only {100 * valid:.1f} % of the box's poses "
            "are reachable, collision free and in view",
        )
    return out
