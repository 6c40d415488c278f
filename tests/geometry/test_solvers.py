"""Tests for squeeze_jax.geometry (PnP, square-marker IPPE, rigid registration).

References are OpenCV (float64) on the same correspondences and a numpy SVD. Every solver
is jitted once per dtype at module scope through ``chex.assert_max_traces(n=1)`` and all
calls of a wrapper share one shape, so the whole file compiles each program once (the
compile, ~4 s for ``pnp`` on a 2-core CPU, dominates the runtime).

"Converged" (OpenCV) follows the brief: OpenCV's reprojection RMS not worse than ours by
more than 1e-3 px, and its points in front of the camera. Planar targets have two local
minima that can lie closer than 1e-3 px in RMS (the planar ambiguity), so there "same
minimum" uses 1e-5 px, and OpenCV's Levenberg-Marquardt, which stops early on the nearly
flat valleys of planar problems, is re-run until its pose stops changing.

Measured on this data (float64 unless stated; max over converged cases):

* ``pnp`` vs ``solvePnP(ITERATIVE)``, 9-point boxes: 1000/1000 converged, 5.6e-6 rad,
  1.2e-6 m (OpenCV's own stopping; ~6e-8 rad once OpenCV is refined to convergence).
  float32 vs float64: 3e-5 rad, 3e-5 m max; median 3e-7 rad, 2e-7 m.
* ``pnp`` on planar 9-point targets vs IPPE + LM: 999/1000 within 1e-5 (one OpenCV stall
  3.7e-4 rad away at +3e-8 px); 4-point subsets via weights vs SQPNP + LM and integer
  weights vs duplicated points: ~2e-9 rad.
* ``pnp_square(iters=0)`` vs ``solvePnP`` / ``solvePnPGeneric(IPPE_SQUARE)``: both
  solutions, same order, 8.5e-7 rad (OpenCV's rvec conversion near pi), 3e-13 m.
  Refined vs IPPE_SQUARE + solvePnPRefineLM to convergence: best 5e-8 rad, 1.3e-9 m;
  second solution 581/582 (one OpenCV stall). float32: 3e-4 rad, 3e-5 m.
* ``register`` vs numpy SVD: 1e-10 (float64), 2e-5 (float32).
"""

from __future__ import annotations

import functools

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

from squeeze_jax import geometry

K = np.array([[614.0474, 0.0, 320.4499], [0.0, 614.0447, 244.8173], [0.0, 0.0, 1.0]])
B = 1000
NOISE_PX = 0.5
SIDE = 0.2
TOL_RAD = 1e-5
TOL_M = 1e-5
CRIT = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-15)
CORNERS = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * SIDE / 2
BOX = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
TETRA = [0, 3, 5, 6]  # four non-coplanar box corners


# --------------------------------------------------------------------------- #
# Compiled solvers: one trace per wrapper (distinct sources -> distinct counters).
# --------------------------------------------------------------------------- #


def _pnp64(K, P, uv, w):
    return geometry.pnp(K, P, uv, w)


def _pnp32(K, P, uv, w):
    return geometry.pnp(K, P, uv, w)


def _sq64(K, side, uv):
    return geometry.pnp_square(K, side, uv)


def _sq64_raw(K, side, uv):
    return geometry.pnp_square(K, side, uv, iters=0, max_rms_px=np.inf)


def _sq32(K, side, uv):
    return geometry.pnp_square(K, side, uv)


def _reg64(P, Q, w):
    return geometry.register(P, Q, w)


chex.clear_trace_counter()
PNP64, PNP32, SQ64, SQ64_RAW, SQ32, REG64 = (
    jax.jit(chex.assert_max_traces(f, n=1))
    for f in (_pnp64, _pnp32, _sq64, _sq64_raw, _sq32, _reg64)
)
x64 = functools.partial(jax.enable_x64, True)


# --------------------------------------------------------------------------- #
# Data (numpy float64, seeded) and numpy / OpenCV helpers.
# --------------------------------------------------------------------------- #


def _project(R, t, P):
    pc = np.einsum("...ij,...nj->...ni", R, P) + t[..., None, :]
    return pc[..., :2] / pc[..., 2:] @ K[:2, :2].T + K[:2, 2], pc[..., 2]


