"""Poses and labels of the dataset's frames: valid joint configurations of the shipped
scene (``sample_poses``) and their float64 keypoint labels (``keypoint_labels``: pose,
pixels, depths, in-image flags).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.perception.dataset.config import DATA_RANGES
from squeeze_jax.robot import camera, kinematics, sampling
from squeeze_jax.robot.sampling import PoseRanges
from squeeze_jax.robot.scene import load_scene

__all__ = ["keypoint_labels", "sample_poses", "scene32"]

_CACHE: dict = {}


def scene32():
    """The shipped scene in float32 (loaded once per process)."""
    if "scene" not in _CACHE:
        _CACHE["scene"] = load_scene()
    return _CACHE["scene"]


def _sampler(ranges: PoseRanges, block: int):
    k = ("sampler", tuple(ranges.low), tuple(ranges.high), block)
    if k not in _CACHE:
        scene = scene32()
        _CACHE[k] = jax.jit(lambda key: sampling.sample_initial(scene, key, block, ranges=ranges))
    return _CACHE[k]


def sample_poses(
    key_seed: int,
    n: int,
    ranges: PoseRanges = DATA_RANGES,
    block: int = 256,
    max_blocks: int = 10000,
):
    """``n`` valid joint configurations of the shipped scene from
    ``sampling.sample_initial`` (samples with ``ok`` False are dropped, more are drawn).

    Candidates come in blocks of ``block``: block ``b`` uses
    ``fold_in(PRNGKey(key_seed), b)``, so the first poses do not depend on ``n``.

    Returns:
      q (n, 6) and pose6 (n, 6), float64 (the float32 samples, cast).
    """
    n = check_int_in("n", n, 0)
    block = check_int_in("block", block, 1)
    key = jax.random.PRNGKey(int(key_seed))
    f = _sampler(ranges, block)
    qs, ps, have, b = [], [], 0, 0
    while have < n:
        if b >= max_blocks:
            raise RuntimeError(f"sample_poses: fewer than {n} valid poses in {b} blocks")
        s = f(jax.random.fold_in(key, b))
        ok = np.asarray(s.ok)
        qs.append(np.asarray(s.q, np.float64)[ok])
        ps.append(np.asarray(s.pose6, np.float64)[ok])
        have += int(ok.sum())
        b += 1
    if n == 0:
        return np.zeros((0, 6)), np.zeros((0, 6))
    return np.concatenate(qs)[:n], np.concatenate(ps)[:n]


def keypoint_labels(q) -> dict[str, np.ndarray]:
    """Float64 labels of joint configurations ``q`` (n, 6) in the shipped scene.

    Returns ``T_C_E`` (n, 4, 4) = ``scene.T_C_R @ fk(scene, q)``, the keypoints' pixels
    ``uv`` (n, 9, 2) and depths ``z`` (n, 9) from ``camera.project_unchecked(scene.K, T_C_E,
    scene.keypoints_E)`` and ``in_image`` (n, 9), all computed under ``jax.enable_x64``.
    """
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or q.shape[1] != 6 or not np.all(np.isfinite(q)):
        raise ValueError(f"q: a finite (n, 6) array, got shape {q.shape}")
    with jax.enable_x64(True):
        if "labels" not in _CACHE:
            s64 = load_scene(dtype=jnp.float64)

            def one(qi):
                T_C_E = s64.T_C_R @ kinematics.fk(s64, qi)
                uv, z = camera.project_unchecked(s64.K, T_C_E, s64.keypoints_E)
                return T_C_E, uv, z, camera.in_image(uv, z, s64.image_size)

            _CACHE["labels"] = jax.jit(jax.vmap(one))
        if len(q) == 0:
            return {
                "T_C_E": np.zeros((0, 4, 4)),
                "uv": np.zeros((0, 9, 2)),
                "z": np.zeros((0, 9)),
                "in_image": np.zeros((0, 9), bool),
            }
        T, uv, z, ii = _CACHE["labels"](jnp.asarray(q, jnp.float64))
        return {
            "T_C_E": np.asarray(T, np.float64),
            "uv": np.asarray(uv, np.float64),
            "z": np.asarray(z, np.float64),
            "in_image": np.asarray(ii, bool),
        }
