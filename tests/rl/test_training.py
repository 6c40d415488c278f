"""Training runs on disk: determinism, checkpoints, resume, policies, CLI errors, sharding."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

import squeeze_jax as sj
from squeeze_jax import rl
from squeeze_jax.cli import train as train_cli
from squeeze_jax.core import io
from squeeze_jax.rl import runner, sac
from squeeze_jax.rl.env import EnvConfig

ROOT = Path(__file__).resolve().parents[2]
TINY = sac.SACConfig(
    total_env_steps=256,
    num_envs=4,
    chunk_steps=16,
    learning_starts=32,
    batch_size=16,
    buffer_size=512,
    hidden=(16, 16),
)
CFG = rl.RunConfig(EnvConfig(estimator="zero_shot"), TINY, seed=3)


def _leaves(path):
    return jax.tree_util.tree_leaves(serialization.msgpack_restore(Path(path).read_bytes()))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    rl.run(CFG, out, progress=False, log=None)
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
    assert rl.config_from_dict(json.loads((full_run / "config.json").read_text())) == CFG


def test_same_seed_gives_bit_identical_parameters(full_run, tmp_path):
    rl.run(CFG, tmp_path / "again", progress=False, log=None)
    for a, b in zip(
        _leaves(full_run / "policy.msgpack"),
        _leaves(tmp_path / "again/policy.msgpack"),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


def test_resume_after_a_kill_continues_bit_identically(full_run, tmp_path):
    out = tmp_path / "killed"
    half = rl.RunConfig(CFG.env, CFG.sac, CFG.seed)
    # Simulate a kill after two chunks: run the first two chunks, then stop.
    env, fns, run_chunk = runner.build(half)
    state = fns.init(jax.random.PRNGKey(half.seed))
    out.mkdir()
    io.write_text(out / "config.json", json.dumps(rl.config_to_dict(half)))
    lines = []
    for _ in range(2):
        state, m = run_chunk(state)
        lines.append(rl.chunk_line(jax.device_get(m), 0.0))
    io.write_bytes(out / "checkpoint.msgpack", serialization.to_bytes(state))
    # A third chunk was logged but the kill came before its checkpoint.
    lines.append(dict(lines[-1], env_steps=192))
    (out / "log.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    rl.run(half, out, resume=True, progress=False, log=None)
    for a, b in zip(
        _leaves(full_run / "policy.msgpack"), _leaves(out / "policy.msgpack"), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    steps = [json.loads(x)["env_steps"] for x in (out / "log.jsonl").read_text().splitlines()]
    assert steps == [64, 128, 192, 256]


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    p = tmp_path / "f.bin"
    io.write_bytes(p, b"old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        io.write_bytes(p, b"new")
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
        rl.run(CFG, full_run, progress=False, log=None)
    with pytest.raises(FileNotFoundError, match="--resume"):
        rl.run(CFG, tmp_path / "empty", resume=True, progress=False, log=None)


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
    _, fns, run_chunk = runner.build(CFG)
    ref, _ = run_chunk(fns.init(jax.random.PRNGKey(CFG.seed)))
    code = f"""
import json, jax, numpy as np
from squeeze_jax import rl
from squeeze_jax.rl.sharding import shard_training_state
assert len(jax.devices()) == 2
cfg = rl.config_from_dict(json.loads({json.dumps(rl.config_to_dict(CFG))!r}))
_, fns, run_chunk = rl.build(cfg)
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
    from squeeze_jax.rl.env import STOP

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


# ------------------------------------------------------------------------------ issue 29
# Resume reads its files defensively and never makes a run worse (items 20 and 21): a torn
# last log line is dropped (with a warning), any other bad line names the file and the line;
# a checkpoint that does not deserialize, is another configuration's or holds non-finite
# values is refused before anything is written; flags that contradict config.json are
# refused; a finished run is left untouched and its good policy.msgpack survives a bad
# checkpoint; a chunk that diverges stops the run with the last finite checkpoint kept.


@pytest.fixture(scope="module")
def half():
    """The checkpoint bytes and log lines of CFG's run killed after two of its four chunks."""
    _, fns, run_chunk = runner.build(CFG)
    state = fns.init(jax.random.PRNGKey(CFG.seed))
    lines = []
    for _ in range(2):
        state, m = run_chunk(state)
        lines.append(json.dumps(rl.chunk_line(jax.device_get(m), 0.0)))
    return serialization.to_bytes(state), lines


def _half_run(half, out: Path) -> Path:
    out.mkdir()
    (out / "config.json").write_text(json.dumps(rl.config_to_dict(CFG)))
    (out / "checkpoint.msgpack").write_bytes(half[0])
    (out / "log.jsonl").write_text("".join(x + "\n" for x in half[1]))
    return out