def _rms(P, uv, R, t, w=None):
    """Per-point Euclidean reprojection RMS (pixels), weighted."""
    e2 = np.sum((_project(R, t, P)[0] - uv) ** 2, -1)
    w = np.ones_like(e2) if w is None else w
    return np.sqrt(np.sum(w * e2, -1) / np.sum(w, -1))


def _angle(Ra, Rb):
    return np.linalg.norm(Rot.from_matrix(np.swapaxes(Ra, -1, -2) @ Rb).as_rotvec(), axis=-1)


def _translations(rng, n):
    z = rng.uniform(0.5, 1.2, n)
    return np.stack([rng.uniform(-0.2, 0.2, n) * z, rng.uniform(-0.15, 0.15, n) * z, z], -1)


def _facing(rng, n, max_tilt_deg=60.0):
    """Rotations R_C_X whose z axis points back at the camera within max_tilt."""
    axis = rng.normal(size=(n, 3))
    axis[:, 2] = 0
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    tilt = Rot.from_rotvec(axis * rng.uniform(0, np.deg2rad(max_tilt_deg), (n, 1)))
    spin = Rot.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1)))
    return (tilt * Rot.from_euler("x", np.pi) * spin).as_matrix()


def _cv_refine(P, uv, rv, tv):
    """solvePnPRefineLM repeated until the pose stops changing (OpenCV's LM stops early
    on flat valleys)."""
    for _ in range(30):
        rv2, tv2 = cv2.solvePnPRefineLM(P, uv, K, None, rv.copy(), tv.copy(), criteria=CRIT)
        done = max(np.abs(rv2 - rv).max(), np.abs(tv2 - tv).max()) < 1e-13
        rv, tv = rv2, tv2
        if done:
            break
    return rv, tv


def _cv_pnp(P, uv, flag, refine=False):
    P, uv = np.ascontiguousarray(P), np.ascontiguousarray(uv)
    Rs, ts = np.zeros((len(P), 3, 3)), np.zeros((len(P), 3))
    for i in range(len(P)):
        _, rv, tv = cv2.solvePnP(P[i], uv[i], K, None, flags=flag)
        if refine:
            rv, tv = _cv_refine(P[i], uv[i], rv, tv)
        Rs[i], ts[i] = cv2.Rodrigues(rv)[0], tv[:, 0]
    return Rs, ts


@pytest.fixture(scope="module")
def box9():
    """1000 gripper-like boxes (8 corners + centroid, sides 0.1-0.2 m, object origin off
    the centroid), random rotations, 0.5-1.2 m away, 0.5 px noise."""
    rng = np.random.default_rng(0)
    P = BOX[None] * rng.uniform(0.1, 0.2, (B, 1, 3))
    P = np.concatenate([P, np.zeros((B, 1, 3))], 1) + rng.uniform(-0.05, 0.05, (B, 1, 3))
    R = Rot.random(B, random_state=1).as_matrix()
    t = _translations(rng, B)
    uv = _project(R, t, P)[0] + rng.normal(0, NOISE_PX, (B, 9, 2))
    return P, uv, R, t


@pytest.fixture(scope="module")
def planar9():
    """1000 planar targets (rectangle corners + 5 inner points) facing the camera."""
    rng = np.random.default_rng(2)
    ab = np.concatenate([BOX[None, ::2, :2].repeat(B, 0), rng.uniform(-0.5, 0.5, (B, 5, 2))], 1)
    ab = ab * rng.uniform(0.1, 0.2, (B, 1, 2)) + rng.normal(0, 0.005, (B, 9, 2))
    P = np.concatenate([ab, np.zeros((B, 9, 1))], -1)
    R, t = _facing(rng, B), _translations(rng, B)
    return P, _project(R, t, P)[0] + rng.normal(0, NOISE_PX, (B, 9, 2))


@pytest.fixture(scope="module")
def markers():
    """1000 views of a 0.2 m square marker, tilted up to 60 deg, 0.5 px noise."""
    rng = np.random.default_rng(3)
    R, t = _facing(rng, B), _translations(rng, B)
    return _project(R, t, CORNERS[None])[0] + rng.normal(0, NOISE_PX, (B, 4, 2)), R, t


@pytest.fixture(scope="module")
def pnp64(box9):
    P, uv, _, _ = box9
    with x64():
        out = PNP64(K, P, uv, np.ones((B, 9)))
    chex.assert_shape(out[0], (B, 4, 4))
    chex.assert_shape(out[1], (B,))
    chex.assert_type(out[0], jnp.float64)
    return tuple(np.asarray(x) for x in out)


