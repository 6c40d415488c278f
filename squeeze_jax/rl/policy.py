"""A trained policy: ``Policy`` (pure, jittable ``act``) and ``load_policy`` of a run folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from squeeze_jax.rl import sac
from squeeze_jax.rl.checkpoint import leaf_list, nonfinite_leaves
from squeeze_jax.rl.run_config import RunConfig, read_config

__all__ = ["Policy", "load_policy"]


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
        raise ValueError(f"load_policy: {pol_path} holds non-finite parameters ({leaf_list(bad)})")
    return Policy(cfg, params, nets)
