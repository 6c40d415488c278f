"""Training runs on disk: config, atomic checkpoints, a JSONL log, a reward plot, resume.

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

Errors about the files are ``RunError`` (a ``SchemaError``, so a ``ValueError``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from squeeze_jax.core.schema import SchemaError, read_text
from squeeze_jax.rl import sac
from squeeze_jax.rl.env import EnvConfig, make_env
from squeeze_jax.robot.sampling import PoseRanges

__all__ = [
    "RunConfig",
    "RunError",
    "DivergedError",
    "run",
    "read_config",
    "read_log_lines",
    "config_diff",
    "Policy",
    "load_policy",
    "atomic_write_bytes",
    "atomic_write_text",
    "config_to_dict",
    "config_from_dict",
]

FORMAT_VERSION = 1


class RunError(SchemaError):
    """A run folder's file that cannot be used; the message starts with the file."""


class DivergedError(FloatingPointError):
    """Training produced non-finite parameters or optimiser state (nothing of it was saved)."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    env: EnvConfig = EnvConfig()
    sac: sac.SACConfig = sac.SACConfig()
    seed: int = 0

    def validate(self):
        self.env.validate()
        self.sac.validate()
        if not isinstance(self.env.estimator, str):
            raise ValueError("env.estimator: a run on disk needs a family name, not a function")


# --------------------------------------------------------------------------- files


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never half."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; run files are for people to open
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def save_cell(cell_path, out: Path) -> Path:
    """Copy a cell file into the run folder as ``cell.yaml``, its ``mjcf`` made relative
    to the folder, so that ``load_policy`` (and eval.py) read the cell the run used."""
    import yaml

    from squeeze_jax.robot.cell import load_cell

    cell = load_cell(cell_path, check=False)
    spec = dict(cell.spec)
    mjcf = (Path(cell.path).parent / spec["mjcf"]).resolve()
    spec["mjcf"] = os.path.relpath(mjcf, Path(out).resolve())
    dest = Path(out) / "cell.yaml"
    head = f"# The cell this run trained in (a copy of {cell_path}, mjcf relative to here).\n"
    atomic_write_text(dest, head + yaml.safe_dump(spec, sort_keys=False))
    return dest


def config_to_dict(cfg: RunConfig) -> dict:
    env = dataclasses.asdict(cfg.env)
    env["ranges"] = {"low": list(cfg.env.ranges.low), "high": list(cfg.env.ranges.high)}
    env["estimator_params"] = dict(cfg.env.estimator_params)
    s = dataclasses.asdict(cfg.sac)
    return {"format": FORMAT_VERSION, "seed": cfg.seed, "env": env, "sac": s}


def config_from_dict(d: dict) -> RunConfig:
    if d.get("format") != FORMAT_VERSION:
        raise ValueError(f"config: unsupported format {d.get('format')!r}")
    env = dict(d["env"])
    env["ranges"] = PoseRanges(tuple(env["ranges"]["low"]), tuple(env["ranges"]["high"]))
    env["estimator_params"] = tuple(sorted(env["estimator_params"].items()))
    for k in ("obs_ref_rpy_R", "obs_ref_rpy_C"):
        env[k] = tuple(env[k])
    s = dict(d["sac"])
    s["hidden"] = tuple(s["hidden"])
    return RunConfig(EnvConfig(**env), sac.SACConfig(**s), int(d["seed"]))


def read_config(path) -> RunConfig:
    """The validated ``RunConfig`` of a run's config.json; ``RunError`` naming the file if it
    is unreadable, not JSON, not a run config or holds an invalid value."""
    path = Path(path)
    text = read_text(path, error=RunError)
    try:
        cfg = config_from_dict(json.loads(text))
        cfg.validate()
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise RunError(f"{path}: not a valid run config ({type(e).__name__}: {e})") from None
    return cfg


def config_diff(a: RunConfig, b: RunConfig) -> dict[str, tuple]:
    """``{dotted field: (value in a, value in b)}`` where two configurations differ, as their
    JSON form says (``"sac.hidden": ([16, 16], [32, 32])``, ``"env.estimator_params.path"``)."""
    out: dict[str, tuple] = {}

    def walk(x, y, name):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                walk(x.get(k), y.get(k), f"{name}.{k}" if name else k)
        elif x != y:
            out[name] = (x, y)

    da, db = (json.loads(json.dumps(config_to_dict(c))) for c in (a, b))
    walk(da, db, "")
    return out


# --------------------------------------------------------------------------- training


def _episode_stats(info) -> dict:
    """Per-episode quantities summed over finished episodes (see sac.make_train)."""
    stopped = (info["terminated"] & ~info["truncated"]).astype(jnp.float32)  # a stop action
    ratio = jnp.where(info["add_0"] > 0, info["add"] / info["add_0"], 1.0)
    ratio = jnp.where(jnp.isfinite(ratio), ratio, 10.0)
    return {"stopped": stopped, "add_ratio": ratio, "improved": (ratio < 1).astype(jnp.float32)}


def _chunk_line(m: dict, elapsed: float) -> dict:
    m = {k: float(np.asarray(v)) for k, v in m.items()}
    n = max(m.get("episodes", 0.0), 1.0)
    out = {
        "env_steps": int(m["env_steps"]),
        "updates": int(m["updates"]),
        "episodes": int(m["episodes"]),
        "mean_return": m["mean_episode_return"],
        "stop_rate": m.get("ep_stopped", 0.0) / n,
        "add_ratio": m.get("ep_add_ratio", 0.0) / n,
        "improved_rate": m.get("ep_improved", 0.0) / n,
        "mean_episode_length": m["mean_episode_length"],
        "critic_loss": m["critic_loss"],
        "policy_loss": m["policy_loss"],
        "alpha": m["alpha"],
        "entropy": m["entropy"],
        "elapsed_s": round(elapsed, 2),
    }
    return out


def ema_curve(y, ema: float) -> np.ndarray:
    """Exponential moving average ``s_i = ema s_(i-1) + (1 - ema) y_i``, ``s_0 = y_0``."""
    y = np.asarray(y, float)
    s = np.empty_like(y)
    acc = y[0] if len(y) else 0.0
    for i, v in enumerate(y):
        acc = ema * acc + (1 - ema) * v if i else v
        s[i] = acc
    return s


def read_log_lines(log_path: Path, *, warn: bool = True) -> list[dict]:
    """Every chunk line of a run's log.jsonl, checked.

    A last line without its newline that is not valid JSON is torn (the run was killed
    while writing it; its chunk has no checkpoint either): it is dropped, with a
    ``RuntimeWarning`` if ``warn``. Any other line that is not a JSON object with integer
    ``env_steps`` and ``episodes``, ``env_steps`` increasing, is a ``RunError`` naming the
    file and the line. Blank lines are skipped.
    """
    log_path = Path(log_path)
    *complete, tail = read_text(log_path, error=RunError).split("\n")
    rows, prev = [], -1
    for i, line in enumerate([*complete, tail], 1):
        if not line.strip():
            continue
        torn = i == len(complete) + 1  # the text after the last newline
        try:
            row = json.loads(line)
            ok = isinstance(row, dict) and all(
                isinstance(row.get(k), int) and not isinstance(row.get(k), bool) and row[k] >= 0
                for k in ("env_steps", "episodes")
            )
            why = "" if ok else "a JSON object with integer env_steps and episodes >= 0"
        except json.JSONDecodeError as e:
            why = f"not JSON ({e.msg} at column {e.colno})"
        if why and torn:
            if warn:
                warnings.warn(
                    f"{log_path}: line {i}: dropped a torn last line (no newline: the run was "
                    "killed while writing it)",
                    RuntimeWarning,
                    stacklevel=2,
                )
            continue
        if why:
            raise RunError(f"{log_path}: line {i}: {why}, got {line[:80]!r}")
        if row["env_steps"] <= prev:
            raise RunError(
                f"{log_path}: line {i}: env_steps {row['env_steps']} after {prev}: "
                "the lines are out of order"
            )
        prev = row["env_steps"]
        rows.append(row)
    return rows


def read_log(log_path: Path) -> list[dict]:
    """The chunk lines of a run's log.jsonl that saw at least one finished episode."""
    return [r for r in read_log_lines(log_path, warn=False) if r["episodes"] > 0]