@pytest.fixture(scope="module")
def pnp32(box9):
    P, uv, _, _ = box9
    out = PNP32(K, P, uv, np.ones((B, 9)))
    chex.assert_type(out[0], jnp.float32)
    return tuple(np.asarray(x) for x in out)


def _pnp64_np(P, uv, w):
    with x64():
        return tuple(np.asarray(x) for x in PNP64(K, P, uv, w))


def _assert_agree(name, T, R_ref, t_ref, conv, n_min, min_frac=1.0):
    """Poses agree within TOL_RAD / TOL_M wherever ``conv``; with ``min_frac`` < 1 a few
    may not (OpenCV stalled on a flat valley, its error equal to ours to ~1e-8 px)."""
    dR = _angle(R_ref, T[:, :3, :3])[conv]
    dt = np.linalg.norm(t_ref - T[:, :3, 3], axis=-1)[conv]
    ok = (dR < TOL_RAD) & (dt < TOL_M)
    print(
        f"{name}: converged {conv.sum()}, max {dR.max():.2e} rad, {dt.max():.2e} m, "
        f"within tolerance {ok.sum()}"
    )
    assert conv.sum() >= n_min, (name, conv.sum())
    assert ok.mean() >= min_frac, (name, dR.max(), dt.max(), ok.sum())


# --------------------------------------------------------------------------- #
# pnp
# --------------------------------------------------------------------------- #


def test_pnp_matches_opencv_iterative_float64(box9, pnp64):
    P, uv, R_true, t_true = box9
    T, valid = pnp64
    assert valid.all()
    chex.assert_tree_all_finite(T)
    Rc, tc = _cv_pnp(P, uv, cv2.SOLVEPNP_ITERATIVE)
    ours, theirs = _rms(P, uv, T[:, :3, :3], T[:, :3, 3]), _rms(P, uv, Rc, tc)
    assert np.all(ours <= theirs + 1e-9)  # never a worse minimum than OpenCV
    conv = (theirs <= ours + 1e-3) & (_project(Rc, tc, P)[1].min(-1) > 0)
    _assert_agree("pnp vs ITERATIVE", T, Rc, tc, conv, n_min=990)
    # Sanity against the truth: noise-limited, not exact.
    assert _angle(R_true, T[:, :3, :3]).max() < 0.05
    assert np.linalg.norm(t_true - T[:, :3, 3], axis=-1).max() < 0.05


def test_pnp_fast_mode_matches_opencv_iterative(box9):
    # The estimators' fast mode (DLT + POSIT starts, classic LM, 5 iterations) on the box.
    P, uv, _, _ = box9
    with x64():
        T, valid = (np.asarray(x) for x in geometry.pnp(K, P, uv, iters=5, fast=True))
    assert valid.all()
    Rc, tc = _cv_pnp(P, uv, cv2.SOLVEPNP_ITERATIVE)
    ours, theirs = _rms(P, uv, T[:, :3, :3], T[:, :3, 3]), _rms(P, uv, Rc, tc)
    conv = (theirs <= ours + 1e-3) & (_project(Rc, tc, P)[1].min(-1) > 0)
    _assert_agree("pnp fast vs ITERATIVE", T, Rc, tc, conv, n_min=990)


def test_pnp_float32_precision(pnp32, pnp64):
    T32, v32 = pnp32
    T64, _ = pnp64
    assert v32.all()
    dR = _angle(T64[:, :3, :3], T32[:, :3, :3].astype(np.float64))
    dt = np.linalg.norm(T64[:, :3, 3] - T32[:, :3, 3], axis=-1)
    print(
        f"float32 vs float64: max {dR.max():.2e} rad, {dt.max():.2e} m; median "
        f"{np.median(dR):.1e} rad, {np.median(dt):.1e} m"
    )
    assert dR.max() < 5e-4 and dt.max() < 5e-4
    assert np.median(dR) < 1e-5 and np.median(dt) < 1e-5


