"""Tests for squeeze_jax.calibration (multi-pose calibration, AX=XB / AY=ZB solvers).

All problems of a method run as one batch through one jitted program (wrapped in
``chex.assert_max_traces(n=1)``), so each method compiles once per file: the batch holds
the OpenCV noise protocol (100 trials x 10 poses), noise-free problems and the failure
cases, all with K = 10 poses. References are OpenCV (float64) on the same data.

OpenCV's eye-to-hand call (see the module docstring of ``hand_eye``):
``cv2.calibrateHandEye(R/t of inv(T_R_E), R/t of T_C_M)`` -> ``T_R_C``;
``cv2.calibrateRobotWorldHandEye(R/t of T_C_M, R/t of T_R_E)`` -> ``(T_M_E, T_C_R)``.
Errors are measured on ``T_R_C`` (what OpenCV's hand-eye returns): geodesic angle of the
rotation, norm of the translation difference.
"""

from __future__ import annotations

import functools

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from squeeze_jax import calibration
from squeeze_jax.calibration import conditioning, methods, robot_world
from squeeze_jax.core import linalg
from squeeze_jax.testing import (
    OPENCV_HAND_EYE,
    OPENCV_ROBOT_WORLD,
    opencv_hand_eye,
    recording_truth,
    transform,
    wide_recordings,
)

METHODS = calibration.HAND_EYE_METHODS
# OpenCV's test tolerances (test_hand_eye.cpp); robot-world methods use the loose ones.
ROT_TOL = {"andreff": 1e-2, "daniilidis": 1e-2}
T_TOL = {"andreff": 7e-2}
# "No worse than OpenCV": our error medians may exceed OpenCV's only by round-off.
MEDIAN_SLACK = 1.0 + 1e-9

K = 10
N_TRIALS = 100
N_CLEAN = 10


# --------------------------------------------------------------------------- #
# Data.
# --------------------------------------------------------------------------- #


def _rand_T(rng, n, rot=1.0, t_mean=(0.0, 0.0, 0.0), t_sd=0.3):
    R = Rotation.from_rotvec(rng.normal(size=(n, 3)) * rot).as_matrix()
    return transform(R, np.asarray(t_mean) + rng.normal(size=(n, 3)) * t_sd)


def _problem(rng, noise=False):
    """Eye-to-hand: camera ~1.2 m from the base, marker ~0.1 m off the flange."""
    T_R_C = _rand_T(rng, 1, rot=1.5, t_mean=(1.2, 0.0, 0.5), t_sd=0.1)[0]
    T_C_R = np.linalg.inv(T_R_C)
    T_E_M = _rand_T(rng, 1, rot=1.0, t_sd=0.07)[0]
    T_R_E = _rand_T(rng, K, rot=0.8, t_mean=(0.5, 0.0, 0.4), t_sd=0.15)
    T_C_M = T_C_R @ T_R_E @ T_E_M
    if noise:  # OpenCV protocol: sigma 0.002 on rvec components, 0.005 m on translations
        rv = Rotation.from_matrix(T_C_M[:, :3, :3]).as_rotvec() + rng.normal(0, 0.002, (K, 3))
        T_C_M = transform(
            Rotation.from_rotvec(rv).as_matrix(), T_C_M[:, :3, 3] + rng.normal(0, 0.005, (K, 3))
        )
    return T_R_E, T_C_M, T_C_R, T_E_M


def _rotz(a):
    return Rotation.from_rotvec(np.outer(a, [0, 0, 1.0])).as_matrix()