def plot_reward_curve(log_path: Path, png_path: Path, ema: float | None = None) -> None:
    """Exponential moving average of the mean episode return per chunk (paper Fig. 8).

    ``ema`` defaults to ``1 - 5 / n_chunks`` (at least 0.5), a span of about a fifth of
    the run whatever the number of chunks.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log_path)
    if not rows:
        return
    x = np.array([r["env_steps"] for r in rows])
    y = np.array([r["mean_return"] for r in rows])
    if ema is None:
        ema = max(0.5, 1.0 - 5.0 / len(y))
    s = ema_curve(y, ema)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(x, y, "o-", alpha=0.35, ms=3, label="mean per chunk")
    ax.plot(x, s, lw=2, label=f"EMA ({ema:.2f})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.set_title("SAC-Discrete training reward")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = png_path.with_name(f".{png_path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, png_path)


@functools.lru_cache(maxsize=8)
def build(cfg: RunConfig):
    """The environment, the SAC functions and the jitted ``run_chunk`` of a configuration.

    Cached per configuration, so repeated runs in one process compile once.
    """
    cfg.validate()
    env = make_env(cfg.env)
    fns = sac.make_train(cfg.sac, env, episode_stats=_episode_stats)
    return env, fns._replace(init=jax.jit(fns.init)), jax.jit(fns.run_chunk)


_LEARNED = ("params", "policy_opt_state", "q_opt_state", "log_alpha", "alpha_opt_state")


def _dotted(path) -> str:
    """A pytree path as ``params.policy.params.Dense_0.kernel``."""
    return ".".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path)


def nonfinite_leaves(tree) -> list[str]:
    """The dotted paths of the floating leaves of ``tree`` that hold a NaN or an infinity
    (fetched to the host)."""
    bad = []
    for path, x in jax.tree_util.tree_leaves_with_path(jax.device_get(tree)):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.inexact) and not np.all(np.isfinite(x)):
            bad.append(_dotted(path))
    return bad


def _learned_nonfinite(state) -> list[str]:
    """Non-finite leaves of a TrainingState's parameters, optimiser states and log alpha."""
    return nonfinite_leaves({k: getattr(state, k) for k in _LEARNED})


