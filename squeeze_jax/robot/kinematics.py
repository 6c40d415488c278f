"""Forward and inverse kinematics of the tool frame, compiled from the scene's MjModel.

The hot path is a closed-form product over the n hinge joints (``Scene.T_parent``,
``Scene.joint_axis``), equal to MuJoCo's ``mj_kinematics`` of the tool site and to
``mjx.kinematics``; ``fk_mjx`` keeps the MJX computation as the checked reference.

All functions take any leading batch shape, are pure, and work under ``jax.jit`` and
``jax.vmap``. At the Python boundary, concrete inputs are checked (shape, NaN/inf, joint
limits, rigid targets, integer/real parameters) and a ``ValueError`` names the bad
argument. Under tracing nothing can raise: ``fk``, ``fk_marker`` and ``jacobian`` return a
``with_valid`` flag (False for non-finite or out-of-limit joints, ``squeeze_jax.core.checks.
in_range_p``) and ``ik`` an ``ok`` flag that ANDs the validity of its inputs; non-finite
joints are replaced by the home configuration so no NaN leaves the function.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import (
    check_broadcast,
    check_finite,
    check_int,
    check_real,
    check_shape,
    check_transform,
    concrete_numpy,
    in_range_p,
    transform_p,
)
from squeeze_jax.robot.scene import Scene

__all__ = [
    "fk",
    "fk_marker",
    "fk_mjx",
    "joint_frames",
    "jacobian",
    "ik",
    "IKResult",
    "within_limits",
    "check_q",
    "with_backend",
]

_LIMIT_TOL = 1e-6


# --------------------------------------------------------------------------- checks


def check_q(scene: Scene, q, name: str = "q"):
    """Boundary check of joint angles: shape (..., n), finite, inside the joint limits."""
    n = scene.n_joints
    q = check_shape(name, q, (n,))
    a = concrete_numpy(q)
    if a is not None:
        check_finite(name, a)
        lo, hi = np.asarray(scene.q_low), np.asarray(scene.q_high)
        out = (a < lo - _LIMIT_TOL) | (a > hi + _LIMIT_TOL)
        if np.any(out):
            j = int(np.argwhere(out)[0][-1])
            v = float(a.reshape(-1, n)[np.argwhere(out.reshape(-1, n))[0][0], j])
            raise ValueError(
                f"{name}: {scene.joint_names[j]} = {v:.4f} rad is outside its limits "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] ({int(out.sum())} value(s) out of range)"
            )
    return jnp.asarray(q)


def within_limits(scene: Scene, q) -> jnp.ndarray:
    """(...,) bool: every joint finite and within its limits (``in_range_p``, 1e-6 rad)."""
    q = jnp.asarray(q)
    return jnp.asarray(in_range_p(q, scene.q_low, scene.q_high, _LIMIT_TOL, event_ndim=1))


def sanitize_q(scene: Scene, q):
    """Replace non-finite joints by home (inside jit nothing can raise)."""
    q = jnp.asarray(q, dtype=scene.q_low.dtype)
    return jnp.where(jnp.isfinite(q), q, scene.q_home)


# --------------------------------------------------------------------------- FK


def _hinge_blocks(scene: Scene):
    """Constant pieces of R_parent @ Rot(axis, q) = A + sin q B + (1 - cos q) C."""
    Rp = scene.T_parent[:, :3, :3]
    u = scene.joint_axis
    z = jnp.zeros_like(u[:, 0])
    Kx = jnp.stack(
        [
            jnp.stack([z, -u[:, 2], u[:, 1]], -1),
            jnp.stack([u[:, 2], z, -u[:, 0]], -1),
            jnp.stack([-u[:, 1], u[:, 0], z], -1),
        ],
        -2,
    )
    return Rp, Rp @ Kx, Rp @ Kx @ Kx, scene.T_parent[:, :3, 3]


def joint_frames_unchecked(scene: Scene, q):
    """Rotations (..., n+1, 3, 3) and origins (..., n+1, 3) of frames 0 (base) to n, in R."""
    if scene.kinematics == "mjx":
        return _mjx_map(scene, q, lambda d: _mjx_frames(scene, d))
    A, B, C, tp = _hinge_blocks(scene)
    s, c = jnp.sin(q), 1.0 - jnp.cos(q)
    batch = q.shape[:-1]
    R = jnp.broadcast_to(jnp.eye(3, dtype=q.dtype), batch + (3, 3))
    t = jnp.zeros(batch + (3,), dtype=q.dtype)
    Rs, ts = [R], [t]
    for k in range(scene.n_joints):
        if scene.joint_types and scene.joint_types[k] == "slide":
            # Frame k = frame k-1 @ T_parent[k-1] @ Trans(axis q): it moves, it does not turn.
            t = t + jnp.einsum("...ij,j->...i", R, tp[k])
            R = R @ A[k]
            t = t + jnp.einsum("...ij,j->...i", R, scene.joint_axis[k]) * q[..., k, None]
        else:
            local = A[k] + s[..., k, None, None] * B[k] + c[..., k, None, None] * C[k]
            t = t + jnp.einsum("...ij,j->...i", R, tp[k])
            R = R @ local
        Rs.append(R)
        ts.append(t)
    return jnp.stack(Rs, -3), jnp.stack(ts, -2)


def _compose_fixed(R6, t6, T_6_X):
    R = R6 @ T_6_X[:3, :3]
    t = t6 + jnp.einsum("...ij,j->...i", R6, T_6_X[:3, 3])
    return se3.make_unchecked(R, t)


def fk_unchecked(scene: Scene, q):
    if scene.kinematics == "mjx":
        return _mjx_map(scene, q, lambda d: _mjx_site(scene, d, scene.names[0]))
    Rs, ts = joint_frames_unchecked(scene, q)
    return _compose_fixed(Rs[..., -1, :, :], ts[..., -1, :], scene.T_6_E)


def fk_marker_unchecked(scene: Scene, q):
    if scene.kinematics == "mjx":
        return _mjx_map(scene, q, lambda d: _mjx_site(scene, d, scene.names[2]))
    Rs, ts = joint_frames_unchecked(scene, q)
    return _compose_fixed(Rs[..., -1, :, :], ts[..., -1, :], scene.T_6_M)


def fk(scene: Scene, q, *, with_valid: bool = False):
    """Pose T_R_E (..., 4, 4) of the tool frame in the robot base for joints q (..., n).

    With ``with_valid=True`` returns ``(T_R_E, valid)`` where ``valid`` (...,) is False for
    joints outside the limits or non-finite (only possible under ``jit``: eagerly they
    raise); non-finite joints are evaluated at home, so ``T_R_E`` is always finite.
    """
    q = check_q(scene, q)
    valid = within_limits(scene, q)
    T = fk_unchecked(scene, sanitize_q(scene, q))
    return (T, valid) if with_valid else T


def fk_marker(scene: Scene, q, *, with_valid: bool = False):
    """Pose T_R_M (..., 4, 4) of the ArUco marker frame in the robot base (``with_valid``
    as in ``fk``)."""
    q = check_q(scene, q)
    valid = within_limits(scene, q)
    T = fk_marker_unchecked(scene, sanitize_q(scene, q))
    return (T, valid) if with_valid else T


def joint_frames(scene: Scene, q):
    """Frames 0..n of the chain as transforms (..., n+1, 4, 4) in R (frame n: last joint)."""
    q = check_q(scene, q)
    Rs, ts = joint_frames_unchecked(scene, sanitize_q(scene, q))
    return se3.make_unchecked(Rs, ts)


def fk_mjx(scene: Scene, q):
    """Reference FK through ``mjx.kinematics`` (slow on CPU; for checks and benchmarks).

    Returns T_R_E (..., 4, 4). Vectorised with ``jax.vmap`` over the batch.
    """
    q = check_q(scene, q)
    return _fk_mjx_fn(scene.mj_model, scene.names[0])(jnp.asarray(q))


@functools.lru_cache(maxsize=8)
def _fk_mjx_fn(mj_model, site_name: str = "tool_frame"):
    """The jitted, batched MJX FK of ``mj_model``'s tool frame (compiled once per model)."""
    from squeeze_jax.robot.scene import import_mjx, to_mjx_model

    mjx = import_mjx()
    mx = to_mjx_model(mj_model)
    site = mj_model.site(site_name).id

    def single(q):
        d = mjx.make_data(mx)
        d = mjx.kinematics(mx, d.replace(qpos=q.astype(d.qpos.dtype)))
        return se3.make_unchecked(d.site_xmat[site].reshape(3, 3), d.site_xpos[site])

    def batched(q):
        T = jax.vmap(single)(q.reshape(-1, q.shape[-1]))
        return T.reshape(q.shape[:-1] + (4, 4))

    return jax.jit(batched)


