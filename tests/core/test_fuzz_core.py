"""The validity promise for the pure core (se3, metrics, calibration, stats, reward,
solvers), property-tested with Hypothesis.

The promise (README, ``squeeze_jax.core.checks``): eagerly, bad input raises a ``ValueError``
that names the argument; inside ``jit`` a function with a flag returns ``valid = False``
with a finite placeholder (``+inf`` for an error metric), or a correct answer. Inputs are
drawn from classes: rigid transforms, scaled rotations (2R, 1.0005R), reflections, bad
last rows, NaN, inf, translations near the float32 maximum. References are numpy (float64)
and scipy.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.core import se3
from squeeze_jax.geometry import registration

pytestmark = pytest.mark.fuzz

KINDS = ("rigid", "rigid", "scaled2", "scaled1.0005", "reflection", "bad_row", "nan", "inf", "huge")
BAD = {"scaled2", "scaled1.0005", "reflection", "bad_row", "nan", "inf"}
DTYPES = ("float32", "float64")
# Two pose batches of independent classes, in either precision.
TWO_POSES = dict(
    seed=st.integers(0, 2**31 - 1),
    kind_a=st.sampled_from(KINDS),
    kind_b=st.sampled_from(KINDS),
    dtype=st.sampled_from(DTYPES),
)


def make_T(seed: int, kind: str, batch=(3,)) -> np.ndarray:
    """A batch of float64 transforms of one class (the last element is always rigid)."""
    rng = np.random.default_rng(seed)
    n = int(np.prod(batch))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.uniform(-2.0, 2.0, (n, 3))
    i = 0  # the class applies to the first element
    if kind == "scaled2":
        T[i, :3, :3] *= 2.0
    elif kind == "scaled1.0005":
        T[i, :3, :3] *= 1.0005
    elif kind == "reflection":
        T[i, :3, :3] = T[i, :3, :3] @ np.diag([1.0, 1.0, -1.0])
    elif kind == "bad_row":
        T[i, 3, :3] = rng.uniform(0.01, 1.0, 3)
    elif kind == "nan":
        T[i, rng.integers(4), rng.integers(4)] = np.nan
    elif kind == "inf":
        T[i, rng.integers(3), 3] = np.inf * rng.choice([-1, 1])
    elif kind == "huge":
        T[i, :3, 3] = rng.choice([-3e38, 3e38], 3)
    return T.reshape(batch + (4, 4))


def _names_arg(err: pytest.ExceptionInfo, *names: str) -> bool:
    return any(re.search(rf"\b{n}\b", str(err.value)) for n in names)


def _x64(dtype):
    return jax.enable_x64(dtype == "float64")


_JIT = {
    "pose_error": jax.jit(lambda a, b: sj.pose_error(a, b, with_valid=True)),
    "calibrate": jax.jit(lambda a, b: sj.calibrate(a, b, with_valid=True)),
    "add": jax.jit(lambda p, a, b: sj.add(p, a, b, with_valid=True)),
    "quat": jax.jit(lambda q: se3.quat_to_matrix(q, with_valid=True)),
    "summary": jax.jit(lambda v: sj.summary(v, with_valid=True)),
    "add_auc": jax.jit(lambda v: sj.add_auc(v, with_valid=True)),
}


def _ref_pose_error(A, B):
    et = np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1)
    R = np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]
    er = Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude().reshape(R.shape[:-2])
    return et, er


# --------------------------------------------------------------------------- pose_error


@given(**TWO_POSES)
def test_pose_error_flag_or_right(seed, kind_a, kind_b, dtype):
    A, B = make_T(seed, kind_a), make_T(seed + 1, kind_b)
    with _x64(dtype):
        a, b = jnp.asarray(A, dtype), jnp.asarray(B, dtype)
        et, er, valid = (np.asarray(x) for x in _JIT["pose_error"](a, b))
        assert np.all(~np.isnan(et)) and np.all(~np.isnan(er))
        bad = np.zeros(3, bool)
        bad[0] = kind_a in BAD or kind_b in BAD
        assert not np.any(valid & bad), "a non-rigid input was flagged valid"
        assert np.all(np.isinf(et[~valid])) and np.all(np.isinf(er[~valid]))
        ref_t, ref_r = _ref_pose_error(A[valid], B[valid])
        tol = 1e-4 if dtype == "float32" else 1e-9
        np.testing.assert_allclose(et[valid], ref_t, rtol=tol, atol=tol)
        np.testing.assert_allclose(er[valid], ref_r, atol=10 * tol)
        assert np.all(valid[1:]) or kind_a == "huge" or kind_b == "huge"
        # Eagerly: the same bad input raises, naming the argument.
        if kind_a in BAD or kind_b in BAD:
            with pytest.raises(ValueError) as err:
                sj.pose_error(a, b)
            assert _names_arg(err, "T_true" if kind_a in BAD else "T_est")
        else:
            e_et, e_er = sj.pose_error(a, b)
            np.testing.assert_array_equal(np.isinf(e_et), ~valid)


def test_pose_error_examples_of_the_issue():
    R = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.1, 0.2, 0.3]
    T2 = T.copy()
    T2[:3, :3] = 2 * R
    et, er, valid = _JIT["pose_error"](jnp.asarray(T, jnp.float32), jnp.asarray(T2, jnp.float32))
    assert not bool(valid) and np.isinf(et) and np.isinf(er)
    H1, H2 = T.copy(), T.copy()
    H1[:3, 3], H2[:3, 3] = 3e38, -3e38
    et, er, valid = _JIT["pose_error"](jnp.asarray(H1, jnp.float32), jnp.asarray(H2, jnp.float32))
    assert not bool(valid) and np.isinf(et)
    # Batch mismatch names both arguments.
    with pytest.raises(ValueError, match="T_true and T_est"):
        sj.pose_error(np.tile(T, (3, 1, 1)), np.tile(T, (2, 1, 1)))


def test_calibrate_examples_of_the_issue():
    T = make_T(3, "rigid", batch=())
    B = T.copy()
    B[3, :3] = [0.1, 0.0, 0.0]  # a bad last row: refused eagerly, flagged under jit
    T_C_R, ok = _JIT["calibrate"](jnp.asarray(T, jnp.float32), jnp.asarray(B, jnp.float32))
    assert not bool(ok)
    np.testing.assert_array_equal(np.asarray(T_C_R), np.eye(4))
    with pytest.raises(ValueError, match="T_R_E: last row"):
        sj.calibrate(T, B, with_valid=True)
    H = T.copy()
    H[:3, 3] = [3e38, -3e38, 3e38]
    G = -H + 2 * T
    T_C_R, ok = _JIT["calibrate"](jnp.asarray(H, jnp.float32), jnp.asarray(G, jnp.float32))
    assert np.all(np.isfinite(np.asarray(T_C_R)))
    with np.errstate(over="ignore", invalid="ignore"):
        ref = H @ np.linalg.inv(G)
    assert not bool(ok) or np.allclose(np.asarray(T_C_R), ref, rtol=1e-4)


def test_float32_results_cast_to_float64_are_rotations():
    """A rotation computed in float32 and cast to float64 is accepted (tolerance follows the
    dtype with a float64 floor of 1e-6), by pose_error and by calibrate_multi."""
    rng = np.random.default_rng(7)
    R32 = se3.rpy_to_matrix(jnp.asarray(rng.uniform(-3, 3, (50, 3)), jnp.float32))
    R32 = np.asarray(R32 @ R32 @ R32)  # a few float32 products
    with jax.enable_x64(True):
        R64 = R32.astype(np.float64)
        T = np.tile(np.eye(4), (50, 1, 1))
        T[:, :3, :3], T[:, :3, 3] = R64, rng.uniform(-1, 1, (50, 3))
        err = np.abs(np.swapaxes(R64, -1, -2) @ R64 - np.eye(3)).max()
        assert 1e-8 < err < 1e-6  # would have been refused by the old 1e-8 tolerance
        et, er = sj.pose_error(T, T)
        assert np.all(np.asarray(et) == 0) and np.all(np.asarray(er) < 1e-6)
        T_C_R, ok = sj.calibrate_multi(T[:5], np.tile(np.eye(4), (5, 1, 1)), np.eye(3))
        assert bool(ok) and T_C_R.dtype == jnp.float64
    # A scaled rotation is still refused.
    with pytest.raises(ValueError, match="T_true"):
        sj.pose_error(np.diag([1.0005, 1.0005, 1.0005, 1.0]), np.eye(4))


# --------------------------------------------------------------------------- calibrate, add


@given(**TWO_POSES)
def test_calibrate_flag_or_right(seed, kind_a, kind_b, dtype):
    A, B = make_T(seed, kind_a), make_T(seed + 1, kind_b)
    with _x64(dtype):
        a, b = jnp.asarray(A, dtype), jnp.asarray(B, dtype)
        T, valid = (np.asarray(x) for x in _JIT["calibrate"](a, b))
        assert np.all(np.isfinite(T))
        if kind_a in BAD or kind_b in BAD:
            assert not valid[0]
        np.testing.assert_array_equal(T[~valid], np.broadcast_to(np.eye(4), T[~valid].shape))
        with np.errstate(invalid="ignore", over="ignore"):
            ref = A @ np.linalg.inv(B)
        tol = 1e-4 if dtype == "float32" else 1e-9
        np.testing.assert_allclose(T[valid], ref[valid], rtol=tol, atol=tol)
        if kind_a in BAD or kind_b in BAD:
            with pytest.raises(ValueError) as err:
                sj.calibrate(a, b)
            assert _names_arg(err, "T_C_E" if kind_a in BAD else "T_R_E")


@given(
    seed=st.integers(0, 2**31 - 1),
    kind=st.sampled_from(KINDS),
    points=st.sampled_from(("ok", "nan", "inf")),
    dtype=st.sampled_from(DTYPES),
)
def test_add_flag_or_right(seed, kind, points, dtype):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.1, 0.1, (7, 3))
    if points != "ok":
        P[rng.integers(7), rng.integers(3)] = np.nan if points == "nan" else np.inf
    A, B = make_T(seed, "rigid"), make_T(seed + 1, kind)
    with _x64(dtype):
        p, a, b = (jnp.asarray(x, dtype) for x in (P, A, B))
        d, valid = (np.asarray(x) for x in _JIT["add"](p, a, b))
        assert not np.any(np.isnan(d)) and np.all(np.isinf(d[~valid]))
        if points != "ok":
            assert not np.any(valid)
        if kind in BAD:
            assert not valid[0]
        pa, pb = P @ np.swapaxes(A[..., :3, :3], -1, -2), P @ np.swapaxes(B[..., :3, :3], -1, -2)
        with np.errstate(invalid="ignore", over="ignore"):
            d_ref = pa + A[:, None, :3, 3] - pb - B[:, None, :3, 3]
            ref = np.linalg.norm(d_ref, axis=-1).mean(-1)
        tol = 1e-4 if dtype == "float32" else 1e-9
        np.testing.assert_allclose(d[valid], ref[valid], rtol=tol, atol=tol)
        if points != "ok" or kind in BAD:
            with pytest.raises(ValueError) as err:
                sj.add(p, a, b)
            assert _names_arg(err, "points_E" if points != "ok" else "T_C_E_est")


def test_add_with_no_points_raises():
    with pytest.raises(ValueError, match="points_E"):
        sj.add(np.zeros((0, 3)), np.eye(4), np.eye(4))


# --------------------------------------------------------------------------- se3


@given(
    w=st.floats(-2, 2),
    x=st.floats(-2, 2),
    y=st.floats(-2, 2),
    z=st.floats(-2, 2),
    special=st.sampled_from(("none", "zero", "nan", "inf", "tiny")),
)
def test_quat_to_matrix_flag_or_right(w, x, y, z, special):
    q = np.array([w, x, y, z])
    if special == "zero":
        q[:] = 0.0
    elif special == "nan":
        q[1] = np.nan
    elif special == "inf":
        q[2] = np.inf
    elif special == "tiny":
        q = q * 1e-30
    R, valid = (np.asarray(v) for v in _JIT["quat"](jnp.asarray(q, jnp.float32)))
    assert np.all(np.isfinite(R))
    norm = np.linalg.norm(q) if np.all(np.isfinite(q)) else np.nan
    if not valid:
        np.testing.assert_array_equal(R, np.eye(3))
        assert not (norm > 1e-6), f"a normalisable quaternion was refused: {q}"
        with pytest.raises(ValueError, match=r"\bq\b"):
            se3.quat_to_matrix(q)
    else:
        assert norm > 0
        ref = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()  # scipy is scalar-last
        np.testing.assert_allclose(R, ref, atol=1e-5)


@pytest.mark.parametrize("bad", ["abcdef", None, object(), [1, 2, "x", 4, 5, 6]])
def test_from_pose6_names_its_argument(bad):
    with pytest.raises(ValueError, match=r"^p: "):
        se3.from_pose6(bad)


# --------------------------------------------------------------------------- stats, reward


@given(
    values=st.lists(
        st.one_of(
            st.floats(0, 10, allow_nan=False), st.just(np.inf), st.just(np.nan), st.just(-np.inf)
        ),
        min_size=1,
        max_size=9,
    )
)
def test_summary_and_auc_flag_or_right(values):
    x = np.asarray(values, np.float32)
    has_nan, neg = np.any(np.isnan(x) | np.isneginf(x)), np.any(x < 0)
    s, valid = _JIT["summary"](jnp.asarray(x))
    fields = np.array([float(v) for v in s])
    if has_nan:
        assert not bool(valid) and np.all(np.isnan(fields)), "NaN in, NaN in every field"
        with pytest.raises(ValueError, match=r"^x: "):
            sj.summary(x)
    else:
        assert bool(valid) and not np.any(np.isnan(fields)), fields
        # References: numpy on the data with +inf as a value above all others.
        big = np.where(np.isinf(x), 1e30, x.astype(np.float64))
        ref_med = np.median(big)
        assert float(s.mean) == pytest.approx(np.mean(x), rel=1e-5)
        assert float(s.median) == pytest.approx(ref_med, rel=1e-5) or (
            ref_med > 1e20 and np.isinf(float(s.median))
        )
        if np.any(np.isinf(x)):
            assert np.isinf(float(s.std))
        else:
            assert float(s.std) == pytest.approx(np.std(x), rel=1e-4, abs=1e-6)
            assert float(s.mad) == pytest.approx(np.median(np.abs(x - np.median(x))), abs=1e-5)
    with np.errstate(over="ignore", invalid="ignore"):
        ref = np.mean(
            np.where(
                np.isnan(x) | (x < 0), 0.0, np.clip(1 - np.where(np.isinf(x), 1e9, x) / 0.05, 0, 1)
            )
        )
    auc, ok = _JIT["add_auc"](jnp.asarray(x))
    assert np.isfinite(float(auc)) and 0.0 <= float(auc) <= 100.0
    assert float(auc) == pytest.approx(100 * ref, abs=1e-4)
    assert bool(ok) == (not has_nan and not neg)
    if has_nan or neg:
        with pytest.raises(ValueError, match="add_values"):
            sj.add_auc(x)


def test_stats_examples_of_the_issue():
    s = sj.summary(jnp.full(4, jnp.inf))
    assert np.isinf(float(s.std)) and np.isinf(float(s.iqr_std))
    s = jax.jit(sj.summary)(jnp.array([1.0, jnp.nan, 3.0]))
    assert all(np.isnan(float(v)) for v in s)
    with pytest.raises(ValueError, match="add_values: need at least one"):
        sj.add_auc(jnp.zeros((0,)))
    with pytest.raises(ValueError, match="add_values: distances must be >= 0"):
        sj.add_auc(jnp.array([-jnp.inf, 0.01]))
    for bad in (jnp.ones(2), np.nan, np.inf, -1.0, "0.05"):
        with pytest.raises(ValueError, match="max_threshold"):
            sj.add_auc(jnp.ones(3), max_threshold=bad)


def test_reward_accepts_inf_add_and_refuses_nan():
    assert float(sj.reward(jnp.inf, 0.01, 3)) == 1.0  # an invalid final estimate: lowest
    with pytest.raises(ValueError, match="add_n"):
        sj.reward(jnp.nan, 0.01, 3)


# --------------------------------------------------------------------------- solvers

_REGISTER = jax.jit(registration.register_unchecked)


@given(seed=st.integers(0, 2**31 - 1), bad=st.sampled_from(("none", "nan_P", "inf_Q", "w_nan")))
def test_register_flag_or_right(seed, bad):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.1, 0.1, (8, 3))
    T = make_T(seed, "rigid", batch=())
    Q = P @ T[:3, :3].T + T[:3, 3]
    w = np.ones(8)
    if bad == "nan_P":
        P[2, 1] = np.nan
    elif bad == "inf_Q":
        Q[5, 0] = np.inf
    elif bad == "w_nan":
        w[3] = np.nan
    T_hat, ok = _REGISTER(*(jnp.asarray(x, jnp.float32) for x in (P, Q, w)))
    assert np.all(np.isfinite(np.asarray(T_hat)))
    if bad == "none":
        assert bool(ok)
        np.testing.assert_allclose(np.asarray(T_hat), T, atol=1e-4)
        return
    assert not bool(ok)
    name = {"nan_P": "P", "inf_Q": "Q", "w_nan": "weights"}[bad]
    with pytest.raises(ValueError, match=rf"^{name}: "):
        registration.register(P, Q, w)