def _failure_cases(rng):
    """(name, T_R_E, T_C_M, T_C_R, T_E_M, expect) with expect 'invalid' or 'right_or_invalid'."""
    _, _, T_C_R, T_E_M = _problem(rng)
    cases = []

    def add(name, T_R_E, expect):
        cases.append((name, T_R_E, T_C_R @ T_R_E @ T_E_M, T_C_R, T_E_M, expect))

    base = _rand_T(rng, 1, t_mean=(0.5, 0, 0.4), t_sd=0.1)[0]
    jitter = _rand_T(rng, K, rot=1e-9, t_sd=1e-9)
    add("near_identical", base @ jitter, "invalid")
    add(
        "pure_translation",
        transform(np.tile(base[:3, :3], (K, 1, 1)), rng.normal(size=(K, 3))),
        "invalid",
    )
    angles = rng.uniform(-2, 2, K)
    add("parallel_axes", base @ transform(_rotz(angles), rng.normal(size=(K, 3)) * 0.2), "invalid")
    # Relative rotations within 1e-6 rad of 180 degrees about x, y and z, plus generic poses.
    near_pi = np.pi - 1e-6
    R = Rotation.from_rotvec(rng.normal(size=(K, 3))).as_matrix()
    R[1] = Rotation.from_rotvec([near_pi, 0, 0]).as_matrix() @ R[0]
    R[2] = Rotation.from_rotvec([0, near_pi, 0]).as_matrix() @ R[0]
    R[3] = Rotation.from_rotvec([0, 0, near_pi]).as_matrix() @ R[0]
    add("near_180", transform(R, rng.normal(size=(K, 3)) * 0.3), "right_or_invalid")
    # Large motions (angles up to ~175 deg) whose quaternions get w ~ 0 and whose
    # canonical (w >= 0) sign is decided per matrix: sign flips must not matter.
    ax = rng.normal(size=(K, 3))
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    ang = rng.uniform(2.9, 3.05, K) * np.where(rng.random(K) < 0.5, -1, 1)
    add(
        "sign_flips",
        transform(Rotation.from_rotvec(ax * ang[:, None]).as_matrix(), rng.normal(size=(K, 3))),
        "right",
    )
    return cases


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(2024)
    noisy = [_problem(rng, noise=True) for _ in range(N_TRIALS)]
    clean = [_problem(rng) for _ in range(N_CLEAN)]
    fail = _failure_cases(rng)
    stack = lambda xs, i: np.stack([x[i] for x in xs])  # noqa: E731
    allp = noisy + clean + [c[1:5] for c in fail]
    return {
        "T_R_E": stack(allp, 0),
        "T_C_M": stack(allp, 1),
        "T_C_R": stack(allp, 2),
        "T_E_M": stack(allp, 3),
        "noisy": slice(0, N_TRIALS),
        "clean": slice(N_TRIALS, N_TRIALS + N_CLEAN),
        "fail": {c[0]: (N_TRIALS + N_CLEAN + n, c[5]) for n, c in enumerate(fail)},
    }


_JITTED = {}


def _jitted(method):
    if method not in _JITTED:
        _JITTED[method] = jax.jit(chex.assert_max_traces(_named(calibration.hand_eye, method), n=1))
    return _JITTED[method]


def _named(fn, method, **kw):
    """``fn(*args, method=method)`` with a per-method name: chex counts traces per
    (source, name) footprint, so each method needs its own name."""

    def f(*args):
        return fn(*args, **kw) if kw else fn(*args, method=method)

    f.__name__ = f"{fn.__name__}_{method}"
    return f


@pytest.fixture(scope="module")
def results(data):
    """method -> (T_C_R, T_E_M, valid) numpy over the whole batch (one compile each)."""
    chex.clear_trace_counter()
    _JITTED.clear()
    out = {}
    with jax.enable_x64(True):
        for m in METHODS:
            Z, X, v = _jitted(m)(jnp.asarray(data["T_R_E"]), jnp.asarray(data["T_C_M"]))
            out[m] = (np.asarray(Z), np.asarray(X), np.asarray(v))
    return out


def _opencv(method, T_R_E, T_C_M):
    """OpenCV's answer as (T_C_R, T_E_M or None)."""
    if method in OPENCV_HAND_EYE:
        G = np.linalg.inv(T_R_E)
        R, t = cv2.calibrateHandEye(
            list(G[:, :3, :3]), list(G[:, :3, 3:]), list(T_C_M[:, :3, :3]), list(T_C_M[:, :3, 3:]),
            method=OPENCV_HAND_EYE[method],
        )  # fmt: skip
        return np.linalg.inv(transform(R, t.ravel())), None
    A, B = T_C_M, T_R_E
    R1, t1, R2, t2 = cv2.calibrateRobotWorldHandEye(
        list(A[:, :3, :3]), list(A[:, :3, 3:]), list(B[:, :3, :3]), list(B[:, :3, 3:]),
        method=OPENCV_ROBOT_WORLD[method],
    )  # fmt: skip
    return transform(R2, t2.ravel()), np.linalg.inv(transform(R1, t1.ravel()))


