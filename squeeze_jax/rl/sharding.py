"""Spread the environment batch over all devices (GPUs, hosts, or forced CPU devices).

The training state is placed so that every per-environment array (the env states, the last
observations, the per-env episode accumulators) is split along its leading ``num_envs`` axis
over a 1-D device mesh named ``"envs"``, and everything else (network parameters, optimizer
states, the replay buffer) is replicated. ``jax.jit`` then partitions ``vmap(env.step)``
across devices automatically (GSPMD); the same code runs on one CPU, several GPUs or, with
``XLA_FLAGS=--xla_force_host_platform_device_count=2``, two CPU devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["env_mesh", "shard_training_state", "ENV_AXIS"]

ENV_AXIS = "envs"


def env_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all) with the axis name ``"envs"``."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devices), (ENV_AXIS,))


def shard_training_state(state, num_envs: int, mesh: Mesh | None = None):
    """Place a SAC ``TrainingState``: env-batched fields split over ``mesh``, rest replicated."""
    mesh = mesh or env_mesh()
    n_dev = mesh.devices.size
    if num_envs % n_dev:
        raise ValueError(f"num_envs: {num_envs} is not divisible by the {n_dev} devices")
    split = NamedSharding(mesh, PartitionSpec(ENV_AXIS))
    replicated = NamedSharding(mesh, PartitionSpec())

    def put_split(tree):
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, split), tree)

    state = jax.tree_util.tree_map(lambda x: jax.device_put(x, replicated), state)
    return state.replace(
        env_state=put_split(state.env_state),
        obs=put_split(state.obs),
        episode_return=put_split(state.episode_return),
        episode_length=put_split(state.episode_length),
    )
