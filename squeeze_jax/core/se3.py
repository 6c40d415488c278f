"""Rotations and rigid transforms (SO(3) / SE(3)) in JAX.

Conventions
-----------
* ``T_a_b`` is a 4x4 homogeneous transform, the pose of frame ``b`` in ``a``.
  Every function takes any leading batch shape (``(..., 4, 4)``, ``(..., 3, 3)``,
  ...), is pure, and works under ``jax.jit`` and ``jax.vmap``.
* 6-vector poses are ``[x, y, z, rx, ry, rz]`` (metres, radians) with
  ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` (extrinsic xyz, scipy ``from_euler("xyz")``).
* Quaternions are scalar-first ``(w, x, y, z)``.
* dtypes are preserved (float32 -> float32, float64 -> float64); integer input
  is promoted to JAX's default float type.

Each public function checks its inputs (shape always, values when concrete, see
``_checks``) and then calls a private ``_name`` twin that does no checks. Other
library modules should call the private twins inside jitted hot code.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import (
    array_module,
    check_finite,
    check_rotation,
    check_shape,
    check_transform,
    finite_p,
    is_concrete,
    rotation_p,
)

__all__ = [
    "rpy_to_matrix",
    "matrix_to_rpy",
    "quat_to_matrix",
    "matrix_to_quat",
    "exp_so3",
    "log_so3",
    "make",
    "rotation",
    "translation",
    "from_pose6",
    "to_pose6",
    "inverse",
    "transform_points",
    "geodesic_angle",
    "project_to_so3",
    "is_rotation",
]


# --------------------------------------------------------------------------- #
# Small numerical helpers (no checks).
# --------------------------------------------------------------------------- #


def as_float(x) -> jax.Array:
    """``x`` as a JAX array; integer/bool input promoted to the default float dtype."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jax.dtypes.canonicalize_dtype(jnp.float64))
    return x


def eps(x) -> float:
    return float(jnp.finfo(x.dtype).eps)


def _mT(x: jax.Array) -> jax.Array:
    """Transpose of the last two axes."""
    return jnp.swapaxes(x, -1, -2)