def test_pnp_planar_targets(planar9):
    P, uv = planar9
    T, valid = _pnp64_np(P, uv, np.ones((B, 9)))
    assert valid.all()
    Rc, tc = _cv_pnp(P, uv, cv2.SOLVEPNP_IPPE, refine=True)
    ours, theirs = _rms(P, uv, T[:, :3, :3], T[:, :3, 3]), _rms(P, uv, Rc, tc)
    assert np.all(ours <= theirs + 1e-9)
    conv = (theirs <= ours + 1e-5) & (_project(Rc, tc, P)[1].min(-1) > 0)
    _assert_agree("pnp vs IPPE+LM, planar", T, Rc, tc, conv, n_min=990, min_frac=0.995)


def test_pnp_four_points_via_weights(box9):
    """Only 4 non-coplanar corners weighted; the other 5 hold garbage that must not matter."""
    P, uv, _, _ = box9
    w = np.zeros((B, 9))
    w[:, TETRA] = 1.0
    rest = [i for i in range(9) if i not in TETRA]
    Pg, uvg = P.copy(), uv.copy()
    Pg[:, rest] = 1e3
    uvg[:, rest] = -1e6
    T, valid = _pnp64_np(Pg, uvg, w)
    assert valid.all()
    P4, uv4 = P[:, TETRA], uv[:, TETRA]
    Rc, tc = _cv_pnp(P4, uv4, cv2.SOLVEPNP_SQPNP, refine=True)
    ours, theirs = _rms(P4, uv4, T[:, :3, :3], T[:, :3, 3]), _rms(P4, uv4, Rc, tc)
    assert np.all(ours <= theirs + 1e-9)
    conv = (theirs <= ours + 1e-3) & (_project(Rc, tc, P4)[1].min(-1) > 0)
    _assert_agree("pnp 4 points (weights) vs SQPNP+LM", T, Rc, tc, conv, n_min=980)