# --------------------------------------------------------------------------- MJX backend


def with_backend(scene: Scene, kinematics: str) -> Scene:
    """The scene with its kinematics computed by ``"chain"`` (the compiled product, the
    default) or ``"mjx"`` (``mjx.kinematics`` and ``mjx.jac`` on ``scene.mj_model``).

    Every function of this module, and so the validity test, the sampler, the estimators
    and the environment, then runs on that backend; both give the same poses to float
    rounding (tests/robot/test_cell.py checks them on every shipped cell).
    """
    if kinematics not in ("chain", "mjx"):
        raise ValueError(f"kinematics: 'chain' or 'mjx', got {kinematics!r}")
    return scene.replace(kinematics=kinematics)


def _mjx_map(scene: Scene, q, fn, *, com: bool = False):
    """``fn(d)`` of the MJX data after ``mjx.kinematics`` (and ``mjx.com_pos``, needed by
    ``mjx.jac``) at each configuration of q (..., n), batched with ``vmap``."""
    from squeeze_jax.robot.scene import import_mjx

    mjx = import_mjx()
    mx = scene.mjx_model

    def one(qq):
        d = mjx.make_data(mx)
        d = mjx.kinematics(mx, d.replace(qpos=qq.astype(d.qpos.dtype)))
        return fn(mjx.com_pos(mx, d) if com else d)

    out = jax.vmap(one)(q.reshape((-1, scene.n_joints)))
    return jax.tree_util.tree_map(lambda x: x.reshape(q.shape[:-1] + x.shape[1:]), out)


