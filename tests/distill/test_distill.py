"""Tests for squeeze_jax.distill: collecting, fitting and validating a distilled surrogate.

The oracle is a stub image estimator whose error field is known in closed form: it reads
the true pose off a fake frame (no OpenGL needed) and perturbs it by a smooth systematic
field, Gaussian noise, a 5 % gross failure and an invalid region. The distilled surrogate
must recover that field; scipy checks the rank and KS statistics; chex the shapes, dtypes
and trace counts of the jitted surrogate.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation as Rot

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.distill import collect as C
from squeeze_jax.distill import model as M
from squeeze_jax.distill import pipeline as P
from squeeze_jax.distill import validate as V
from squeeze_jax.estimators import se3_perturb
from squeeze_jax.testing import FakeRenderer

SIGMA_T, SIGMA_R = 0.0005, 0.002  # the stub's noise (m, rad)


def field(q):
    """The stub's systematic error (..., 6) = (δr rad, δt m) as a function of q."""
    q = np.asarray(q, np.float64)
    dr = 0.01 * np.stack([np.sin(3 * q[..., 3]), 0 * q[..., 0], np.cos(2 * q[..., 4])], -1)
    dt = 0.003 * np.stack([np.sin(4 * q[..., 0]), np.cos(3 * q[..., 1]), np.sin(2 * q[..., 2])], -1)
    return np.concatenate([dr, dt], -1)


def invalid_region(T_C_E):
    return T_C_E[..., 0, 3] > 0.05  # the right of the image (about 20 % of the poses)


def stub(frame, scene):
    rng = np.random.default_rng(frame.seed)
    xi = field(frame.q) + np.r_[SIGMA_R * rng.normal(size=3), SIGMA_T * rng.normal(size=3)]
    if rng.uniform() < 0.05:  # a gross failure: 8 cm along the optical axis
        xi[5] += 0.08
    return perturb(frame.T_C_E, xi), not invalid_region(frame.T_C_E)


def perturb(T, xi):
    """The model's perturbation in numpy (``estimators.se3_perturb``, checked equal in
    test_errors_from_samples_inverts_the_perturbation): R_hat = exp(δr) R, t_hat = t + δt.
    The stub runs once per sample, so it must not pay eager JAX dispatch."""
    T_hat = np.array(T, np.float64)
    T_hat[:3, :3] = Rot.from_rotvec(xi[:3]).as_matrix() @ T_hat[:3, :3]
    T_hat[:3, 3] += xi[3:]
    return T_hat


def bad_stub(frame, scene):
    """Misbehaves by seed: raises, NaN, wrong shape, not a rotation; else the stub."""
    k = frame.seed % 8
    if k == 0:
        raise RuntimeError("detector crashed")
    if k == 1:
        return np.full((4, 4), np.nan), True
    if k == 2:
        return np.eye(3), True
    if k == 3:
        T = np.eye(4)
        T[:3, :3] *= 2.0
        return T, True
    return stub(frame, scene)


@pytest.fixture(scope="module")
def distilled(tmp_path_factory):
    """The whole distill.py pipeline on the stub (small): the folder and its data."""
    out = tmp_path_factory.mktemp("distilled") / "stub"
    jobs = [P.Job(stub, "stub", out, "marker", False, False)]
    data = P.run(
        jobs,
        seed=3,
        poses=2000,
        repeat=200,
        draws=2,
        heldout=300,
        move_starts=12,
        fit_steps=2500,
        fit_kwargs={"hidden": (64, 64)},
        progress=False,
        command="test",
        renderer=FakeRenderer(),
    )
    return out, data["stub"]


# --------------------------------------------------------------------------- statistics


def test_spearman_and_ks_match_scipy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=300)
    b = a + rng.normal(size=300)
    b[:20] = np.round(b[:20])  # ties
    a[5:15] = 1.0
    assert sj.stats.spearman(a, b) == pytest.approx(stats.spearmanr(a, b).statistic, abs=1e-12)
    c = rng.normal(0.2, 1.0, size=250)
    assert V.ks_2samp(a, c) == pytest.approx(stats.ks_2samp(a, c).statistic, abs=1e-12)
    # c(0.05) = 1.3581 (Smirnov's asymptotic two-sample value).
    assert V.ks_critical(100, 100) == pytest.approx(1.3581 * np.sqrt(2 / 100), rel=1e-4)
    with pytest.raises(ValueError, match="spearman"):
        sj.stats.spearman(a, b[:-1])


