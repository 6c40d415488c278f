"""Forward and inverse kinematics against MuJoCo C and MJX."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax.testing import mujoco_fk

MODES = {"eager": lambda f: f, "jit": jax.jit}


def _angle(Ra, Rb):
    M = np.swapaxes(Ra, -1, -2).astype(np.float64) @ Rb.astype(np.float64)
    c = np.clip((np.trace(M, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    s = (
        np.linalg.norm(
            np.stack(
                [
                    M[..., 2, 1] - M[..., 1, 2],
                    M[..., 0, 2] - M[..., 2, 0],
                    M[..., 1, 0] - M[..., 0, 1],
                ],
                -1,
            ),
            axis=-1,
        )
        / 2
    )
    return np.arctan2(s, c)


def test_fk_equals_mujoco_c_on_1000_configurations(scene, random_q, jitted):
    ref = mujoco_fk(scene.mj_model, random_q)
    T = np.asarray(jitted["fk"](jnp.asarray(random_q, jnp.float32)))
    pos = np.abs(T[:, :3, 3] - ref[:, :3, 3]).max()
    rot = _angle(ref[:, :3, :3], T[:, :3, :3]).max()
    assert pos < 1e-5, pos
    assert rot < 1e-5, rot
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0, 0, 0, 1], (1000, 4)))


@pytest.mark.slow
def test_fk_equals_mjx_kinematics(scene, random_q, jitted):
    q = jnp.asarray(random_q[:64], jnp.float32)
    T_mjx = np.asarray(sj.fk_mjx(scene, q))
    T = np.asarray(jitted["fk"](q))
    np.testing.assert_allclose(T, T_mjx, atol=2e-6)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_fk_shapes_jit_and_eager(scene, random_q, mode, batch):
    q = jnp.asarray(random_q[: int(np.prod(batch, dtype=int))].reshape(batch + (6,)), jnp.float32)
    f = MODES[mode](lambda q: sj.fk(scene, q, with_valid=True))
    T, valid = f(q)
    chex.assert_shape(T, batch + (4, 4))
    chex.assert_shape(valid, batch)
    chex.assert_tree_all_finite(T)
    assert bool(jnp.all(valid))
    np.testing.assert_allclose(T, sj.fk(scene, q), atol=1e-6)


def test_fk_does_not_retrace(scene, random_q):
    chex.clear_trace_counter()
    f = jax.jit(chex.assert_max_traces(lambda q: sj.fk(scene, q), n=1))
    f(jnp.asarray(random_q[:8], jnp.float32))
    f(jnp.asarray(random_q[8:16], jnp.float32))


@pytest.mark.parametrize(
    "q, match",
    [
        (np.zeros(5), r"q: expected shape \(\.\.\., 6\)"),
        (np.array([0, np.nan, 0, 0, 0, 0.0]), "q: contains 1 NaN"),
        (np.array([0, 0, np.inf, 0, 0, 0.0]), "q: contains 1 NaN or inf"),
        (np.array([0, 0, 0, 0, 2.6, 0.0]), "q: joint_5 = 2.6000 rad is outside"),
    ],
)
def test_fk_rejects_bad_input(scene, q, match):
    with pytest.raises(ValueError, match=match):
        sj.fk(scene, q)


def test_fk_inside_jit_flags_instead_of_nan(scene):
    q = jnp.array([[0, jnp.nan, 0, 0, 0, 0], [0, 0, 0, 0, 3.0, 0], [0.1] * 6], jnp.float32)
    T, valid = jax.jit(lambda q: sj.fk(scene, q, with_valid=True))(q)
    chex.assert_tree_all_finite(T)
    assert valid.tolist() == [False, False, True]


def test_jacobian_matches_autodiff(scene, random_q):
    q = jnp.asarray(random_q[:4], jnp.float32)
    J = sj.jacobian(scene, q)
    chex.assert_shape(J, (4, 6, 6))

    def pos(qq):
        return sj.kinematics.fk_unchecked(scene, qq)[:3, 3]

    Jv = jax.vmap(jax.jacfwd(pos))(q)
    np.testing.assert_allclose(J[:, :3], Jv, atol=1e-5)
    # Angular part: dR/dq_k R^T = [w_k]x.
    dR = jax.vmap(jax.jacfwd(lambda qq: sj.kinematics.fk_unchecked(scene, qq)[:3, :3]))(q)
    R = sj.fk(scene, q)[:, :3, :3]
    W = jnp.einsum("bijk,blj->bkil", dR, R)  # (b, joint, 3, 3) skew matrices
    w = jnp.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
    np.testing.assert_allclose(J[:, 3:], jnp.swapaxes(w, -1, -2), atol=1e-5)


@pytest.mark.slow
def test_ik_from_home_reaches_99_percent_of_paper_targets(scene, jitted):
    p = sj.sample_pose6(jax.random.PRNGKey(7), (1000,))
    T_t = sj.se3.from_pose6(p)
    res = jitted["ik"](scene.q_home, T_t)
    # Independent check of the returned joints with MuJoCo C.
    T = mujoco_fk(scene.mj_model, np.asarray(res.q, np.float64))
    pos = np.linalg.norm(T[:, :3, 3] - np.asarray(T_t[:, :3, 3]), axis=-1)
    rot = _angle(np.asarray(T_t[:, :3, :3]), T[:, :3, :3])
    reached = (pos < 1e-4) & (rot < np.deg2rad(0.05))
    assert reached.mean() >= 0.99, reached.mean()
    assert (
        np.array_equal(np.asarray(res.ok), reached) or np.mean(np.asarray(res.ok) == reached) > 0.99
    )


@pytest.mark.parametrize("mode", MODES)
def test_ik_shapes_broadcast_and_flags(scene, random_q, mode):
    q_true = jnp.asarray(random_q[:6].reshape(2, 3, 6) * 0.3, jnp.float32)
    T_t = sj.fk(scene, q_true)
    f = MODES[mode](lambda q0, T: sj.ik(scene, q0, T))
    q, ok = f(q_true * 0.8, T_t)  # start nearby: IK is local
    chex.assert_shape(q, (2, 3, 6))
    chex.assert_shape(ok, (2, 3))
    chex.assert_tree_all_finite(q)
    np.testing.assert_allclose(sj.fk(scene, q), T_t, atol=2e-4)
    assert ok.tolist() == [[True] * 3] * 2


def test_ik_does_not_retrace_and_flags_nan_inside_jit(scene):
    chex.clear_trace_counter()
    q0 = jnp.full(6, 0.15, jnp.float32)
    f = jax.jit(chex.assert_max_traces(lambda T: sj.ik(scene, q0, T), n=1))
    T1 = sj.fk(scene, jnp.full((3, 6), 0.2, jnp.float32))
    T2 = T1.at[1, 0, 3].set(jnp.nan)
    _, ok1 = f(T1)
    q2, ok2 = f(T2)
    assert ok1.tolist() == [True] * 3
    assert ok2.tolist() == [True, False, True]
    chex.assert_tree_all_finite(q2)


def test_ik_rejects_bad_input(scene):
    T = np.asarray(sj.fk(scene, np.zeros(6)))
    with pytest.raises(ValueError, match="T_R_E_target"):
        sj.ik(scene, scene.q_home, T * 2.0)
    with pytest.raises(ValueError, match="T_R_E_target"):
        sj.ik(scene, scene.q_home, T[:3])
    with pytest.raises(ValueError, match="q0: joint_1"):
        sj.ik(scene, np.array([3.0, 0, 0, 0, 0, 0]), T)
    with pytest.raises(ValueError, match="iters"):
        sj.ik(scene, scene.q_home, T, iters=0)


def _bad_targets(T):
    """Targets that are not finite rigid transforms (issue 12), from a rigid ``T`` (4, 4)."""
    T = np.asarray(T, np.float32)
    R = T[:3, :3]
    out = {}
    for name, M in (
        ("2R", 2.0 * R),
        ("1.0005R", 1.0005 * R),
        ("reflection", R @ np.diag([1.0, 1.0, -1.0]).astype(np.float32)),
    ):
        X = T.copy()
        X[:3, :3] = M
        out[name] = X
    X = T.copy()
    X[3, 0] = 0.5
    out["bottom row"] = X
    X = T.copy()
    X[0, 3] = np.nan
    out["nan"] = X
    X = T.copy()
    X[1, 1] = np.inf
    out["inf"] = X
    return out


def test_ik_under_jit_flags_non_rigid_targets_with_inf_errors(scene, jitted):
    """Issue 12: 2R, 1.0005R, a reflection or a bad bottom row gave ok=True, rot_err 0; a NaN
    target gave errors 0.0. Now: ok False, errors +inf, q finite; eagerly a ValueError."""
    q_true = np.array([0.3, -0.4, 0.5, 0.2, 0.6, -0.3], np.float32)
    T = np.asarray(sj.fk(scene, q_true))
    good = jitted["ik"](scene.q_home, T)
    assert bool(good.ok) and float(good.pos_err) < 1e-4
    for name, X in _bad_targets(T).items():
        res = jitted["ik"](scene.q_home, X)
        assert not bool(res.ok), name
        assert float(res.pos_err) == np.inf and float(res.rot_err) == np.inf, name
        chex.assert_tree_all_finite(res.q)
        assert bool(sj.kinematics.within_limits(scene, res.q)), name
        with pytest.raises(ValueError, match="T_R_E_target"):
            sj.ik(scene, scene.q_home, X)


def test_ik_under_jit_from_a_bad_start_flags_unless_it_solves(scene, jitted):
    """q0 outside the limits or NaN under jit: the start is clipped (NaN joints from home);
    ok is True only for a returned q that is a solution (checked with MuJoCo C)."""
    q_true = np.array([0.3, -0.4, 0.5, 0.2, 0.6, -0.3], np.float32)
    T = np.asarray(sj.fk(scene, q_true))
    lo, hi = np.asarray(scene.q_low), np.asarray(scene.q_high)
    for q0 in (
        np.array([5.0, 0, 0, 0, 0, 0], np.float32),
        np.array([np.nan, 0.1, 0.2, 0, 0.5, 0], np.float32),
        np.full(6, np.inf, np.float32),
        (q_true + 1e-3).astype(np.float32),
    ):
        res = jitted["ik"](q0, T)
        q = np.asarray(res.q)
        assert np.all(np.isfinite(q)) and np.all((q >= lo - 1e-6) & (q <= hi + 1e-6))
        assert np.isfinite(float(res.pos_err)) and np.isfinite(float(res.rot_err))
        T_mj = mujoco_fk(scene.mj_model, q[None].astype(np.float64))[0]
        pos = np.linalg.norm(T_mj[:3, 3] - T[:3, 3])
        rot = _angle(T[None, :3, :3], T_mj[None, :3, :3])[0]
        if bool(res.ok):
            assert pos < 1e-4 + 1e-5 and rot < np.deg2rad(0.05) + 1e-5
        else:
            assert float(res.pos_err) >= 1e-4 or float(res.rot_err) >= np.deg2rad(0.05)
    assert bool(jitted["ik"]((q_true + 1e-3).astype(np.float32), T).ok)


def test_ik_rejects_bad_arguments_by_name(scene):
    """Issue 12: a batch mismatch, iters=2.5 and damping/rot_weight nan or <= 0 raised
    broadcasting or fori_loop errors, or were accepted."""
    T = np.asarray(sj.fk(scene, np.zeros((3, 6))))
    q0 = np.zeros((2, 6))
    with pytest.raises(ValueError, match=r"q0 and T_R_E_target: batch shapes do not broadcast"):
        sj.ik(scene, q0, T)
    for kw, match in (
        ({"iters": 2.5}, "iters: expected an integer"),
        ({"iters": 0}, "iters: must be >= 1"),
        ({"damping": np.nan}, "damping: must be finite"),
        ({"damping": -1.0}, "damping: must be > 0"),
        ({"damping": 0.0}, "damping: must be > 0"),
        ({"rot_weight": np.nan}, "rot_weight: must be finite"),
        ({"rot_weight": 0.0}, "rot_weight: must be > 0"),
        ({"pos_tol": -1e-4}, "pos_tol: must be > 0"),
        ({"rot_tol": np.inf}, "rot_tol: must be finite"),
        ({"rot_tol": "0.1"}, "rot_tol: expected a real number"),
    ):
        with pytest.raises(ValueError, match=match):
            sj.ik(scene, scene.q_home, T[0], **kw)


def test_jacobian_with_valid_flags_nan_and_out_of_limit_joints(scene):
    """Issue 12: jacobian at a NaN or out-of-limit q silently returned the home Jacobian."""
    q = jnp.array([[0, jnp.nan, 0, 0, 0, 0], [5.0, 0, 0, 0, 0, 0], [0.1] * 6], jnp.float32)
    J, valid = jax.jit(lambda q: sj.jacobian(scene, q, with_valid=True))(q)
    chex.assert_shape([J, valid], [(3, 6, 6), (3,)])
    chex.assert_tree_all_finite(J)
    assert valid.tolist() == [False, False, True]
    np.testing.assert_array_equal(J[2], sj.jacobian(scene, q[2]))  # default return unchanged
    assert sj.jacobian(scene, q[2]).shape == (6, 6)
    with pytest.raises(ValueError, match="q: contains 1 NaN"):
        sj.jacobian(scene, q[0], with_valid=True)
    with pytest.raises(ValueError, match="q: joint_1"):
        sj.jacobian(scene, q[1])