def _vee(A: jax.Array) -> jax.Array:
    """(A[2,1] - A[1,2], A[0,2] - A[2,0], A[1,0] - A[0,1]), i.e. vee(A - A^T)."""
    return jnp.stack(
        [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
        axis=-1,
    )


def hat(w: jax.Array) -> jax.Array:
    """Skew-symmetric matrix [w]_x with [w]_x v = w x v."""
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def _safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm with a zero (not NaN) gradient at x = 0."""
    sq = jnp.sum(x * x, axis=axis)
    zero = sq == 0
    return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, sq)))


def _wrap_pi(a: jax.Array) -> jax.Array:
    """Map atan2 output in [-pi, pi] to (-pi, pi]."""
    return jnp.where(a <= -jnp.pi, -a, a)


def _trace(A: jax.Array) -> jax.Array:
    return A[..., 0, 0] + A[..., 1, 1] + A[..., 2, 2]


def _rotation_angle(R: jax.Array) -> jax.Array:
    """Angle in [0, pi] of rotation R, via atan2 (accurate near 0 and pi)."""
    s = 0.5 * _safe_norm(_vee(R))
    c = 0.5 * (_trace(R) - 1.0)
    return jnp.arctan2(s, c)


# --------------------------------------------------------------------------- #
# Private implementations (no checks).
# --------------------------------------------------------------------------- #


def rpy_to_matrix_unchecked(rpy: jax.Array) -> jax.Array:
    cx, cy, cz = (jnp.cos(rpy[..., i]) for i in range(3))
    sx, sy, sz = (jnp.sin(rpy[..., i]) for i in range(3))
    rows = [
        [cy * cz, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [cy * sz, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_rpy_unchecked(R: jax.Array) -> jax.Array:
    # R[2, 1:] = cos(ry) * (sin rx, cos rx). At gimbal lock (cos ry ~ 0) rx is
    # undetermined: set rx = 0. rz is then recovered from R @ Rx(rx)^T = Rz Ry,
    # whose column 1 is (-sin rz, cos rz, 0); this holds for any rx, so the
    # round trip rpy -> R stays exact to float precision even near the lock.
    r21, r22 = R[..., 2, 1], R[..., 2, 2]
    cy = _safe_norm(jnp.stack([r21, r22], axis=-1))
    lock = cy <= 4.0 * eps(R)
    rx = jnp.where(lock, 0.0, jnp.arctan2(jnp.where(lock, 0.0, r21), jnp.where(lock, 1.0, r22)))
    ry = jnp.arctan2(-R[..., 2, 0], cy)
    c, s = jnp.cos(rx), jnp.sin(rx)
    rz = jnp.arctan2(s * R[..., 0, 2] - c * R[..., 0, 1], c * R[..., 1, 1] - s * R[..., 1, 2])
    return jnp.stack([_wrap_pi(rx), ry, _wrap_pi(rz)], axis=-1)


def _quat_ok(q: jax.Array) -> jax.Array:
    """A quaternion that can be normalised: finite with a norm well above underflow."""
    xp = array_module(q)
    n2 = xp.sum(xp.where(finite_p(q), q, 0.0) ** 2, axis=-1)
    return finite_p(q, 1) & (n2 > float(np.finfo(as_float(q).dtype).tiny) ** 0.5)


def quat_to_matrix_unchecked(q: jax.Array) -> jax.Array:
    ok = _quat_ok(q)
    q = jnp.where(ok[..., None], q, jnp.asarray([1.0, 0.0, 0.0, 0.0], q.dtype))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat_unchecked(R: jax.Array) -> jax.Array:
    # Shepperd: row i below equals 4 q_i q, with 4 q_i^2 on its diagonal entry.
    # Take the row with the largest q_i^2 (well conditioned), normalise, and
    # flip to w >= 0. Branchless: all four are computed.
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (
        tuple(R[..., i, j] for j in range(3)) for i in range(3)
    )
    cand = jnp.stack(
        [
            jnp.stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], -1),
            jnp.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], -1),
            jnp.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], -1),
            jnp.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], -1),
        ],
        axis=-2,
    )
    diag = jnp.diagonal(cand, axis1=-2, axis2=-1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def exp_so3_unchecked(w: jax.Array) -> jax.Array:
    # R = I + A K + B K^2, A = sin t / t, B = (1 - cos t) / t^2 = 2 sin^2(t/2) / t^2.
    # Taylor series below a threshold; double-where keeps gradients finite at 0.
    t2 = jnp.sum(w * w, axis=-1)
    small = t2 < eps(w) ** 0.5
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    half_sinc = jnp.sin(0.5 * t) / t
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * half_sinc * half_sinc)
    K = hat(w)
    eye = jnp.eye(3, dtype=w.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log_so3_unchecked(R: jax.Array) -> jax.Array:
    # v = vee(R - R^T) / 2 = sin(t) * axis. For t <= pi/2 use w = v * t / sin t.
    # For t > pi/2 take the axis from the symmetric part
    # (R + R^T)/2 - cos t I = (1 - cos t) axis axis^T (largest column), with its
    # sign from v; sin t -> 0 near pi, so v alone would lose the axis there.
    v = 0.5 * _vee(R)
    s = _safe_norm(v)
    c = 0.5 * (_trace(R) - 1.0)
    t = jnp.arctan2(s, c)
    near_pi = c < 0
    small = t * t < eps(R) ** 0.5
    s_safe = jnp.where(near_pi | small, 1.0, s)
    ratio = jnp.where(small, 1.0 + t * t / 6.0, t / s_safe)  # t / sin t
    w_gen = v * ratio[..., None]

    eye = jnp.eye(3, dtype=R.dtype)
    B = 0.5 * (R + _mT(R)) - c[..., None, None] * eye
    k = jnp.argmax(jnp.diagonal(B, axis1=-2, axis2=-1), axis=-1)
    col = jnp.take_along_axis(B, k[..., None, None], axis=-1)[..., 0]
    col = jnp.where(near_pi[..., None], col, 1.0)  # keep unused lanes NaN-free
    axis = col / jnp.linalg.norm(col, axis=-1, keepdims=True)
    sign = jnp.where(jnp.sum(axis * v, axis=-1) < 0, -1.0, 1.0)
    w_pi = (sign * t)[..., None] * axis
    return jnp.where(near_pi[..., None], w_pi, w_gen)


def make_unchecked(R: jax.Array, t: jax.Array) -> jax.Array:
    dtype = jnp.result_type(R, t)
    batch = jnp.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    R = jnp.broadcast_to(R, batch + (3, 3)).astype(dtype)
    t = jnp.broadcast_to(t, batch + (3,)).astype(dtype)
    top = jnp.concatenate([R, t[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], dtype=dtype), batch + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def rotation_unchecked(T: jax.Array) -> jax.Array:
    return T[..., :3, :3]


def translation_unchecked(T: jax.Array) -> jax.Array:
    return T[..., :3, 3]


def from_pose6_unchecked(p: jax.Array) -> jax.Array:
    return make_unchecked(rpy_to_matrix_unchecked(p[..., 3:]), p[..., :3])


def to_pose6_unchecked(T: jax.Array) -> jax.Array:
    return jnp.concatenate(
        [translation_unchecked(T), matrix_to_rpy_unchecked(rotation_unchecked(T))], axis=-1
    )


def inverse_unchecked(T: jax.Array) -> jax.Array:
    Rt = _mT(rotation_unchecked(T))
    return make_unchecked(Rt, -(Rt @ translation_unchecked(T)[..., None])[..., 0])


def transform_points_unchecked(T: jax.Array, p: jax.Array) -> jax.Array:
    return p @ _mT(rotation_unchecked(T)) + translation_unchecked(T)[..., None, :]


def geodesic_angle_unchecked(R_a: jax.Array, R_b: jax.Array) -> jax.Array:
    return _rotation_angle(_mT(R_a) @ R_b)


def det3(M: jax.Array) -> jax.Array:
    """Determinant of 3x3 matrices (..., 3, 3) as the triple product c0 . (c1 x c2).

    Element-wise, no LAPACK call: besides being faster for small batched matrices, this
    avoids a jaxlib CPU deadlock seen when two batched LAPACK kernels run at once on a
    2-core machine (each waits for the other's share of the same thread pool).
    """
    return jnp.sum(M[..., :, 0] * jnp.cross(M[..., :, 1], M[..., :, 2]), axis=-1)


def project_to_so3_unchecked(M: jax.Array) -> jax.Array:
    U, _, Vt = jnp.linalg.svd(M)
    d = jnp.sign(det3(U) * det3(Vt))
    d = jnp.where(d == 0, 1.0, d)
    ones = jnp.ones_like(d)
    scale = jnp.stack([ones, ones, d], axis=-1)
    return (U * scale[..., None, :]) @ Vt


def is_rotation_unchecked(R: jax.Array, atol: float | None = None) -> jax.Array:
    return rotation_p(R, atol)


# --------------------------------------------------------------------------- #
# Input checking.
# --------------------------------------------------------------------------- #


def _arg(name: str, x, trailing, *, rot: bool = False, transform: bool = False) -> jax.Array:
    """Shape-check ``x``, promote to float, then value-check it (when concrete)."""
    x = as_float(check_shape(name, x, trailing))
    if transform:
        check_transform(name, x)
    elif rot:
        check_rotation(name, x)
    else:
        check_finite(name, x)
    return x


# --------------------------------------------------------------------------- #
# Public API.
# --------------------------------------------------------------------------- #


def rpy_to_matrix(rpy) -> jax.Array:
    """Euler angles ``[rx, ry, rz]`` (..., 3) -> rotation ``Rz @ Ry @ Rx`` (..., 3, 3)."""
    return rpy_to_matrix_unchecked(_arg("rpy", rpy, (3,)))


def matrix_to_rpy(R) -> jax.Array:
    """Rotation (..., 3, 3) -> ``[rx, ry, rz]`` (..., 3).

    ``rx, rz`` in (-pi, pi], ``ry`` in [-pi/2, pi/2]. At gimbal lock
    (``ry = +-pi/2``) ``rx = 0`` and ``rz`` absorbs the remaining rotation.
    """
    return matrix_to_rpy_unchecked(_arg("R", R, (3, 3), rot=True))


def quat_to_matrix(q, *, with_valid: bool = False):
    """Quaternion ``(w, x, y, z)`` (..., 4), normalised first -> rotation (..., 3, 3).

    A zero (or non-finite) quaternion raises when concrete; under ``jit`` it gives the
    identity, and ``valid = False`` with ``with_valid=True`` (returns ``(R, valid)``).
    """
    q = _arg("q", q, (4,))
    if is_concrete(q) and not np.all(_quat_ok(np.asarray(q))):
        raise ValueError("q: zero quaternion cannot be normalised")
    R = quat_to_matrix_unchecked(q)
    return (R, _quat_ok(q)) if with_valid else R


def matrix_to_quat(R) -> jax.Array:
    """Rotation (..., 3, 3) -> unit quaternion ``(w, x, y, z)`` (..., 4) with ``w >= 0``."""
    return matrix_to_quat_unchecked(_arg("R", R, (3, 3), rot=True))


def exp_so3(w) -> jax.Array:
    """Rotation vector (axis * angle) (..., 3) -> rotation (..., 3, 3) (Rodrigues)."""
    return exp_so3_unchecked(_arg("w", w, (3,)))


def log_so3(R) -> jax.Array:
    """Rotation (..., 3, 3) -> rotation vector (..., 3) with angle in [0, pi]."""
    return log_so3_unchecked(_arg("R", R, (3, 3), rot=True))


def make(R, t) -> jax.Array:
    """Rotation (..., 3, 3) and translation (..., 3) -> transform (..., 4, 4).

    Batch dimensions of ``R`` and ``t`` broadcast.
    """
    return make_unchecked(_arg("R", R, (3, 3)), _arg("t", t, (3,)))


def rotation(T) -> jax.Array:
    """Rotation block (..., 3, 3) of a transform (..., 4, 4)."""
    return rotation_unchecked(_arg("T", T, (4, 4)))


def translation(T) -> jax.Array:
    """Translation (..., 3) of a transform (..., 4, 4)."""
    return translation_unchecked(_arg("T", T, (4, 4)))


def from_pose6(p) -> jax.Array:
    """Pose ``[x, y, z, rx, ry, rz]`` (..., 6) -> transform (..., 4, 4)."""
    return from_pose6_unchecked(_arg("p", p, (6,)))


def to_pose6(T) -> jax.Array:
    """Transform (..., 4, 4) -> pose ``[x, y, z, rx, ry, rz]`` (..., 6)."""
    return to_pose6_unchecked(_arg("T", T, (4, 4), transform=True))


def inverse(T) -> jax.Array:
    """Inverse of a rigid transform (..., 4, 4): ``(R^T, -R^T t)``."""
    return inverse_unchecked(_arg("T", T, (4, 4), transform=True))


def transform_points(T, p) -> jax.Array:
    """Apply transforms (..., 4, 4) to points (..., N, 3); batch dimensions broadcast."""
    return transform_points_unchecked(_arg("T", T, (4, 4)), _arg("p", p, (None, 3)))


def geodesic_angle(R_a, R_b) -> jax.Array:
    """Angle (...,) in [0, pi] of ``R_a^T R_b``; batch dimensions broadcast."""
    return geodesic_angle_unchecked(
        _arg("R_a", R_a, (3, 3), rot=True), _arg("R_b", R_b, (3, 3), rot=True)
    )


def project_to_so3(M) -> jax.Array:
    """Nearest rotation (Frobenius norm) to any 3x3 matrix (..., 3, 3), via SVD."""
    return project_to_so3_unchecked(_arg("M", M, (3, 3)))


def is_rotation(R, atol: float | None = None) -> jax.Array:
    """Bool (...,): ``R^T R ~ I`` and ``det R ~ 1`` within ``atol``.

    Does not raise on non-rotations (jittable). ``atol`` defaults to 1e-4 for
    float32 and 1e-8 for float64.
    """
    return is_rotation_unchecked(_arg("R", R, (3, 3)), atol)
