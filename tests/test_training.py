"""Training runs on disk: determinism, checkpoints, resume, policies, CLI errors, sharding."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

import squeeze_jax as sj
from squeeze_jax import sac, training
from squeeze_jax.env import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
TINY = sac.SACConfig(
    total_env_steps=256,
    num_envs=4,
    chunk_steps=16,
    learning_starts=32,
    batch_size=16,
    buffer_size=512,
    hidden=(16, 16),
)
CFG = training.RunConfig(EnvConfig(estimator="zero_shot"), TINY, seed=3)


def _leaves(path):
    return jax.tree_util.tree_leaves(serialization.msgpack_restore(Path(path).read_bytes()))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    training.run(CFG, out, progress=False, log=None)
    return out


def test_run_writes_every_artefact(full_run):
    for name in (
        "config.json",
        "checkpoint.msgpack",
        "log.jsonl",
        "reward_curve.png",
        "policy.msgpack",
    ):
        assert (full_run / name).stat().st_size > 0, name
    lines = [json.loads(x) for x in (full_run / "log.jsonl").read_text().splitlines()]
    assert [x["env_steps"] for x in lines] == [64, 128, 192, 256]
    assert {"mean_return", "stop_rate", "add_ratio", "critic_loss", "alpha"} <= set(lines[0])
    assert training.config_from_dict(json.loads((full_run / "config.json").read_text())) == CFG


def test_same_seed_gives_bit_identical_parameters(full_run, tmp_path):
    training.run(CFG, tmp_path / "again", progress=False, log=None)
    for a, b in zip(
        _leaves(full_run / "policy.msgpack"),
        _leaves(tmp_path / "again/policy.msgpack"),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


def test_resume_after_a_kill_continues_bit_identically(full_run, tmp_path):
    out = tmp_path / "killed"
    half = training.RunConfig(CFG.env, CFG.sac, CFG.seed)
    # Simulate a kill after two chunks: run the first two chunks, then stop.
    env, fns, run_chunk = training.build(half)
    state = fns.init(jax.random.PRNGKey(half.seed))
    out.mkdir()
    training.atomic_write_text(out / "config.json", json.dumps(training.config_to_dict(half)))
    lines = []
    for _ in range(2):
        state, m = run_chunk(state)
        lines.append(training._chunk_line(jax.device_get(m), 0.0))
    training.atomic_write_bytes(out / "checkpoint.msgpack", serialization.to_bytes(state))
    # A third chunk was logged but the kill came before its checkpoint.
    lines.append(dict(lines[-1], env_steps=192))
    (out / "log.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    training.run(half, out, resume=True, progress=False, log=None)
    for a, b in zip(
        _leaves(full_run / "policy.msgpack"), _leaves(out / "policy.msgpack"), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    steps = [json.loads(x)["env_steps"] for x in (out / "log.jsonl").read_text().splitlines()]
    assert steps == [64, 128, 192, 256]


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    p = tmp_path / "f.bin"
    training.atomic_write_bytes(p, b"old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        training.atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["f.bin"]


def test_load_policy_acts_under_jit_and_rejects_bad_files(full_run, tmp_path):
    pol = sj.load_policy(full_run)
    assert pol.estimator == "zero_shot"
    obs = jnp.zeros((5, 13))
    a = jax.jit(lambda o, k: jax.vmap(lambda oo, kk: pol.act(oo, kk, True))(o, k))(
        obs, jax.random.split(jax.random.PRNGKey(0), 5)
    )
    assert a.shape == (5,) and a.dtype == jnp.int32
    assert bool(jnp.all((a >= 0) & (a < 13)))
    with pytest.raises(FileNotFoundError, match="is missing"):
        sj.load_policy(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((full_run / "config.json").read_text())
    (bad / "policy.msgpack").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="corrupted"):
        sj.load_policy(bad)


def test_refuses_to_overwrite_and_to_resume_nothing(full_run, tmp_path):
    with pytest.raises(FileExistsError, match="--resume"):
        training.run(CFG, full_run, progress=False, log=None)
    with pytest.raises(FileNotFoundError, match="--resume"):
        training.run(CFG, tmp_path / "empty", resume=True, progress=False, log=None)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--estimator", "dope"], "invalid choice: 'dope'"),
        (["--steps", "-5"], "total_env_steps"),
        (["--batch-size", "512", "--buffer-size", "256"], "batch_size"),
        (["--estimator-param", "bias_px=1"], "params: depth has no parameter"),
    ],
)
def test_cli_rejects_bad_configuration_at_once(args, message):
    r = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args, "--out", "/nonexistent/x"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert message in r.stderr


def test_cli_rejects_a_non_writable_output(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro, os.W_OK):  # root ignores permission bits
        ro = Path("/proc/squeeze-jax-run")
    r = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--steps", "64", "--out", str(ro)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode != 0
    assert "train.py: error" in r.stderr or "Error" in r.stderr


@pytest.mark.slow
def test_env_batch_shards_over_two_forced_cpu_devices(full_run, tmp_path):
    """One chunk of ``CFG`` with its env batch split over two (forced) CPU devices equals
    the same chunk on one device. The one-device reference runs here, where ``full_run``
    has compiled it; the subprocess compiles only the sharded program."""
    _, fns, run_chunk = training.build(CFG)
    ref, _ = run_chunk(fns.init(jax.random.PRNGKey(CFG.seed)))
    code = f"""