def test_pnp_integer_weights_equal_duplicated_points(box9, pnp64):
    """Weight k on a point is the same objective as k copies of it for OpenCV."""
    P, uv, _, _ = box9
    w = np.random.default_rng(4).integers(1, 4, (B, 9)).astype(float)
    T, valid = _pnp64_np(P, uv, w)
    assert valid.all()
    Rc, tc = np.zeros((B, 3, 3)), np.zeros((B, 3))
    for i in range(B):
        rep = np.repeat(np.arange(9), w[i].astype(int))
        _, rv, tv = cv2.solvePnP(P[i, rep], uv[i, rep], K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        rv, tv = _cv_refine(P[i, rep], uv[i, rep], rv, tv)
        Rc[i], tc[i] = cv2.Rodrigues(rv)[0], tv[:, 0]
    ours, theirs = _rms(P, uv, T[:, :3, :3], T[:, :3, 3], w), _rms(P, uv, Rc, tc, w)
    conv = theirs <= ours + 1e-3
    _assert_agree("pnp integer weights vs duplicated points", T, Rc, tc, conv, n_min=990)
    # A common scale of the weights changes nothing.
    T2, _ = _pnp64_np(P, uv, 3.7 * w)
    np.testing.assert_allclose(T2, T, atol=1e-9)


def _degenerate_pnp(box9):
    """Copies of box9 with cases 0..11 made degenerate; the rest stay valid controls."""
    P, uv, R, t = (x.copy() for x in box9)
    w = np.ones((B, 9))
    w[0, 3:] = 0.0  # 3 weighted points
    w[1] = 0.0  # none
    line = np.linspace(-0.1, 0.1, 9)[:, None] * np.array([1.0, 0.5, 0.2])
    P[2], uv[2] = line, _project(R[2], t[2], line)[0]  # collinear object points
    t_behind = np.array([0.0, 0.0, -0.8])
    uv[3] = _project(R[3], t_behind, P[3])[0]  # whole object behind the camera
    t_cross = np.array([0.0, 0.0, 0.02])
    uv[4] = _project(R[4], t_cross, P[4])[0]  # object straddling the camera plane
    plane = np.concatenate(
        [np.random.default_rng(5).uniform(-0.1, 0.1, (9, 2)), np.zeros((9, 1))], 1
    )
    R_edge = Rot.from_euler("y", 90, degrees=True).as_matrix()  # plane contains the centre
    P[5], uv[5] = plane, _project(R_edge, np.array([0.0, 0.0, 0.8]), plane)[0]
    uv[6, 4, 0] = np.nan
    P[7, 2, 1] = np.inf
    w[8, 0] = np.nan
    w[9, 0] = -1.0
    uv[10] = np.random.default_rng(6).uniform(0, 640, (9, 2))  # no pose fits: RMS too large
    uv[11, :, 0] = np.nan
    return P, uv, w, 12


def test_pnp_degenerate_inputs_flagged_never_nan(box9, pnp64):
    P, uv, w, n_bad = _degenerate_pnp(box9)
    T, valid = _pnp64_np(P, uv, w)  # same compiled program: no retrace
    chex.assert_tree_all_finite(T)
    assert not valid[:n_bad].any(), np.where(valid[:n_bad])
    assert valid[n_bad:].all()
    np.testing.assert_array_equal(T[:n_bad], np.broadcast_to(_placeholder(), (n_bad, 4, 4)))
    np.testing.assert_allclose(T[n_bad:], pnp64[0][n_bad:], atol=1e-12)
    # A non-finite or singular K invalidates everything, still without NaN.
    for bad in (np.full((3, 3), np.nan), np.diag([0.0, 0.0, 1.0])):
        T, valid = _pnp_bad_k(box9, bad)
        chex.assert_tree_all_finite(T)
        assert not valid.any()


def _pnp_bad_k(box9, K_bad):
    with x64():
        out = PNP64(K_bad, box9[0], box9[1], np.ones((B, 9)))
    return tuple(np.asarray(x) for x in out)


def _placeholder():
    T = np.eye(4)
    T[2, 3] = 1.0
    return T


def test_pnp_jit_matches_eager_with_batch_dims(box9, pnp64):
    """The public function called eagerly (its own jitted private twin) on a (2, 500)
    batch with broadcast K and default weights, against the module-level jit of the flat
    batch: two differently fused XLA programs, equal to float64 rounding."""
    P, uv, _, _ = box9
    with x64():
        T, valid = geometry.pnp(K, P.reshape(2, 500, 9, 3), uv.reshape(2, 500, 9, 2))
    chex.assert_shape(T, (2, 500, 4, 4))
    chex.assert_shape(valid, (2, 500))
    chex.assert_type(T, jnp.float64)
    np.testing.assert_array_equal(np.asarray(valid).reshape(B), pnp64[1])
    np.testing.assert_allclose(np.asarray(T).reshape(B, 4, 4), pnp64[0], atol=1e-9)


# --------------------------------------------------------------------------- #
# pnp_square
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def cv_markers(markers):
    """OpenCV: solvePnP and solvePnPGeneric with IPPE_SQUARE, and both generic solutions
    refined by solvePnPRefineLM to convergence."""
    uv = markers[0]
    out = {
        k: np.zeros(s)
        for k, s in (
            ("R", (B, 3, 3)),
            ("t", (B, 3)),
            ("Rg", (B, 2, 3, 3)),
            ("tg", (B, 2, 3)),
            ("Rr", (B, 2, 3, 3)),
            ("tr", (B, 2, 3)),
        )
    }
    for i in range(B):
        _, rv, tv = cv2.solvePnP(CORNERS, uv[i], K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        out["R"][i], out["t"][i] = cv2.Rodrigues(rv)[0], tv[:, 0]
        _, rvs, tvs, _ = cv2.solvePnPGeneric(
            CORNERS, uv[i], K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        for k in range(2):
            out["Rg"][i, k], out["tg"][i, k] = cv2.Rodrigues(rvs[k])[0], tvs[k][:, 0]
            rv, tv = _cv_refine(CORNERS, uv[i], rvs[k], tvs[k])
            out["Rr"][i, k], out["tr"][i, k] = cv2.Rodrigues(rv)[0], tv[:, 0]
    return out


def _sq_np(fn, uv, side=SIDE, K_=K):
    with x64():
        return tuple(np.asarray(x) for x in fn(K_, np.full(B, side), uv))


def test_pnp_square_raw_ippe_matches_opencv(markers, cv_markers):
    """iters=0 is plain IPPE: OpenCV's SOLVEPNP_IPPE_SQUARE, both solutions, same order."""
    uv = markers[0]
    T, T_alt, valid = _sq_np(SQ64_RAW, uv)
    assert valid.all()
    conv = np.ones(B, bool)
    _assert_agree("IPPE_SQUARE solvePnP", T, cv_markers["R"], cv_markers["t"], conv, B)
    _assert_agree(
        "IPPE_SQUARE generic[0]", T, cv_markers["Rg"][:, 0], cv_markers["tg"][:, 0], conv, B
    )
    _assert_agree(
        "IPPE_SQUARE generic[1]", T_alt, cv_markers["Rg"][:, 1], cv_markers["tg"][:, 1], conv, B
    )
    P = CORNERS[None]
    assert np.all(
        _rms(P, uv, T[:, :3, :3], T[:, :3, 3]) <= _rms(P, uv, T_alt[:, :3, :3], T_alt[:, :3, 3])
    )


def test_pnp_square_refined_matches_opencv(markers, cv_markers):
    uv, R_true, t_true = markers
    T, T_alt, valid = _sq_np(SQ64, uv)
    assert valid.all()
    chex.assert_tree_all_finite((T, T_alt))
    P = CORNERS[None]
    ours = np.stack([_rms(P, uv, X[:, :3, :3], X[:, :3, 3]) for X in (T, T_alt)], 1)
    assert np.all(ours[:, 0] <= ours[:, 1] + 1e-9)  # sorted by reprojection error
    cv = np.stack([_rms(P, uv, cv_markers["Rr"][:, k], cv_markers["tr"][:, k]) for k in (0, 1)], 1)
    best = np.argmin(cv, 1)
    Rb, tb = cv_markers["Rr"][np.arange(B), best], cv_markers["tr"][np.arange(B), best]
    assert np.all(ours[:, 0] <= cv[np.arange(B), best] + 1e-9)
    conv = cv[np.arange(B), best] <= ours[:, 0] + 1e-5
    _assert_agree("pnp_square vs IPPE_SQUARE+LM (best)", T, Rb, tb, conv, n_min=990)
    # The second solution: where both refinements end in a distinct local minimum of the
    # same error, it is the same minimum.
    Ra, ta = cv_markers["Rr"][np.arange(B), 1 - best], cv_markers["tr"][np.arange(B), 1 - best]
    distinct = (_angle(Rb, Ra) > 1e-3) & (_angle(T[:, :3, :3], T_alt[:, :3, :3]) > 1e-3)
    same = distinct & (np.abs(cv[np.arange(B), 1 - best] - ours[:, 1]) <= 1e-5)
    _assert_agree(
        "pnp_square vs IPPE_SQUARE+LM (alternative)", T_alt, Ra, ta, same, n_min=500, min_frac=0.99
    )
    assert _angle(R_true, T[:, :3, :3]).max() < 0.2


def test_pnp_square_float32(markers):
    uv = markers[0]
    T32, _, v32 = (np.asarray(x) for x in SQ32(K, np.full(B, SIDE), uv))
    T64, _, _ = _sq_np(SQ64, uv)
    assert T32.dtype == np.float32 and v32.all()
    dR = _angle(T64[:, :3, :3], T32[:, :3, :3].astype(np.float64))
    dt = np.linalg.norm(T64[:, :3, 3] - T32[:, :3, 3], axis=-1)
    print(f"pnp_square float32 vs float64: max {dR.max():.2e} rad, {dt.max():.2e} m")
    assert np.median(dR) < 1e-4 and dt.max() < 1e-3


def test_pnp_square_degenerate_inputs_flagged_never_nan(markers):
    uv = markers[0].copy()
    R_edge = Rot.from_euler("y", 90, degrees=True).as_matrix()
    uv[0] = _project(R_edge, np.array([0.0, 0.0, 0.8]), CORNERS)[0]  # edge-on: a line
    R_near = (
        Rot.from_euler("y", 89.95, degrees=True).as_matrix()
        @ _facing(np.random.default_rng(0), 1, 0)[0]
    )
    uv[1] = _project(R_near, np.array([0.0, 0.0, 0.8]), CORNERS)[0]  # 89.95 deg: sliver
    uv[2, 2] = 0.5 * (uv[2, 1] + uv[2, 3])  # corner 2 on the line 1-3: three collinear
    uv[3] = uv[3, [0, 2, 1, 3]]  # corners out of order: self-intersecting
    uv[4, 2] = 0.2 * uv[4, 2] + 0.8 * uv[4, 0]  # corner pulled inside: non-convex
    uv[5, 1, 1] = np.nan
    uv[6] = uv[6, 0]  # all corners coincide
    T, T_alt, valid = _sq_np(SQ64, uv)
    chex.assert_tree_all_finite((T, T_alt))
    assert not valid[:7].any(), np.where(valid[:7])
    assert valid[7:].all()
    T, T_alt, valid = _sq_np(SQ64, markers[0], side=-0.2)  # jitted: no raise, flagged
    assert not valid.any()
    chex.assert_tree_all_finite((T, T_alt))
    T, T_alt, valid = _sq_np(SQ64, markers[0], K_=np.full((3, 3), np.nan))
    assert not valid.any()
    chex.assert_tree_all_finite((T, T_alt))
    # Reversed winding is a convex quad of the marker seen from behind: accepted.
    _, _, valid = _sq_np(SQ64, markers[0][:, ::-1])
    assert valid.mean() > 0.99


def test_pnp_square_eager_raw_matches_jit_and_broadcasts(markers):
    """Eager public call with K and side broadcast over a (2, 500) batch vs the jit."""
    uv = markers[0]
    with x64():
        T, T_alt, valid = geometry.pnp_square(
            K[None, None],
            np.full((1, 500), SIDE),
            uv.reshape(2, 500, 4, 2),
            iters=0,
            max_rms_px=np.inf,
        )
    chex.assert_shape((T, T_alt), (2, 500, 4, 4))
    chex.assert_shape(valid, (2, 500))
    T_j, T_alt_j, _ = _sq_np(SQ64_RAW, uv)
    np.testing.assert_allclose(np.asarray(T).reshape(B, 4, 4), T_j, atol=1e-12)
    np.testing.assert_allclose(np.asarray(T_alt).reshape(B, 4, 4), T_alt_j, atol=1e-12)


# --------------------------------------------------------------------------- #
# register
# --------------------------------------------------------------------------- #


def _kabsch_np(P, Q, w):
    pm = np.einsum("bn,bni->bi", w, P) / w.sum(-1, keepdims=True)
    qm = np.einsum("bn,bni->bi", w, Q) / w.sum(-1, keepdims=True)
    H = np.einsum("bn,bni,bnj->bij", w, P - pm[:, None], Q - qm[:, None])
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((len(P), 3))
    D[:, 2] = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    R = np.swapaxes(Vt, 1, 2) @ (D[:, :, None] * np.swapaxes(U, 1, 2))
    return R, qm - np.einsum("bij,bj->bi", R, pm)


@pytest.fixture(scope="module")
def reg_data():
    rng = np.random.default_rng(7)
    P = rng.uniform(-0.3, 0.3, (B, 10, 3))
    R = Rot.random(B, random_state=8).as_matrix()
    t = rng.uniform(-1, 1, (B, 3))
    Q = np.einsum("bij,bnj->bni", R, P) + t[:, None] + rng.normal(0, 0.01, (B, 10, 3))
    w = rng.uniform(0, 1, (B, 10)) * (rng.uniform(size=(B, 10)) > 0.2)
    w[:, :3] += 0.1  # at least 3 weighted points
    return P, Q, w, R, t


def test_register_matches_numpy_svd(reg_data):
    P, Q, w, R_true, t_true = reg_data
    R_ref, t_ref = _kabsch_np(P, Q, w)
    with x64():
        T, valid = (np.asarray(x) for x in REG64(P, Q, w))
    assert valid.all()
    assert _angle(R_ref, T[:, :3, :3]).max() < 1e-10
    np.testing.assert_allclose(T[:, :3, 3], t_ref, atol=1e-10)
    assert np.median(_angle(R_true, T[:, :3, :3])) < 0.05
    # float32, eager public call: ~1e-6.
    T32, v32 = geometry.register(P, Q, w)
    assert T32.dtype == jnp.float32 and np.asarray(v32).all()
    assert _angle(R_ref, np.asarray(T32[:, :3, :3], np.float64)).max() < 2e-5
    np.testing.assert_allclose(np.asarray(T32[:, :3, 3]), t_ref, atol=2e-5)


def test_register_reflection_case_and_vmap(reg_data):
    """Planar P (rank-2 covariance) still gives a proper rotation; vmap == batch."""
    P, Q, w, R_true, t_true = reg_data
    Pp = P.copy()
    Pp[:, :, 2] = 0.0
    Qp = np.einsum("bij,bnj->bni", R_true, Pp) + t_true[:, None]
    with x64():
        T, valid = (np.asarray(x) for x in REG64(Pp, Qp, w))
        T_v, valid_v = jax.vmap(geometry.register)(Pp[:8], Qp[:8], w[:8])
    assert valid.all()
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)
    assert _angle(R_true, T[:, :3, :3]).max() < 1e-8
    np.testing.assert_allclose(np.asarray(T_v), T[:8], atol=1e-12)


def test_register_degenerate_inputs_flagged_never_nan(reg_data):
    P, Q, w, _, _ = (x.copy() for x in reg_data)
    w[0, 2:] = 0.0  # 2 weighted points
    P[1] = np.linspace(0, 1, 10)[:, None] * np.array([1.0, 2.0, 3.0])  # collinear P
    Q[2] = 0.5  # coincident Q
    P[3, 4, 0] = np.nan
    w[4, 1] = -1.0
    w[5] = 0.0
    Q[6, 0] = np.inf
    with x64():
        T, valid = (np.asarray(x) for x in REG64(P, Q, w))
    chex.assert_tree_all_finite(T)
    assert not valid[:7].any() and valid[7:].all()


# --------------------------------------------------------------------------- #
# Boundary checks, retracing.
# --------------------------------------------------------------------------- #

P9 = np.zeros((9, 3))
UV9 = np.zeros((9, 2))


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: geometry.pnp(np.full((3, 3), np.nan), P9, UV9), "K"),
        (lambda: geometry.pnp(K, P9 + np.nan, UV9), "points_X"),
        (lambda: geometry.pnp(K, P9, UV9 + np.inf), "uv"),
        (lambda: geometry.pnp(K, P9, UV9, np.full(9, np.nan)), "weights"),
        (lambda: geometry.pnp(K, P9, UV9, -np.ones(9)), "weights"),
        (lambda: geometry.pnp_square(K * np.nan, SIDE, UV9[:4]), "K"),
        (lambda: geometry.pnp_square(K, np.nan, UV9[:4]), "side"),
        (lambda: geometry.pnp_square(K, 0.0, UV9[:4]), "side"),
        (lambda: geometry.pnp_square(K, SIDE, UV9[:4] + np.nan), "uv"),
        (lambda: geometry.register(P9 + np.nan, P9), "P"),
        (lambda: geometry.register(P9, P9 + np.nan), "Q"),
        (lambda: geometry.register(P9, P9, np.full(9, np.inf)), "weights"),
    ],
)
def test_bad_values_raise_naming_argument(call, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        call()


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: geometry.pnp(K[:2], P9, UV9), "K"),
        (lambda: geometry.pnp(K, P9[:, :2], UV9), "points_X"),
        (lambda: geometry.pnp(K, P9, P9), "uv"),
        (lambda: geometry.pnp(K, P9, UV9[:8]), "uv"),
        (lambda: geometry.pnp(K, P9, UV9, np.ones(8)), "weights"),
        (lambda: geometry.pnp(K, P9, UV9, iters=-1), "iters"),
        (lambda: geometry.pnp(K, P9, UV9, iters=2.5), "iters"),
        (lambda: geometry.pnp_square(K, SIDE, UV9[:3]), "uv"),
        (lambda: geometry.pnp_square(K, np.ones(2), UV9[:4, :, None]), "uv"),
        (lambda: geometry.register(P9, P9[:8]), "Q"),
        (lambda: geometry.register(P9[:, :2], P9), "P"),
    ],
)
def test_bad_shapes_raise(call, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        call()


def test_shape_errors_raise_under_jit():
    with pytest.raises(ValueError, match="^uv:"):
        jax.jit(geometry.pnp)(K, P9, UV9[:8])


def test_no_retrace_with_new_values(box9, reg_data):
    """Every module-level wrapper is traced once; calling again with new values (same
    shapes) runs the cached program, and chex raises if it ever traced twice."""
    P, uv, _, _ = box9
    for scale in (1.0, 1.01):
        PNP32(K * scale, P + 0.01 * scale, uv + scale, np.full((B, 9), scale))
    P, Q, w, _, _ = reg_data
    with x64():
        REG64(P, Q, w)
        REG64(P * 2.0, Q - 0.1, w + 0.5)
    for f in (PNP64, PNP32, REG64):
        assert f._cache_size() <= 1
