"""rl: the pose-tuning MDP, SAC-Discrete and training runs on disk.

``env`` (the MDP: ``make_env(EnvConfig(...))``), ``reward`` (Eq. 2-3 and the log-ratio
reward), ``sac/`` (networks, losses, replay, the jitted training loop), ``sharding`` (the env
batch over devices), ``run_config`` / ``run_log`` / ``checkpoint`` (a run folder's
config.json, log.jsonl and msgpack files), ``runner`` (``run``: train or resume a run
folder), ``policy`` (``load_policy``), ``recipes`` (train.py's presets) and ``gym`` (the
Gymnasium adapters; imported on its own: ``from squeeze_jax.rl.gym import SqueezeEnv``)::

    from squeeze_jax import rl
    cfg = rl.RunConfig(rl.EnvConfig(estimator="marker"), rl.sac.SACConfig(total_env_steps=2000))
    rl.run(cfg, "runs/marker")
    policy = rl.load_policy("runs/marker")
"""

from squeeze_jax.rl import sac
from squeeze_jax.rl.checkpoint import DivergedError, nonfinite_leaves, restore
from squeeze_jax.rl.env import (
    NUM_ACTIONS,
    STOP,
    WORKSPACE_POINTS_R,
    Env,
    EnvConfig,
    EnvState,
    Move,
    continuous_rpy,
    make_env,
)
from squeeze_jax.rl.policy import Policy, load_policy
from squeeze_jax.rl.recipes import PRESETS, cell_settings, estimator_params
from squeeze_jax.rl.reward import log_ratio_reward
from squeeze_jax.rl.run_config import (
    FORMAT_VERSION,
    RunConfig,
    RunError,
    config_diff,
    config_from_dict,
    config_to_dict,
    read_config,
    save_cell,
)
from squeeze_jax.rl.run_log import (
    chunk_line,
    ema_curve,
    plot_reward_curve,
    read_log,
    read_log_lines,
)
from squeeze_jax.rl.runner import build, run
from squeeze_jax.rl.sharding import env_mesh, shard_training_state

__all__ = [
    "sac",
    "Env",
    "EnvConfig",
    "EnvState",
    "Move",
    "make_env",
    "NUM_ACTIONS",
    "STOP",
    "WORKSPACE_POINTS_R",
    "continuous_rpy",
    "log_ratio_reward",
    "env_mesh",
    "shard_training_state",
    "FORMAT_VERSION",
    "RunConfig",
    "RunError",
    "DivergedError",
    "config_to_dict",
    "config_from_dict",
    "read_config",
    "config_diff",
    "save_cell",
    "chunk_line",
    "ema_curve",
    "read_log",
    "read_log_lines",
    "plot_reward_curve",
    "nonfinite_leaves",
    "restore",
    "build",
    "run",
    "Policy",
    "load_policy",
    "PRESETS",
    "estimator_params",
    "cell_settings",
]