def _files(d: Path) -> dict:
    """Every file of a folder: name -> (bytes, mtime), temporary files included."""
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(d.iterdir())}


def _poisoned(data: bytes, field: str) -> bytes:
    """A checkpoint with every floating value of ``field`` (a TrainingState field) NaN."""
    raw = serialization.msgpack_restore(data)
    raw[field] = jax.tree_util.tree_map(
        lambda x: np.full_like(x, np.nan) if np.issubdtype(np.asarray(x).dtype, np.floating) else x,
        raw[field],
    )
    return serialization.msgpack_serialize(raw)


def _steps(out: Path) -> list[int]:
    return [json.loads(x)["env_steps"] for x in (out / "log.jsonl").read_text().splitlines()]


# ----------------------------------------------------------------------------- item 20


def test_resume_drops_a_torn_last_log_line_and_continues_bit_identically(full_run, half, tmp_path):
    """Before: json.JSONDecodeError naming no file; the log had to be edited by hand."""
    out = _half_run(half, tmp_path / "run")
    with open(out / "log.jsonl", "a") as f:
        f.write('{"env_steps": 192, "updates": 2')  # killed mid-write: no newline
    with pytest.warns(RuntimeWarning, match=r"log\.jsonl: line 3: dropped a torn last line"):
        rl.run(CFG, out, resume=True, progress=False, log=None)
    assert _steps(out) == [64, 128, 192, 256]
    assert (out / "policy.msgpack").read_bytes() == (full_run / "policy.msgpack").read_bytes()


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"env_steps": 64, "episodes": 3}\nnot json\n', r"log\.jsonl: line 2: not JSON"),
        ('{"env_steps": 64}\n', r"log\.jsonl: line 1: a JSON object with integer env_steps"),
        ('{"env_steps": 128, "episodes": 1}\n{"env_steps": 64, "episodes": 1}\n', "out of order"),
    ],
    ids=["garbage", "no-episodes", "order"],
)
def test_resume_refuses_a_bad_log_line_naming_file_and_line(half, tmp_path, text, message):
    out = _half_run(half, tmp_path / "run")
    (out / "log.jsonl").write_text(text)
    before = _files(out)
    with pytest.raises(ValueError, match=message):
        rl.run(CFG, out, resume=True, progress=False, log=None)
    assert _files(out) == before


@pytest.mark.parametrize("field", ["params", "q_opt_state"])
def test_resume_refuses_a_non_finite_checkpoint_and_writes_nothing(half, tmp_path, field):
    """Before: trained to the end and wrote a NaN policy.msgpack."""
    out = _half_run(half, tmp_path / "run")
    (out / "checkpoint.msgpack").write_bytes(_poisoned(half[0], field))
    before = _files(out)
    with pytest.raises(
        ValueError, match=rf"checkpoint\.msgpack: non-finite values in {field}\..*nothing was"
    ):
        rl.run(CFG, out, resume=True, progress=False, log=None)
    assert _files(out) == before and not (out / "policy.msgpack").exists()


def _other_config_checkpoint(data: bytes) -> bytes:
    """A checkpoint of CFG with hidden (8, 8): its structure, its shapes (zeros)."""
    other = dataclasses.replace(CFG, sac=dataclasses.replace(TINY, hidden=(8, 8)))
    _, fns, _ = runner.build(other)
    shapes = jax.eval_shape(fns.init, jax.random.PRNGKey(0))
    return serialization.to_bytes(
        jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), shapes)
    )


def _missing_key(data: bytes) -> bytes:
    raw = serialization.msgpack_restore(data)
    del raw["alpha_opt_state"]
    return serialization.msgpack_serialize(raw)