import json, jax, numpy as np
from squeeze_jax import training
from squeeze_jax.sharding import shard_training_state
assert len(jax.devices()) == 2
cfg = training.config_from_dict(json.loads({json.dumps(training.config_to_dict(CFG))!r}))
_, fns, run_chunk = training.build(cfg)
st = shard_training_state(fns.init(jax.random.PRNGKey(cfg.seed)), cfg.sac.num_envs)
b, _ = run_chunk(st)
assert len(b.obs.sharding.device_set) == 2, b.obs.sharding
np.save({str(tmp_path / "obs.npy")!r}, np.asarray(b.obs))
print("sharded ok")
"""
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip())
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "sharded ok" in r.stdout
    np.testing.assert_allclose(np.load(tmp_path / "obs.npy"), np.asarray(ref.obs), atol=1e-5)


def test_policy_act_checks_obs_and_stops_on_garbage_under_jit():
    """Issue 12: policy.act(obs[:5]) raised a flax shape error and a NaN obs gave action 0.
    Eagerly a ValueError names obs; under jit a non-finite obs gives STOP (and valid False
    with ``with_valid``); finite observations act as before (the argmax of the logits)."""
    from squeeze_jax.env import STOP

    pol = sj.load_policy(ROOT / "models" / "zero_shot")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(6, 13)).astype(np.float32)
    with pytest.raises(ValueError, match=r"obs: expected shape \(\.\.\., 13\), got \(5,\)"):
        pol.act(obs[0, :5], jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="obs: contains 1 NaN"):
        pol.act(np.where(np.arange(13) == 4, np.nan, obs[0]), jax.random.PRNGKey(0))
    bad = obs.copy()
    bad[1, 3], bad[2, 0], bad[3] = np.nan, np.inf, -np.inf
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    f = jax.jit(jax.vmap(lambda o, k: pol.act(o, k, True, with_valid=True)))
    a, valid = f(bad, keys)
    assert valid.tolist() == [True, False, False, False, True, True]
    assert a.dtype == jnp.int32 and a[1:4].tolist() == [STOP] * 3
    greedy = np.argmax(np.asarray(pol.logits(obs)), axis=-1)
    np.testing.assert_array_equal(np.asarray(a)[[0, 4, 5]], greedy[[0, 4, 5]])
    a2 = jax.jit(jax.vmap(lambda o, k: pol.act(o, k)))(bad, keys)  # sampled, no flag
    assert a2[1:4].tolist() == [STOP] * 3
    np.testing.assert_array_equal(np.asarray(pol.act(obs, keys[0], True)), greedy)
