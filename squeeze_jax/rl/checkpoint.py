"""A training run's checkpoint.msgpack and policy.msgpack, restored and checked.

``restore`` reads a flax-msgpack file into a configuration's structure, shapes and dtypes (a
file of another configuration is a ``RunError``); ``read_state`` checks a checkpoint's
values (finite, a whole number of chunks); ``policy_problem`` says why a policy file is not
valid; ``write_policy`` writes only a finite policy (``DivergedError`` otherwise).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from flax import serialization

from squeeze_jax.core.io import write_bytes
from squeeze_jax.rl.run_config import RunConfig, RunError

__all__ = [
    "DivergedError",
    "nonfinite_leaves",
    "learned_nonfinite",
    "leaf_list",
    "restore",
    "read_state",
    "policy_problem",
    "write_policy",
]


class DivergedError(FloatingPointError):
    """Training produced non-finite parameters or optimiser state (nothing of it was saved)."""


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


def learned_nonfinite(state) -> list[str]:
    """Non-finite leaves of a TrainingState's parameters, optimiser states and log alpha."""
    return nonfinite_leaves({k: getattr(state, k) for k in _LEARNED})


def leaf_list(bad: list[str], n: int = 3) -> str:
    """The first ``n`` of the dotted leaf names ``bad``, and how many more."""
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


def read_state(path: Path, template, cfg: RunConfig):
    """The validated TrainingState of a checkpoint (``RunError`` naming the file)."""
    if not path.is_file():
        raise RunError(f"{path}: not a regular file")
    state = restore(template, path.read_bytes(), str(path))
    bad = learned_nonfinite(state)
    if bad:
        raise RunError(f"{path}: non-finite values in {leaf_list(bad)} (a diverged run's state)")
    per_chunk, total = cfg.sac.steps_per_chunk, cfg.sac.num_chunks
    steps = int(state.env_steps)
    if steps < 0 or steps % per_chunk or steps > total * per_chunk:
        raise RunError(
            f"{path}: env_steps {steps} is not a whole number of chunks of {per_chunk} "
            f"steps up to {total * per_chunk}, as config.json gives"
        )
    return state


def policy_problem(path: Path, template) -> str | None:
    """Why ``policy.msgpack`` at ``path`` is not a valid policy of ``template``'s shapes
    (``None`` if it is: readable, matching and finite)."""
    if not path.is_file():
        return f"{path.name} is missing: the run has not finished"
    try:
        params = restore(template, path.read_bytes(), str(path))
    except RunError as e:
        return str(e)
    bad = nonfinite_leaves(params)
    return f"{path}: non-finite values in {leaf_list(bad)}" if bad else None


def write_policy(path: Path, state) -> None:
    """Write ``state``'s policy parameters, refusing a non-finite one."""
    bad = nonfinite_leaves(state.params.policy)
    if bad:
        raise DivergedError(f"{path}: not written: non-finite values in {leaf_list(bad)}")
    write_bytes(path, serialization.to_bytes(state.params.policy))
