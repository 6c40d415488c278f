"""Conditioning of a hand-eye motion set: which pose pairs a method may read, and whether
the set is well enough conditioned for its answer in the input's precision.

Degenerate and ill-conditioned input (docs/handeye.md): ``valid`` is computed from the
data, never from a truth, per method and in the input's precision (eps), so that on
noise-free data a valid answer is right to about sqrt(eps) (f32 3.5e-4, f64 1.5e-8; rad, m):

* every input pose must pass ``checks.transform_p`` (finite, rotation within the dtype's
  tolerance, last row 0 0 0 1), K >= 3, and the answer must be finite;
* motion spread: with s1 the second singular value (rms) of the pair motion vectors
  2 q_xyz (hand and marker, the smaller) and L the largest translation (m), the predicted
  rounding error ``c * eps * ((1 + L) / s1) ** 3`` must not exceed sqrt(eps), ``c`` per
  method and dtype in ``COND_LIMITS`` (twice the envelope measured by
  ``benchmarks/hand_eye_conditioning.py``). This flags pure translations, parallel axes and
  motions too small for the precision (in float32 s1 below 0.04-0.14 rad for L = 1 m);
* tsai, park, horaud and daniilidis read a sign off each pair (quaternion, rotation
  vector), set by rounding where the pair's angle is near 180 degrees: pairs with
  |w| = |cos(angle / 2)| <= sqrt(eps) (hand or marker) get zero weight, and the spread test
  runs on the remaining pairs (so I, Rx(π), Ry(π), Rz(π) is flagged for them, while andreff
  and li, which read no sign, solve it). Without such pairs the answer is bit for bit the
  unweighted one;
* tsai also needs eps * cond(N) <= 1e-2 for its 3x3 normal matrix N (singular when the
  unknown R_X is a 180-degree rotation), shah a gap K^2 - s_2^2 > sqrt(eps) K^2 below the
  top singular value of its Kronecker sum.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.linalg import after

__all__ = ["COND_LIMITS", "PAIR_SIGN_METHODS", "motion_conditioning"]

# Conditioning (see the module docstring and docs/handeye.md). The rounding error of every
# method's answer (rad and m) is below ``c * eps * ((1 + L) / s1) ** 3``, s1 the second
# singular value (rms) of the pair motion vectors 2 q_xyz (rad), L the largest translation
# in the data (m); ``valid`` is False where that prediction exceeds ``sqrt(eps)`` (f32
# 3.5e-4, f64 1.5e-8). c (float32, float64) is twice the largest error / (eps * model)
# measured by ``python benchmarks/hand_eye_conditioning.py`` on noise-free tiny,
# anisotropic and generic motion sets (K = 5, 10, 20).
COND_LIMITS = {
    "tsai": (0.13, 1.0),
    "park": (0.04, 0.1),
    "horaud": (0.12, 0.15),
    "daniilidis": (0.2, 0.08),
    "andreff": (0.03, 0.07),
    "shah": (0.5, 0.6),
    "li": (0.9, 60.0),
}
# Methods that read a sign off each pair's motion (quaternion: tsai, horaud, daniilidis;
# rotation vector: park). A pair's sign is set by rounding where its angle is within
# ~eps of 180 deg (w = cos(angle / 2) ~ 0); such pairs get zero weight.
PAIR_SIGN_METHODS = ("tsai", "park", "horaud", "daniilidis")


def _spread(a, keep=None):
    """(s1, s2): the 2nd and 3rd singular values (rms) of the (P, 3) motion vectors ``a``
    (rows with ``keep`` False left out). s1 > 0 iff the motions rotate about >= 2 axes."""
    if keep is not None:
        a = jnp.where(keep[:, None], a, 0.0)
        n = jnp.maximum(jnp.sum(keep), 1).astype(a.dtype)
    else:
        n = a.shape[0]
    s = jnp.sqrt(jnp.clip(jnp.linalg.eigvalsh(a.T @ a / n), 0.0))  # ascending
    return s[1], s[2]


def _pair_quat(R):
    """(w, v) of every pair motion R_j R_i^T (i < j) from the K poses' rotations ``R``:
    w = cos(θ/2) and v = 2 q_xyz = 2 sin(θ/2) axis, up to a common sign.

    v is ≈ the rotation vector for small θ and well defined up to sign at 180° (the Gram
    matrix in ``_spread`` ignores the sign); cheaper than the log map. q_j ⊗ conj(q_i) is
    bilinear in the poses' quaternions, so K conversions replace K(K-1)/2 matrix products
    and conversions; its rounding error is ~eps, so |w| tells a pair near 180° reliably.
    """
    q = se3.matrix_to_quat_unchecked(R)
    K = R.shape[0]
    qj = jnp.concatenate([q[d:] for d in range(1, K)])
    qi = jnp.concatenate([q[: K - d] for d in range(1, K)])
    wj, vj, wi, vi = qj[:, :1], qj[:, 1:], qi[:, :1], qi[:, 1:]
    w = wj[:, 0] * wi[:, 0] + jnp.sum(vj * vi, axis=-1)
    return w, 2.0 * (wi * vj - wj * vi - jnp.cross(vj, vi))


def _pair_axes(R):
    """v = 2 q_xyz of every pair motion (see ``_pair_quat``)."""
    return _pair_quat(R)[1]


def _predicted_error(method, s1, L, eps):
    """The predicted rounding error of ``method``'s answer (rad and m) for motions of
    spread ``s1`` (rad) and translation scale ``L`` (m), in precision ``eps``."""
    c = COND_LIMITS[method][0 if eps >= float(np.finfo(np.float32).eps) else 1]
    s1 = jnp.maximum(s1, jnp.finfo(s1.dtype).tiny)
    return c * eps * ((1.0 + L) / s1) ** 3


def _angle_keep(vA, vB, pair_angles):
    """Pairs whose hand and marker motions both turn by an angle within ``pair_angles``
    (lo, hi) rad, read off |v| = 2 sin(angle / 2) (Tsai's |P|, as OpenCV reads it)."""
    lo, hi = (2.0 * np.sin(a / 2.0) for a in pair_angles)
    nA, nB = jnp.linalg.norm(vA, axis=-1), jnp.linalg.norm(vB, axis=-1)
    return (nA >= lo) & (nB >= lo) & (nA <= hi) & (nB <= hi)


def motion_conditioning(T_R_E, T_C_M, method, pair_angles=None):
    """(w, ok, predicted error): the pair weights (0 for a pair left out) and the flag of
    the motion set's conditioning for ``method`` (see the module docstring)."""
    dt = T_R_E.dtype
    eps = se3.eps(T_R_E)
    wA, vA = _pair_quat(T_R_E[:, :3, :3])
    wB, vB = _pair_quat(after(T_C_M[:, :3, :3], wA))
    if method in PAIR_SIGN_METHODS:
        keep = (jnp.abs(wA) > eps**0.5) & (jnp.abs(wB) > eps**0.5)
    else:
        keep = None
    if pair_angles is not None:
        sel = _angle_keep(vA, vB, pair_angles)
        keep = sel if keep is None else keep & sel
    sA = _spread(vA, keep)
    sB = _spread(after(vB, sA), keep)
    s1 = jnp.minimum(sA[0], sB[0])
    t = jnp.concatenate([T_R_E[:, :3, 3], T_C_M[:, :3, 3]])
    L = jnp.max(jnp.abs(t))
    err = _predicted_error(method, s1, L, eps)
    ok = (err <= eps**0.5) & jnp.isfinite(err)
    w = jnp.ones_like(wA) if keep is None else keep.astype(dt)
    return after(w, sB), ok, err