@pytest.mark.parametrize(
    "make, message",
    [
        (
            _other_config_checkpoint,
            r"policy\.params\.Dense_0\.bias is float32\[8\] where config\.json gives float32\[16\]",
        ),
        (_missing_key, r"does not match config\.json's structure"),
        (lambda data: data[: len(data) // 2], "not a flax msgpack file"),
        (lambda data: b"\x00garbage", "not a flax msgpack file"),
    ],
    ids=["hidden-8", "missing-key", "truncated", "garbage"],
)
def test_resume_refuses_a_checkpoint_that_does_not_fit_the_config(half, tmp_path, make, message):
    """Before: another configuration's checkpoint ended in a JAX traceback."""
    out = _half_run(half, tmp_path / "run")
    (out / "checkpoint.msgpack").write_bytes(make(half[0]))
    before = _files(out)
    with pytest.raises(ValueError, match=r"^\S*checkpoint\.msgpack: .*" + message):
        rl.run(CFG, out, resume=True, progress=False, log=None)
    assert _files(out) == before


def test_resume_refuses_a_bad_config_json(half, tmp_path):
    out = _half_run(half, tmp_path / "run")
    (out / "config.json").write_text('{"format": 1, "seed": 3}')
    with pytest.raises(ValueError, match=r"^\S*config\.json: not a valid run config"):
        rl.run(None, out, resume=True, progress=False, log=None)


def test_resume_refuses_flags_that_contradict_config_json(full_run, tmp_path, capsys):
    """Before: --resume with other --estimator, --steps, --hidden silently ignored them."""
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    before = _files(out)
    main = train_cli.main
    argv = ["--resume", "--out", str(out), "--no-progress"]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--estimator", "depth", "--steps", "256", "--hidden", "32", "32"])
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert "--resume: flags that disagree with" in err
    assert "--estimator (env.estimator: 'depth' given, 'zero_shot' in config.json)" in err
    assert "--hidden (sac.hidden: [32, 32] given, [16, 16] in config.json)" in err
    assert "--steps (" not in err  # 256 is config.json's
    # An explicit flag at its default value contradicts too (num_envs is 4 here, 8 by default).
    with pytest.raises(SystemExit):
        main([*argv, "--num-envs", "8"])
    assert "--num-envs (sac.num_envs: 8 given, 4 in config.json)" in capsys.readouterr().err
    assert _files(out) == before
    # Flags left at their defaults, or given with config.json's values, are no contradiction.
    assert main(argv) == 0
    assert main([*argv, "--steps", "256", "--hidden", "16", "16", "--estimator", "zero_shot"]) == 0
    assert "nothing to resume" in capsys.readouterr().out
    assert _files(out) == before


def test_run_refuses_a_resume_config_other_than_config_json(full_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    other = dataclasses.replace(CFG, sac=dataclasses.replace(TINY, hidden=(32, 32)))
    with pytest.raises(ValueError, match=r"sac\.hidden: \[16, 16\] in config\.json, \[32, 32\]"):
        rl.run(other, out, resume=True, progress=False, log=None)


# ----------------------------------------------------------------------------- item 21


def test_resume_of_a_finished_run_writes_nothing_and_says_so(full_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    before, said = _files(out), []
    last = rl.run(CFG, out, resume=True, progress=False, log=said.append)
    assert _files(out) == before
    assert len(said) == 1 and "finished (256 env steps): nothing to resume" in said[0]
    assert last["env_steps"] == 256


def test_resume_with_a_bad_checkpoint_keeps_the_good_policy(full_run, tmp_path):
    """Before: a finished run whose checkpoint went bad (NaN) had its policy.msgpack
    overwritten with the NaN policy."""
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    ckpt = out / "checkpoint.msgpack"
    ckpt.write_bytes(_poisoned(ckpt.read_bytes(), "params"))
    before = _files(out)
    with pytest.raises(ValueError, match="the finished run's policy, is valid and kept"):
        rl.run(CFG, out, resume=True, progress=False, log=None)
    assert _files(out) == before
    rl.load_policy(out)  # finite, loads


def test_resume_writes_a_missing_final_policy_from_the_final_checkpoint(full_run, tmp_path):
    out = tmp_path / "run"  # killed after the last checkpoint, before policy.msgpack
    shutil.copytree(full_run, out)
    (out / "policy.msgpack").unlink()
    rl.run(CFG, out, resume=True, progress=False, log=None)
    assert (out / "policy.msgpack").read_bytes() == (full_run / "policy.msgpack").read_bytes()


def test_a_diverging_chunk_stops_the_run_with_the_last_finite_checkpoint(monkeypatch, tmp_path):
    """A chunk leaving NaN parameters is not checkpointed (nor logged, nor a policy)."""
    env, fns, run_chunk = runner.build(CFG)
    calls = []

    def diverging(state):
        new, m = run_chunk(state)
        calls.append(1)
        if len(calls) == 3:
            new = new.replace(params=jax.tree_util.tree_map(lambda x: x * np.nan, new.params))
        return new, m

    monkeypatch.setattr(runner, "build", lambda cfg: (env, fns, diverging))
    out = tmp_path / "run"
    with pytest.raises(
        FloatingPointError,
        match=r"chunk 3 of 4 .* non-finite .*checkpoint\.msgpack is kept at env step 128",
    ):
        rl.run(CFG, out, progress=False, log=None)
    assert not (out / "policy.msgpack").exists() and _steps(out) == [64, 128]
    raw = serialization.msgpack_restore((out / "checkpoint.msgpack").read_bytes())
    assert int(raw["env_steps"]) == 128
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(raw["params"]))


def test_every_train_flag_is_compared_on_resume():
    """A flag train.py gains must say which config fields it sets (or that it is fine with
    --resume), else --resume refuses it."""
    mod = train_cli
    dests = {a.dest for a in mod.parser()._actions if a.dest != "help"}
    assert dests == set(mod.FLAG_FIELDS) | mod.RESUME_FLAGS