def _errors(T_C_R_est, T_C_R_true):
    """(rotation angle, translation norm) of the error of T_R_C."""
    A, B = np.linalg.inv(T_C_R_est), np.linalg.inv(T_C_R_true)
    dR = np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]
    c = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    return np.arccos(c), np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1)


# --------------------------------------------------------------------------- #
# Hand-eye: accuracy.
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_truth_and_opencv(method, data, results):
    Z, X, v = (r[data["clean"]] for r in results[method])
    T_R_E, T_C_M = data["T_R_E"][data["clean"]], data["T_C_M"][data["clean"]]
    assert v.all()
    np.testing.assert_allclose(Z, data["T_C_R"][data["clean"]], atol=1e-8)
    np.testing.assert_allclose(X, data["T_E_M"][data["clean"]], atol=1e-8)
    for n in range(N_CLEAN):
        Zcv, Xcv = _opencv(method, T_R_E[n], T_C_M[n])
        np.testing.assert_allclose(Z[n], Zcv, atol=1e-8)
        if Xcv is not None:
            np.testing.assert_allclose(X[n], Xcv, atol=1e-8)


@pytest.mark.parametrize("method", METHODS)
def test_opencv_noise_protocol(method, data, results):
    """100 trials x 10 poses, sigma 0.002 (rvec) / 0.005 m (t) on T_C_M: OpenCV's
    tolerances on every trial and error medians no larger than OpenCV's."""
    sl = data["noisy"]
    Z, _, v = (r[sl] for r in results[method])
    assert v.all()
    er, et = _errors(Z, data["T_C_R"][sl])
    assert er.max() < ROT_TOL.get(method, 2e-2), er.max()
    assert et.max() < T_TOL.get(method, 5e-2), et.max()
    cv = np.stack([_opencv(method, a, b)[0] for a, b in zip(data["T_R_E"][sl], data["T_C_M"][sl])])
    cr, ct = _errors(cv, data["T_C_R"][sl])
    assert np.median(er) <= MEDIAN_SLACK * np.median(cr), (np.median(er), np.median(cr))
    assert np.median(et) <= MEDIAN_SLACK * np.median(ct), (np.median(et), np.median(ct))


def test_refine_improves_and_converges(data, results):
    sl = data["noisy"]
    T_R_E, T_C_M = data["T_R_E"][sl], data["T_C_M"][sl]
    Z0, X0, _ = (r[sl] for r in results["tsai"])
    with jax.enable_x64(True):
        f = jax.jit(chex.assert_max_traces(_named(calibration.refine, "noisy", iters=10), n=1))
        Z, X, v = (np.asarray(x) for x in f(T_R_E, T_C_M, Z0, X0))
        f = jax.jit(chex.assert_max_traces(_named(calibration.refine, "clean", iters=10), n=1))
        # Noise-free data from a perturbed start converges to the truth.
        cl = data["clean"]
        dT = _rand_T(np.random.default_rng(5), N_CLEAN, rot=0.05, t_sd=0.02)
        Zc, Xc, vc = f(
            data["T_R_E"][cl], data["T_C_M"][cl], data["T_C_R"][cl] @ dT, data["T_E_M"][cl]
        )
    assert v.all() and vc.all()
    np.testing.assert_allclose(np.asarray(Zc), data["T_C_R"][cl], atol=1e-9)
    np.testing.assert_allclose(np.asarray(Xc), data["T_E_M"][cl], atol=1e-9)

    def cost(Z, X):
        P = Z[:, None] @ T_R_E @ X[:, None]
        return np.sum((P[..., :3, :] - T_C_M[..., :3, :]) ** 2, axis=(1, 2, 3))

    assert np.all(cost(Z, X) <= cost(Z0, X0) * (1 + 1e-12))


# --------------------------------------------------------------------------- #
# Hand-eye: failure inputs (one test each; every method).
# --------------------------------------------------------------------------- #


def _check_case(name, data, results):
    i, expect = data["fail"][name]
    for m in METHODS:
        Z, X, v = (r[i] for r in results[m])
        assert np.all(np.isfinite(Z)) and np.all(np.isfinite(X)), m
        right = np.allclose(Z, data["T_C_R"][i], atol=1e-6) and np.allclose(
            X, data["T_E_M"][i], atol=1e-6
        )
        if expect == "invalid":
            assert not v, m
        elif expect == "right":
            assert v and right, m
        else:
            assert (v and right) or not v, m
        if not v:
            np.testing.assert_array_equal(Z, np.eye(4))