def test_errors_from_samples_inverts_the_perturbation():
    rng = np.random.default_rng(1)
    scene = sj.load_scene()
    q = rng.uniform(np.asarray(scene.q_low) / 2, np.asarray(scene.q_high) / 2, (20, 6))
    T = np.asarray(jax.vmap(lambda qq: scene.T_C_R @ sj.fk(scene, qq))(jnp.asarray(q)))
    xi = np.c_[0.05 * rng.normal(size=(20, 3)), 0.01 * rng.normal(size=(20, 3))]
    T_hat = np.asarray(jax.vmap(lambda t, x: se3_perturb(t, x[:3], x[3:]))(T, xi))
    np.testing.assert_allclose(M.errors_from_samples(T, T_hat), xi, atol=2e-5)
    np.testing.assert_allclose(M.errors_from_samples(T[3], T_hat[3]), xi[3], atol=2e-5)
    T_np = np.stack([perturb(t, x) for t, x in zip(T, xi)])  # the stub's numpy version
    np.testing.assert_allclose(T_np, T_hat, atol=2e-6)


# --------------------------------------------------------------------------- recovery


@pytest.mark.slow
def test_distilled_surrogate_recovers_the_known_field(distilled):
    folder, data = distilled
    for f in (
        "surrogate.msgpack",
        "config.json",
        "fit_log.jsonl",
        "validation.json",
        "validation.md",
        "fit.png",
    ):
        assert (folder / f).is_file(), f
    sur = M.load(folder)
    h = data["heldout"]
    first = h["draw"] == 0
    T, q = h["T_C_E"][first], h["q"][first]
    out = jax.jit(jax.vmap(sur.predict))(jnp.asarray(T, jnp.float32), jnp.asarray(q, jnp.float32))
    truth = field(q)
    inside = ~invalid_region(T)
    mu = np.asarray(out["mu"])
    # The systematic field (3 mm / 0.01 rad amplitude) is recovered to a fraction of it.
    err_t = np.linalg.norm(mu[inside, 3:] - truth[inside, 3:], axis=-1)
    assert np.median(err_t) < 0.0008, np.median(err_t)
    for k in range(3, 6):
        assert np.corrcoef(mu[inside, k], truth[inside, k])[0, 1] > 0.9
    assert np.corrcoef(mu[inside, 0], truth[inside, 0])[0, 1] > 0.9
    # The residual noise, the failure rate and the invalid region.
    sig_t = np.exp(np.asarray(out["log_sigma"])[inside, 3:])
    assert 0.5 * SIGMA_T < np.median(sig_t) < 2.0 * SIGMA_T
    assert 0.02 < float(np.mean(np.asarray(out["p_fail"])[inside])) < 0.1
    pred_invalid = np.asarray(out["p_invalid"]) > 0.5
    assert 0.1 < np.mean(~inside) < 0.4
    assert np.mean(pred_invalid == ~inside) > 0.9
    val = json.loads((folder / "validation.json").read_text())
    assert val["per_pose"]["ee_et"]["rho"] > 0.6
    assert set(val["targets"]) == {
        "per_pose_rho_ee_et",
        "per_pose_rho_ee_er",
        "per_move_rho",
        "quantiles_and_ratio",
        "ks",
    }
    cfg = json.loads((folder / "config.json").read_text())
    assert cfg["family"] == "marker" and cfg["fit"]["samples"] == 2200


@pytest.mark.slow
def test_distilled_estimator_jit_batched_chex(distilled, scene):
    folder, _ = distilled
    est = estimators.make("distilled", path=str(folder))
    assert est.name == "distilled" and est.step_r == pytest.approx(np.deg2rad(2.0))
    s = sj.sample_initial(scene, jax.random.PRNGKey(5), 6)
    q = np.asarray(s.q).reshape(2, 3, 6)
    T, valid = est(jax.random.PRNGKey(0), scene, q)
    chex.assert_shape(T, (2, 3, 4, 4))
    chex.assert_shape(valid, (2, 3))
    chex.assert_type(valid, bool)
    chex.assert_tree_all_finite(T)
    T2, _ = est(jax.random.PRNGKey(0), scene, q)
    np.testing.assert_array_equal(np.asarray(T), np.asarray(T2))  # same key, same estimate

    @jax.jit
    @chex.assert_max_traces(n=1)
    def single(k, qq):
        return est.single(k, scene, qq)

    k = jax.random.PRNGKey(7)
    for i in range(3):
        Tj, vj = single(k, q[0, i])
        Tn, vn = est.single(k, scene, jnp.asarray(q[0, i]))
        np.testing.assert_allclose(np.asarray(Tj), np.asarray(Tn), atol=1e-5)
        assert bool(vj) == bool(vn)
    # Out-of-limit joints under jit: invalid and the identity, never NaN.
    bad = np.asarray(q[0, 0]).copy()
    bad[0] = 50.0
    Tb, vb = single(k, bad)
    assert not bool(vb)
    np.testing.assert_array_equal(np.asarray(Tb), np.eye(4))
    # The estimate is near the truth (the stub's errors are millimetres).
    T_true = np.asarray(scene.T_C_R @ jax.vmap(lambda qq: sj.fk(scene, qq))(q.reshape(-1, 6)))
    ok = np.asarray(valid).ravel()
    dt = np.linalg.norm(np.asarray(T).reshape(-1, 4, 4)[ok, :3, 3] - T_true[ok, :3, 3], axis=-1)
    assert np.median(dt) < 0.02


