"""``refine``: Levenberg-Marquardt refinement of both hand-eye unknowns on the pose residual."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from squeeze_jax.calibration.poses import all_rigid, check_poses, sanitize_poses
from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_int, check_real, check_transform
from squeeze_jax.core.linalg import as_common_dtype

__all__ = ["refine", "refine_unchecked"]


def _pose_residual(T_C_R, T_R_E, T_E_M, T_C_M, scale):
    P = T_C_R @ T_R_E @ T_E_M
    r_rot = (P[:, :3, :3] - T_C_M[:, :3, :3]).reshape(-1) * scale
    r_t = (P[:, :3, 3] - T_C_M[:, :3, 3]).reshape(-1)
    return jnp.concatenate([r_rot, r_t])


def _refine_single(T_R_E, T_C_M, T_C_R, T_E_M, iters, scale):
    dt = T_R_E.dtype
    eye = jnp.eye(4, dtype=dt)
    ok_in = all_rigid(T_R_E) & all_rigid(T_C_M) & all_rigid(T_C_R) & all_rigid(T_E_M)
    T_R_E, T_C_M = sanitize_poses(T_R_E), sanitize_poses(T_C_M)
    T_C_R0, T_E_M0 = sanitize_poses(T_C_R), sanitize_poses(T_E_M)

    def compose(x, Z, X):
        dZ = se3.make_unchecked(se3.exp_so3_unchecked(x[:3]), x[3:6])
        dX = se3.make_unchecked(se3.exp_so3_unchecked(x[6:9]), x[9:12])
        return dZ @ Z, X @ dX

    def res(x, Z, X):
        Zn, Xn = compose(x, Z, X)
        return _pose_residual(Zn, T_R_E, Xn, T_C_M, scale)

    def step(_, state):
        Z, X, lam = state
        x0 = jnp.zeros(12, dt)
        r = res(x0, Z, X)
        J = jax.jacfwd(res)(x0, Z, X)
        H = J.T @ J
        g = J.T @ r
        dx = -jnp.linalg.solve(H + lam * jnp.diag(jnp.diag(H) + 1e-12), g)
        Zn, Xn = compose(dx, Z, X)
        better = jnp.sum(res(dx, Z, X) ** 2) < jnp.sum(r**2)
        better = better & jnp.all(jnp.isfinite(dx))
        Z = jnp.where(better, Zn, Z)
        X = jnp.where(better, Xn, X)
        lam = jnp.clip(jnp.where(better, lam * 0.3, lam * 10.0), 1e-12, 1e12)
        return Z, X, lam

    Z, X, _ = jax.lax.fori_loop(0, iters, step, (T_C_R0, T_E_M0, jnp.asarray(1e-3, dt)))
    Z = se3.make_unchecked(se3.project_to_so3_unchecked(Z[:3, :3]), Z[:3, 3])
    X = se3.make_unchecked(se3.project_to_so3_unchecked(X[:3, :3]), X[:3, 3])
    ok = ok_in & jnp.all(jnp.isfinite(Z)) & jnp.all(jnp.isfinite(X))
    return jnp.where(ok, Z, eye), jnp.where(ok, X, eye), ok


@functools.partial(jax.jit, static_argnames=("iters",))
def refine_unchecked(T_R_E, T_C_M, T_C_R, T_E_M, *, iters=10, scale=1.0):
    f = functools.partial(_refine_single, iters=iters, scale=scale)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4),(4,4),(4,4)->(4,4),(4,4),()")(
        T_R_E, T_C_M, T_C_R, T_E_M
    )


def refine(T_R_E, T_C_M, T_C_R, T_E_M, *, iters: int = 10, rot_scale: float = 1.0):
    """Levenberg-Marquardt refinement of both unknowns: ``(T_C_R, T_E_M, valid)``.

    Minimises ``sum_k rot_scale^2 ||R_pred_k - R_C_M_k||_F^2 + ||t_pred_k - t_C_M_k||^2``
    with ``T_pred_k = T_C_R @ T_R_E_k @ T_E_M``, over 12 parameters (left se(3) increment
    on ``T_C_R``, right increment on ``T_E_M``), ``iters`` damped Gauss-Newton steps
    (a step is kept only if it lowers the cost). ``rot_scale`` (metres, finite, > 0) and
    ``iters`` (int >= 0) are static; a bad value raises ``ValueError`` naming it.

    ``valid`` is False (identity placeholders) where any input pose fails
    ``checks.transform_p`` (non-finite, not rigid, last row not (0, 0, 0, 1)) or the result
    is not finite. It says nothing about convergence: check the residual for that.
    """
    iters = check_int("iters", iters, minimum=0)
    rot_scale = check_real("rot_scale", rot_scale, positive=True)
    T_R_E = check_poses("T_R_E", T_R_E, min_k=1)
    T_C_M = check_poses("T_C_M", T_C_M, T_R_E.shape[-3])
    T_C_R = se3.as_float(check_transform("T_C_R", T_C_R))
    T_E_M = se3.as_float(check_transform("T_E_M", T_E_M))
    T_R_E, T_C_M, T_C_R, T_E_M = as_common_dtype(T_R_E, T_C_M, T_C_R, T_E_M)
    return refine_unchecked(T_R_E, T_C_M, T_C_R, T_E_M, iters=int(iters), scale=float(rot_scale))