def test_near_identical_poses(data, results):
    _check_case("near_identical", data, results)


def test_pure_translations(data, results):
    _check_case("pure_translation", data, results)


def test_parallel_rotation_axes(data, results):
    _check_case("parallel_axes", data, results)


def test_near_180_relative_rotations(data, results):
    _check_case("near_180", data, results)
    i, _ = data["fail"]["near_180"]
    # Methods that do not use per-pair quaternion / rotation-vector signs stay exact.
    for m in ("andreff", "shah", "li"):
        assert results[m][2][i], m


def test_quaternion_sign_flips(data, results):
    _check_case("sign_flips", data, results)


@pytest.mark.parametrize("use_jit", [False, True])
def test_pair_axes_match_scipy(use_jit):
    """The bilinear pair quaternions (w, 2 q_xyz) equal scipy's of R_j R_i^T up to a common
    sign, pairs i < j in the order of ``_rel``; the spread (s1, s2) equals numpy's singular
    values of the axes, and s1 is 0 for rotations about one axis."""
    rng = np.random.default_rng(7)
    R = Rotation.random(K, random_state=rng).as_matrix()
    f = jax.jit(conditioning._pair_quat) if use_jit else conditioning._pair_quat
    g = jax.jit(conditioning._spread) if use_jit else conditioning._spread
    with jax.enable_x64(True):
        w, a = (np.asarray(x) for x in f(jnp.asarray(R)))
        pairs = [(i, i + d) for d in range(1, K) for i in range(K - d)]
        q = np.stack([Rotation.from_matrix(R[j] @ R[i].T).as_quat() for i, j in pairs])
        ref = 2 * q[:, :3]
        chex.assert_shape(a, (K * (K - 1) // 2, 3))
        sign = np.sign(w * q[:, 3])
        np.testing.assert_allclose(w, sign * q[:, 3], atol=1e-12)
        np.testing.assert_allclose(a, sign[:, None] * ref, atol=1e-12)
        np.testing.assert_allclose(np.asarray(conditioning._pair_axes(jnp.asarray(R))), a, atol=0)
        s1, s2 = (float(x) for x in g(jnp.asarray(a)))
        sv = np.linalg.svd(ref / np.sqrt(len(pairs)), compute_uv=False)
        np.testing.assert_allclose([s1, s2], sv[1::-1], rtol=1e-10)
        # All rotations about one axis: no spread.
        Rz = Rotation.from_rotvec(np.outer(rng.uniform(-2, 2, K), [0, 0, 1])).as_matrix()
        assert float(g(f(jnp.asarray(Rz))[1])[0]) < 1e-7


@pytest.mark.parametrize("use_jit", [False, True])
def test_normalise_rot_is_the_svd_projection(use_jit):
    """Newton's polar iteration gives the nearest rotation to ±M (numpy SVD projection of
    the det-positive sign), for scaled near-rotations and for far-from-orthogonal M."""
    rng = np.random.default_rng(3)
    R = Rotation.random(200, random_state=rng).as_matrix()
    scale = rng.uniform(-3, 3, (200, 1, 1))
    M = scale * (R + rng.normal(size=R.shape) * rng.choice([0.0, 1e-3, 0.3, 1.0], (200, 1, 1)))
    sign = np.sign(np.linalg.det(M))[:, None, None]
    U, _, Vt = np.linalg.svd(M * sign)
    ref = U @ Vt  # det(M * sign) > 0, so U V^T is already a rotation
    f = jax.vmap(robot_world._normalise_rot)
    f = jax.jit(f) if use_jit else f
    with jax.enable_x64(True):
        out = np.asarray(f(jnp.asarray(M)))
    chex.assert_tree_all_finite(out)
    np.testing.assert_allclose(out, ref, atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


@pytest.mark.parametrize("use_jit", [False, True])
def test_eigh2_matches_numpy(use_jit):
    """Closed-form symmetric 2x2 eigen-decomposition against numpy, incl. diagonal and
    multiple-of-identity matrices."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(100, 2, 2))
    Q = A + np.swapaxes(A, -1, -2)
    Q[0] = np.diag([2.0, -1.0])
    Q[1] = np.diag([-1.0, 2.0])
    Q[2] = 3.0 * np.eye(2)
    Q[3] = np.zeros((2, 2))
    f = jax.vmap(linalg.eigh2)
    f = jax.jit(f) if use_jit else f
    with jax.enable_x64(True):
        mu, E = (np.asarray(x) for x in f(jnp.asarray(Q)))
    w, _ = np.linalg.eigh(Q)
    np.testing.assert_allclose(mu, w, atol=1e-12)
    np.testing.assert_allclose(Q @ E, E * mu[:, None, :], atol=1e-12)  # Q e_i = mu_i e_i
    np.testing.assert_allclose(
        np.swapaxes(E, -1, -2) @ E, np.tile(np.eye(2), (100, 1, 1)), atol=1e-12
    )


def test_two_poses():
    rng = np.random.default_rng(3)
    T_R_E, T_C_M, _, _ = _problem(rng)
    with pytest.raises(ValueError, match="T_R_E"):
        calibration.hand_eye(T_R_E[:2], T_C_M[:2])
    with jax.enable_x64(True):
        Z, X, v = methods.hand_eye_unchecked(
            jnp.asarray(T_R_E[:2]), jnp.asarray(T_C_M[:2]), method="tsai"
        )
    assert not bool(v) and np.all(np.isfinite(Z)) and np.all(np.isfinite(X))


def test_boundary_errors():
    rng = np.random.default_rng(4)
    T_R_E, T_C_M, T_C_R, T_E_M = _problem(rng)
    bad = T_C_M.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="T_C_M"):
        calibration.hand_eye(T_R_E, bad)
    skew = T_R_E.copy()
    skew[1, :3, :3] *= 1.1
    with pytest.raises(ValueError, match="T_R_E"):
        calibration.hand_eye(skew, T_C_M)
    with pytest.raises(ValueError, match="T_C_M"):
        calibration.hand_eye(T_R_E, T_C_M[:5])
    with pytest.raises(ValueError, match="method"):
        calibration.hand_eye(T_R_E, T_C_M, method="nope")
    with pytest.raises(ValueError, match="iters"):
        calibration.refine(T_R_E, T_C_M, T_C_R, T_E_M, iters=-1)
    with pytest.raises(ValueError, match="points_E"):
        calibration.calibrate_multi(T_C_R @ T_R_E, T_R_E, np.zeros((4, 2)))


def test_nan_inside_jit_is_flagged(data):
    T_R_E, T_C_M = data["T_R_E"][:2].copy(), data["T_C_M"][:2].copy()
    T_C_M[0, 3, 1, 1] = np.nan
    with jax.enable_x64(True):
        Z, X, v = (np.asarray(x) for x in methods.hand_eye_unchecked(T_R_E, T_C_M, method="park"))
    assert v.tolist() == [False, True]
    assert np.all(np.isfinite(Z)) and np.all(np.isfinite(X))


# --------------------------------------------------------------------------- #
# Hand-eye: jit vs eager, shapes, batching, float32.
# --------------------------------------------------------------------------- #


def test_jit_matches_eager_and_shapes(data, results):
    sl = slice(N_TRIALS, N_TRIALS + 3)
    with jax.enable_x64(True):
        Z, X, v = calibration.hand_eye(data["T_R_E"][sl], data["T_C_M"][sl], method="daniilidis")
    chex.assert_shape([Z, X], (3, 4, 4))
    chex.assert_shape(v, (3,))
    np.testing.assert_allclose(np.asarray(Z), results["daniilidis"][0][sl], atol=1e-12)
    np.testing.assert_allclose(np.asarray(X), results["daniilidis"][1][sl], atol=1e-12)
    # Extra batch dims and float32.
    T_R_E = data["T_R_E"][data["clean"]].reshape(2, 5, K, 4, 4).astype(np.float32)
    T_C_M = data["T_C_M"][data["clean"]].reshape(2, 5, K, 4, 4).astype(np.float32)
    Z, X, v = calibration.hand_eye(T_R_E, T_C_M, method="park")
    chex.assert_shape([Z, X], (2, 5, 4, 4))
    assert Z.dtype == jnp.float32 and bool(v.all())
    np.testing.assert_allclose(
        np.asarray(Z).reshape(-1, 4, 4), data["T_C_R"][data["clean"]], atol=2e-3
    )


def test_no_retrace(data):
    """The results fixture jitted each method once through assert_max_traces(n=1); a
    second call with new values of the same shape must not retrace."""
    with jax.enable_x64(True):
        for m in ("tsai", "shah"):
            f = _jitted(m)
            out = f(jnp.asarray(data["T_R_E"][::-1]), jnp.asarray(data["T_C_M"][::-1]))
            jax.block_until_ready(out)


# --------------------------------------------------------------------------- #
# calibrate_multi.
# --------------------------------------------------------------------------- #


def _multi_data(rng, n, noise_rot=0.0, noise_t=0.0, M=6):
    T_C_R = np.linalg.inv(_rand_T(rng, n, rot=1.5, t_mean=(1.2, 0, 0.5), t_sd=0.1))
    T_R_E = _rand_T(rng, n * K, rot=0.8, t_mean=(0.5, 0, 0.4), t_sd=0.15).reshape(n, K, 4, 4)
    T_C_E = T_C_R[:, None] @ T_R_E
    if noise_rot or noise_t:
        rv = Rotation.from_matrix(T_C_E[..., :3, :3].reshape(-1, 3, 3)).as_rotvec()
        rv = rv + rng.normal(0, noise_rot, rv.shape)
        R = Rotation.from_rotvec(rv).as_matrix().reshape(n, K, 3, 3)
        T_C_E = transform(R, T_C_E[..., :3, 3] + rng.normal(0, noise_t, (n, K, 3)))
    P = rng.normal(size=(n, M, 3)) * 0.05
    return T_C_E, T_R_E, P, T_C_R


def _numpy_points(T_C_E, T_R_E, P, w):
    Q = np.einsum("kab,mb->kma", T_C_E[:, :3, :3], P) + T_C_E[:, None, :3, 3]
    S = np.einsum("kab,mb->kma", T_R_E[:, :3, :3], P) + T_R_E[:, None, :3, 3]
    Q, S, w = Q.reshape(-1, 3), S.reshape(-1, 3), w.reshape(-1)
    qm, sm = w @ Q / w.sum(), w @ S / w.sum()
    H = ((S - sm) * w[:, None]).T @ (Q - qm)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return transform(R, qm - R @ sm)


def _numpy_chordal(T_C_E, T_R_E):
    T = T_C_E @ np.linalg.inv(T_R_E)
    U, _, Vt = np.linalg.svd(T[:, :3, :3].sum(0))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    return transform(U @ D @ Vt, T[:, :3, 3].mean(0))


@pytest.fixture(scope="module")
def multi():
    chex.clear_trace_counter()
    return {
        m: jax.jit(chex.assert_max_traces(_named(calibration.calibrate_multi, m), n=1))
        for m in ("points", "chordal")
    }


def test_calibrate_multi(multi):
    rng = np.random.default_rng(7)
    n = 50
    clean = _multi_data(rng, n)
    noisy = _multi_data(rng, n, noise_rot=0.01, noise_t=0.005)
    w = rng.uniform(0.2, 2.0, (n, K, 6))
    with jax.enable_x64(True):
        for m in ("points", "chordal"):
            for T_C_E, T_R_E, P, T_C_R in (clean, noisy):
                Z, v = (np.asarray(x) for x in multi[m](T_C_E, T_R_E, P, np.ones((n, K, 6))))
                assert v.all()
                if T_C_E is clean[0]:
                    np.testing.assert_allclose(Z, T_C_R, atol=1e-10)
                    continue
                # Noise: beats the median single-pose error (T_C_E_k inv(T_R_E_k)).
                er, et = _errors(Z, T_C_R)
                single = T_C_E @ np.linalg.inv(T_R_E)
                sr, st = _errors(single, np.broadcast_to(T_C_R[:, None], single.shape))
                assert np.median(er) < np.median(sr)
                assert np.median(et) < np.median(st)
            # numpy reference (weighted points; chordal is unweighted here).
            T_C_E, T_R_E, P, _ = noisy
            ww = w if m == "points" else np.ones_like(w)
            Z, _ = multi[m](T_C_E, T_R_E, P, ww)
            for i in range(n):
                ref = (
                    _numpy_points(T_C_E[i], T_R_E[i], P[i], ww[i])
                    if m == "points"
                    else _numpy_chordal(T_C_E[i], T_R_E[i])
                )
                np.testing.assert_allclose(np.asarray(Z[i]), ref, atol=1e-10)
        # Eager, no weights: same answer, shapes.
        Z_e, v_e = calibration.calibrate_multi(noisy[0][:2], noisy[1][:2], noisy[2][:2])
        chex.assert_shape(Z_e, (2, 4, 4))
        Z_j, _ = multi["points"](noisy[0], noisy[1], noisy[2], np.ones((n, K, 6)))
        np.testing.assert_allclose(np.asarray(Z_e), np.asarray(Z_j[:2]), atol=1e-12)


def test_calibrate_multi_invalid(multi):
    rng = np.random.default_rng(8)
    T_C_E, T_R_E, P, _ = _multi_data(rng, 50)
    T_C_E = T_C_E.copy()
    T_C_E[0, 2, 0, 0] = np.nan
    w = np.ones((50, K, 6))
    w[1] = 0.0
    with jax.enable_x64(True):
        for m in ("points", "chordal"):
            Z, v = (np.asarray(x) for x in multi[m](T_C_E, T_R_E, P, w))
            assert v[:3].tolist() == [False, False, True] and v[2:].all(), m
            assert np.all(np.isfinite(Z))
    with pytest.raises(ValueError, match="T_C_E"):
        calibration.calibrate_multi(T_C_E, T_R_E, P)
    with pytest.raises(ValueError, match="weights"):
        calibration.calibrate_multi(T_R_E, T_R_E, P, -w)


def test_pair_sign_near_180_degrees_under_noise():
    """Recordings whose pose pairs turn by nearly 180 degrees: measurement noise flips the
    canonical quaternion sign of the marker motion against the hand motion on some pairs.
    Tsai, Horaud and Daniilidis read q_B's sign against a sign-free first estimate, so
    each valid answer stays within 3 mm of the truth (measured max 1.7 mm). Without that,
    on these 100 recordings (12 random orientations each, 0.5 mm / 0.05 deg noise, 7 pairs
    within 0.1 deg of 180 deg) Tsai was 35 mm and Daniilidis 39 mm off on one of them with
    valid=True; OpenCV's Daniilidis is 43 mm off on two."""
    T_R_E, T_C_M, T_C_R = wide_recordings()
    n, k = T_R_E.shape[:2]
    # The set holds pairs within 0.1 deg of 180 deg, where the noise can flip the sign.
    near = 0
    for i in range(n):
        R = T_R_E[i, :, :3, :3]
        for a in range(k - 1):
            ang = Rotation.from_matrix(R[a + 1 :] @ R[a].T).magnitude()
            near += int(np.sum(ang > np.pi - np.deg2rad(0.1)))
    assert near >= 1
    t_true = np.linalg.inv(T_C_R)[:3, 3]
    for method in ("tsai", "horaud", "daniilidis"):
        T, _, ok = calibration.hand_eye(T_R_E, T_C_M, method=method)
        T_R_C = np.linalg.inv(np.asarray(T, np.float64))
        err = np.linalg.norm(T_R_C[:, :3, 3] - t_true, axis=-1)
        ok = np.asarray(ok)
        assert ok.mean() > 0.95, (method, ok.mean())
        assert err[ok].max() < 0.003, (method, np.sort(err[ok])[-3:])


# --------------------------------------------------------------------------- #
# Pair selection (pair_angles).
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("use_jit", [False, True])
def test_opencv_pair_selection_is_opencvs_tsai(use_jit):
    """OpenCV's Tsai (calibrateHandEye since 4.10) solves on the pose pairs whose hand and
    camera motions both have |P| = 2 sin(angle / 2) within [0.3, 1.7]. With that selection
    ours gives its answer to rounding, on wide recordings where it drops many pairs; on
    every pair (our default) the answers differ."""
    pa = calibration.OPENCV_TSAI_PAIR_ANGLES
    np.testing.assert_allclose(2 * np.sin(np.array(pa) / 2), [0.3, 1.7], rtol=1e-15)

    def f(a, b):
        return calibration.hand_eye(a, b, "tsai", pair_angles=pa)

    with jax.enable_x64(True):  # the recordings' rotations rigid to float64 rounding
        T_R_E, T_C_M, _ = wide_recordings(n=6)
        Z, _, v = (jax.jit(f) if use_jit else f)(jnp.asarray(T_R_E), jnp.asarray(T_C_M))
        Z_all = calibration.hand_eye(T_R_E, T_C_M, "tsai")[0]
    assert np.asarray(v).all()
    ref = np.stack([opencv_hand_eye(a, b) for a, b in zip(T_R_E, T_C_M)])
    np.testing.assert_allclose(np.linalg.inv(np.asarray(Z)), ref, atol=1e-10)
    assert np.abs(np.linalg.inv(np.asarray(Z_all)) - ref).max() > 1e-4


def _one_far_sample(rng, k=8):
    """k - 1 orientations within 0.3 rad of each other (pairs turn by at most 35 deg) and
    one turned by 150 deg from them (its pairs turn by more than 100 deg)."""
    T_C_R, T_E_M = recording_truth()
    rv = rng.normal(0, 1, (k, 3))
    rv = 0.3 * rv / np.linalg.norm(rv, axis=-1, keepdims=True) * rng.uniform(0.3, 1, (k, 1))
    R = Rotation.from_rotvec(rv)
    R = Rotation.concatenate([R[:-1], Rotation.from_rotvec([0, 0, np.deg2rad(150)]) * R[-1]])
    T_R_E = transform(R.as_matrix(), rng.uniform(-0.3, 0.5, (k, 3)))
    noise = transform(
        Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.05), (k, 3))).as_matrix(),
        rng.normal(0, 5e-4, (k, 3)),
    )
    return T_R_E, T_C_R @ T_R_E @ T_E_M @ noise


