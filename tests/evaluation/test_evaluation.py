"""Evaluation: baselines, report tables, Table III/IV plumbing, shipped agents, eval.py CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

import squeeze_jax as sj
from squeeze_jax.evaluation import figures, markdown, rollouts, tables
from squeeze_jax.rl.env import STOP

ROOT = Path(__file__).resolve().parents[2]
FAMILIES = ("depth", "keypoint", "zero_shot", "marker")
STAT_KEYS = {"mean", "std", "median", "mad", "iqr_mean", "iqr_std"}


@pytest.fixture(scope="module")
def depth_policy():
    return sj.load_policy(ROOT / "models/depth")


@pytest.fixture(scope="module")
def depth_env(depth_policy):
    """The shipped depth agent's environment: the one ``eval.py --model models/depth``
    builds, so that its rollouts of 4 episodes (test_eval_cli_writes_report_and_figures)
    are the same programs as small_eval's and come from the compilation cache."""
    return sj.make_env(depth_policy.config.env)


@pytest.fixture(scope="module")
def small_eval(depth_env, depth_policy):
    """Every baseline on the same 4 episodes (one compiled rollout each)."""
    env = depth_env
    pol = depth_policy
    policies = {
        "agent": (lambda o, k: pol.act(o, k, True), False),
        "random": (rollouts.random_policy(env), False),
        "oracle": (rollouts.make_oracle(env), True),
        "oracle_hand_eye": (rollouts.make_oracle(env, "hand_eye"), True),
        "model_based": (rollouts.make_model_based(env), True),
    }
    return tables.evaluate(env, policies, jax.random.PRNGKey(11), 4)


def test_oracle_never_ends_worse_than_it_started_and_moves(small_eval, depth_env):
    r = small_eval["oracle"]
    env = depth_env
    add0 = np.asarray(rollouts.gripper_add(env, r.initial))
    add1 = np.asarray(rollouts.gripper_add(env, r.final))
    np.testing.assert_allclose(add0, np.asarray(r.initial.add_0), rtol=1e-6)
    assert np.all(add1 <= add0)
    assert np.any(add1 < add0) and np.all(r.length >= 1)
    assert np.all(np.asarray(r.actions)[np.asarray(r.actions) >= 0] <= STOP)
    r = small_eval["oracle_hand_eye"]
    et0, _ = rollouts.hand_eye_errors(env, r.initial)
    et1, _ = rollouts.hand_eye_errors(env, r.final)
    assert np.all(np.asarray(et1) <= np.asarray(et0)) and np.any(et1 < et0)
    with pytest.raises(ValueError, match="target"):
        rollouts.make_oracle(env, "auc")


def test_all_methods_start_from_the_same_poses_and_report_has_every_key(depth_env, small_eval):
    meta = {"model": "models/depth", "estimator": "depth", "estimator_seed": 0,
            "episodes": 4, "eval_key": 11, "command": "test", "seconds": 0.0}  # fmt: skip
    rep = tables.build_report(depth_env, small_eval, meta, multi_pose_k=2)
    assert set(rep["methods"]) == {
        "initial", "agent", "random", "oracle", "oracle_hand_eye", "model_based"
    }  # fmt: skip
    for row in rep["methods"].values():
        for target in ("hand_eye", "end_effector"):
            assert set(row[target]["et_cm"]) == STAT_KEYS
            assert set(row[target]["er_deg"]) == STAT_KEYS
            assert 0.0 <= row[target]["add_auc"] <= 100.0
        assert row["multi_pose"]["calibrations"] == 2
    # The table's numbers are sj.summary of the errors, in cm.
    et, _ = rollouts.hand_eye_errors(depth_env, small_eval["agent"].final)
    s = sj.summary(et * 100)
    got = rep["methods"]["agent"]["hand_eye"]["et_cm"]
    np.testing.assert_allclose([got["mean"], got["mad"]], [s.mean, s.mad], rtol=1e-6)
    he = {m: rep["methods"][m]["hand_eye"]["et_cm"]["mean"] for m in rep["methods"]}
    expected = (he["initial"] - he["agent"]) / (he["initial"] - he["oracle_hand_eye"])
    np.testing.assert_allclose(rep["squeeze_ratio_hand_eye"], expected)
    md = markdown.to_markdown(rep)
    assert "Table I" in md and "Table II" in md and "Table III" in md and "DenseFusion" in md
    assert "held-out episodes" in md
    md_val = markdown.to_markdown({**rep, "meta": {**rep["meta"], "validation": True}})
    assert "validation episodes" in md_val and "held-out episodes" not in md_val