def _T_R_W(scene: Scene, dtype):
    """The world in the base frame R, as (R_R_W, t_R_W)."""
    from squeeze_jax.robot.scene import base_world_T

    T_W_R = base_world_T(scene.mj_model, scene.names[0])
    R_RW = T_W_R[:3, :3].T
    return jnp.asarray(R_RW, dtype), jnp.asarray(-R_RW @ T_W_R[:3, 3], dtype)


def _mjx_frames(scene: Scene, d):
    """Chain frames 0..n in R from MJX data: body orientations at the joint anchors."""
    R_RW, t_RW = _T_R_W(scene, d.xpos.dtype)
    bodies = jnp.asarray(scene.chain_bodies[1:])
    # Each joint's anchor on its body's final pose (after a slide joint's translation; for
    # a body with several joints, the frame its geoms ride on, as in the chain).
    p_j = jnp.asarray(scene.mj_model.jnt_pos[np.asarray(scene.chain_joints)], d.xpos.dtype)
    R_W = d.xmat[..., bodies, :, :]
    t_W = d.xpos[..., bodies, :] + jnp.einsum("...kij,kj->...ki", R_W, p_j)
    Rk = jnp.einsum("ij,...kjl->...kil", R_RW, R_W)
    tk = jnp.einsum("ij,...kj->...ki", R_RW, t_W) + t_RW
    batch = Rk.shape[:-3]
    R0 = jnp.broadcast_to(jnp.eye(3, dtype=Rk.dtype), batch + (1, 3, 3))
    t0 = jnp.zeros(batch + (1, 3), Rk.dtype)
    return jnp.concatenate([R0, Rk], -3), jnp.concatenate([t0, tk], -2)


def _mjx_site(scene: Scene, d, name: str):
    R_RW, t_RW = _T_R_W(scene, d.xpos.dtype)
    i = scene.mj_model.site(name).id
    R = jnp.einsum("ij,...jl->...il", R_RW, d.site_xmat[..., i, :, :])
    t = jnp.einsum("ij,...j->...i", R_RW, d.site_xpos[..., i, :]) + t_RW
    return se3.make_unchecked(R, t)


def _mjx_pose_and_jacobian(scene: Scene, q):
    """T_R_E and MJX's Jacobian (``mjx.jac`` of the tool site's point on its body)."""
    from squeeze_jax.robot.scene import import_mjx

    mjx = import_mjx()
    mx = scene.mjx_model
    site = scene.mj_model.site(scene.names[0]).id
    body = int(scene.mj_model.site_bodyid[site])

    def one(d):
        T = _mjx_site(scene, d, scene.names[0])
        R_RW, _ = _T_R_W(scene, T.dtype)
        jacp, jacr = mjx.jac(mx, d, d.site_xpos[site], body)  # (nv, 3) each, in W
        return T, jnp.concatenate([R_RW @ jacp.T, R_RW @ jacr.T], 0)

    return _mjx_map(scene, q, one, com=True)


