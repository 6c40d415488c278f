"""Greedy next-best-view selection with exchange passes, on the normal matrix.

Given each candidate image's information block ``A_k`` (12x12, ``planning.information``)
and the prior ``H0``, the plan is the set of n candidates whose summed information gives
the smallest camera covariance ``C = [(H0 + sum A_k)^-1]_camera``:

- ``"logdet"`` (default): ``log det C``, D-optimality on the camera block (the volume of
  its error ellipsoid; it does not depend on the units of position and angle);
- ``"trace"``: ``trace C_position`` (m^2), A-optimality on the camera's position.

Greedy: step j adds the candidate that lowers the criterion most given the j - 1 already
chosen (Yang, Rebello & Waslander 2023 pick the next view by the same information gain).
Each step scores every candidate at once: the update ``H + A_k`` has rank up to 2N (N
target points), and with 12 unknowns a batched 12x12 inverse of the sum is cheaper than
the Woodbury form of a rank-2N update. Then ``rounds`` exchange passes (Fedorov's
exchange): each chosen pose in turn is removed and the best candidate, itself included,
put back, which undoes the greedy's early choices made with too little information. The
criterion never rises along the way. Jittable, ``n`` and ``rounds`` static.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from squeeze_jax.calibration.planning.information import camera_covariance

__all__ = ["CRITERIA", "Selection", "criterion_of", "select_unchecked"]

CRITERIA = ("logdet", "trace")


class Selection(NamedTuple):
    index: jnp.ndarray  # (n,) chosen candidates, in the order chosen
    H: jnp.ndarray  # (12, 12) prior + their information
    greedy_score: jnp.ndarray  # (n,) the criterion after each greedy step
    score: jnp.ndarray  # () the criterion after the exchange passes


def criterion_of(C, criterion: str):
    """The criterion (...,) of camera covariances C (..., 6, 6)."""
    if criterion == "logdet":
        sign, logdet = jnp.linalg.slogdet(C)
        return jnp.where(sign > 0, logdet, jnp.inf)
    if criterion == "trace":
        return jnp.trace(C[..., :3, :3], axis1=-2, axis2=-1)
    raise ValueError(f"criterion: one of {CRITERIA}, got {criterion!r}")


def _scores(H, A, allowed, criterion):
    s = criterion_of(camera_covariance(H[None] + A), criterion)
    return jnp.where(allowed & jnp.isfinite(s), s, jnp.inf)


def select_unchecked(A, valid, H0, n: int, criterion: str = "logdet", rounds: int = 2):
    """Choose ``n`` of the candidates ``A`` (S, 12, 12) where ``valid`` (S,); see the module.

    ``valid`` must hold at least n candidates (the caller checks; otherwise an invalid
    candidate would be chosen with an infinite score)."""
    S = A.shape[0]

    def greedy_step(carry, _):
        H, taken = carry
        s = _scores(H, A, valid & ~taken, criterion)
        k = jnp.argmin(s)
        return (H + A[k], taken.at[k].set(True)), (k, s[k])

    taken0 = jnp.zeros(S, bool)
    (H, taken), (index, greedy_score) = jax.lax.scan(greedy_step, (H0, taken0), None, length=n)

    def exchange(j, carry):
        H, taken, index = carry
        i = j % n
        k_old = index[i]
        H_minus = H - A[k_old]
        free = taken.at[k_old].set(False)
        s = _scores(H_minus, A, valid & ~free, criterion)
        k = jnp.argmin(s)
        return H_minus + A[k], free.at[k].set(True), index.at[i].set(k)

    _, _, index = jax.lax.fori_loop(0, n * rounds, exchange, (H, taken, index))
    H = H0 + jnp.sum(A[index], 0)  # summed afresh: no drift from the add-and-remove passes
    score = criterion_of(camera_covariance(H), criterion)
    return Selection(index, H, greedy_score, score)