@pytest.mark.parametrize("method", ["tsai", "park", "horaud", "daniilidis", "andreff"])
def test_pair_selection_equals_leaving_the_sample_out(method):
    """A selection that drops exactly the pairs of one sample solves the same equations as
    the recording without that sample: the same answer, rotation and translation. A
    selection keeping every pair gives the default answer."""
    rng = np.random.default_rng(11)
    with jax.enable_x64(True):
        T_R_E, T_C_M = _one_far_sample(rng)
        Z, X, v = calibration.hand_eye(T_R_E, T_C_M, method, pair_angles=(0.0, np.deg2rad(100)))
        Z_ref, _, v_ref = calibration.hand_eye(T_R_E[:-1], T_C_M[:-1], method)
        Z_all, _, _ = calibration.hand_eye(T_R_E, T_C_M, method)
        Z_sel_all, _, _ = calibration.hand_eye(T_R_E, T_C_M, method, pair_angles=(0.0, np.pi))
    assert bool(v) and bool(v_ref)
    np.testing.assert_allclose(np.asarray(Z), np.asarray(Z_ref), atol=1e-10)
    np.testing.assert_allclose(np.asarray(Z_sel_all), np.asarray(Z_all), atol=1e-12)
    assert np.abs(np.asarray(Z_all) - np.asarray(Z_ref)).max() > 1e-5  # the sample matters