# --------------------------------------------------------------------------- Jacobian, IK


def _pose_and_jacobian(scene: Scene, q):
    """T_R_E and the geometric Jacobian (..., 6, n): rows [v; w] in R, columns joints."""
    if scene.kinematics == "mjx":
        return _mjx_pose_and_jacobian(scene, q)
    Rs, ts = joint_frames_unchecked(scene, q)
    T = _compose_fixed(Rs[..., -1, :, :], ts[..., -1, :], scene.T_6_E)
    p = T[..., :3, 3]
    # Axis of joint k in R: frame k's rotation applied to its local axis.
    z = jnp.einsum("...kij,kj->...ki", Rs[..., 1:, :, :], scene.joint_axis)
    o = ts[..., 1:, :]
    Jv = jnp.cross(z, p[..., None, :] - o)
    J = jnp.concatenate([Jv, z], axis=-1)  # (..., n joints, 6)
    if scene.joint_types:  # a slide joint moves the tool along its axis and turns nothing
        slide = jnp.asarray([t == "slide" for t in scene.joint_types])[:, None]
        J = jnp.where(slide, jnp.concatenate([z, jnp.zeros_like(z)], axis=-1), J)
    return T, jnp.swapaxes(J, -1, -2)


def jacobian(scene: Scene, q, *, with_valid: bool = False):
    """Geometric Jacobian (..., 6, n) of the tool frame: [linear; angular] in R.

    With ``with_valid=True`` returns ``(J, valid)``; ``valid`` (...,) is False for joints
    outside the limits or non-finite (under ``jit``; eagerly they raise), where ``J`` is
    the (finite) Jacobian at the sanitized joints (non-finite ones at home).
    """
    q = check_q(scene, q)
    valid = within_limits(scene, q)
    J = _pose_and_jacobian(scene, sanitize_q(scene, q))[1]
    return (J, valid) if with_valid else J


class IKResult(NamedTuple):
    q: jnp.ndarray  # (..., n) joint solution (clipped to the limits)
    ok: jnp.ndarray  # (...,) converged within tolerances
    pos_err: jnp.ndarray  # (...,) metres
    rot_err: jnp.ndarray  # (...,) radians


def pose_residual(T, T_target, rot_weight):
    e_p = T_target[..., :3, 3] - T[..., :3, 3]
    e_r = se3.log_so3_unchecked(T_target[..., :3, :3] @ jnp.swapaxes(T[..., :3, :3], -1, -2))
    return jnp.concatenate([e_p, rot_weight * e_r], -1), e_p, e_r


# Defaults of ``ik``; the environment and the sampler use the same.
IK_POS_TOL = 1e-4  # m
IK_ROT_TOL = float(np.deg2rad(0.05))  # rad
IK_ROT_WEIGHT = 0.1  # m per rad
IK_DAMPING = 1e-2


def ik_unchecked(
    scene: Scene,
    q0,
    T_target,
    iters: int,
    pos_tol=IK_POS_TOL,
    rot_tol=IK_ROT_TOL,
    rot_weight=IK_ROT_WEIGHT,
    damping=IK_DAMPING,
):
    """Levenberg-Marquardt with accept/reject on the weighted pose residual."""
    w = jnp.concatenate([jnp.ones(3, q0.dtype), jnp.full(3, rot_weight, q0.dtype)])

    def cost_of(q):
        T, J = _pose_and_jacobian(scene, q)
        e, _, _ = pose_residual(T, T_target, rot_weight)
        return jnp.sum(e * e, -1), e, J * w[:, None]

    def body(_, carry):
        q, cost, e, J, lam = carry
        JtJ = jnp.swapaxes(J, -1, -2) @ J
        g = jnp.einsum("...ji,...j->...i", J, e)
        H = JtJ + lam[..., None, None] * jnp.eye(q.shape[-1], dtype=q.dtype)
        dq = jnp.linalg.solve(H, g[..., None])[..., 0]
        q_new = jnp.clip(q + dq, scene.q_low, scene.q_high)
        cost_new, e_new, J_new = cost_of(q_new)
        accept = cost_new < cost
        a = accept[..., None]
        q = jnp.where(a, q_new, q)
        e = jnp.where(a, e_new, e)
        J = jnp.where(a[..., None], J_new, J)
        cost = jnp.where(accept, cost_new, cost)
        lam = jnp.clip(jnp.where(accept, lam * 0.3, lam * 5.0), 1e-9, 1e6)
        return q, cost, e, J, lam

    cost0, e0, J0 = cost_of(q0)
    lam0 = jnp.full(q0.shape[:-1], damping, dtype=q0.dtype)
    q, *_ = jax.lax.fori_loop(0, iters, body, (q0, cost0, e0, J0, lam0))
    T = fk_unchecked(scene, q)
    _, e_p, e_r = pose_residual(T, T_target, rot_weight)
    pos_err = jnp.linalg.norm(e_p, axis=-1)
    rot_err = jnp.linalg.norm(e_r, axis=-1)
    ok = (pos_err < pos_tol) & (rot_err < rot_tol) & within_limits(scene, q)
    ok = ok & jnp.all(jnp.isfinite(T_target.reshape(T_target.shape[:-2] + (16,))), -1)
    return IKResult(q, ok, pos_err, rot_err)


