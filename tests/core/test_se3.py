"""Tests for squeeze_jax.core.se3.

Conversions are checked against ``scipy.spatial.transform.Rotation`` on 10 000
inputs per set (uniformly random rotations plus the numerically hard sets:
gimbal lock, angles near pi, near 0 and exact identity), in float32 and in
float64. float64 runs inside ``jax.enable_x64(True)`` (a context manager, so the
setting does not leak into other test files).

Tolerances: float32 has eps ~1.2e-7, so matrices and well-conditioned angles
agree with float64 scipy to a few ulp; 1e-5 leaves margin. Euler angles are
ill-conditioned (error ~ eps / cos(ry)); cos(ry) reaches ~1e-2 in 10 000
random rotations, hence a looser 1e-4 for float32 angles, and at gimbal lock the
angles are not unique at all, so there only reconstructed matrices are compared.
float64 uses 1e-9 throughout.
"""

from __future__ import annotations

import inspect
import math
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

from squeeze_jax.core import se3
from squeeze_jax.testing import unit_vectors

N = 10_000
TOL = {"float32": 1e-5, "float64": 1e-9}
ANGLE_TOL = {"float32": 1e-4, "float64": 1e-9}
PUBLIC = se3.__all__
JIT = {name: jax.jit(getattr(se3, name)) for name in PUBLIC}


@pytest.fixture(params=["float32", "float64"])
def dtype(request):
    """Run the test in float32 (default JAX config) or float64 (x64 context)."""
    with jax.enable_x64(request.param == "float64"):
        yield request.param


# --------------------------------------------------------------------------- #
# Data sets (float64 references, built once).
# --------------------------------------------------------------------------- #


def _axis_angle_set(seed, angles):
    return Rot.from_rotvec(unit_vectors(np.random.default_rng(seed), len(angles)) * angles[:, None])


def _gimbal_rpy(seed=3):
    rng = np.random.default_rng(seed)
    rpy = rng.uniform(-np.pi, np.pi, (N, 3))
    sign = rng.choice([-1.0, 1.0], N)
    rpy[:, 1] = sign * (np.pi / 2 - 10 ** rng.uniform(-6, -3, N))
    rpy[:50, 1] = np.pi / 2  # exactly at the lock
    rpy[50:100, 1] = -np.pi / 2
    return rpy


SETS = {
    "random": Rot.random(N, random_state=0),
    "near_pi": _axis_angle_set(
        2, np.r_[np.full(100, np.pi), np.pi - np.logspace(-12, -6, N - 100)]
    ),
    "near_zero": _axis_angle_set(4, np.r_[np.zeros(100), np.logspace(-12, -3, N - 100)]),
    "gimbal": Rot.from_euler("xyz", _gimbal_rpy()),
    "identity": Rot.identity(N),
}
SET_NAMES = list(SETS)


def _cast(x, dtype):
    return np.asarray(x, dtype=dtype)


def _f64(x):
    return np.asarray(x, dtype=np.float64)


def _angle_diff(a, b):
    return np.abs((_f64(a) - _f64(b) + np.pi) % (2 * np.pi) - np.pi)


def _max_err_up_to_sign(a, b):
    a, b = _f64(a), _f64(b)
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)).max()


# --------------------------------------------------------------------------- #
# Agreement with scipy.
# --------------------------------------------------------------------------- #


def test_rpy_to_matrix_matches_scipy(dtype):
    rng = np.random.default_rng(5)
    uniform = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi], (N, 3))
    for rpy in (_cast(uniform, dtype), _cast(_gimbal_rpy(), dtype)):
        R = JIT["rpy_to_matrix"](rpy)
        assert R.dtype == dtype
        ref = Rot.from_euler("xyz", _f64(rpy)).as_matrix()
        np.testing.assert_allclose(R, ref, rtol=0, atol=TOL[dtype])


