"""SAC-Discrete (Christodoulou 2019) in pure JAX: networks, losses, replay and training loop.

The paper trains SAC-Discrete with 13 discrete pose-tuning actions on a 13-D state::

    from squeeze_jax.rl import sac
    config = sac.SACConfig(total_env_steps=20_000)
    fns = sac.make_train(config, env)
    state, metrics = jax.jit(fns.train)(jax.random.PRNGKey(0))   # or jax.vmap over keys
    action = fns.act(state.params.policy, obs, key, deterministic=True)
"""

from squeeze_jax.rl.sac import losses, networks, replay
from squeeze_jax.rl.sac.config import SACConfig
from squeeze_jax.rl.sac.losses import (
    critic_loss,
    critic_target,
    entropy,
    policy_loss,
    polyak_update,
    soft_state_value,
    temperature_loss,
)
from squeeze_jax.rl.sac.networks import NetworkParams, SACNetworks, make_networks, select_action
from squeeze_jax.rl.sac.replay import ReplayBuffer, Transition
from squeeze_jax.rl.sac.train import (
    METRIC_KEYS,
    SACParams,
    SACTrain,
    TrainingState,
    make_train,
)

__all__ = [
    "losses",
    "networks",
    "replay",
    "critic_loss",
    "critic_target",
    "entropy",
    "policy_loss",
    "polyak_update",
    "soft_state_value",
    "temperature_loss",
    "NetworkParams",
    "SACNetworks",
    "make_networks",
    "select_action",
    "ReplayBuffer",
    "Transition",
    "METRIC_KEYS",
    "SACConfig",
    "SACParams",
    "SACTrain",
    "TrainingState",
    "make_train",
]
