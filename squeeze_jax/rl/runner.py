"""The training loop on disk: ``run`` trains (or resumes) a run folder chunk by chunk.

A run directory ``models/<run>/`` holds::

    config.json        the full configuration (environment, estimator, SAC), human-readable
    checkpoint.msgpack the latest TrainingState (flax serialization), written atomically
    log.jsonl          one JSON line per chunk (env steps, return, stop rate, ADD ratio, losses)
    reward_curve.png   the smoothed reward curve (the paper's Fig. 8 style)
    policy.msgpack     the final policy parameters (what ``load_policy`` reads)

``run(...)`` trains chunk by chunk (each a jitted ``lax.scan``); after every chunk the log line
and the checkpoint are written with write-to-temp + ``os.replace``, so a killed run loses at
most the chunk in flight, and ``resume=True`` continues bit-identically from the checkpoint.

What a run promises (a mistake is refused with an error naming the file, never trained on):

* A chunk that leaves a non-finite parameter or optimiser state (a diverged run) stops the run
  with ``DivergedError`` before anything of that chunk is written: the checkpoint on disk
  stays the last finite one, and ``policy.msgpack`` is written only from a finite state.
* Resume reads and checks every file before it writes anything. config.json must be a valid
  run config (its configuration wins; a ``cfg`` passed to ``run`` that differs is refused
  with the differing fields). checkpoint.msgpack must deserialize into this configuration's
  structure, shapes and dtypes (a checkpoint of another configuration is refused), hold
  finite parameters and optimiser state, and a whole number of chunks. log.jsonl may end in
  a torn line (no newline: the run was killed while writing it), which is dropped with a
  warning; any other unreadable line is an error naming the file and the line.
* Resume never makes things worse: a finished run (checkpoint at the last chunk, valid
  ``policy.msgpack``) is left untouched and says so; a bad checkpoint is refused and the
  message says whether ``policy.msgpack`` is valid (it is kept either way).

Errors about the files are ``RunError`` (a ``SchemaError``, so a ``ValueError``). The
configuration and its files are in ``run_config``, the log in ``run_log``, the checkpoint
and policy files in ``checkpoint``; ``policy.load_policy`` reads a finished run.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from squeeze_jax.core import io
from squeeze_jax.rl import sac
from squeeze_jax.rl.checkpoint import (
    DivergedError,
    leaf_list,
    learned_nonfinite,
    policy_problem,
    read_state,
    write_policy,
)
from squeeze_jax.rl.env import make_env
from squeeze_jax.rl.run_config import (
    RunConfig,
    RunError,
    config_diff,
    config_to_dict,
    read_config,
    save_cell,
)
from squeeze_jax.rl.run_log import chunk_line, plot_reward_curve, read_log_lines

__all__ = ["build", "run"]


def _episode_stats(info) -> dict:
    """Per-episode quantities summed over finished episodes (see sac.make_train)."""
    stopped = (info["terminated"] & ~info["truncated"]).astype(jnp.float32)  # a stop action
    ratio = jnp.where(info["add_0"] > 0, info["add"] / info["add_0"], 1.0)
    ratio = jnp.where(jnp.isfinite(ratio), ratio, 10.0)
    return {"stopped": stopped, "add_ratio": ratio, "improved": (ratio < 1).astype(jnp.float32)}


@functools.lru_cache(maxsize=8)
def build(cfg: RunConfig):
    """The environment, the SAC functions and the jitted ``run_chunk`` of a configuration.

    Cached per configuration, so repeated runs in one process compile once.
    """
    cfg.validate()
    env = make_env(cfg.env)
    fns = sac.make_train(cfg.sac, env, episode_stats=_episode_stats)
    return env, fns._replace(init=jax.jit(fns.init)), jax.jit(fns.run_chunk)


def _open_resume(cfg: RunConfig | None, out: Path):
    """Read and check a run folder for resuming; writes nothing.

    Returns ``(config, state, log lines up to the checkpoint, policy problem or None)``.
    """
    ckpt, log_path, cfg_path = out / "checkpoint.msgpack", out / "log.jsonl", out / "config.json"
    if not cfg_path.exists() or not ckpt.exists():
        raise FileNotFoundError(f"--resume: no config.json and checkpoint.msgpack in {out}")
    disk = read_config(cfg_path)
    if cfg is not None and cfg != disk:
        diff = config_diff(disk, cfg)
        listed = "; ".join(f"{k}: {a!r} in config.json, {b!r} given" for k, (a, b) in diff.items())
        raise RunError(
            f"{cfg_path}: resume with another configuration ({listed or 'not equal'}); "
            "resume with config.json's (cfg=None) or train in another folder"
        )
    _, fns, _ = build(disk)
    # Structure, shapes and dtypes only: eval_shape runs (and compiles) nothing.
    template = jax.eval_shape(fns.init, jax.random.PRNGKey(disk.seed))
    problem = policy_problem(out / "policy.msgpack", template.params.policy)
    try:
        state = read_state(ckpt, template, disk)
    except RunError as e:
        kept = problem or "policy.msgpack, the finished run's policy, is valid and kept"
        raise RunError(f"{e}; nothing was written ({kept})") from None
    lines = read_log_lines(log_path) if log_path.exists() else []
    # Drop log lines of a chunk that was logged but whose checkpoint was not written.
    done_steps = int(state.env_steps)
    lines = [x for x in lines if x["env_steps"] <= done_steps]
    return disk, state, lines, problem


def run(
    cfg: RunConfig | None,
    out: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    log=print,
) -> dict:
    """Train (or resume) the run in directory ``out``. Returns the last log line.

    A new run needs ``cfg`` and a folder without a checkpoint. ``resume=True`` continues
    the run in ``out`` with its config.json's configuration: ``cfg`` may be ``None``; one
    that differs is refused (``RunError`` listing the fields). Every file is checked before
    anything is written (see the module docstring); a finished run is left untouched.
    A chunk that diverges raises ``DivergedError`` with the last finite checkpoint kept.
    """
    out = Path(out)
    ckpt, log_path, cfg_path = out / "checkpoint.msgpack", out / "log.jsonl", out / "config.json"
    pol_path = out / "policy.msgpack"
    t0 = time.perf_counter()
    if resume:
        cfg, state, lines, problem = _open_resume(cfg, out)
        env, fns, run_chunk = build(cfg)
    else:
        if cfg is None:
            raise ValueError("cfg: a new run needs a RunConfig")
        cfg.validate()
        if ckpt.exists():
            raise FileExistsError(f"{out} already holds a run; use --resume or another --out")
        out.mkdir(parents=True, exist_ok=True)
        if not os.access(out, os.W_OK):
            raise PermissionError(f"--out: {out} is not writable")
        io.write_text(cfg_path, json.dumps(config_to_dict(cfg), indent=2))
        if cfg.env.cell is not None:
            save_cell(cfg.env.cell, out)
        io.write_text(log_path, "")
        env, fns, run_chunk = build(cfg)
        state = fns.init(jax.random.PRNGKey(cfg.seed))
    per_chunk = cfg.sac.num_envs * cfg.sac.chunk_steps
    total_chunks = cfg.sac.num_chunks
    done_chunks = int(np.asarray(state.env_steps)) // per_chunk
    if resume:
        if done_chunks >= total_chunks and problem is None:
            if log:
                log(
                    f"{out}: the run is finished ({done_chunks * per_chunk} env steps): "
                    "nothing to resume; its files are left as they are"
                )
            return dict(lines[-1]) if lines else {}
        io.write_text(log_path, "".join(json.dumps(x) + "\n" for x in lines))
    if len(jax.devices()) > 1:
        from squeeze_jax.rl.sharding import shard_training_state

        state = shard_training_state(state, cfg.sac.num_envs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total_chunks * per_chunk,
            initial=done_chunks * per_chunk,
            unit="step",
            desc=f"train {cfg.env.estimator}",
            dynamic_ncols=True,
        )
    last = dict(lines[-1]) if resume and lines else {}
    try:
        for i in range(done_chunks, total_chunks):
            new, m = run_chunk(state)
            bad = learned_nonfinite(new)
            if bad:
                kept = (
                    f"{ckpt} is kept at env step {i * per_chunk}"
                    if ckpt.exists()
                    else "no checkpoint was written"
                )
                raise DivergedError(
                    f"{out}: chunk {i + 1} of {total_chunks} (env steps {i * per_chunk} to "
                    f"{(i + 1) * per_chunk}) left non-finite values in {leaf_list(bad)}: training "
                    f"diverged (a lower learning rate may help); nothing of this chunk was "
                    f"written, {kept}"
                )
            state = new
            last = chunk_line(jax.device_get(m), time.perf_counter() - t0)
            io.append_jsonl(log_path, last)
            io.write_bytes(ckpt, serialization.to_bytes(state))
            if bar is not None:
                bar.update(per_chunk)
                bar.set_postfix(
                    ret=f"{last['mean_return']:.2f}",
                    stop=f"{last['stop_rate']:.2f}",
                    add=f"{last['add_ratio']:.2f}",
                    alpha=f"{last['alpha']:.3f}",
                )
    finally:
        if bar is not None:
            bar.close()
    write_policy(pol_path, state)
    plot_reward_curve(log_path, out / "reward_curve.png")
    last = dict(last, wall_s=round(time.perf_counter() - t0, 1))
    if log:
        log(
            f"{out}: {total_chunks * per_chunk} env steps in {last['wall_s']} s "
            f"(incl. compile); last chunk: return {last.get('mean_return', math.nan):.2f}, "
            f"stop rate {last.get('stop_rate', math.nan):.2f}, "
            f"ADD ratio {last.get('add_ratio', math.nan):.2f}"
        )
    return last