def test_systematic_field_alone_is_the_mean_perturbation(distilled, scene):
    """noise=0, failures=0: every estimate is T_C_E perturbed by the field μ, whatever the
    key; the defaults keep the fitted draw (keys differ, estimates differ)."""
    folder, _ = distilled
    sur = M.load(folder)
    q = np.asarray(sj.sample_initial(scene, jax.random.PRNGKey(11), 4).q)
    mean = estimators.make("distilled", path=str(folder), noise=0.0, failures=0.0)
    full = estimators.make("distilled", path=str(folder))
    T_a, ok_a = mean(jax.random.PRNGKey(0), scene, q)
    T_b, ok_b = mean(jax.random.PRNGKey(1), scene, q)
    np.testing.assert_array_equal(np.asarray(T_a), np.asarray(T_b))
    assert bool(np.all(ok_a)) and bool(np.all(ok_b))
    T_C_E = np.asarray(scene.T_C_R @ jax.vmap(lambda qq: sj.fk(scene, qq))(jnp.asarray(q)))
    mu = np.asarray(sur.predict(jnp.asarray(T_C_E, jnp.float32), jnp.asarray(q, jnp.float32))["mu"])
    xi = M.errors_from_samples(T_C_E, np.asarray(T_a))  # scipy's rotation log
    np.testing.assert_allclose(xi, mu, atol=2e-5)
    F_a, _ = full(jax.random.PRNGKey(0), scene, q)
    F_b, _ = full(jax.random.PRNGKey(1), scene, q)
    assert np.abs(np.asarray(F_a) - np.asarray(F_b)).max() > 1e-5
    for bad in ({"noise": 1.5}, {"failures": -0.1}, {"noise": "x"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            estimators.make("distilled", path=str(folder), **bad)


@pytest.fixture(scope="module")
def stub_agent(distilled, tmp_path_factory):
    """A tiny agent trained by train.py on the stub's surrogate: (run folder, exit code)."""
    from squeeze_jax.cli import train

    folder, _ = distilled
    out = tmp_path_factory.mktemp("stub_agent") / "run"
    rc = train.main(
        [
            "--estimator", "distilled", "--estimator-path", str(folder),
            "--steps", "48", "--num-envs", "2", "--chunk-steps", "8",
            "--learning-starts", "8", "--batch-size", "8", "--hidden", "16", "16",
            "--out", str(out), "--no-progress",
        ]
    )  # fmt: skip
    return out, rc


@pytest.mark.slow
def test_train_py_on_a_distilled_surrogate(distilled, stub_agent):
    folder, _ = distilled
    out, rc = stub_agent
    assert rc == 0
    lines = (out / "log.jsonl").read_text().splitlines()
    assert len(lines) == 3  # 48 steps / (2 envs x 8 steps) chunks
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"]["estimator"] == "distilled"
    assert cfg["env"]["estimator_params"] == {"path": str(folder)}
    assert cfg["env"]["reward_points"] == "base"  # the shipped recipe of the marker family
    pol = sj.load_policy(out)
    assert pol.config.env.estimator == "distilled"


def test_split_poses_holds_out_the_last_base_poses_never_along_ones():
    pidx = np.r_[np.repeat(np.arange(10), 2), -1, -2, -3]  # 10 poses x 2 draws, 3 along
    tr, va = M.split_poses(pidx, 0.1)  # cut at the 0.9 quantile of 0..9: 8.1
    np.testing.assert_array_equal(va, [18, 19])  # pose 9, both draws
    np.testing.assert_array_equal(tr, np.r_[0:18, 20, 21, 22])
    tr, va = M.split_poses(pidx, 0.0)
    assert len(va) == 0 and len(tr) == len(pidx)


@pytest.mark.slow
def test_along_an_agents_own_trajectories(distilled, stub_agent, tmp_path, monkeypatch):
    """DAgger-style samples: the states the agent visits on its surrogate and the 12 moves
    from each; rendered, and handed to the fit together with the base samples (the fit
    and validation themselves are tested above, so here they are recorded, not run)."""
    from squeeze_jax.distill import along as A
    from squeeze_jax.evaluation import rollouts as E

    folder, data = distilled
    agent, _ = stub_agent
    pol = sj.load_policy(agent)
    env = sj.make_env(pol.config.env)
    act = lambda o, k: pol.act(o, k, True)  # noqa: E731
    key = jax.random.PRNGKey(A.ALONG_SEED_OFFSET)
    # Every visited state, against evaluation's rollout with the same key: one state at
    # the start and one per move (a stop keeps the pose), and the final pose among them.
    states, alive = A.visited(env, act, key, 6)
    r = E.rollout(env, act, key, 6)
    n_moves = np.asarray(r.length) - np.asarray(r.stopped)
    np.testing.assert_array_equal(alive.sum(0), 1 + n_moves)
    q_all, q_final = np.asarray(states.q), np.asarray(r.final.q)
    for e in range(6):
        d = np.abs(q_all[alive[:, e], e] - q_final[e]).max(-1)
        assert d.min() < 1e-6
    s = A.along_set(agent, seed=3, episodes=6, max_states=10)
    cfgs, feas = s.extra["configs"], s.extra["feasible"]
    assert cfgs.shape == (10, 13, 6) and feas[:, 0].all() and feas.mean() > 0.5
    chosen = q_all[s.extra["step"], s.extra["episode"]]
    np.testing.assert_allclose(cfgs[:, 0], chosen)
    moved = np.abs(cfgs[:, 1:] - cfgs[:, :1]).max(-1)
    assert np.all(moved[feas[:, 1:]] > 1e-4)  # a feasible move moves the arm
    np.testing.assert_array_equal(s.q, cfgs.reshape(-1, 6)[feas.reshape(-1)])
    assert np.all(s.pose_index < 0) and len(np.unique(s.seeds)) == len(s.seeds)
    for split in ("train", "heldout", "moves"):  # its noise seeds are its own
        assert not np.isin(s.seeds, data[split]["seeds"]).any()
    # The pipeline: base shards reused (no render), the along samples rendered and fitted.
    work = tmp_path / "stub"
    shutil.copytree(folder / "samples", work / "samples")
    fits, validated = [], []

    def fake_fit(folder, train, settings, **kw):
        fits.append((train, settings))
        return "fitted"

    monkeypatch.setattr(M, "fit_and_save", fake_fit)
    monkeypatch.setattr(V, "validate_and_save", lambda *a: validated.append(a[1]))
    along = {"policy": agent, "episodes": 6, "states": 10, "round": 0}
    d = P.run(
        [P.Job(stub, "stub", work, "marker", False, False)],
        seed=3, poses=2000, repeat=200, draws=2, heldout=300, move_starts=12,
        progress=False, command="test", renderer=FakeRenderer(), along=along,
    )  # fmt: skip
    got = d["stub"]["along"]
    np.testing.assert_array_equal(got["q"], s.q)
    assert got["valid"].mean() > 0.5
    ((train, settings),) = fits
    assert validated == ["fitted"]
    assert settings["along"]["samples"] == len(s.q) and settings["along"]["policy"] == str(agent)
    base = d["stub"]["train"]
    assert len(train["valid"]) == len(base["valid"]) + len(s.q) == 2200 + len(s.q)
    np.testing.assert_array_equal(train["q"], np.concatenate([base["q"], s.q]))
    np.testing.assert_array_equal(train["pose_index"][len(base["q"]) :], s.pose_index)
    tr, va = M.split_poses(train["pose_index"], 0.1)  # what the fit holds out: base poses only
    assert np.isin(np.flatnonzero(train["pose_index"] < 0), tr).all() and len(va) > 0


# --------------------------------------------------------------------------- bad input


def test_misbehaving_estimator_counted_invalid_and_resumed(tmp_path, scene):
    s = sj.sample_initial(scene, jax.random.PRNGKey(2), 24)
    q = np.asarray(s.q, np.float64)
    seeds = np.arange(24, dtype=np.int64) + 800
    calls = []

    def counting(frame, sc):
        calls.append(frame.seed)
        return bad_stub(frame, sc)

    kw = dict(shard_size=8, progress=False, renderer=FakeRenderer())
    (res,) = C.collect([counting], q, seeds, [tmp_path], "train", **kw)
    assert len(calls) == 24
    k = seeds % 8
    np.testing.assert_array_equal(res["status"][k == 0], 2)  # raised
    np.testing.assert_array_equal(res["status"][k == 1], 3)  # NaN
    np.testing.assert_array_equal(res["status"][k == 2], 4)  # wrong shape
    np.testing.assert_array_equal(res["status"][k == 3], 5)  # not a rotation
    assert not res["valid"][k < 4].any()
    np.testing.assert_array_equal(res["T_hat"][k < 4], np.broadcast_to(np.eye(4), (12, 4, 4)))
    msgs = (tmp_path / "samples" / "train_messages.txt").read_text()
    assert "RuntimeError: detector crashed" in msgs
    # Resume: only the missing shard is redone; a torn shard counts as missing.
    (tmp_path / "samples" / "train_0001.npz").unlink()
    (tmp_path / "samples" / "train_0002.npz").write_bytes(b"torn")
    calls.clear()
    (res2,) = C.collect([counting], q, seeds, [tmp_path], "train", **kw)
    assert sorted(calls) == sorted(seeds[8:].tolist())
    np.testing.assert_array_equal(res2["status"], res["status"])


def test_bad_specs_are_clear_errors(monkeypatch):
    from squeeze_jax.perception import image_estimators as IE

    monkeypatch.setattr(IE, "_REGISTRY", IE._new_registry())
    monkeypatch.setattr(IE, "_IMPORTED", set())
    with pytest.raises(IE.CollectError, match="neither one of"):
        IE.resolve("no_such_estimator")
    with pytest.raises(IE.CollectError, match="not a registered"):
        IE.resolve("numpy.linalg:inv")  # a name never imports
    with pytest.raises(IE.CollectError, match="cannot import"):
        IE.import_image_estimator("no_such_module_xyz:estimate")
    with pytest.raises(IE.CollectError, match="has no"):
        IE.import_image_estimator("numpy:no_such_function")
    assert IE.import_image_estimator("numpy.linalg:inv") is np.linalg.inv
    assert IE.resolve("numpy.linalg:inv") is np.linalg.inv  # registered by the import
    assert C.CollectError is IE.CollectError and C.resolve is IE.resolve  # the collector's


def test_missing_or_corrupt_surrogate_folder(tmp_path, distilled):
    missing = tmp_path / "nope"
    with pytest.raises(M.SurrogateError, match=str(missing)):
        estimators.make("distilled", path=str(missing))
    with pytest.raises(ValueError, match="path"):
        estimators.make("distilled")
    folder, _ = distilled
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text((folder / "config.json").read_text())
    with pytest.raises(M.SurrogateError, match="surrogate.msgpack is missing"):
        M.load(broken)
    (broken / "surrogate.msgpack").write_bytes((folder / "surrogate.msgpack").read_bytes()[:100])
    with pytest.raises(M.SurrogateError, match="corrupt surrogate weights"):
        M.load(broken)
    (broken / "surrogate.msgpack").write_bytes((folder / "surrogate.msgpack").read_bytes())
    (broken / "config.json").write_text("{not json")
    with pytest.raises(M.SurrogateError, match="corrupt surrogate config"):
        M.load(broken)


def test_train_py_refuses_a_missing_surrogate(tmp_path, capsys):
    from squeeze_jax.cli import train

    with pytest.raises(SystemExit) as e:
        train.main(["--estimator", "distilled", "--estimator-path", str(tmp_path / "x")])
    assert e.value.code == 2
    assert "no such surrogate folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main(["--estimator", "distilled"])
    assert "needs --estimator-path" in capsys.readouterr().err


def test_presets():
    from squeeze_jax.cli import train

    a = train.parser().parse_args([])
    train.apply_preset(a)
    assert (a.steps, a.updates_per_step, a.reward_points) == (100_000, 2, "end_effector")
    a = train.parser().parse_args(["--preset", "paper"])
    train.apply_preset(a)
    assert (a.steps, a.updates_per_step, a.reward_points) == (20_000, 1, "end_effector")
    a = train.parser().parse_args(["--estimator", "marker", "--steps", "500"])
    train.apply_preset(a)
    assert (a.steps, a.updates_per_step, a.reward_points) == (500, 2, "base")
    assert a.reward == "paper"


def test_systematic_field_recipe_trains_on_the_field_and_evaluates_on_the_fit(distilled):
    """train.py's flags for the field recipe reach the config; eval.py evaluates such an
    agent on the surrogate as fitted (same resets and estimates as any other agent)."""
    import importlib.util
    from pathlib import Path

    from squeeze_jax.cli import train

    folder, _ = distilled
    a = train.parser().parse_args(
        [
            "--estimator", "distilled", "--estimator-path", str(folder), "--reward", "log_ratio",
            "--estimator-param", "noise=0", "--estimator-param", "failures=0",
        ]
    )  # fmt: skip
    train.apply_preset(a)
    cfg = train.config_from_args(a).env
    assert cfg.reward == "log_ratio" and cfg.reward_points == "base"
    assert dict(cfg.estimator_params) == {"path": str(folder), "noise": 0.0, "failures": 0.0}
    est = estimators.make(cfg.estimator, **dict(cfg.estimator_params))
    assert (est.params.noise, est.params.failures) == (0.0, 0.0)
    sj.make_env(cfg)  # a valid configuration
    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("eval_cli", root / "eval.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    ev, scaled = cli.evaluation_env_config(cfg)
    assert scaled == {"noise": 0.0, "failures": 0.0}
    assert ev.estimator_params == (("path", str(folder)),) and ev.reward == "log_ratio"
    assert estimators.make(ev.estimator, **dict(ev.estimator_params)).params.noise == 1.0
    plain = dataclasses.replace(cfg, estimator_params=(("path", str(folder)),))
    assert cli.evaluation_env_config(plain) == (plain, {})


# --------------------------------------------------------------------------- rendered


@pytest.mark.slow
def test_rendered_estimator_in_jit(scene):
    from squeeze_jax.perception import render

    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(str(e))
    est = estimators.make("rendered", image_estimator="marker")
    s = sj.sample_initial(scene, jax.random.PRNGKey(11), 2)
    f = jax.jit(jax.vmap(lambda k, q: est.single(k, scene, q)))
    T, valid = f(jax.random.split(jax.random.PRNGKey(0), 2), s.q)
    chex.assert_shape(T, (2, 4, 4))
    assert np.asarray(valid).all()
    T_true = np.asarray(scene.T_C_R @ s.T_R_E)
    assert np.abs(np.asarray(T)[:, :3, 3] - T_true[:, :3, 3]).max() < 0.02
    with pytest.raises(ValueError, match="image_estimator"):
        estimators.make("rendered", image_estimator="nope")


def test_registered_names():
    assert set(estimators.names()) == set(estimators.FAMILIES) | {"distilled", "rendered"}
    assert estimators.family_of("keypoint") == "keypoint"
    assert estimators.family_of("rendered", (("image_estimator", "keypoint_cnn"),)) == "keypoint"


@pytest.mark.slow
def test_distill_cli_with_a_module_function_estimator(tmp_path):
    """``distill.py --image-estimator examples.plain_aruco:estimate`` end to end on a few
    rendered poses: the folder it writes is a surrogate that ``make`` loads."""
    import distill
    from squeeze_jax.perception import render

    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(str(e))
    out = tmp_path / "plain"
    rc = distill.main(
        [
            "--image-estimator", "examples.plain_aruco:estimate", "--family", "marker",
            "--out", str(out), "--poses", "40", "--repeat", "5", "--heldout", "12",
            "--move-starts", "2", "--fit-steps", "60", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["spec"] == "examples.plain_aruco:estimate"
    assert cfg["render"] == {"marker": True, "depth": False}
    assert cfg["fit"]["samples"] == 50  # 40 poses, 5 of them drawn 3 times
    (res,) = [C.load_samples(out, "heldout")]
    assert len(res["valid"]) == 24 and res["valid"].mean() > 0.8  # the plate is seen
    est = estimators.make("distilled", path=str(out))
    assert est.step_r == pytest.approx(np.deg2rad(2.0))
    # A bad spec is a usage error, exit code 2, before anything is rendered.
    with pytest.raises(SystemExit) as e:
        distill.main(["--image-estimator", "examples.nope:estimate", "--out", str(tmp_path / "n")])
    assert e.value.code == 2