def _names(bad: list[str], n: int = 3) -> str:
    return ", ".join(bad[:n]) + (f" and {len(bad) - n} more" if len(bad) > n else "")


def restore(template, data: bytes, where: str):
    """flax-msgpack ``data`` restored into ``template``'s structure (a pytree of arrays or
    ``jax.ShapeDtypeStruct``), every leaf a numpy array of the template leaf's shape and
    dtype; a ``RunError`` naming ``where`` otherwise (not msgpack, another structure, another
    shape: a file of another configuration)."""
    try:
        raw = serialization.msgpack_restore(data)
    except Exception as e:  # msgpack raises its own exception types
        raise RunError(f"{where}: not a flax msgpack file ({type(e).__name__}: {e})") from None
    try:
        tree = serialization.from_state_dict(template, raw)
    except Exception as e:  # flax raises ValueError/KeyError/TypeError for a structure
        raise RunError(
            f"{where}: does not match config.json's structure ({type(e).__name__}: "
            f"{str(e)[:300]}): a file of another configuration?"
        ) from None
    want_def = jax.tree_util.tree_structure(template)
    if jax.tree_util.tree_structure(tree) != want_def:
        raise RunError(f"{where}: does not match config.json's structure")
    leaves = []
    for (path, x), t in zip(
        jax.tree_util.tree_leaves_with_path(tree), jax.tree_util.tree_leaves(template), strict=True
    ):
        x = np.asarray(x)
        if x.shape != tuple(t.shape) or x.dtype != t.dtype:
            raise RunError(
                f"{where}: {_dotted(path)} is {x.dtype}{list(x.shape)} where "
                f"config.json gives {np.dtype(t.dtype)}{list(t.shape)}: a file of another "
                "configuration?"
            )
        leaves.append(x)
    return jax.tree_util.tree_unflatten(want_def, leaves)


