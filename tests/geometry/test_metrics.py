"""ADD (Eq. 1), pose errors, reward (Eq. 2-3) and single-pose calibration (Eq. 4)."""

from __future__ import annotations

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

import squeeze_jax as sj
from squeeze_jax.testing import rotvec_transform

MODES = {"eager": lambda f: f, "jit": jax.jit}


def _random_T(rng, n):
    return np.stack(
        [
            rotvec_transform(r, t)
            for r, t in zip(Rot.random(n, random_state=rng).as_rotvec(), rng.normal(size=(n, 3)))
        ]
    )


@pytest.mark.parametrize("mode", MODES)
def test_add_hand_computed_and_against_numpy(scene, mode):
    f = MODES[mode](sj.add)
    pts = scene.points_E
    T = rotvec_transform([0.1, -0.2, 0.3], [0.1, 0.0, 1.0])
    shifted = T.copy()
    shifted[:3, 3] += [0.03, 0.04, 0.0]  # a pure 5 cm translation moves every point 5 cm
    np.testing.assert_allclose(f(pts, T, shifted), 0.05, rtol=1e-5)
    np.testing.assert_allclose(f(pts, T, T), 0.0, atol=1e-7)
    rng = np.random.default_rng(0)
    Ta, Tb = _random_T(rng, 7), _random_T(rng, 7)
    P = np.asarray(pts, np.float64)
    ref = np.mean(
        np.linalg.norm(
            (P @ np.swapaxes(Ta[:, :3, :3], 1, 2) + Ta[:, None, :3, 3])
            - (P @ np.swapaxes(Tb[:, :3, :3], 1, 2) + Tb[:, None, :3, 3]),
            axis=-1,
        ),
        -1,
    )
    got = f(pts, jnp.asarray(Ta, jnp.float32), jnp.asarray(Tb, jnp.float32))
    chex.assert_shape(got, (7,))
    np.testing.assert_allclose(got, ref, rtol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_pose_error_against_scipy(mode):
    rng = np.random.default_rng(1)
    Ta, Tb = _random_T(rng, 50), _random_T(rng, 50)
    et, er = MODES[mode](sj.pose_error)(jnp.asarray(Ta, jnp.float32), jnp.asarray(Tb, jnp.float32))
    ref_r = (Rot.from_matrix(Ta[:, :3, :3]).inv() * Rot.from_matrix(Tb[:, :3, :3])).magnitude()
    np.testing.assert_allclose(et, np.linalg.norm(Ta[:, :3, 3] - Tb[:, :3, 3], axis=-1), rtol=1e-5)
    np.testing.assert_allclose(er, ref_r, atol=2e-5)
    # Exactly 2 degrees about any axis.
    et, er = sj.pose_error(np.eye(4), rotvec_transform([0, 0, np.deg2rad(2)], [0, 0, 0.01]))
    np.testing.assert_allclose([et, np.rad2deg(er)], [0.01, 2.0], rtol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_reward_table(mode):
    f = MODES[mode](sj.reward)
    add0 = 0.02
    add_n = jnp.array([0.01, 0.02, 0.039, 0.04, 0.079, 0.08, 0.5])
    np.testing.assert_array_equal(f(add_n, add0, 3), [8, 4, 4, 2, 2, 1, 1])
    np.testing.assert_array_equal(f(add_n, add0, 1), [-1] * 7)  # stop as the first action
    np.testing.assert_array_equal(f(0.01, add0, jnp.array([1, 2, 10])), [-1, 8, 8])


@pytest.mark.parametrize("mode", MODES)
def test_log_ratio_reward_values(mode):
    f = MODES[mode](sj.log_ratio_reward)
    before = jnp.array([0.02, 0.02, 0.02, 0.02, 0.02, jnp.inf, jnp.inf])
    after = jnp.array([0.01, 0.02, 0.04, 1e-5, jnp.inf, 0.01, jnp.inf])
    # log 2, 0, -log 2, log 2000 clipped to 2, into an invalid estimate -2, out of one +2,
    # between two 0.
    want = [np.log(2.0), 0.0, -np.log(2.0), 2.0, -2.0, 2.0, 0.0]
    np.testing.assert_allclose(f(before, after), want, rtol=1e-6, atol=1e-7)
    # An episode's moves telescope to log(ADD_0 / ADD_n).
    adds = jnp.array([0.03, 0.021, 0.025, 0.012, 0.014])
    total = jnp.sum(f(adds[:-1], adds[1:]))
    np.testing.assert_allclose(total, np.log(0.03 / 0.014), rtol=1e-5)
    assert float(sj.log_ratio_reward(0.02, 1e-5, clip=10.0)) == pytest.approx(np.log(2000.0))


def test_log_ratio_reward_rejects_bad_input_and_flags_nan_inside_jit():
    with pytest.raises(ValueError, match="add_after"):
        sj.log_ratio_reward(0.01, np.nan)
    with pytest.raises(ValueError, match="add_before"):
        sj.log_ratio_reward(-0.01, 0.01)
    with pytest.raises(ValueError, match="clip"):
        sj.log_ratio_reward(0.01, 0.02, clip=0.0)
    r = jax.jit(sj.log_ratio_reward)(jnp.array([jnp.nan, 0.01]), jnp.array([0.01, jnp.nan]))
    np.testing.assert_array_equal(r, [0.0, 0.0])  # finite, never NaN


def test_reward_rejects_nan_at_the_boundary():
    with pytest.raises(ValueError, match="add_n"):
        sj.reward(np.nan, 0.01, 2)


@pytest.mark.parametrize("mode", MODES)
def test_calibrate_recovers_the_extrinsic_and_matches_numpy(scene, random_q, mode):
    f = MODES[mode](lambda a, b: sj.calibrate(a, b, with_valid=True))
    T_R_E = sj.fk(scene, jnp.asarray(random_q[:10], jnp.float32))
    T_C_E = scene.T_C_R @ T_R_E
    T_C_R, valid = f(T_C_E, T_R_E)
    chex.assert_shape(T_C_R, (10, 4, 4))
    assert bool(jnp.all(valid))
    np.testing.assert_allclose(T_C_R, jnp.broadcast_to(scene.T_C_R, (10, 4, 4)), atol=2e-6)
    rng = np.random.default_rng(2)
    A, B = _random_T(rng, 5), _random_T(rng, 5)
    np.testing.assert_allclose(
        sj.calibrate(jnp.asarray(A), jnp.asarray(B)), A @ np.linalg.inv(B), atol=1e-5
    )


def test_calibrate_flags_inside_jit_and_raises_outside(scene):
    T = np.asarray(sj.fk(scene, np.zeros(6)))
    bad = T.copy()
    bad[0, 0] = np.nan
    T_C_R, valid = jax.jit(lambda a, b: sj.calibrate(a, b, with_valid=True))(jnp.stack([T, bad]), T)
    assert valid.tolist() == [True, False]
    chex.assert_tree_all_finite(T_C_R)
    with pytest.raises(ValueError, match="T_C_E"):
        sj.calibrate(bad, T)
    with pytest.raises(ValueError, match="T_R_E: expected shape"):
        sj.calibrate(T, T[:3])
    with pytest.raises(ValueError, match="T_C_E .rotation block.: 1 matrix"):
        sj.calibrate(T * np.diag([2, 1, 1, 1.0]), T)


def test_metrics_flag_nan_inside_jit(scene):
    T = jnp.stack([jnp.eye(4), jnp.eye(4).at[0, 3].set(jnp.nan)])
    d, ok = jax.jit(lambda a: sj.add(scene.points_E, a, jnp.eye(4), with_valid=True))(T)
    et, er, ok2 = jax.jit(lambda a: sj.pose_error(a, jnp.eye(4), with_valid=True))(T)
    assert ok.tolist() == ok2.tolist() == [True, False]
    assert float(d[0]) == 0.0 and float(et[0]) == 0.0 and float(er[0]) == 0.0
    assert np.isposinf(d[1]) and np.isposinf(et[1]) and np.isposinf(er[1])  # worst, not NaN
    with pytest.raises(ValueError, match="T_C_E_est"):
        sj.add(scene.points_E, np.eye(4), np.asarray(T[1]))


def test_no_retrace_on_new_values(scene):
    chex.clear_trace_counter()
    add = jax.jit(chex.assert_max_traces(sj.add, n=1))
    cal = jax.jit(chex.assert_max_traces(sj.calibrate, n=1))
    err = jax.jit(chex.assert_max_traces(sj.pose_error, n=1))
    rew = jax.jit(chex.assert_max_traces(sj.reward, n=1))
    for s in (0.1, 0.2):
        T = sj.fk(scene, jnp.full((3, 6), s, jnp.float32))
        add(scene.points_E, T, T)
        cal(T, T)
        err(T, T)
        rew(jnp.array([s]), jnp.array([0.1]), jnp.array([2]))


def test_calibration_agrees_with_opencv_pose_composition(scene):
    # The same composition via OpenCV's rvec/tvec algebra (cv2.composeRT).
    T_R_E = np.asarray(sj.fk(scene, np.array(sj.Q_HOME)), np.float64)
    T_C_E = rotvec_transform([0.2, 0.1, -0.3], [0.05, -0.02, 0.9])
    T_E_R = np.linalg.inv(T_R_E)
    r1, _ = cv2.Rodrigues(T_E_R[:3, :3])
    r2, _ = cv2.Rodrigues(T_C_E[:3, :3])
    t1, t2 = T_E_R[:3, 3].reshape(3, 1), T_C_E[:3, 3].reshape(3, 1)
    r, t = cv2.composeRT(r1, t1, r2, t2)[:2]
    got = np.asarray(sj.calibrate(jnp.asarray(T_C_E, jnp.float32), jnp.asarray(T_R_E, jnp.float32)))
    np.testing.assert_allclose(got[:3, :3], cv2.Rodrigues(r)[0], atol=2e-6)
    np.testing.assert_allclose(got[:3, 3], t.ravel(), atol=2e-6)