def test_pair_selection_that_keeps_too_little_is_flagged_and_bad_values_refused():
    rng = np.random.default_rng(12)
    T_R_E, T_C_M = _one_far_sample(rng)
    # No pair turns by 170-180 deg: nothing to solve on, so not valid, and no NaN.
    f = functools.partial(calibration.hand_eye, method="park", pair_angles=(np.deg2rad(170), np.pi))
    for g in (f, jax.jit(f)):
        Z, X, v = g(T_R_E, T_C_M)
        assert not bool(v) and np.all(np.isfinite(Z)) and np.all(np.isfinite(X))
    # The far sample's pairs alone (> 100 deg) turn about several axes: still valid.
    _, _, v = calibration.hand_eye(T_R_E, T_C_M, "park", pair_angles=(np.deg2rad(100), np.pi))
    assert bool(v)
    with pytest.raises(ValueError, match="static"):  # traced angles cannot select pairs
        jax.jit(lambda a: calibration.hand_eye(T_R_E, T_C_M, "park", pair_angles=(a, 3.0)))(0.1)
    for bad, msg in [
        ((0.5, 0.2), "min < max"),
        ((-0.1, 1.0), "min < max"),
        ((0.0, 4.0), "min < max"),
        ((np.nan, 1.0), "min < max"),
        (("a", 1.0), "radians"),
        (0.3, "radians"),
        ((0.1, 0.2, 0.3), "radians"),
    ]:
        with pytest.raises(ValueError, match=msg):
            calibration.hand_eye(T_R_E, T_C_M, "tsai", pair_angles=bad)
    with pytest.raises(ValueError, match="AX=XB"):
        calibration.hand_eye(T_R_E, T_C_M, "shah", pair_angles=calibration.OPENCV_TSAI_PAIR_ANGLES)