@pytest.mark.parametrize("which", SET_NAMES)
def test_matrix_to_rpy_matches_scipy(dtype, which):
    R = _cast(SETS[which].as_matrix(), dtype)
    rpy = np.asarray(JIT["matrix_to_rpy"](R))
    assert rpy.dtype == dtype
    rx, ry, rz = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    assert np.all((rx > -np.pi) & (rx <= np.pi) & (rz > -np.pi) & (rz <= np.pi))
    assert np.all(np.abs(ry) <= np.pi / 2)
    np.testing.assert_allclose(JIT["rpy_to_matrix"](rpy), R, rtol=0, atol=TOL[dtype])
    if which == "gimbal":
        # Angles are not unique near the lock; at the lock itself rx = 0.
        assert np.all(rx[:100] == 0)
        np.testing.assert_allclose(np.abs(ry[:100]), np.pi / 2, rtol=0, atol=TOL[dtype])
        return
    ref = Rot.from_matrix(_f64(R)).as_euler("xyz")
    assert _angle_diff(rpy, ref).max() < ANGLE_TOL[dtype]


def test_quat_to_matrix_matches_scipy(dtype):
    rng = np.random.default_rng(6)
    unnormalised = rng.normal(size=(N, 4)) * rng.uniform(0.1, 10.0, (N, 1))
    special = [SETS[k].as_quat(scalar_first=True) for k in ("near_pi", "near_zero", "identity")]
    for q in [unnormalised] + special + [-x for x in special]:
        q = _cast(q, dtype)
        R = JIT["quat_to_matrix"](q)
        assert R.dtype == dtype
        ref = Rot.from_quat(_f64(q), scalar_first=True).as_matrix()
        np.testing.assert_allclose(R, ref, rtol=0, atol=TOL[dtype])


@pytest.mark.parametrize("which", SET_NAMES)
def test_matrix_to_quat_matches_scipy(dtype, which):
    R = _cast(SETS[which].as_matrix(), dtype)
    q = np.asarray(JIT["matrix_to_quat"](R))
    assert q.dtype == dtype
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(_f64(q), axis=-1), 1.0, rtol=0, atol=TOL[dtype])
    ref = Rot.from_matrix(_f64(R)).as_quat(canonical=True, scalar_first=True)
    # Up to sign: at w = 0 (angle pi) both q and -q are canonical.
    assert _max_err_up_to_sign(q, ref) < TOL[dtype]


@pytest.mark.parametrize("which", SET_NAMES)
def test_exp_so3_matches_scipy(dtype, which):
    w = _cast(SETS[which].as_rotvec(), dtype)
    R = JIT["exp_so3"](w)
    assert R.dtype == dtype
    np.testing.assert_allclose(R, Rot.from_rotvec(_f64(w)).as_matrix(), rtol=0, atol=TOL[dtype])


@pytest.mark.parametrize("which", SET_NAMES)
def test_log_so3_matches_scipy(dtype, which):
    R = _cast(SETS[which].as_matrix(), dtype)
    w = np.asarray(JIT["log_so3"](R))
    assert w.dtype == dtype
    assert np.all(np.linalg.norm(_f64(w), axis=-1) <= np.pi + TOL[dtype])
    ref = Rot.from_matrix(_f64(R)).as_rotvec()
    np.testing.assert_allclose(JIT["exp_so3"](w), R, rtol=0, atol=TOL[dtype])
    if which == "near_pi":
        # At angle pi, w and -w are the same rotation; the sign is only
        # resolvable once pi - angle is well above the rounding noise.
        assert _max_err_up_to_sign(w, ref) < TOL[dtype]
        if dtype == "float64":
            resolvable = np.pi - SETS[which].magnitude() > 1e-9
            np.testing.assert_allclose(w[resolvable], ref[resolvable], rtol=0, atol=TOL[dtype])
    else:
        np.testing.assert_allclose(w, ref, rtol=0, atol=TOL[dtype])


@pytest.mark.parametrize("which", SET_NAMES)
def test_geodesic_angle_matches_scipy(dtype, which):
    delta = SETS[which]
    r_a = Rot.random(len(delta), random_state=7)
    r_b = r_a * delta
    ref = (r_a.inv() * r_b).magnitude()
    R_a, R_b = _cast(r_a.as_matrix(), dtype), _cast(r_b.as_matrix(), dtype)
    ang = JIT["geodesic_angle"](R_a, R_b)
    assert ang.dtype == dtype
    np.testing.assert_allclose(ang, ref, rtol=0, atol=TOL[dtype])
    # Relative to the identity (no rounding from R_a), near 0 and pi too.
    eye = np.broadcast_to(np.eye(3, dtype=dtype), R_a.shape)
    got = JIT["geodesic_angle"](eye, _cast(delta.as_matrix(), dtype))
    assert np.all((got >= 0) & (got <= np.asarray(np.pi, dtype)))  # pi rounded to dtype
    np.testing.assert_allclose(got, delta.magnitude(), rtol=0, atol=TOL[dtype])


