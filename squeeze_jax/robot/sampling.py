"""Initial end-effector poses in the paper's ranges (paper IV-A, DESIGN §4), with rejection.

A candidate pose6 ``[x, y, z, rx, ry, rz]`` is drawn uniformly in the box, solved by IK
from the home configuration, and kept only if IK converged and the configuration is valid
(joint limits, no collision, gripper in the camera image). Rejected candidates are redrawn
inside a ``lax.while_loop``, so the kept poses are uniform over the valid part of the box.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_int, check_real
from squeeze_jax.robot import kinematics, validity
from squeeze_jax.robot.scene import Scene

__all__ = [
    "PoseRanges",
    "PAPER_RANGES",
    "check_ranges",
    "sample_pose6",
    "InitialPoses",
    "sample_initial",
    "collect_valid",
]


class PoseRanges(NamedTuple):
    """Uniform box for pose6 ``[x, y, z, rx, ry, rz]`` in R (metres, radians)."""

    low: tuple[float, ...]
    high: tuple[float, ...]


_D = np.pi / 180.0
PAPER_RANGES = PoseRanges(
    low=(0.2, -0.2, 0.2, -20 * _D, 160 * _D, -20 * _D),
    high=(0.3, 0.2, 0.3, 20 * _D, 200 * _D, 20 * _D),
)


def sample_pose6(key, shape=(), ranges: PoseRanges = PAPER_RANGES, dtype=jnp.float32):
    """Uniform pose6 samples of shape ``shape + (6,)`` inside ``ranges``."""
    lo = jnp.asarray(ranges.low, dtype)
    hi = jnp.asarray(ranges.high, dtype)
    return jax.random.uniform(key, tuple(shape) + (6,), dtype, lo, hi)


class InitialPoses(NamedTuple):
    q: jnp.ndarray  # (n, 6) joints
    T_R_E: jnp.ndarray  # (n, 4, 4) tool pose reached (IK solution)
    pose6: jnp.ndarray  # (n, 6) commanded pose6 (the sampled target)
    ok: jnp.ndarray  # (n,) a valid sample was found within max_tries
    tries: jnp.ndarray  # (n,) candidates drawn (1 = first one accepted)


def sample_one(scene, key, ranges, max_tries, ik_iters, clearance_m, margin_px):
    q_home = scene.q_home

    def draw(k):
        p = sample_pose6(k, (), ranges, scene.q_low.dtype)
        T = se3.from_pose6_unchecked(p)
        res = kinematics.ik_unchecked(scene, q_home, T, ik_iters)
        v = validity.validity_unchecked(scene, res.q, clearance_m, margin_px)
        return p, res.q, kinematics.fk_unchecked(scene, res.q), res.ok & v.valid

    def cond(c):
        return (~c[4]) & (c[5] < max_tries)

    def body(c):
        key, *_, n = c
        key, sub = jax.random.split(key)
        p, q, T, ok = draw(sub)
        return key, p, q, T, ok, n + 1

    z6 = jnp.zeros(6, scene.q_low.dtype)
    init = (
        key,
        z6,
        q_home,
        kinematics.fk_unchecked(scene, q_home),
        jnp.array(False),
        jnp.array(0, jnp.int32),
    )
    _, p, q, T, ok, n = jax.lax.while_loop(cond, body, init)
    return InitialPoses(q, T, p, ok, n)


def check_ranges(ranges) -> PoseRanges:
    """``ranges`` as a ``PoseRanges`` of Python floats (hashable: a static argument), or a
    ``ValueError`` saying what is wrong with it."""
    try:
        lo = np.asarray(ranges.low, dtype=float)
        hi = np.asarray(ranges.high, dtype=float)
    except (AttributeError, TypeError, ValueError) as e:
        raise ValueError("ranges: need a PoseRanges of 6 lows and 6 highs") from e
    if lo.shape != (6,) or hi.shape != (6,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise ValueError("ranges: need 6 finite lows and 6 finite highs")
    if np.any(hi < lo):
        raise ValueError("ranges: need 6 lows <= 6 highs")
    return PoseRanges(tuple(float(v) for v in lo), tuple(float(v) for v in hi))


def sample_initial(
    scene: Scene,
    key,
    n: int,
    *,
    ranges: PoseRanges = PAPER_RANGES,
    max_tries: int = 64,
    ik_iters: int = 30,
    clearance_m: float = 0.0,
    margin_px: float = 10.0,
) -> InitialPoses:
    """Draw ``n`` valid initial configurations (jittable with ``n`` static).

    The rejected fraction is ``1 - n / tries.sum()``; ``ok`` is False where no valid pose
    was found within ``max_tries`` candidates (then ``q`` is the last candidate, finite and
    within the limits). ``ok`` is the AND of IK's flag (converged, within the limits, a
    finite rigid target) and ``validity`` (limits, no collision, in view) at ``q``.
    Arguments are static and checked at once (``ValueError`` naming the argument).
    """
    n = check_int("n", n, minimum=1)
    max_tries = check_int("max_tries", max_tries, minimum=1)
    ik_iters = check_int("ik_iters", ik_iters, minimum=1)
    clearance_m = check_real("clearance_m", clearance_m)
    margin_px = check_real("margin_px", margin_px)
    ranges = check_ranges(ranges)
    keys = jax.random.split(key, n)
    one = lambda k: sample_one(  # noqa: E731
        scene, k, ranges, max_tries, ik_iters, clearance_m, margin_px
    )
    return jax.vmap(one)(keys)


def collect_valid(
    sample_block, key_seed: int, n: int, n_joints: int, *, max_blocks=10000, who="sample"
):
    """The first ``n`` valid samples of blocks drawn by ``sample_block(key) -> InitialPoses``
    (a jitted ``sample_initial``), block ``b`` from ``fold_in(PRNGKey(key_seed), b)``, so the
    first poses do not depend on ``n``; samples with ``ok`` False are dropped.

    Returns q (n, n_joints) and pose6 (n, 6), float64. Raises ``RuntimeError`` (naming
    ``who``) when ``max_blocks`` blocks hold fewer than ``n`` valid samples.
    """
    key = jax.random.PRNGKey(int(key_seed))
    qs, ps, have, b = [np.zeros((0, n_joints))], [np.zeros((0, 6))], 0, 0
    while have < n:
        if b >= max_blocks:
            raise RuntimeError(f"{who}: fewer than {n} valid poses in {b} blocks")
        s = sample_block(jax.random.fold_in(key, b))
        ok = np.asarray(s.ok)
        qs.append(np.asarray(s.q, np.float64)[ok])
        ps.append(np.asarray(s.pose6, np.float64)[ok])
        have += int(ok.sum())
        b += 1
    return np.concatenate(qs)[:n], np.concatenate(ps)[:n]
