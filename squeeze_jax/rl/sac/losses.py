"""SAC-Discrete losses as small pure functions (Christodoulou 2019, arXiv:1910.07207).

Shapes: ``B`` is the batch, ``A`` the number of actions, and critic arrays carry a leading
axis of size 2 (the twin critics, see :mod:`squeeze_jax.rl.sac.networks`). ``logits`` are the
policy's unnormalised log-probabilities; every ``log pi`` is ``jax.nn.log_softmax(logits)``,
which is finite even where ``pi`` underflows to 0 (so ``pi * log pi`` is 0, never NaN).

In the discrete setting the expectations over actions that continuous SAC estimates with a
sampled (reparameterised) action are computed exactly, as a sum over the ``A`` actions
(Christodoulou 2019, Sec. 3, changes (ii)-(iv)). Equation numbers below refer to that
paper's Sec. 3 (discrete versions): soft state value eq. (10), temperature objective eq. (11),
policy objective eq. (12); the critic objective is SAC's ``J_Q`` (Haarnoja et al. 2018,
repeated in Christodoulou 2019, Sec. 2) evaluated with eq. (10).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "entropy",
    "soft_state_value",
    "critic_target",
    "critic_loss",
    "policy_loss",
    "temperature_loss",
    "polyak_update",
]


def entropy(logits):
    """Entropy ``H(pi(.|s)) = -sum_a pi(a|s) log pi(a|s)`` of a categorical, shape ``(...)``."""
    log_pi = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(log_pi) * log_pi, axis=-1)


def soft_state_value(logits, q_values, alpha):
    """Soft state value ``V(s) = pi(s)^T [Q(s) - alpha log pi(s)]``; Christodoulou 2019, eq. (10).

    Args:
      logits: policy logits at ``s``, ``(..., A)``.
      q_values: ``Q(s, .)`` for all actions, ``(..., A)`` (for the target: the element-wise
        minimum of the two target critics).
      alpha: temperature, scalar.
    Returns:
      ``V(s)``, shape ``(...)``.
    """
    log_pi = jax.nn.log_softmax(logits, axis=-1)
    return jnp.sum(jnp.exp(log_pi) * (q_values - alpha * log_pi), axis=-1)


def critic_target(reward, terminated, next_logits, next_q_target, alpha, gamma):
    """Soft TD target ``y = r + gamma (1 - terminated) V_targ(s')`` (gradient stopped).

    ``V_targ(s') = sum_a' pi(a'|s') [min_j Q_targ_j(s', a') - alpha log pi(a'|s')]`` is
    eq. (10) of Christodoulou 2019 with the clipped double-Q minimum over the two target
    critics (Sec. 3 / Fujimoto et al. 2018). ``terminated`` masks the bootstrap only at a true
    terminal state; a time-limit truncation must pass ``terminated = False`` so the target
    still bootstraps from ``s'``.

    Args:
      reward: ``(B,)``.
      terminated: ``(B,)`` bool or {0, 1} float.
      next_logits: policy logits at ``s'``, ``(B, A)``.
      next_q_target: target critics at ``s'``, ``(2, B, A)``.
      alpha: temperature, scalar.
      gamma: discount, scalar.
    Returns:
      ``y``, ``(B,)``, with ``jax.lax.stop_gradient`` applied.
    """
    q_min = jnp.min(next_q_target, axis=0)
    v_next = soft_state_value(next_logits, q_min, alpha)
    not_done = 1.0 - jnp.asarray(terminated, v_next.dtype)
    return jax.lax.stop_gradient(reward + gamma * not_done * v_next)


def critic_loss(q_values, actions, target):
    """Soft Bellman residual ``J_Q`` of SAC (Haarnoja et al. 2018; Christodoulou 2019, Sec. 2).

    ``loss = mean_{j, b} 0.5 (Q_j(s_b, a_b) - y_b)^2``: half the squared error, averaged over
    the batch *and* over the two critics (so it equals the mean of the two critics' losses,
    each of which is half an MSE). ``target`` is treated as a constant (gradient stopped).

    Args:
      q_values: online critics at ``s``, ``(2, B, A)``.
      actions: int actions taken, ``(B,)``.
      target: ``y`` from :func:`critic_target`, ``(B,)``.
    Returns:
      scalar loss.
    """
    q_taken = jnp.take_along_axis(q_values, actions[None, :, None].astype(jnp.int32), axis=-1)
    td = q_taken[..., 0] - jax.lax.stop_gradient(target)[None]
    return jnp.mean(0.5 * jnp.square(td))


def policy_loss(logits, q_values, alpha):
    """Policy objective ``J_pi = mean_s pi(s)^T [alpha log pi(s) - min_j Q_j(s)]``; eq. (12).

    The expectation over actions is the exact sum over the ``A`` actions (no
    reparameterisation, Christodoulou 2019, Sec. 3). ``q_values`` and ``alpha`` are constants
    here (gradient stopped); only ``logits`` carry gradient. Minimising it moves ``pi``
    towards ``softmax(min_j Q_j / alpha)``.

    Args:
      logits: ``(B, A)``.
      q_values: online critics at the same states, ``(2, B, A)``.
      alpha: temperature, scalar.
    Returns:
      scalar loss.
    """
    q_min = jax.lax.stop_gradient(jnp.min(q_values, axis=0))
    alpha = jax.lax.stop_gradient(alpha)
    log_pi = jax.nn.log_softmax(logits, axis=-1)
    return jnp.mean(jnp.sum(jnp.exp(log_pi) * (alpha * log_pi - q_min), axis=-1))


def temperature_loss(log_alpha, logits, target_entropy):
    """Temperature objective of Christodoulou 2019, eq. (11), in the ``log alpha`` form.

    Eq. (11) reads ``J(alpha) = pi(s)^T [-alpha (log pi(s) + H_target)]``, i.e.
    ``alpha (H(pi(.|s)) - H_target)``. We optimise ``log_alpha`` (so ``alpha = exp(log_alpha)``
    stays positive) and use the common variant with ``log_alpha`` in place of ``alpha``::

        loss = -mean_s log_alpha * stop_grad(sum_a pi(a|s) (log pi(a|s) + H_target))
             =  mean_s log_alpha * stop_grad(H(pi(.|s)) - H_target)

    Sign convention: ``d loss / d log_alpha = mean H - H_target``. Gradient *descent* thus
    lowers ``alpha`` while the policy's entropy is above the target and raises it while the
    entropy is below. The gradient differs from eq. (11)'s by the positive factor ``alpha``
    only, so both have the same fixed point (mean entropy = ``H_target``). ``logits`` carry no
    gradient here.

    Args:
      log_alpha: scalar.
      logits: ``(B, A)``.
      target_entropy: scalar ``H_target`` in nats (at most ``log A`` to be reachable).
    Returns:
      scalar loss.
    """
    log_pi = jax.nn.log_softmax(logits, axis=-1)
    neg_entropy_gap = jnp.sum(jnp.exp(log_pi) * (log_pi + target_entropy), axis=-1)
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(neg_entropy_gap))


def polyak_update(target_params, online_params, tau):
    """Soft target update ``theta_targ <- tau theta + (1 - tau) theta_targ`` (leaf-wise)."""
    return jax.tree_util.tree_map(
        lambda t, o: (1.0 - tau) * t + tau * o, target_params, online_params
    )