def test_pose6_matches_scipy(dtype):
    rng = np.random.default_rng(8)
    r = SETS["random"]
    p = _cast(np.c_[rng.normal(size=(N, 3)), r.as_euler("xyz")], dtype)
    T = JIT["from_pose6"](p)
    np.testing.assert_allclose(T[:, :3, :3], r.as_matrix(), rtol=0, atol=TOL[dtype])
    np.testing.assert_allclose(T[:, :3, 3], p[:, :3], rtol=0, atol=0)
    np.testing.assert_allclose(T[:, 3], np.broadcast_to([0, 0, 0, 1], (N, 4)), rtol=0, atol=0)
    p2 = JIT["to_pose6"](T)
    assert _angle_diff(p2, p).max() < ANGLE_TOL[dtype]


def test_project_to_so3(dtype):
    rng = np.random.default_rng(9)
    M = _cast(rng.normal(size=(N, 3, 3)), dtype)
    R = np.asarray(JIT["project_to_so3"](M))
    assert R.dtype == dtype
    assert np.all(JIT["is_rotation"](R))
    U, _, Vt = np.linalg.svd(_f64(M))
    D = np.ones((N, 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    np.testing.assert_allclose(R, (U * D[:, None, :]) @ Vt, rtol=0, atol=100 * TOL[dtype])
    # A rotation is its own projection; a noisy rotation projects back near it.
    R0 = _cast(SETS["random"].as_matrix(), dtype)
    np.testing.assert_allclose(JIT["project_to_so3"](R0), R0, rtol=0, atol=TOL[dtype])
    noisy = R0 * 2.0 + _cast(1e-4 * rng.normal(size=R0.shape), dtype)
    np.testing.assert_allclose(JIT["project_to_so3"](noisy), R0, rtol=0, atol=1e-3)


def test_is_rotation(dtype):
    R = _cast(SETS["random"].as_matrix(), dtype)
    reflect = R * np.array([1, 1, -1], dtype=dtype)
    assert np.all(JIT["is_rotation"](R))
    assert not np.any(JIT["is_rotation"](2 * R))
    assert not np.any(JIT["is_rotation"](reflect))
    assert not np.any(JIT["is_rotation"](R + 1e-2))
    assert np.all(se3.is_rotation(R[:2] + 1e-2, atol=0.1))
    assert JIT["is_rotation"](np.eye(3, dtype=dtype)).shape == ()


def test_inverse_and_transform_points(dtype):
    rng = np.random.default_rng(10)
    R = _cast(SETS["random"].as_matrix(), dtype)
    t = _cast(rng.normal(size=(N, 3)), dtype)
    T = JIT["make"](R, t)
    eye = np.broadcast_to(np.eye(4), T.shape)
    np.testing.assert_allclose(T @ JIT["inverse"](T), eye, rtol=0, atol=10 * TOL[dtype])
    np.testing.assert_allclose(JIT["inverse"](T) @ T, eye, rtol=0, atol=10 * TOL[dtype])
    p = _cast(rng.normal(size=(N, 7, 3)), dtype)
    ref = np.einsum("bij,bnj->bni", _f64(R), _f64(p)) + _f64(t)[:, None, :]
    np.testing.assert_allclose(JIT["transform_points"](T, p), ref, rtol=0, atol=10 * TOL[dtype])


# --------------------------------------------------------------------------- #
# Hand-computed values.
# --------------------------------------------------------------------------- #


def _j(name, *args):
    """Jitted call on float32 arrays (shared compile cache with the other tests)."""
    return JIT[name](*(np.asarray(a, np.float32) for a in args))


def test_hand_computed_values():
    rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(_j("rpy_to_matrix", [0.0, 0, np.pi / 2]), rz90, atol=1e-6)
    np.testing.assert_allclose(_j("matrix_to_rpy", rz90), [0, 0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(_j("exp_so3", [0.0, 0, np.pi / 2]), rz90, atol=1e-6)
    np.testing.assert_allclose(_j("log_so3", rz90), [0, 0, np.pi / 2], atol=1e-6)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(_j("matrix_to_quat", rz90), [s, 0, 0, s], atol=1e-6)
    np.testing.assert_allclose(_j("quat_to_matrix", [2.0, 0, 0, 2]), rz90, atol=1e-6)
    # 180 deg about x: quaternion (0, 1, 0, 0), rotation vector (pi, 0, 0).
    rx180 = np.diag([1.0, -1, -1])
    np.testing.assert_allclose(_j("matrix_to_quat", rx180), [0, 1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(_j("log_so3", rx180), [np.pi, 0, 0], atol=1e-6)
    np.testing.assert_allclose(_j("geodesic_angle", np.eye(3), rx180), np.pi, atol=1e-6)
    np.testing.assert_allclose(_j("geodesic_angle", rz90, rz90), 0.0, atol=1e-6)
    # T: rotate 90 deg about z, then translate by (1, 2, 3).
    T = _j("make", rz90, [1.0, 2, 3])
    expected_T = [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]
    np.testing.assert_allclose(T, expected_T, atol=0)
    expected_inv = [[0, 1, 0, -2], [-1, 0, 0, 1], [0, 0, 1, -3], [0, 0, 0, 1]]
    np.testing.assert_allclose(_j("inverse", T), expected_inv, atol=1e-6)
    np.testing.assert_allclose(_j("transform_points", T, [[1.0, 0, 0]]), [[1, 3, 3]], atol=1e-6)
    np.testing.assert_allclose(_j("from_pose6", [1.0, 2, 3, 0, 0, np.pi / 2]), T, atol=1e-6)
    np.testing.assert_allclose(_j("to_pose6", T), [1, 2, 3, 0, 0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(_j("rotation", T), rz90, atol=0)
    np.testing.assert_allclose(_j("translation", T), [1, 2, 3], atol=0)
    # Nearest rotation to a reflection diag(1, 1, -1) has det +1.
    assert np.isclose(np.linalg.det(np.asarray(_j("project_to_so3", np.diag([1.0, 1, -1])))), 1)
    np.testing.assert_allclose(_j("project_to_so3", 3 * rz90), rz90, atol=1e-6)


def test_gimbal_lock_angles_exact():
    # R = Rz(rz) Ry(+-pi/2) Rx(rx) depends only on rz -+ rx; we report rx = 0.
    for ry, rz_expected in [(np.pi / 2, 0.5 - 0.3), (-np.pi / 2, 0.5 + 0.3)]:
        R = Rot.from_euler("xyz", [0.3, ry, 0.5]).as_matrix()
        rpy = _j("matrix_to_rpy", R)
        np.testing.assert_allclose(rpy, [0.0, ry, rz_expected], atol=1e-6)
        np.testing.assert_allclose(_j("rpy_to_matrix", rpy), R, atol=1e-6)


def test_angle_range_boundary():
    # rx, rz in (-pi, pi]: a rotation of pi about z gives rz = +pi, not -pi.
    rpy = _j("matrix_to_rpy", np.diag([-1.0, -1, 1]))
    np.testing.assert_allclose(rpy, [0, 0, np.pi], atol=1e-6)
    assert rpy[2] > 0


# --------------------------------------------------------------------------- #
# Generic behaviour of every public function: jit, vmap, batch shapes, dtypes.
# --------------------------------------------------------------------------- #

# name -> (kinds of the positional arguments, trailing shape of the output)
SPECS = {
    "rpy_to_matrix": (("vec3",), (3, 3)),
    "matrix_to_rpy": (("R",), (3,)),
    "quat_to_matrix": (("quat",), (3, 3)),
    "matrix_to_quat": (("R",), (4,)),
    "exp_so3": (("vec3",), (3, 3)),
    "log_so3": (("R",), (3,)),
    "make": (("R", "vec3"), (4, 4)),
    "rotation": (("T",), (3, 3)),
    "translation": (("T",), (3,)),
    "from_pose6": (("pose6",), (4, 4)),
    "to_pose6": (("T",), (6,)),
    "inverse": (("T",), (4, 4)),
    "transform_points": (("T", "points"), (7, 3)),
    "geodesic_angle": (("R", "R"), ()),
    "project_to_so3": (("M",), (3, 3)),
    "is_rotation": (("R",), ()),
}
ROTATION_CHECKED = {"matrix_to_rpy", "matrix_to_quat", "log_so3", "geodesic_angle"}
TRANSFORM_CHECKED = {"to_pose6", "inverse"}
BATCHES = [(), (5,), (2, 3)]


def test_specs_cover_public_api():
    assert set(SPECS) == set(PUBLIC)
    # Each public function has an unchecked private twin for hot internal code.
    assert all(callable(getattr(se3, name + "_unchecked")) for name in PUBLIC)


def _example(kind, batch, dtype="float32", seed=0):
    rng = np.random.default_rng(seed)
    n = math.prod(batch)
    R = Rot.random(n, random_state=seed).as_matrix().reshape(batch + (3, 3))
    if kind == "R":
        x = R
    elif kind == "T":
        x = np.zeros(batch + (4, 4))
        x[..., :3, :3], x[..., :3, 3], x[..., 3, 3] = R, rng.normal(size=batch + (3,)), 1
    elif kind == "M":
        x = rng.normal(size=batch + (3, 3))
    else:
        trailing = {"vec3": (3,), "quat": (4,), "pose6": (6,), "points": (7, 3)}[kind]
        x = rng.normal(size=batch + trailing)
    return _cast(x, dtype)


def _args(name, batch, dtype="float32", seed=0):
    kinds, _ = SPECS[name]
    return tuple(_example(k, batch, dtype, seed + i) for i, k in enumerate(kinds))


@pytest.mark.parametrize("batch", BATCHES, ids=str)
@pytest.mark.parametrize("name", PUBLIC)
def test_batch_shapes(name, batch):
    out = JIT[name](*_args(name, batch))
    chex.assert_shape(out, batch + SPECS[name][1])
    chex.assert_tree_all_finite(out)
    assert out.dtype == (jnp.bool_ if name == "is_rotation" else jnp.float32)


@pytest.mark.parametrize("name", PUBLIC)
def test_jit_matches_eager(name):
    args = _args(name, (2, 3))  # same shape as above: the jitted version is cached
    eager, jitted = getattr(se3, name)(*args), JIT[name](*args)
    chex.assert_equal_shape([eager, jitted])
    chex.assert_tree_all_finite(eager)
    # Equal up to float32 rounding (XLA fuses and reorders differently from eager).
    chex.assert_trees_all_close(eager, jitted, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", PUBLIC)
def test_vmap_matches_batched_without_retrace(name):
    # One jitted vmap (compiling is the slow part of this file) checks both that
    # vmap agrees with native batching and that new values of the same shape
    # do not retrace.
    chex.clear_trace_counter()
    fn = jax.jit(jax.vmap(chex.assert_max_traces(getattr(se3, name), n=1)))
    for seed in (0, 10):
        args = _args(name, (5,), seed=seed)
        chex.assert_trees_all_close(fn(*args), JIT[name](*args), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", ["rpy_to_matrix", "transform_points"])
def test_dtype_preserved_and_promoted(name):
    with jax.enable_x64(True):
        out = JIT[name](*_args(name, (2,), "float64"))
        assert out.dtype == jnp.float64
        out = JIT[name](*_args(name, (2,), "float32"))
        assert out.dtype == jnp.float32
    # float64 numpy input without x64 becomes float32, as everywhere in JAX.
    assert JIT[name](*_args(name, (2,), "float64")).dtype == jnp.float32


def test_int_input_promotes_to_default_float():
    ints = np.arange(3)
    assert JIT["rpy_to_matrix"](ints).dtype == jnp.float32
    assert JIT["make"](np.eye(3, dtype=int), ints).dtype == jnp.float32
    with jax.enable_x64(True):
        assert JIT["rpy_to_matrix"](ints).dtype == jnp.float64


def test_make_broadcasts():
    R = _example("R", (5,))
    chex.assert_shape(JIT["make"](R, np.zeros(3, np.float32)), (5, 4, 4))
    chex.assert_shape(JIT["make"](R[0], np.zeros((2, 1, 3), np.float32)), (2, 1, 4, 4))


def test_transform_points_broadcasts():
    T = _example("T", (5,))
    chex.assert_shape(JIT["transform_points"](T, _example("points", ())), (5, 7, 3))
    chex.assert_shape(JIT["transform_points"](T[0], _example("points", (2, 3))), (2, 3, 7, 3))
    chex.assert_shape(JIT["transform_points"](T[:, None], _example("points", (4,))), (5, 4, 7, 3))
    chex.assert_shape(JIT["geodesic_angle"](_example("R", (5, 1)), _example("R", (4,))), (5, 4))


# --------------------------------------------------------------------------- #
# Gradients.
# --------------------------------------------------------------------------- #


def test_exp_so3_grad_finite_at_zero():
    g = jax.jit(jax.grad(lambda w: jnp.sum(se3.exp_so3(w))))(jnp.zeros(3))
    chex.assert_tree_all_finite(g)
    # exp(w) = I + [w]_x + O(|w|^2) and the entries of [w]_x sum to 0.
    np.testing.assert_allclose(g, 0.0, atol=1e-6)
    g = jax.jit(jax.jacfwd(se3.exp_so3))(jnp.zeros(3))
    chex.assert_tree_all_finite(g)


SINGULAR = np.stack(
    [
        np.eye(3),  # angle 0
        np.diag([1.0, -1, -1]),  # angle pi
        Rot.from_rotvec([0, 0, np.pi - 1e-7]).as_matrix(),
        Rot.from_euler("xyz", [0.3, np.pi / 2, 0.5]).as_matrix(),  # gimbal lock
    ]
).astype(np.float32)


@pytest.mark.parametrize("name", ["log_so3", "matrix_to_quat", "matrix_to_rpy", "geodesic_angle"])
def test_grad_finite_at_singular_points(name):
    fn = getattr(se3, name)
    loss = (lambda R: jnp.sum(fn(R, R))) if name == "geodesic_angle" else lambda R: jnp.sum(fn(R))
    chex.assert_tree_all_finite(jax.jit(jax.grad(loss))(SINGULAR))


# --------------------------------------------------------------------------- #
# Bad input.
# --------------------------------------------------------------------------- #


def _bad_cases():
    for name in PUBLIC:
        fn = getattr(se3, name)
        params = list(inspect.signature(fn).parameters)
        for i in range(len(SPECS[name][0])):
            yield name, i, params[i], "shape"
            yield name, i, params[i], "nan"
            yield name, i, params[i], "inf"
            if name in ROTATION_CHECKED | TRANSFORM_CHECKED:
                yield name, i, params[i], "scaled"
                yield name, i, params[i], "reflection"
            if name in TRANSFORM_CHECKED:
                yield name, i, params[i], "last_row"


def _corrupt(x, how):
    x = np.array(x)
    if how == "shape":
        return np.concatenate([x, x[..., :1]], axis=-1)
    if how in ("nan", "inf"):
        x.reshape(-1)[-1] = np.nan if how == "nan" else np.inf
        return x
    if how == "scaled":
        x[..., :3, :3] *= 2
        return x
    if how == "reflection":
        x[..., :3, 2] *= -1
        return x
    x[..., 3, 0] = 0.5  # last_row
    return x


@pytest.mark.parametrize("name, i, param, how", list(_bad_cases()))
def test_bad_input_raises_naming_argument(name, i, param, how):
    args = list(_args(name, (2,)))
    args[i] = _corrupt(args[i], how)
    with pytest.raises(ValueError, match=rf"^{re.escape(param)}\b"):
        getattr(se3, name)(*args)


def test_zero_quaternion_raises():
    with pytest.raises(ValueError, match=r"^q\b"):
        se3.quat_to_matrix(np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]]))


def test_shape_errors_raise_under_jit():
    with pytest.raises(ValueError, match=r"^R\b"):
        JIT["log_so3"](np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match=r"^p\b"):
        JIT["transform_points"](np.eye(4, dtype=np.float32), np.zeros((5, 2), np.float32))


def test_is_rotation_does_not_raise_under_jit():
    bad = np.diag([2.0, 1, 1]).astype(np.float32)
    assert not JIT["is_rotation"](bad)
    assert not se3.is_rotation(bad)
