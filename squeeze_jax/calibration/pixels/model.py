"""The pixel refinement's model: the kinematic chain, the parameters and the predicted
pixels with their analytic Jacobian.

Frames as everywhere (``T_a_b`` is b in a; metres, radians); ``chain`` predicts the target
poses ``T_C_M_k`` of eye-to-hand (``inv(T_R_C) @ T_R_E_k @ T_E_M``) and eye-in-hand
(``inv(T_E_C) @ inv(T_R_E_k) @ T_R_M``) setups (``SETUPS``).

Parameters (``PARAM_NAMES``, the order of ``PixelFit.cov``): the camera (``T_fixed``) as
its position ``t = t0 + dt`` (m, additive) and orientation ``R = R0 @ exp([w])`` (rad, a
right increment), so the covariance of ``(dt, w)`` is directly the uncertainty of the
camera's position (m, in R for eye-to-hand, in E for eye-in-hand) and orientation (rad,
the rotation vector of ``R_hat^T R``, in the camera frame); ``T_moving`` the same way;
with the static flag ``intrinsics=True`` also fx, fy, cx, cy (px) and the first five
distortion terms k1 k2 p1 p2 k3 (the other terms stay as given). ``make_state`` packs the
starting poses and camera into the solver's state, ``retract`` moves a state by a
parameter increment, ``predict_with_jacobian`` gives the pixels of a state with their
Jacobian by the chain rule (checked against ``jax.jacfwd`` in the tests).

The constants of the robust solver (``HUBER_K``, ``REJECT_K``, ``MAD_K``), the depth
below which a corner counts as behind the camera (``MIN_DEPTH``) and the condition limit
of a valid fit (``COND_LIMIT``) live here too, beside ``n_params``.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.geometry.camera_model import distortion_jacobian

__all__ = [
    "COND_LIMIT",
    "HUBER_K",
    "K_of",
    "MAD_K",
    "MIN_DEPTH",
    "N_INTRINSIC_PARAMS",
    "N_POSE_PARAMS",
    "PARAM_NAMES",
    "REJECT_K",
    "SETUPS",
    "chain",
    "check_setup",
    "make_state",
    "n_params",
    "predict_with_jacobian",
    "retract",
]

SETUPS = ("eye_to_hand", "eye_in_hand")
_POSE_NAMES = ("t_x", "t_y", "t_z", "w_x", "w_y", "w_z")
PARAM_NAMES = (
    _POSE_NAMES
    + tuple("moving_" + n for n in _POSE_NAMES)
    + ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
)
N_POSE_PARAMS = 12
N_INTRINSIC_PARAMS = 9

COND_LIMIT = 1e10  # equilibrated normal matrix; a degenerate set reaches ~1e14 and beyond
HUBER_K = 1.345  # Huber's threshold in robust scales (95 % efficiency, 1-D Gaussian)
REJECT_K = 3.0  # the rejection point in Huber thresholds: 3 c = 7 sigma for Gaussian corners
MAD_K = 1.4826  # median absolute deviation -> Gaussian sd


def huber_consistency() -> float:
    """E[w e^2] / E[e^2] for Gaussian corner noise: how much the Huber weights shrink the
    weighted residual sum that estimates sigma^2. A corner's 2-D residual norm e is
    Rayleigh(sigma); with the threshold c = HUBER_K * MAD_K * median(e) (in units of sigma,
    median(e) = sqrt(2 ln 2)), E[min(e^2, c e)] = 2 - 2 exp(-c^2/2) + c sqrt(pi/2)
    erfc(c / sqrt(2)), against E[e^2] = 2. The skipped tail beyond REJECT_K c (7 sigma)
    changes it by less than 1e-9. 0.9643 with the constants above: without it, sigma reads
    1.8 % low (measured: 0.982 px for 1 px) and the intervals are 2 % too narrow."""
    c = HUBER_K * MAD_K * math.sqrt(2.0 * math.log(2.0))
    tail = c * math.sqrt(math.pi / 2.0) * math.erfc(c / math.sqrt(2.0))
    return (2.0 - 2.0 * math.exp(-c * c / 2.0) + tail) / 2.0


HUBER_CONSISTENCY = huber_consistency()
MIN_DEPTH = 1e-6  # m: a used corner closer (or behind) invalidates a fit / an LM trial


def n_params(intrinsics: bool) -> int:
    """The number of unknowns: 12 (both poses), 21 with the intrinsics."""
    return N_POSE_PARAMS + (N_INTRINSIC_PARAMS if intrinsics else 0)


def check_setup(setup):
    if setup not in SETUPS:
        raise ValueError(f"setup: one of {SETUPS}, got {setup!r}")
    return setup


def chain(T_fixed, T_moving, T_R_E, setup: str):
    """Target poses T_C_M (..., 4, 4) predicted for robot poses T_R_E (..., 4, 4).

    eye_to_hand: ``inv(T_R_C) @ T_R_E @ T_E_M``; eye_in_hand: ``inv(T_E_C) @ inv(T_R_E) @
    T_R_M`` (``T_fixed``, ``T_moving`` (..., 4, 4) broadcast). Computed on the 3x3 blocks
    (XLA on CPU runs batched 4x4 dots far slower). No checks, jittable.
    """
    check_setup(setup)
    Rf, tf = T_fixed[..., :3, :3], T_fixed[..., :3, 3]
    Rm, tm = T_moving[..., :3, :3], T_moving[..., :3, 3]
    Re, te = T_R_E[..., :3, :3], T_R_E[..., :3, 3]
    RfT = jnp.swapaxes(Rf, -1, -2)
    if setup == "eye_to_hand":
        R = RfT @ Re @ Rm
        p = jnp.sum(Re * tm[..., None, :], axis=-1) + te - tf  # T_R_E t_m - t_f, in R
    else:
        ReT = jnp.swapaxes(Re, -1, -2)
        R = RfT @ ReT @ Rm
        p = jnp.sum(ReT * (tm - te)[..., None, :], axis=-1) - tf  # in E
    t = jnp.sum(RfT * p[..., None, :], axis=-1)
    return se3.make_unchecked(R, t)


def make_state(T_fixed, T_moving, K, dist12):
    """The LM state: (t_f (3), R_f (3, 3), t_m (3), R_m (3, 3), (fx, fy, cx, cy), dist (12))."""
    kin = jnp.stack([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    return (T_fixed[:3, 3], T_fixed[:3, :3], T_moving[:3, 3], T_moving[:3, :3], kin, dist12)


def retract(theta, state, intrinsics):
    """The state moved by the parameter increment ``theta`` (P,) (see the module doc)."""
    tf, Rf, tm, Rm, kin, dist = state
    tf = tf + theta[0:3]
    Rf = Rf @ se3.exp_so3_unchecked(theta[3:6])
    tm = tm + theta[6:9]
    Rm = Rm @ se3.exp_so3_unchecked(theta[9:12])
    if intrinsics:
        kin = kin + theta[12:16]
        dist = dist.at[:5].add(theta[16:21])
    return (tf, Rf, tm, Rm, kin, dist)


def K_of(kin):
    fx, fy, cx, cy = kin[0], kin[1], kin[2], kin[3]
    o, i = jnp.zeros_like(fx), jnp.ones_like(fx)
    return jnp.stack([jnp.stack([fx, o, cx]), jnp.stack([o, fy, cy]), jnp.stack([o, o, i])])


def _safe_recip(x):
    ok = x != 0
    return jnp.where(ok, 1.0 / jnp.where(ok, x, 1.0), 1.0)


def predict_with_jacobian(state, T_R_E, object_points, setup, intrinsics):
    """Pixels (S, N, 2), depths (S, N) and d pixels / d theta (S, N, 2, P) of a state,
    the Jacobian by the chain rule (analytic: with forward-mode autodiff of the same model
    216 batched fits ran ~2x longer). The model's points are
    ``p_C = R_f^T (A (R_m p + t_m) + b - t_f)`` with ``A, b = R_E, t_E`` (eye-to-hand)
    or ``R_E^T, -R_E^T t_E`` (eye-in-hand), so
    ``d p_C / d(t_f, w_f, t_m, w_m) = (-R_f^T, [p_C]x, R_f^T A, -R_f^T A R_m [p]x)``."""
    tf, Rf, tm, Rm, kin, dist = state
    Re, te = T_R_E[:, :3, :3], T_R_E[:, :3, 3]
    if setup == "eye_to_hand":
        A, b = Re, te
    else:
        A = jnp.swapaxes(Re, -1, -2)
        b = -jnp.einsum("sij,sj->si", A, te)
    q = object_points @ Rm.T + tm  # (S, N, 3)
    p_C = (jnp.einsum("sij,snj->sni", A, q) + b[:, None, :] - tf) @ Rf  # R_f^T (...)
    z = p_C[..., 2]
    iz = _safe_recip(z)
    x, y = p_C[..., 0] * iz, p_C[..., 1] * iz
    xd, yd, D, Dk = distortion_jacobian(x, y, dist)
    fx, fy, cx, cy = kin[0], kin[1], kin[2], kin[3]
    uv = jnp.stack([fx * xd + cx, fy * yd + cy], -1)
    o = jnp.zeros_like(iz)
    dn = jnp.stack(  # d (x', y') / d p_C, (S, N, 2, 3)
        [jnp.stack([iz, o, -x * iz], -1), jnp.stack([o, iz, -y * iz], -1)], -2
    )
    f = jnp.stack([fx, fy])[:, None]  # (2, 1): rows scaled by fx, fy
    G = f * (D @ dn)  # d uv / d p_C, (S, N, 2, 3)
    RfT = Rf.T
    M = RfT @ A  # (S, 3, 3)
    G_tf = -G @ RfT
    G_wf = G @ se3.hat(p_C)
    GM = G @ M[:, None]  # (S, N, 2, 3)
    G_wm = -(GM @ Rm) @ se3.hat(object_points)
    blocks = [G_tf, G_wf, GM, G_wm]
    if intrinsics:
        one = jnp.ones_like(xd)
        blocks.append(
            jnp.stack([jnp.stack([xd, o, one, o], -1), jnp.stack([o, yd, o, one], -1)], -2)
        )
        blocks.append(f * Dk)
    return uv, z, jnp.concatenate(blocks, -1)