def test_episode_states_replays_the_rollouts_episode(depth_env, depth_policy, small_eval):
    """The trajectory figure's replay is the evaluated episode: same start, actions, end.
    Episode 0 of the agent, as eval.py draws it (so the CLI test reuses its compile)."""
    r = small_eval["agent"]
    ep = 0
    act = lambda o, k: depth_policy.act(o, k, True)  # noqa: E731
    steps = figures.episode_states(depth_env, act, jax.random.PRNGKey(11), ep)
    n = int(r.length[ep])
    assert len(steps) == n + 1 and steps[0][2] is None
    assert [a for _, _, a in steps[1:]] == [int(a) for a in np.asarray(r.actions[ep, :n])]
    np.testing.assert_allclose(steps[0][0], r.initial.T_R_E[ep], atol=1e-6)
    np.testing.assert_allclose(steps[-1][0], r.final.T_R_E[ep], atol=1e-5)
    np.testing.assert_allclose(steps[-1][1], r.final.T_C_E_hat[ep], atol=1e-4)


def _pnp_cv2(K, P, uv):
    ok, rvec, tvec = cv2.solvePnP(P, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


def test_predicted_add_matches_monte_carlo_of_cv2_solvepnp(scene):
    """The model-based baseline's covariance against OpenCV PnP under pixel noise σ = 1."""
    K = np.asarray(scene.K, np.float64)
    P = np.asarray(scene.keypoints_E, np.float64)
    pts = np.asarray(scene.points_E, np.float64)
    T = np.eye(4)
    T[:3, :3] = Rot.from_euler("xyz", [170, 10, 30], degrees=True).as_matrix()
    T[:3, 3] = [0.05, -0.03, 0.55]
    uv0 = (P @ T[:3, :3].T + T[:3, 3]) @ K.T
    uv0 = uv0[:, :2] / uv0[:, 2:]
    rng = np.random.default_rng(0)
    sq = []
    for _ in range(400):
        T_hat = _pnp_cv2(K, P, uv0 + rng.normal(size=uv0.shape))
        d = (pts @ T[:3, :3].T + T[:3, 3]) - (pts @ T_hat[:3, :3].T + T_hat[:3, 3])
        sq.append(np.mean(np.sum(d**2, -1)))
    mc = np.sqrt(np.mean(sq))
    for f in (rollouts.predicted_add, jax.jit(rollouts.predicted_add)):
        pred = float(f(jnp.asarray(K), jnp.asarray(T), jnp.asarray(P), jnp.asarray(pts)))
        assert abs(pred / mc - 1) < 0.15, (pred, mc)


def test_multi_pose_and_table_iv_recover_the_truth_from_noise_free_states(depth_env):
    """Table III/IV plumbing: exact estimates give zero error. Two solvers, one per
    formulation (AX=XB, AX=ZB), keep the compile short; test_hand_eye checks every solver
    on noise-free data."""
    sc = depth_env.scene
    s = sj.sample_initial(sc, jax.random.PRNGKey(5), 40)
    T_R_E = s.T_R_E
    T_C_E = sc.T_C_R @ T_R_E
    states = sj.EnvState(
        s.q, s.pose6, T_R_E, T_C_E, jnp.ones(40, bool), jnp.zeros(40), jnp.zeros(40),
        jnp.zeros(40, jnp.int32), jnp.ones(40, bool),
    )  # fmt: skip
    mp = tables.multi_pose(depth_env, states, 10)
    assert mp["calibrations"] == 4 and mp["et_cm"]["mean"] < 1e-3 and mp["er_deg"]["mean"] < 1e-3
    fake = {"initial": states, "agent": rollouts.Rollout(states, states, None, None, None)}
    t4 = tables.table_iv(depth_env, fake, viewpoints=20, methods=("tsai", "shah"))
    assert t4["calibrations"] == 2
    for name in ("initial", "agent"):
        assert set(t4[name]) == {"tsai", "shah"}
        for m, row in t4[name].items():
            assert row["valid"] == 1.0, m
            assert row["et_cm"]["mean"] < 0.05 and row["er_deg"]["mean"] < 0.05, (m, row)


@pytest.mark.parametrize("family", FAMILIES)
def test_shipped_agent_loads_acts_and_records_its_command(family):
    d = ROOT / "models" / family
    pol = sj.load_policy(d)
    assert pol.estimator == family
    cmd = (d / "TRAIN_COMMAND").read_text()
    assert f"--estimator {family}" in cmd and "train.py" in cmd
    obs = jnp.zeros((3, 13 if pol.config.env.include_step else 12))
    act = jax.jit(jax.vmap(lambda o, k: pol.act(o, k, True)))
    a = act(obs, jax.random.split(jax.random.PRNGKey(0), 3))
    chex.assert_shape(a, (3,))
    assert bool(jnp.all((a >= 0) & (a < 13)))


def _run_eval(args, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("eval_cli", ROOT / "eval.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    code = mod.main([str(a) for a in args])
    return code, capsys.readouterr()


def test_eval_rejects_another_family_a_missing_file_and_a_corrupted_checkpoint(tmp_path, capsys):
    code, out = _run_eval(["--model", ROOT / "models/depth", "--estimator", "keypoint"], capsys)
    assert code == 2 and "trained with the 'depth' estimator" in out.err
    code, out = _run_eval(["--model", tmp_path / "nothing"], capsys)
    assert code == 2 and "config.json is missing" in out.err
    bad = tmp_path / "bad"
    shutil.copytree(ROOT / "models/depth", bad, ignore=shutil.ignore_patterns("checkpoint*"))
    (bad / "policy.msgpack").write_bytes(b"\x93garbage")
    code, out = _run_eval(["--model", bad], capsys)
    assert code == 2 and "corrupted" in out.err
    (bad / "config.json").write_text("{not json")
    code, out = _run_eval(["--model", bad], capsys)
    assert code == 2 and "not a valid run config" in out.err


@pytest.mark.slow
def test_eval_cli_writes_report_and_figures(tmp_path, capsys):
    out = tmp_path / "ev"
    # small_eval's methods in small_eval's order: the same compiled rollout (cache hit).
    code, cap = _run_eval(
        ["--model", ROOT / "models/depth", "--episodes", 4, "--multi-pose", 2, "--out", out,
         "--methods", "agent,random,oracle,oracle_hand_eye,model_based"],
        capsys,
    )  # fmt: skip
    assert code == 0, cap.err[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert set(rep["methods"]) == {
        "initial", "agent", "random", "oracle", "oracle_hand_eye", "model_based"
    }  # fmt: skip
    assert rep["meta"]["eval_key"] == rollouts.EVAL_SEED_OFFSET
    for f in ("report.md", "add_threshold.png", "error_distributions.png", "trajectory.png"):
        assert (out / f).stat().st_size > 1000, f


def test_the_evaluation_package_reexports_its_public_names():
    """``sj.evaluation`` is the package: every name in its ``__all__`` resolves, the
    rollout names it always had included."""
    ev = sj.evaluation
    assert all(hasattr(ev, n) for n in ev.__all__), [n for n in ev.__all__ if not hasattr(ev, n)]
    assert ev.EVAL_SEED_OFFSET == 1_000_003 and ev.VALIDATION_SEED_OFFSET == 2_000_003
    assert ev.rollout is rollouts.rollout and ev.hand_eye_errors is rollouts.hand_eye_errors
    assert ev.evaluate is tables.evaluate and ev.to_markdown is markdown.to_markdown
    assert len(ev.ACTION_NAMES) == STOP + 1 and ev.ACTION_NAMES[STOP] == "stop"
