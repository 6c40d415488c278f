"""The validity promise, in one place: predicates that are checked eagerly and traced.

Every public function validates its inputs with the predicates below. Each predicate is
written once and runs on two array modules:

* on *concrete* input (numpy arrays, Python scalars, committed ``jax.Array`` values) it
  runs in numpy, and the ``check_*`` functions raise a ``ValueError`` that names the
  argument when it fails;
* under ``jax.jit`` / ``jax.vmap`` the input is a tracer and nothing can raise, so the
  same predicate is evaluated in ``jax.numpy`` and the function ANDs it into the validity
  flag it returns, with a finite placeholder (``+inf`` for an error metric) where the flag
  is False.

Shape checks are static and raise in both cases.

Tolerances follow the dtype (``rotation_atol``): ``max(1e-4 eps / eps_float32, 1e-6)``,
i.e. 1e-4 for float32 (about 840 eps) and 1e-6 for float64. The float64 floor accepts
rotations computed in float32 and cast up (their orthogonality error is ~1e-7), and still
refuses a scaled rotation (``1.0005 R`` is 1e-3 off) or a reflection.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "is_concrete",
    "concrete_numpy",
    "rotation_atol",
    "as_array",
    "check_shape",
    "check_broadcast",
    "check_finite",
    "check_rotation",
    "check_transform",
    "check_int",
    "check_int_in",
    "check_real",
    "finite_p",
    "rotation_p",
    "transform_p",
    "in_range_p",
]


def is_concrete(*xs) -> bool:
    """True if every argument holds values (no tracer), so value checks can run."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def concrete_numpy(x) -> np.ndarray | None:
    """Return ``x`` as a numpy array if it is concrete, else ``None``."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def array_module(x):
    return jnp if isinstance(x, jax.core.Tracer) else np


def _dtype(x):
    d = np.dtype(x.dtype)
    return d if np.issubdtype(d, np.floating) else np.dtype(jax.dtypes.canonicalize_dtype(float))


_EPS32 = float(np.finfo(np.float32).eps)


def rotation_atol(dtype) -> float:
    """Tolerance of the rotation and rigid-transform predicates for ``dtype``.

    ``max(1e-4 eps / eps_float32, 1e-6)``: 1e-4 for float32 (about 840 eps, the tolerance
    the library has always used in float32), 1e-6 for float64 (see the module doc).
    """
    d = np.dtype(dtype)
    eps = float(np.finfo(d).eps) if np.issubdtype(d, np.floating) else _EPS32
    return max(1e-4 * eps / _EPS32, 1e-6)


# --------------------------------------------------------------------------- predicates
# Each returns a bool array over the batch: numpy for concrete input, jax under tracing.


def finite_p(x, event_ndim: int = 0):
    """True where every value of the trailing ``event_ndim`` axes is finite."""
    xp = array_module(x)
    ok = xp.isfinite(x)
    return xp.all(ok, axis=tuple(range(-event_ndim, 0))) if event_ndim else ok


def _rotation_errors(R):
    """max |R^T R - I| and |det R - 1| (..., ), NaN-free for non-finite input."""
    xp = array_module(R)
    fin = finite_p(R, 2)
    eye = xp.eye(3, dtype=R.dtype)
    Rs = xp.where(fin[..., None, None], R, eye)
    ortho = xp.max(xp.abs(xp.swapaxes(Rs, -1, -2) @ Rs - eye), axis=(-2, -1))
    c0, c1, c2 = Rs[..., :, 0], Rs[..., :, 1], Rs[..., :, 2]
    det = xp.sum(c0 * xp.cross(c1, c2), axis=-1)
    return fin, ortho, xp.abs(det - 1.0)


def rotation_p(R, atol: float | None = None):
    """True where ``R`` (..., 3, 3) is finite with ``R^T R = I`` and ``det R = 1`` (atol)."""
    tol = rotation_atol(_dtype(R)) if atol is None else atol
    fin, ortho, det = _rotation_errors(R)
    return fin & (ortho <= tol) & (det <= tol)


def transform_p(T, atol: float | None = None):
    """True where ``T`` (..., 4, 4) is a finite rigid transform: rotation block a rotation,
    last row (0, 0, 0, 1)."""
    xp = array_module(T)
    tol = rotation_atol(_dtype(T)) if atol is None else atol
    fin = finite_p(T, 2)
    Ts = xp.where(fin[..., None, None], T, xp.eye(4, dtype=T.dtype))
    row = xp.max(xp.abs(Ts[..., 3, :] - xp.asarray([0.0, 0.0, 0.0, 1.0], T.dtype)), axis=-1)
    return fin & rotation_p(Ts[..., :3, :3], tol) & (row <= tol)


def in_range_p(x, low, high, tol: float = 0.0, event_ndim: int = 1):
    """True where every value of the trailing axes is finite and in ``[low - tol, high + tol]``."""
    xp = array_module(x)
    ok = xp.isfinite(x) & (x >= low - tol) & (x <= high + tol)
    return xp.all(ok, axis=tuple(range(-event_ndim, 0))) if event_ndim else ok


# --------------------------------------------------------------------------- boundary


def as_array(name: str, x):
    """``x`` as a real numeric array, or a ``ValueError`` naming ``name``."""
    if isinstance(x, jax.Array | np.ndarray):
        a = x
    else:
        if x is None or isinstance(x, str | bytes):
            raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}")
        try:
            a = jnp.asarray(x)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from e
    if not (jnp.issubdtype(a.dtype, jnp.floating) or jnp.issubdtype(a.dtype, jnp.integer)):
        raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    return a


def check_shape(name: str, x, trailing: Sequence[int | None], *, min_batch_dims: int = 0):
    """Raise ``ValueError`` unless ``x.shape`` ends with ``trailing``.

    ``None`` in ``trailing`` matches any size. Returns ``x`` as an array.
    """
    x = as_array(name, x)
    shape = tuple(x.shape)
    n = len(trailing)
    ok = len(shape) >= n + min_batch_dims and all(
        want is None or got == want for got, want in zip(shape[len(shape) - n :], trailing)
    )
    if not ok:
        want = ", ".join("?" if t is None else str(t) for t in trailing)
        raise ValueError(f"{name}: expected shape (..., {want}), got {shape}")
    return x


def check_broadcast(named_batches: dict[str, tuple]) -> tuple:
    """The broadcast of the batch shapes ``{name: shape}``, or a ``ValueError`` naming them."""
    try:
        return tuple(np.broadcast_shapes(*named_batches.values()))
    except ValueError:
        parts = ", ".join(f"{k} {tuple(v)}" for k, v in named_batches.items())
        msg = f"{' and '.join(named_batches)}: batch shapes do not broadcast ({parts})"
        raise ValueError(msg) from None


def check_finite(name: str, x) -> None:
    """Raise ``ValueError`` if a concrete ``x`` holds NaN or inf."""
    a = concrete_numpy(x)
    if a is not None and not np.all(finite_p(a)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise ValueError(f"{name}: contains {bad} NaN or inf value(s)")


def check_rotation(name: str, R, *, atol: float | None = None) -> None:
    """Raise ``ValueError`` if a concrete ``R`` (..., 3, 3) is not a rotation matrix
    (the eager side of ``rotation_p``)."""
    a = concrete_numpy(R)
    if a is None:
        return
    check_finite(name, a)
    tol = rotation_atol(_dtype(a)) if atol is None else atol
    _, ortho, det = _rotation_errors(a.astype(np.float64))
    bad = (ortho > tol) | (det > tol)
    if np.any(bad):
        worst = float(np.max(np.maximum(ortho, det)))
        raise ValueError(
            f"{name}: {int(np.sum(bad))} matrix/matrices are not rotations "
            f"(|R^T R - I| or |det R - 1| up to {worst:.3g} > {tol:g})"
        )


def check_transform(name: str, T, *, atol: float | None = None):
    """Shape (..., 4, 4), finite, rotation block a rotation, last row (0, 0, 0, 1)
    (the eager side of ``transform_p``). Returns ``T`` as an array."""
    T = check_shape(name, T, (4, 4))
    a = concrete_numpy(T)
    if a is None:
        return T
    check_finite(name, a)
    check_rotation(name + " (rotation block)", a[..., :3, :3], atol=atol)
    tol = rotation_atol(_dtype(a)) if atol is None else atol
    if np.abs(a[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(initial=0.0) > tol:
        raise ValueError(f"{name}: last row must be (0, 0, 0, 1)")
    return T


def check_int(name: str, v, *, minimum: int | None = None) -> int:
    """A Python/numpy integer (not bool, not a float) >= ``minimum``, as ``int``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {v}")
    return int(v)


