"""Property-based tests (Hypothesis) of the robot side of the validity promise (issue 12).

For ``fk``, ``jacobian``, ``ik``, the four estimator families, ``env.step`` and
``Policy.act``, generated inputs (joints in and out of the limits, NaN/inf; rigid, scaled,
reflected, bad-bottom-row and NaN targets; any integer or float action; finite, NaN and
wrongly sized observations) must give a ``ValueError`` naming the argument eagerly and,
under ``jit``, a False flag with finite output (``+inf`` errors) or a correct answer,
checked against MuJoCo C (``mj_kinematics``, ``mj_jacSite``) or numpy.

Every jitted function has fixed shapes and is compiled once per module.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.core.checks import rotation_atol
from squeeze_jax.rl.env import NUM_ACTIONS, STOP, EnvConfig, make_env
from squeeze_jax.testing import fuzz_examples

pytestmark = pytest.mark.fuzz

TOL = 1e-6  # the joint-limit tolerance of kinematics.within_limits
FAMILIES = ("keypoint", "depth", "zero_shot", "marker")


# --------------------------------------------------------------------------- oracles


def _limits(scene):
    return np.asarray(scene.q_low, np.float64), np.asarray(scene.q_high, np.float64)


def _q_ok(scene, q):
    """numpy oracle of a usable joint vector (..., 6)."""
    lo, hi = _limits(scene)
    q = np.asarray(q, np.float64)
    return np.all(np.isfinite(q) & (q >= lo - TOL) & (q <= hi + TOL), axis=-1)


def _mujoco(scene, q):
    """MuJoCo C: tool-site pose (4, 4) and geometric Jacobian [jacp; jacr] (6, 6)."""
    m = scene.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(q, np.float64)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    site = m.site("tool_frame").id
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, site)
    T = np.eye(4)
    T[:3, :3] = d.site_xmat[site].reshape(3, 3)
    T[:3, 3] = d.site_xpos[site]
    return T, np.concatenate([jacp, jacr])


def _angle(Ra, Rb):
    M = np.asarray(Ra, np.float64).T @ np.asarray(Rb, np.float64)
    return float(np.arccos(np.clip((np.trace(M) - 1) / 2, -1, 1)))


def _is_rigid(T, tol):
    """numpy oracle of ``transform_p`` (float64 arithmetic)."""
    T = np.asarray(T, np.float64)
    if not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.abs(R.T @ R - np.eye(3)).max() <= tol
        and abs(np.linalg.det(R) - 1) <= tol
        and np.abs(T[3] - [0, 0, 0, 1]).max() <= tol
    )


# --------------------------------------------------------------------------- strategies

_BAD_VALUES = st.sampled_from([np.nan, np.inf, -np.inf])
# Initial poses of sample_initial (the gripper in view, no collision): most of the joint
# box is not seen by the camera, so "seen" draws start near one of these.
_SEEN = np.array(
    [
        [0.091, -0.124, 1.731, -1.383, -1.419, 0.275],
        [0.205, 0.194, 2.062, -1.559, -1.098, -0.139],
        [0.432, -0.107, 1.602, -1.653, -1.479, 0.667],
        [0.466, 0.171, 1.932, -1.320, -1.259, 0.140],
    ]
)


@st.composite
def joints(draw, scene):
    """(6,) float32: in the limits (anywhere, or near a pose the camera sees), one or more
    joints out of them, or NaN/inf entries."""
    lo, hi = _limits(scene)
    if draw(st.booleans()):
        f = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6)))
        q = lo + f * (hi - lo)
    else:
        d = np.array(draw(st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6)))
        q = _SEEN[draw(st.integers(0, len(_SEEN) - 1))] + d
    kind = draw(st.sampled_from(["in", "in", "out", "nonfinite"]))
    if kind != "in":
        idx = draw(st.lists(st.integers(0, 5), min_size=1, max_size=3, unique=True))
        for i in idx:
            if kind == "out":
                over = draw(st.floats(1e-4, 10.0))
                q[i] = hi[i] + over if draw(st.booleans()) else lo[i] - over
            else:
                q[i] = draw(_BAD_VALUES)
    return q.astype(np.float32)


@st.composite
def targets(draw, scene):
    """(kind, T (4, 4) float32): reachable rigid targets and every class of bad target."""
    q = draw(joints(scene)).astype(np.float64)
    q = np.clip(np.nan_to_num(q), *_limits(scene))
    T = np.asarray(sj.kinematics.fk_unchecked(scene, jnp.asarray(q, jnp.float32)), np.float64)
    kind = draw(st.sampled_from(["rigid", "rigid", "scaled", "reflection", "row", "nonfinite"]))
    if kind == "scaled":
        T[:3, :3] *= draw(st.sampled_from([2.0, 1.0005, 0.999, 0.5, 1.01]))
    elif kind == "reflection":
        axis = draw(st.integers(0, 2))
        T[:3, axis] *= -1.0
    elif kind == "row":
        T[3, draw(st.integers(0, 3))] += draw(st.sampled_from([1.0, -1.0])) * draw(
            st.floats(1e-3, 10.0)
        )
    elif kind == "nonfinite":
        T[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = draw(_BAD_VALUES)
    return kind, T.astype(np.float32)


# --------------------------------------------------------------------------- compiled


@pytest.fixture(scope="module")
def kin(scene, jitted):
    return {
        "fk": jax.jit(lambda q: sj.fk(scene, q, with_valid=True)),
        "jac": jax.jit(lambda q: sj.jacobian(scene, q, with_valid=True)),
        "ik": jitted["ik"],  # (q0 (6,), T (4, 4)) -> IKResult, shared with test_kinematics
    }


@pytest.fixture(scope="module")
def est_fns(scene):
    fns = {}
    for name in FAMILIES:
        est = estimators.make(name)
        fns[name] = (est, jax.jit(lambda k, q, est=est: est(k, scene, q)))
    return fns


@pytest.fixture(scope="module")
def env_fns(scene):
    env = make_env(EnvConfig(estimator="zero_shot"), scene)
    state, obs = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert bool(state.reset_ok)
    return env, jax.jit(env.step), state


# --------------------------------------------------------------------------- kinematics


@settings(max_examples=fuzz_examples(40))
@given(data=st.data())
def test_fuzz_fk_and_jacobian(scene, kin, data):
    q = data.draw(joints(scene))
    ok = bool(_q_ok(scene, q))
    T, valid = kin["fk"](q)
    J, valid_j = kin["jac"](q)
    assert bool(valid) == ok and bool(valid_j) == ok
    assert np.all(np.isfinite(T)) and np.all(np.isfinite(J))
    if ok:
        T_mj, J_mj = _mujoco(scene, q)
        np.testing.assert_allclose(T, T_mj, atol=2e-5)
        np.testing.assert_allclose(J, J_mj, atol=2e-5)
        np.testing.assert_array_equal(sj.fk(scene, q), T)
    else:
        for f in (sj.fk, sj.jacobian, sj.fk_marker):
            with pytest.raises(ValueError, match=r"^q: "):
                f(scene, q)


@settings(max_examples=fuzz_examples(40))
@given(data=st.data())
def test_fuzz_ik(scene, kin, data):
    kind, T = data.draw(targets(scene))
    q0 = data.draw(joints(scene))
    target_ok = _is_rigid(T, rotation_atol(np.float32))
    assert target_ok == (kind == "rigid")  # the generated classes are far from the tolerance
    res = kin["ik"](q0, T)
    event(f"target {kind}, ok {bool(res.ok)}")
    q = np.asarray(res.q)
    assert np.all(np.isfinite(q)) and bool(_q_ok(scene, q))
    if not target_ok:
        assert not bool(res.ok)
        assert float(res.pos_err) == np.inf and float(res.rot_err) == np.inf
        with pytest.raises(ValueError, match="^T_R_E_target"):
            sj.ik(scene, scene.q_home, T)
    else:
        assert np.isfinite(float(res.pos_err)) and np.isfinite(float(res.rot_err))
    if bool(res.ok):  # a correct answer, checked with MuJoCo C
        T_mj, _ = _mujoco(scene, q)
        assert np.linalg.norm(T_mj[:3, 3] - T[:3, 3]) < sj.kinematics.IK_POS_TOL + 1e-5
        assert _angle(T[:3, :3], T_mj[:3, :3]) < sj.kinematics.IK_ROT_TOL + 1e-4
    if not _q_ok(scene, q0):
        with pytest.raises(ValueError, match="^q0: "):
            sj.ik(scene, q0, T)


# --------------------------------------------------------------------------- estimators


@pytest.mark.parametrize("name", FAMILIES)
@settings(max_examples=fuzz_examples(8))
@given(data=st.data())
def test_fuzz_estimators(scene, est_fns, name, data):
    est, f = est_fns[name]
    q = np.stack([data.draw(joints(scene)) for _ in range(3)])
    ok = _q_ok(scene, q)
    seed = data.draw(st.integers(0, 2**31 - 1))
    T, valid = f(jax.random.PRNGKey(seed), q)
    T, valid = np.asarray(T), np.asarray(valid)
    assert np.all(np.isfinite(T))
    assert not np.any(valid & ~ok)
    np.testing.assert_array_equal(T[~ok], np.broadcast_to(np.eye(4), T[~ok].shape))
    event(f"valid estimates: {int(valid.sum())}")
    for i in np.flatnonzero(valid):  # a valid estimate is a rigid transform near the truth
        assert _is_rigid(T[i], rotation_atol(np.float32))
        T_true = np.asarray(scene.T_C_R) @ _mujoco(scene, q[i])[0]
        assert np.linalg.norm(T[i, :3, 3] - T_true[:3, 3]) < 0.5
    if not np.all(ok):
        with pytest.raises(ValueError, match=r"^q: "):
            est(jax.random.PRNGKey(seed), scene, q)


# --------------------------------------------------------------------------- environment


@settings(max_examples=fuzz_examples(30))
@given(
    action=st.one_of(
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-3, NUM_ACTIONS + 2),
    ),
    seed=st.integers(0, 2**31 - 1),
)
def test_fuzz_env_step_actions(env_fns, action, seed):
    env, step, s = env_fns
    key = jax.random.PRNGKey(seed)
    new, obs, r, done, info = step(key, s, jnp.int32(action))
    in_range = 0 <= action < NUM_ACTIONS
    assert bool(info["action_valid"]) == in_range
    assert np.all(np.isfinite(obs)) and np.isfinite(float(r))
    if not in_range:
        assert bool(info["infeasible"]) and not bool(done) and float(r) == 0.0
        np.testing.assert_array_equal(new.q, s.q)
        np.testing.assert_array_equal(new.T_C_E_hat, s.T_C_E_hat)
        with pytest.raises(ValueError, match="^action: "):
            env.step(key, s, action)
    elif action == STOP:
        assert bool(info["terminated"]) and not bool(info["infeasible"])


@settings(max_examples=fuzz_examples(15))
@given(action=st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_fuzz_env_step_rejects_float_actions(env_fns, action):
    env, step, s = env_fns
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="^action: "):
        env.step(key, s, action)  # eagerly
    with pytest.raises(ValueError, match="^action: .*dtype float"):
        step(key, s, jnp.float32(action))  # under jit: dtypes are static


@settings(max_examples=fuzz_examples(25))
@given(data=st.data())
def test_fuzz_env_step_states(scene, env_fns, data):
    env, step, s = env_fns
    q = data.draw(joints(scene))
    field = data.draw(st.sampled_from(["q", "q", "pose6_cmd", "T_C_E_hat"]))
    bad_value = data.draw(_BAD_VALUES)
    if field == "q":
        bad = s.replace(q=jnp.asarray(q))
        usable = bool(_q_ok(scene, q))
    else:
        x = np.asarray(getattr(s, field)).copy()
        x.reshape(-1)[data.draw(st.integers(0, x.size - 1))] = bad_value
        bad = s.replace(**{field: jnp.asarray(x)})
        usable = False
    action = data.draw(st.integers(0, NUM_ACTIONS - 1))
    new, obs, r, done, info = step(jax.random.PRNGKey(1), bad, jnp.int32(action))
    leaves = [new.q, new.pose6_cmd, new.T_R_E, new.T_C_E_hat, obs, r]
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    if not usable:
        assert not bool(info["valid"]) and not bool(new.est_valid)
        assert bool(info["infeasible"]) == (action != STOP)
        np.testing.assert_array_equal(new.q, scene.q_home)
        with pytest.raises(ValueError, match=f"^state.{field}"):
            env.step(jax.random.PRNGKey(1), bad, action)


# --------------------------------------------------------------------------- policy


@pytest.fixture(scope="module")
def policy():
    from pathlib import Path

    pol = sj.load_policy(Path(__file__).resolve().parents[2] / "models" / "zero_shot")
    act = jax.jit(lambda o, k: pol.act(o, k, True, with_valid=True))
    return pol, act


@settings(max_examples=fuzz_examples(40))
@given(
    obs=st.one_of(
        st.lists(st.floats(-10, 10, width=32), min_size=13, max_size=13),
        st.lists(st.floats(width=32), min_size=13, max_size=13),
        st.lists(st.floats(-10, 10, width=32), min_size=1, max_size=20).filter(
            lambda x: len(x) != 13
        ),
    )
)
def test_fuzz_policy_act(policy, obs):
    pol, act = policy
    obs = np.asarray(obs, np.float32)
    key = jax.random.PRNGKey(0)
    if obs.shape != (13,):
        with pytest.raises(ValueError, match=r"^obs: expected shape \(\.\.\., 13\)"):
            pol.act(obs, key)
        return
    finite = bool(np.all(np.isfinite(obs)))
    a, valid = act(obs, key)
    assert 0 <= int(a) < NUM_ACTIONS
    if not finite:
        assert not bool(valid) and int(a) == STOP
        with pytest.raises(ValueError, match="^obs: contains"):
            pol.act(obs, key)
    else:
        logits = np.asarray(pol.logits(obs))
        if np.all(np.isfinite(logits)):
            assert bool(valid) and int(a) == int(np.argmax(logits))
        else:
            assert not bool(valid) and int(a) == STOP


# --------------------------------------------------------------------------- sampling


def test_sample_initial_rejects_bad_arguments_by_name(scene):
    k = jax.random.PRNGKey(0)
    bad_lo = (np.nan,) + sj.PAPER_RANGES.low[1:]
    for kw, match in (
        ({"n": 2.5}, "n: expected an integer"),
        ({"n": 0}, "n: must be >= 1"),
        ({"n": 2, "max_tries": 1.5}, "max_tries: expected an integer"),
        ({"n": 2, "ik_iters": 0}, "ik_iters: must be >= 1"),
        ({"n": 2, "clearance_m": np.nan}, "clearance_m: must be finite"),
        ({"n": 2, "margin_px": "10"}, "margin_px: expected a real number"),
        ({"n": 2, "ranges": sj.PoseRanges(bad_lo, sj.PAPER_RANGES.high)}, "ranges: need 6 finite"),
        ({"n": 2, "ranges": sj.PoseRanges((0.0,) * 5, (1.0,) * 5)}, "ranges: need 6 finite"),
    ):
        n = kw.pop("n")
        with pytest.raises(ValueError, match=match):
            sj.sample_initial(scene, k, n, **kw)