def ik(
    scene: Scene,
    q0,
    T_R_E_target,
    *,
    iters: int = 30,
    pos_tol: float = IK_POS_TOL,
    rot_tol: float = IK_ROT_TOL,
    rot_weight: float = IK_ROT_WEIGHT,
    damping: float = IK_DAMPING,
    full_output: bool = False,
):
    """Inverse kinematics of the tool frame to ``T_R_E_target`` from ``q0``.

    Levenberg-Marquardt on the residual ``[t* - t, w log(R* R^T)]`` (metres, radians,
    ``w = rot_weight`` metres per radian) with the geometric Jacobian, a fixed number of
    iterations (jit-friendly), steps clipped to the joint limits and rejected when they
    do not lower the cost. ``q0`` (..., n) broadcasts against the target batch (..., 4, 4).

    Returns ``(q, ok)``, or ``IKResult(q, ok, pos_err, rot_err)`` with ``full_output``.
    ``ok`` is True exactly where ``q`` is a solution: within the joint limits, within
    ``pos_tol`` metres and ``rot_tol`` radians of the target (defaults 0.1 mm, 0.05°),
    for a valid target. Eagerly a bad argument raises a ``ValueError`` naming it (``q0``
    non-finite or outside the limits, a target that is not a finite rigid transform,
    batch shapes that do not broadcast, ``iters`` not an integer >= 1, ``pos_tol``,
    ``rot_tol``, ``rot_weight``, ``damping`` not finite and > 0). Under ``jit``:

    * a target that is not a finite rigid transform (``transform_p``: a scaled or
      reflected rotation block, a bad last row, NaN/inf) gives ``ok = False``,
      ``pos_err = rot_err = +inf`` and a finite ``q`` (solved toward the identity);
    * a ``q0`` outside the limits starts from ``q0`` clipped into them and a non-finite
      ``q0`` joint from home; ``ok`` then says whether the returned ``q`` is a solution
      (the errors are those of ``q``).
    """
    q0 = check_q(scene, q0, "q0")
    T_R_E_target = check_transform("T_R_E_target", T_R_E_target)
    iters = check_int("iters", iters, minimum=1)
    pos_tol = check_real("pos_tol", pos_tol, positive=True)
    rot_tol = check_real("rot_tol", rot_tol, positive=True)
    rot_weight = check_real("rot_weight", rot_weight, positive=True)
    damping = check_real("damping", damping, positive=True)
    batch = check_broadcast({"q0": q0.shape[:-1], "T_R_E_target": T_R_E_target.shape[:-2]})
    dtype = scene.q_low.dtype
    T_t = jnp.asarray(T_R_E_target, dtype=dtype)
    target_ok = jnp.asarray(transform_p(T_t))
    T_t = jnp.where(target_ok[..., None, None], T_t, jnp.eye(4, dtype=dtype))
    q0 = jnp.clip(sanitize_q(scene, q0), scene.q_low - _LIMIT_TOL, scene.q_high + _LIMIT_TOL)
    q0 = jnp.broadcast_to(q0, batch + (scene.n_joints,))
    T_t = jnp.broadcast_to(T_t, batch + (4, 4))
    target_ok = jnp.broadcast_to(target_ok, batch)
    res = ik_unchecked(scene, q0, T_t, iters, pos_tol, rot_tol, rot_weight, damping)
    inf = jnp.asarray(jnp.inf, res.pos_err.dtype)
    res = IKResult(
        res.q,
        res.ok & target_ok,
        jnp.where(target_ok, res.pos_err, inf),
        jnp.where(target_ok, res.rot_err, inf),
    )
    return res if full_output else (res.q, res.ok)
