"""Property-based tests of the hand-eye validity promise (Hypothesis).

The promise, for ``hand_eye`` (every method), ``refine`` and ``calibrate_multi``: eagerly, bad
input raises a ``ValueError`` naming the argument; under ``jit``, the outputs are finite and
either ``valid`` is False with identity placeholders, or the answer is right. On noise-free
data "right" means T_C_R and T_E_M within 1e-6 (rad and m) in float64 and 1e-3 in float32.
The flag is computed from the data: the classes below are the motion sets on which some
method is ill-conditioned (180-degree pairs, tiny motions, parallel axes, pure translations,
R_X near 180 degrees), mixed with well-posed ones.

Every (method, dtype) is jitted once at module level and reused across examples (K = 5, fixed
shapes). float64 runs inside ``jax.enable_x64(True)``, float32 ones in jax's default mode.
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as Rot

from squeeze_jax import calibration
from squeeze_jax.calibration import ax_xb, methods
from squeeze_jax.testing import fuzz_examples, transform, unit_vectors

pytestmark = pytest.mark.fuzz

METHODS = calibration.HAND_EYE_METHODS
DTYPES = ("float32", "float64")
TOL = {"float32": 1e-3, "float64": 1e-6}
K = 5
CLASSES = (
    "well_spread",
    "near_pi",
    "exact_pi",
    "tiny",
    "parallel_axes",
    "pure_translation",
    "sign_flips",
    "rx_near_pi",
)
EYE = np.eye(4)


def _x64(dtype):
    return jax.enable_x64(True) if dtype == "float64" else contextlib.nullcontext()


def run(method, dtype, T_R_E, T_C_M, pair_angles=None):
    """``hand_eye`` as under ``jit``: ``methods.hand_eye_unchecked`` is the jitted core that
    ``hand_eye`` calls after its eager checks (one compile per method, dtype and shape,
    shared with the eager calls below); ``test_public_jit_matches_core`` checks that
    ``jax.jit(hand_eye)`` gives the same."""
    with _x64(dtype):
        out = methods.hand_eye_unchecked(
            jnp.asarray(T_R_E, dtype),
            jnp.asarray(T_C_M, dtype),
            method=method,
            pair_angles=pair_angles,
        )
        return tuple(np.asarray(x) for x in out)


# --------------------------------------------------------------------------- data


def _exp(v):
    return Rot.from_rotvec(v).as_matrix()


PI_DELTAS = (0.0, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3)


def hand_rotations(rng, cls):
    """K hand rotations (K, 3, 3) of motion class ``cls``."""
    if cls in ("well_spread", "rx_near_pi"):
        return Rot.random(K, random_state=rng).as_matrix()
    R0 = Rot.random(random_state=rng).as_matrix()
    if cls == "near_pi":  # poses R0 and exp((π - δ) n_k) R0: pairs to R0 are near 180°
        v = unit_vectors(rng, K) * (np.pi - rng.choice(PI_DELTAS))
        v[0] = 0
        return _exp(v) @ R0
    if cls == "exact_pi":  # I, Rx(π), Ry(π), Rz(π) (every pair is 180°), then one more
        R = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
        last = rng.choice([0, 1, 2, 3])
        return np.stack(R + [R[last]]) @ (R0 if rng.random() < 0.5 else np.eye(3))
    if cls == "tiny":  # angles 10^-U(1, 7) rad about random axes
        v = unit_vectors(rng, K) * 10 ** -rng.uniform(1, 7)
        v[0] = 0
        return _exp(v) @ R0
    if cls == "parallel_axes":
        n = unit_vectors(rng, 1)
        return _exp(rng.uniform(-3, 3, (K, 1)) * n) @ R0
    if cls == "pure_translation":
        return np.tile(R0, (K, 1, 1))
    # sign_flips: large angles whose canonical quaternion sign is decided per matrix
    ang = rng.uniform(2.9, 3.1, (K, 1)) * rng.choice([-1.0, 1.0], (K, 1))
    return _exp(unit_vectors(rng, K) * ang)


def problem(seed, cls, scale):
    """Noise-free eye-to-hand problem: (T_R_E, T_C_M, T_C_R, T_E_M) in float64."""
    rng = np.random.default_rng(seed)
    T_R_E = transform(hand_rotations(rng, cls), rng.uniform(-1, 1, (K, 3)) * scale)
    if cls == "rx_near_pi":
        R_C_R = _exp(unit_vectors(rng, 1)[0] * (np.pi - rng.choice(PI_DELTAS)))
    else:
        R_C_R = Rot.random(random_state=rng).as_matrix()
    T_C_R = transform(R_C_R, rng.uniform(-1, 1, 3) * scale)
    T_E_M = transform(Rot.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3) * 0.1 * scale)
    return T_R_E, T_C_R @ T_R_E @ T_E_M, T_C_R, T_E_M


def pose_errors(A, B):
    """(rotation angle, translation norm) of A against B, accurate for small angles."""
    A = np.asarray(A, np.float64)
    dR = A[:3, :3].T @ B[:3, :3]
    s = np.linalg.norm(dR - np.eye(3)) / (2 * np.sqrt(2))  # = sin(angle / 2)
    return 2 * np.arcsin(min(s, 1.0)), np.linalg.norm(A[:3, 3] - B[:3, 3])


def check_promise(method, dtype, T_R_E, T_C_M, T_C_R, T_E_M, pair_angles=None):
    """The promise on one noise-free problem; returns valid."""
    Z, X, v = run(method, dtype, T_R_E, T_C_M, pair_angles)
    assert np.all(np.isfinite(Z)) and np.all(np.isfinite(X)), (method, dtype)
    if not v:
        np.testing.assert_array_equal(Z, EYE, err_msg=f"{method} {dtype} placeholder")
        np.testing.assert_array_equal(X, EYE, err_msg=f"{method} {dtype} placeholder")
        return False
    errs = pose_errors(Z, T_C_R) + pose_errors(X, T_E_M)
    assert max(errs) < TOL[dtype], (method, dtype, "valid but wrong: er, et, er_EM, et_EM", errs)
    return True


scales = st.floats(0.01, 2.0)
seeds = st.integers(0, 2**32 - 1)


# --------------------------------------------------------------------------- properties


@pytest.mark.parametrize("cls", CLASSES)
@settings(max_examples=fuzz_examples(12))
@given(seed=seeds, scale=scales)
def test_flag_false_or_answer_right(cls, seed, scale):
    """Every method, float32 and float64: finite, and valid False (identity) or right."""
    data = problem(seed, cls, scale)
    for dtype in DTYPES:
        for m in METHODS:
            check_promise(m, dtype, *data)


AXXB = tuple(ax_xb.AXXB_SOLVERS)  # the five AX=XB methods


@settings(max_examples=fuzz_examples(20))
@given(seed=seeds, scale=scales, cls=st.sampled_from(CLASSES))
def test_pair_selection_keeps_the_promise(seed, scale, cls):
    """With OpenCV's pair selection (``pair_angles``) the promise holds as on every pair:
    the spread test runs on the kept pairs, so a set the selection leaves ill-posed is
    flagged. float64 for the five AX=XB methods, float32 for tsai (one compile each)."""
    data = problem(seed, cls, scale)
    pa = calibration.OPENCV_TSAI_PAIR_ANGLES
    for m in AXXB:
        check_promise(m, "float64", *data, pair_angles=pa)
    check_promise("tsai", "float32", *data, pair_angles=pa)


@settings(max_examples=fuzz_examples(20))
@given(seed=seeds, scale=scales, cls=st.sampled_from(CLASSES), flip=st.integers(0, 2**K - 1))
def test_quaternion_sign_of_inputs_does_not_matter(seed, scale, cls, flip):
    """Flipping the sign of rotation *inputs* is impossible (a matrix has no sign), but
    re-deriving each pose from -q must give the same flag and answer (to round-off)."""
    T_R_E, T_C_M, T_C_R, T_E_M = problem(seed, cls, scale)
    q = Rot.from_matrix(T_R_E[:, :3, :3]).as_quat()
    sign = np.where((flip >> np.arange(K)) & 1, -1.0, 1.0)[:, None]
    T_R_E2 = transform(Rot.from_quat(q * sign).as_matrix(), T_R_E[:, :3, 3])
    T_C_M2 = T_C_R @ T_R_E2 @ T_E_M
    for m in METHODS:
        check_promise(m, "float64", T_R_E2, T_C_M2, T_C_R, T_E_M)


BAD = ("nan", "inf", "scaled", "reflection", "last_row", "huge")


def corrupt(T, kind, k):
    T = np.array(T)
    if kind == "nan":
        T[k, 0, 1] = np.nan
    elif kind == "inf":
        T[k, 2, 3] = np.inf
    elif kind == "scaled":
        T[k, :3, :3] *= 1.0005
    elif kind == "reflection":
        T[k, :3, 0] *= -1
    elif kind == "last_row":
        T[k, 3, :3] = (0.0, 0.1, 0.0)
    else:  # huge: finite but overflows the solvers in float32
        T[k, :3, 3] = 3e38
    return T


@settings(max_examples=fuzz_examples(25))
@given(
    seed=seeds,
    kind=st.sampled_from(BAD),
    which=st.sampled_from(("T_R_E", "T_C_M")),
    k=st.integers(0, K - 1),
    dtype=st.sampled_from(DTYPES),
)
def test_bad_input_under_jit_is_flagged(seed, kind, which, k, dtype):
    """A non-finite or non-rigid pose under jit: valid False, identity, finite (every
    method); eagerly the same input raises a ValueError naming the argument (except
    'huge', a finite rigid transform with a 3e38 m translation: no exact answer is
    representable, so the conditioning flag must catch it)."""
    T_R_E, T_C_M, _, _ = problem(seed, "well_spread", 0.5)
    args = {"T_R_E": T_R_E, "T_C_M": T_C_M}
    args[which] = corrupt(args[which], kind, k)
    for m in METHODS:
        Z, X, v = run(m, dtype, args["T_R_E"], args["T_C_M"])
        assert np.all(np.isfinite(Z)) and np.all(np.isfinite(X)), (m, kind)
        assert not v, (m, kind, which)
        np.testing.assert_array_equal(Z, EYE)
        np.testing.assert_array_equal(X, EYE)
    if kind != "huge":
        with _x64(dtype), pytest.raises(ValueError, match=which):
            calibration.hand_eye(
                jnp.asarray(args["T_R_E"], dtype), jnp.asarray(args["T_C_M"], dtype)
            )


@functools.cache
def _jit_refine():
    return jax.jit(functools.partial(calibration.refine, iters=3))


@functools.cache
def _jit_multi(method):
    return jax.jit(functools.partial(calibration.calibrate_multi, method=method))


@settings(max_examples=fuzz_examples(20))
@given(
    seed=seeds,
    kind=st.sampled_from(BAD[:5]),
    which=st.integers(0, 3),
    k=st.integers(0, K - 1),
)
def test_refine_and_calibrate_multi_flag_bad_input(seed, kind, which, k):
    """refine (any of its four pose inputs) and calibrate_multi under jit: a bad pose gives
    valid False and identity placeholders; eagerly a ValueError names the argument."""
    T_R_E, T_C_M, T_C_R, T_E_M = problem(seed, "well_spread", 0.5)
    names = ("T_R_E", "T_C_M", "T_C_R", "T_E_M")
    args = [T_R_E, T_C_M, T_C_R[None], T_E_M[None]]
    args[which] = corrupt(args[which], kind, k if which < 2 else 0)
    args = [a if i < 2 else a[0] for i, a in enumerate(args)]
    with jax.enable_x64(True):
        Z, X, v = (np.asarray(x) for x in _jit_refine()(*args))
        assert not v and np.all(Z == EYE) and np.all(X == EYE), (kind, names[which])
        with pytest.raises(ValueError, match=names[which]):
            calibration.refine(*args, iters=3)
        # calibrate_multi(T_C_E, T_R_E, points): corrupt T_C_E (= T_C_M) or T_R_E.
        if which < 2:
            P = np.random.default_rng(seed).normal(size=(4, 3)) * 0.05
            T_C_E, T_R_E2 = (args[1], args[0])
            for m in ("points", "chordal"):
                Zm, vm = (np.asarray(x) for x in _jit_multi(m)(T_C_E, T_R_E2, P))
                assert not vm and np.all(Zm == EYE), (m, kind, names[which])
            bad = "T_C_E" if which == 1 else "T_R_E"
            with pytest.raises(ValueError, match=bad):
                calibration.calibrate_multi(T_C_E, T_R_E2, P)


@pytest.mark.parametrize("dtype", DTYPES)
def test_public_jit_matches_core(dtype):
    """``jax.jit(hand_eye)`` (checks skipped under tracing) gives ``_hand_eye``'s answer and
    flag, on good input and on a pose with a bad last row."""
    T_R_E, T_C_M, _, _ = problem(3, "well_spread", 0.5)
    bad = corrupt(T_C_M, "last_row", 2)
    f = jax.jit(functools.partial(calibration.hand_eye, method="tsai"))
    with _x64(dtype):
        for B in (T_C_M, bad):
            a, b = jnp.asarray(T_R_E, dtype), jnp.asarray(B, dtype)
            for x, y in zip(f(a, b), methods.hand_eye_unchecked(a, b, method="tsai")):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert not bool(f(a, b)[2])


# --------------------------------------------------------------------------- eager boundary


def test_eager_bad_arguments_name_the_argument():
    T_R_E, T_C_M, T_C_R, T_E_M = problem(0, "well_spread", 0.5)
    with pytest.raises(ValueError, match="T_R_E"):
        calibration.hand_eye(T_R_E[:2], T_C_M[:2])  # K < 3
    with pytest.raises(ValueError, match="T_C_M"):
        calibration.hand_eye(T_R_E, T_C_M[:4])  # mismatched K
    with pytest.raises(ValueError, match="T_R_E"):
        calibration.hand_eye(T_R_E[..., :3, :], T_C_M)
    with pytest.raises(ValueError, match="method"):
        calibration.hand_eye(T_R_E, T_C_M, method="TSAI")
    for bad in (np.nan, np.inf, -np.inf, 0.0, -1.0, "1", None, True, np.ones(2)):
        with pytest.raises(ValueError, match="rot_scale"):
            calibration.refine(T_R_E, T_C_M, T_C_R, T_E_M, rot_scale=bad)
    for bad in (2.5, -1, True, "3", None):
        with pytest.raises(ValueError, match="iters"):
            calibration.refine(T_R_E, T_C_M, T_C_R, T_E_M, iters=bad)
    with pytest.raises(ValueError, match="T_C_M"):
        calibration.refine(T_R_E, T_C_M[:4], T_C_R, T_E_M)
    with pytest.raises(ValueError, match="T_R_E"):
        calibration.calibrate_multi(T_C_M, T_R_E[:4], np.zeros((3, 3)))
    # Valid rot_scale / iters still work, and refine of the truth is the truth.
    with jax.enable_x64(True):
        Z, X, v = calibration.refine(T_R_E, T_C_M, T_C_R, T_E_M, iters=2, rot_scale=0.1)
    assert bool(v)
    np.testing.assert_allclose(np.asarray(Z), T_C_R, atol=1e-12)


def test_float32_results_cast_to_float64_are_accepted():
    """Poses computed in float32 and cast up (orthogonality ~1e-7) pass the float64 check."""
    T_R_E, T_C_M, T_C_R, T_E_M = problem(1, "well_spread", 0.5)
    a, b = (np.asarray(x, np.float32).astype(np.float64) for x in (T_R_E, T_C_M))
    with jax.enable_x64(True):
        for m in METHODS:
            Z, X, v = calibration.hand_eye(a, b, method=m)
            assert bool(v), m
            np.testing.assert_allclose(np.asarray(Z), T_C_R, atol=1e-5)
        Zm, vm = calibration.calibrate_multi(T_C_R @ a, a, method="chordal")
        assert bool(vm)


# --------------------------------------------------------------------------- the issue's examples


def _issue_180(seed=0):
    rng = np.random.default_rng(seed)
    R = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    # The issue's four poses, and Rx(π) again (K = 5 shares the compiled solvers).
    T_R_E = transform(np.stack(R + [R[1]]), rng.uniform(-0.5, 0.5, (5, 3)))
    T_C_R = transform(Rot.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3))
    T_E_M = transform(Rot.random(random_state=rng).as_matrix(), rng.uniform(-0.1, 0.1, 3))
    return T_R_E, T_C_R @ T_R_E @ T_E_M, T_C_R, T_E_M


def _issue_tiny(seed=0):
    rng = np.random.default_rng(seed)
    # The issue's three rotations (then I and Rx(1e-3) again: K = 5 shares the compiles).
    R = _exp(np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0.0], [0, 0, 0], [1e-3, 0, 0]]))
    T_R_E = transform(R, rng.uniform(-0.5, 0.5, (5, 3)))
    T_C_R = transform(Rot.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3))
    T_E_M = transform(Rot.random(random_state=rng).as_matrix(), rng.uniform(-0.1, 0.1, 3))
    return T_R_E, T_C_R @ T_R_E @ T_E_M, T_C_R, T_E_M


def _assert_each_method_flags_or_is_right(data, dtype):
    """Every method: finite outputs, and valid False (identity) or the true answer."""
    for m in METHODS:
        with _x64(dtype):
            Z, X, v = (
                np.asarray(x)
                for x in calibration.hand_eye(*(jnp.asarray(a, dtype) for a in data[:2]), method=m)
            )
        assert np.all(np.isfinite(Z)) and np.all(np.isfinite(X))
        if v:
            errs = pose_errors(Z, data[2]) + pose_errors(X, data[3])
            assert max(errs) < TOL[dtype], (m, errs)
        else:
            np.testing.assert_array_equal(Z, EYE)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seed", range(3))
def test_issue_motions_of_exactly_180_degrees(seed, dtype):
    """I, Rx(π), Ry(π), Rz(π): every pair is a 180° motion. Before the fix: tsai f64 7.5 cm
    off, daniilidis f64 28 cm, park f32 0.46 m, all with valid True."""
    data = _issue_180(seed)
    _assert_each_method_flags_or_is_right(data, dtype)
    # The linear methods do solve it (they read no per-pair sign).
    for m in ("andreff", "li"):
        with _x64(dtype):
            assert bool(
                calibration.hand_eye(*(jnp.asarray(a, dtype) for a in data[:2]), method=m)[2]
            ), m


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seed", range(3))
def test_issue_tiny_motions(seed, dtype):
    """I, Rx(1e-3), Ry(1e-3): in float32 andreff was 8.7 m off, li 2.3 m, daniilidis 8.9 cm,
    tsai/park/horaud ~6 mm, all valid True; now each is flagged or right (also float64)."""
    data = _issue_tiny(seed)
    _assert_each_method_flags_or_is_right(data, dtype)
    if dtype == "float32":  # too small for float32: every method refuses
        for m in METHODS:
            assert not bool(
                calibration.hand_eye(*(jnp.asarray(a, dtype) for a in data[:2]), method=m)[2]
            )


# --------------------------------------------------------------------------- ordinary data


def _paper_viewpoints(rng, n):
    """n calibrations of 20 viewpoints from the paper's ranges (Table IV): x in [0.2, 0.3],
    y in [-0.2, 0.2], z in [0.2, 0.3] m; rx in ±20°, ry in [160°, 200°], rz in ±20°."""
    lo, hi = np.array([0.2, -0.2, 0.2]), np.array([0.3, 0.2, 0.3])
    t = rng.uniform(lo, hi, (n, 20, 3))
    e = np.stack(
        [
            rng.uniform(-20, 20, (n, 20)),
            rng.uniform(160, 200, (n, 20)),
            rng.uniform(-20, 20, (n, 20)),
        ],
        -1,
    )
    T_R_E = transform(
        Rot.from_euler("xyz", e.reshape(-1, 3), degrees=True).as_matrix().reshape(n, 20, 3, 3), t
    )
    # the scene's
    T_C_R = transform(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [-0.3, 0.2, 1.0])
    T_E_M = transform(Rot.from_euler("xyz", [180, 0, 90], degrees=True).as_matrix(), [0, 0, 0.02])
    T_C_M = T_C_R @ T_R_E @ T_E_M
    return T_R_E, T_C_M, T_C_R, T_E_M


def test_paper_viewpoints_stay_valid_in_float32_with_margin():
    """Table IV's kind of data (20 viewpoints, float32, noise-free and with 2 mm / 0.1°
    noise): every method valid, and the predicted error at most half the threshold."""
    rng = np.random.default_rng(11)
    T_R_E, T_C_M, T_C_R, _ = _paper_viewpoints(rng, 100)
    noisy = T_C_M.copy()
    rv = Rot.from_matrix(noisy[..., :3, :3].reshape(-1, 3, 3)).as_rotvec()
    rv += rng.normal(0, np.deg2rad(0.1), rv.shape)
    noisy[..., :3, :3] = Rot.from_rotvec(rv).as_matrix().reshape(noisy.shape[:-2] + (3, 3))
    noisy[..., :3, 3] += rng.normal(0, 0.002, noisy.shape[:-2] + (3,))
    a = jnp.asarray(T_R_E, jnp.float32)
    for B in (T_C_M, noisy):
        b = jnp.asarray(B, jnp.float32)
        for m in METHODS:
            Z, _, v, err = (np.asarray(x) for x in methods.hand_eye_raw(a, b, method=m))
            assert v.all(), (m, int((~v).sum()))
            assert err.max() < 0.5 * np.finfo(np.float32).eps ** 0.5, (m, err.max())
            if B is T_C_M:
                assert max(pose_errors(Z[i], T_C_R)[1] for i in range(5)) < 1e-4, m