def _read_state(path: Path, template, cfg: RunConfig):
    """The validated TrainingState of a checkpoint (``RunError`` naming the file)."""
    if not path.is_file():
        raise RunError(f"{path}: not a regular file")
    state = restore(template, path.read_bytes(), str(path))
    bad = _learned_nonfinite(state)
    if bad:
        raise RunError(f"{path}: non-finite values in {_names(bad)} (a diverged run's state)")
    per_chunk, total = cfg.sac.steps_per_chunk, cfg.sac.num_chunks
    steps = int(state.env_steps)
    if steps < 0 or steps % per_chunk or steps > total * per_chunk:
        raise RunError(
            f"{path}: env_steps {steps} is not a whole number of chunks of {per_chunk} "
            f"steps up to {total * per_chunk}, as config.json gives"
        )
    return state


def _policy_problem(path: Path, template) -> str | None:
    """Why ``policy.msgpack`` at ``path`` is not a valid policy of ``template``'s shapes
    (``None`` if it is: readable, matching and finite)."""
    if not path.is_file():
        return f"{path.name} is missing: the run has not finished"
    try:
        params = restore(template, path.read_bytes(), str(path))
    except RunError as e:
        return str(e)
    bad = nonfinite_leaves(params)
    return f"{path}: non-finite values in {_names(bad)}" if bad else None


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
    policy_problem = _policy_problem(out / "policy.msgpack", template.params.policy)
    try:
        state = _read_state(ckpt, template, disk)
    except RunError as e:
        kept = policy_problem or "policy.msgpack, the finished run's policy, is valid and kept"
        raise RunError(f"{e}; nothing was written ({kept})") from None
    lines = read_log_lines(log_path) if log_path.exists() else []
    # Drop log lines of a chunk that was logged but whose checkpoint was not written.
    done_steps = int(state.env_steps)
    lines = [x for x in lines if x["env_steps"] <= done_steps]
    return disk, state, lines, policy_problem


def _write_policy(path: Path, state) -> None:
    """Write ``state``'s policy parameters, refusing a non-finite one."""
    bad = nonfinite_leaves(state.params.policy)
    if bad:
        raise DivergedError(f"{path}: not written: non-finite values in {_names(bad)}")
    atomic_write_bytes(path, serialization.to_bytes(state.params.policy))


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
        cfg, state, lines, policy_problem = _open_resume(cfg, out)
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
        atomic_write_text(cfg_path, json.dumps(config_to_dict(cfg), indent=2))
        if cfg.env.cell is not None:
            save_cell(cfg.env.cell, out)
        atomic_write_text(log_path, "")
        env, fns, run_chunk = build(cfg)
        state = fns.init(jax.random.PRNGKey(cfg.seed))
    per_chunk = cfg.sac.num_envs * cfg.sac.chunk_steps
    total_chunks = cfg.sac.num_chunks
    done_chunks = int(np.asarray(state.env_steps)) // per_chunk
    if resume:
        if done_chunks >= total_chunks and policy_problem is None:
            if log:
                log(
                    f"{out}: the run is finished ({done_chunks * per_chunk} env steps): "
                    "nothing to resume; its files are left as they are"
                )
            return dict(lines[-1]) if lines else {}
        atomic_write_text(log_path, "".join(json.dumps(x) + "\n" for x in lines))
    if len(jax.devices()) > 1:
        from squeeze_jax.core.sharding import shard_training_state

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
            bad = _learned_nonfinite(new)
            if bad:
                kept = (
                    f"{ckpt} is kept at env step {i * per_chunk}"
                    if ckpt.exists()
                    else "no checkpoint was written"
                )
                raise DivergedError(
                    f"{out}: chunk {i + 1} of {total_chunks} (env steps {i * per_chunk} to "
                    f"{(i + 1) * per_chunk}) left non-finite values in {_names(bad)}: training "
                    f"diverged (a lower learning rate may help); nothing of this chunk was "
                    f"written, {kept}"
                )
            state = new
            last = _chunk_line(jax.device_get(m), time.perf_counter() - t0)
            with open(log_path, "a") as f:
                f.write(json.dumps(last) + "\n")
                f.flush()
                os.fsync(f.fileno())
            atomic_write_bytes(ckpt, serialization.to_bytes(state))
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
    _write_policy(pol_path, state)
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


