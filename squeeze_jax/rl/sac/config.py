"""SAC-Discrete hyper-parameters: ``SACConfig``, its defaults (the paper's authors') and checks."""

from __future__ import annotations

import dataclasses
import math
import numbers

__all__ = ["SACConfig"]


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of SAC-Discrete. Defaults follow the paper's authors where known.

    Attributes:
      total_env_steps: environment transitions over all envs (paper: 20 000). Training runs
        whole chunks, ``num_chunks = ceil(total / (num_envs * chunk_steps))``, so it may run
        up to one chunk more than this; ``TrainingState.env_steps`` holds the exact count.
      num_envs: parallel environments (vmapped).
      chunk_steps: vectorised env steps per ``run_chunk`` call (one ``lax.scan``).
      learning_starts: env transitions (over all envs) acted uniformly at random before the
        policy acts and before any gradient update.
      update_every: do gradient updates on every ``update_every``-th vectorised step.
      updates_per_step: gradient updates each time updates are done. The replay ratio is
        ``updates_per_step * batch_size / (update_every * num_envs)`` samples per transition.
      batch_size, buffer_size: replay minibatch and capacity (paper: 128, 100 000).
      hidden: MLP hidden sizes of the policy and of each critic (paper: (256, 256)).
      actor_lr, critic_lr, alpha_lr: Adam learning rates (paper: 5e-4 each).
      gamma: discount, in (0, 1] (paper: 0.99).
      tau: Polyak rate of the target critics, in (0, 1] (paper: 0.01).
      critic_grad_clip: global-norm clip of the critic gradient (paper: 1.0); None disables.
      autotune_alpha: learn ``log alpha`` by the temperature loss (eq. 11); if False, alpha
        stays at ``init_alpha``.
      init_alpha: initial (or fixed) temperature, > 0.
      target_entropy: entropy target in nats. None (default) means
        ``target_entropy_scale * log(num_actions)``. The paper's authors use ``-13.0``
        (the continuous-SAC heuristic ``-dim(A)``); a categorical policy's entropy is never
        negative, so that target is unreachable, the temperature gradient never changes sign
        and alpha decays geometrically towards 0 at a pace set by ``alpha_lr``: an implicit
        annealing schedule. Pass ``target_entropy=-13.0`` to reproduce it.
      target_entropy_scale: fraction of the maximum entropy ``log(num_actions)`` used when
        ``target_entropy`` is None. Default 0.5, i.e. 1.28 nats for 13 actions, the entropy of
        a policy spread over about ``13 ** 0.5 = 3.6`` actions. Christodoulou's 0.98 keeps the
        policy almost uniform (2.51 of the 2.56 nats possible for 13 actions: an agent that
        must commit to a few useful pose moves and to "stop" would hardly ever act
        decisively), and is known to be too high in practice (CleanRL's Atari default is 0.89;
        Xu et al. 2021 anneal it down). 0.5 keeps exploration bounded away from greedy
        while letting the policy concentrate on a handful of actions.
    """

    total_env_steps: int = 20_000
    num_envs: int = 8
    chunk_steps: int = 250
    learning_starts: int = 1_000
    update_every: int = 1
    updates_per_step: int = 1
    batch_size: int = 128
    buffer_size: int = 100_000
    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 5e-4
    critic_lr: float = 5e-4
    alpha_lr: float = 5e-4
    gamma: float = 0.99
    tau: float = 0.01
    critic_grad_clip: float | None = 1.0
    autotune_alpha: bool = True
    init_alpha: float = 0.2
    target_entropy: float | None = None
    target_entropy_scale: float = 0.5

    def __post_init__(self):
        if isinstance(self.hidden, list):  # keep the config hashable
            object.__setattr__(self, "hidden", tuple(self.hidden))

    @property
    def steps_per_chunk(self) -> int:
        """Environment transitions per chunk (over all envs)."""
        return self.num_envs * self.chunk_steps

    @property
    def num_chunks(self) -> int:
        """Chunks run by ``train``: ``ceil(total_env_steps / steps_per_chunk)``."""
        return -(-self.total_env_steps // self.steps_per_chunk)

    def resolved_target_entropy(self, num_actions: int) -> float:
        """The entropy target in nats for ``num_actions`` actions."""
        if self.target_entropy is not None:
            return float(self.target_entropy)
        return float(self.target_entropy_scale * math.log(num_actions))

    def validate(self) -> SACConfig:
        """Raise ``ValueError`` naming the first invalid field; return ``self`` if all valid."""
        ints = (
            "total_env_steps",
            "num_envs",
            "chunk_steps",
            "learning_starts",
            "update_every",
            "updates_per_step",
            "batch_size",
            "buffer_size",
        )
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        for name in ints:
            v = getattr(self, name)
            if name == "learning_starts":
                if v < 0:
                    raise ValueError(f"learning_starts must be >= 0, got {v}")
            elif v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})"
            )
        if self.num_envs > self.buffer_size:
            raise ValueError(
                f"num_envs ({self.num_envs}) must not exceed buffer_size ({self.buffer_size}): "
                "one vectorised step adds num_envs transitions"
            )
        if not isinstance(self.hidden, tuple) or not all(
            isinstance(h, numbers.Integral) and not isinstance(h, bool) and h >= 1
            for h in self.hidden
        ):
            raise ValueError(f"hidden must be a tuple of positive ints, got {self.hidden!r}")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            v = getattr(self, name)
            if not _finite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not _finite(self.gamma) or not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not _finite(self.tau) or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if self.critic_grad_clip is not None and (
            not _finite(self.critic_grad_clip) or self.critic_grad_clip <= 0
        ):
            raise ValueError(
                f"critic_grad_clip must be None or a finite number > 0, "
                f"got {self.critic_grad_clip!r}"
            )
        if self.target_entropy is not None and not _finite(self.target_entropy):
            raise ValueError(f"target_entropy must be None or finite, got {self.target_entropy!r}")
        if not _finite(self.target_entropy_scale) or not 0.0 < self.target_entropy_scale <= 1.0:
            raise ValueError(
                f"target_entropy_scale must be in (0, 1] (a fraction of log(num_actions)), "
                f"got {self.target_entropy_scale!r}"
            )
        return self


def _finite(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)