def check_int_in(name: str, v, lo: int | None = None, hi: int | None = None) -> int:
    """A Python/numpy integer (not bool) in ``[lo, hi]`` (either bound may be None), as
    ``int``; the message names the argument and the range (``"n: an integer in [1, inf],
    got 0"``). The perception layer's image and dataset arguments use it."""
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise ValueError(f"{name}: an integer, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(
            f"{name}: an integer in [{lo}, {hi if hi is not None else 'inf'}], got {v}"
        )
    return int(v)


def check_real(
    name: str, v, *, positive: bool = False, nonnegative: bool = False, finite: bool = True
) -> float:
    """A real scalar (Python or 0-d array, not bool), finite and of the required sign."""
    if isinstance(v, bool | str | bytes) or v is None:
        raise ValueError(f"{name}: expected a real number, got {v!r}")
    if isinstance(v, jax.core.Tracer):
        raise ValueError(f"{name}: must be a static Python number, not a traced value")
    a = np.asarray(v)
    if a.shape != () or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise ValueError(f"{name}: expected a real scalar, got {v!r}")
    f = float(a)
    if finite and not np.isfinite(f):
        raise ValueError(f"{name}: must be finite, got {f}")
    if positive and not f > 0:
        raise ValueError(f"{name}: must be > 0, got {f}")
    if nonnegative and not f >= 0:
        raise ValueError(f"{name}: must be >= 0, got {f}")
    return f