# --------------------------------------------------------------------------- policies


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A trained policy. ``act(obs, key, deterministic=False)`` is pure and jittable."""

    config: RunConfig
    params: Any
    networks: Any

    @property
    def estimator(self) -> str:
        return self.config.env.estimator

    def logits(self, obs):
        return self.networks.policy_apply(self.params, obs)

    def act(self, obs, key, deterministic: bool = False, *, with_valid: bool = False):
        """Action(s) int32 (...,) for observations ``obs`` (..., obs_dim): a sample of the
        policy, or its argmax if ``deterministic``.

        Eagerly, ``obs`` of the wrong trailing size or holding NaN/inf raises a
        ``ValueError`` naming ``obs``. Under ``jit`` a non-finite observation (or one so
        large that the logits overflow) gives the stop action (``env.STOP``: a policy never
        moves the arm on garbage) and, with ``with_valid=True``, ``(action, valid)`` with
        ``valid`` (...,) False there.
        """
        from squeeze_jax.core.checks import check_finite, check_shape, finite_p
        from squeeze_jax.rl.env import STOP

        obs = check_shape("obs", obs, (self.networks.obs_dim,))
        check_finite("obs", obs)
        ok = jnp.asarray(finite_p(obs, 1))
        logits = self.logits(jnp.where(ok[..., None], obs, jnp.zeros((), obs.dtype)))
        valid = ok & jnp.asarray(finite_p(logits, 1))
        a = sac.select_action(logits, key, deterministic)
        a = jnp.where(valid, a, jnp.asarray(STOP, a.dtype))
        return (a, valid) if with_valid else a


def load_policy(path) -> Policy:
    """Load ``models/<run>`` (its config.json and policy.msgpack) as a ``Policy``."""
    path = Path(path)
    cfg_path, pol_path = path / "config.json", path / "policy.msgpack"
    for p in (cfg_path, pol_path):
        if not p.exists():
            raise FileNotFoundError(f"load_policy: {p} is missing")
    cfg = read_config(cfg_path)
    if cfg.env.cell is not None and (path / "cell.yaml").exists():
        cfg = dataclasses.replace(
            cfg, env=dataclasses.replace(cfg.env, cell=str(path / "cell.yaml"))
        )
    obs_dim = 13 if cfg.env.include_step else 12
    from squeeze_jax.rl.env import NUM_ACTIONS

    nets = sac.make_networks(obs_dim, NUM_ACTIONS, cfg.sac.hidden)
    # The parameters' structure and shapes only (eval_shape: no initialisation is run).
    template = jax.eval_shape(nets.init, jax.random.PRNGKey(0)).policy
    try:
        params = serialization.from_bytes(template, pol_path.read_bytes())
        got = jax.tree_util.tree_map(lambda x: tuple(np.shape(x)), params)
        want = jax.tree_util.tree_map(lambda x: tuple(x.shape), template)
        if got != want:
            raise ValueError(f"parameter shapes {got} where the config gives {want}")
        params = jax.tree_util.tree_map(lambda x, t: jnp.asarray(x, t.dtype), params, template)
    except Exception as e:  # msgpack / structure / shape errors
        raise ValueError(
            f"load_policy: {pol_path} is corrupted or does not match "
            f"the config ({type(e).__name__}: {e})"
        ) from e
    bad = nonfinite_leaves(params)
    if bad:
        raise ValueError(f"load_policy: {pol_path} holds non-finite parameters ({_names(bad)})")
    return Policy(cfg, params, nets)
