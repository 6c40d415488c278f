"""Poses and labels of the dataset's frames: valid joint configurations of the shipped
scene or of a cell's (``sample_poses``) and their float64 keypoint labels
(``keypoint_labels``: pose, pixels, depths, in-image flags).

``cell`` arguments are a cell file's path (``DatasetConfig.cell``); None is the shipped
scene.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.perception.dataset.config import DATA_RANGES, dataset_cell
from squeeze_jax.robot import camera, kinematics, sampling
from squeeze_jax.robot.sampling import PoseRanges
from squeeze_jax.robot.scene import load_scene

__all__ = ["keypoint_labels", "sample_poses", "scene32"]

_CACHE: dict = {}


def scene32(cell: str | None = None):
    """The shipped scene (``cell`` None) or the cell's, in float32 (loaded once per
    process)."""
    k = "scene" if cell is None else ("scene", str(cell))
    if k not in _CACHE:
        _CACHE[k] = load_scene() if cell is None else dataset_cell(cell).scene
    return _CACHE[k]


def _sampler(ranges: PoseRanges, block: int, cell: str | None = None):
    k = ("sampler", tuple(ranges.low), tuple(ranges.high), block)
    if cell is not None:
        k = (*k, str(cell))
    if k not in _CACHE:
        scene = scene32(cell)
        _CACHE[k] = jax.jit(lambda key: sampling.sample_initial(scene, key, block, ranges=ranges))
    return _CACHE[k]


def sample_poses(
    key_seed: int,
    n: int,
    ranges: PoseRanges = DATA_RANGES,
    block: int = 256,
    max_blocks: int = 10000,
    cell: str | None = None,
):
    """``n`` valid joint configurations of the shipped scene (or the cell's) from
    ``sampling.sample_initial`` (samples with ``ok`` False are dropped, more are drawn).

    Candidates come in blocks of ``block``: block ``b`` uses
    ``fold_in(PRNGKey(key_seed), b)``, so the first poses do not depend on ``n``.

    Returns:
      q (n, n_joints) and pose6 (n, 6), float64 (the float32 samples, cast).
    """
    n = check_int_in("n", n, 0)
    block = check_int_in("block", block, 1)
    f = _sampler(ranges, block, cell)
    nj = scene32(cell).n_joints
    return sampling.collect_valid(f, key_seed, n, nj, max_blocks=max_blocks, who="sample_poses")


def keypoint_labels(q, cell: str | None = None) -> dict[str, np.ndarray]:
    """Float64 labels of joint configurations ``q`` (n, n_joints) in the shipped scene
    (or the cell's: its camera pose, ``K``, ``image_size`` and ``keypoints_E``).

    Returns ``T_C_E`` (n, 4, 4) = ``scene.T_C_R @ fk(scene, q)``, the keypoints' pixels
    ``uv`` (n, 9, 2) and depths ``z`` (n, 9) from ``camera.project_unchecked(scene.K, T_C_E,
    scene.keypoints_E)`` and ``in_image`` (n, 9), all computed under ``jax.enable_x64``.
    """
    q = np.asarray(q, np.float64)
    nj = scene32(cell).n_joints
    if q.ndim != 2 or q.shape[1] != nj or not np.all(np.isfinite(q)):
        raise ValueError(f"q: a finite (n, {nj}) array, got shape {q.shape}")
    key = "labels" if cell is None else ("labels", str(cell))
    with jax.enable_x64(True):
        if key not in _CACHE:
            if cell is None:
                s64 = load_scene(dtype=jnp.float64)
            else:
                s64 = dataset_cell(cell, dtype=jnp.float64).scene

            def one(qi):
                T_C_E = s64.T_C_R @ kinematics.fk(s64, qi)
                uv, z = camera.project_unchecked(s64.K, T_C_E, s64.keypoints_E)
                return T_C_E, uv, z, camera.in_image(uv, z, s64.image_size)

            _CACHE[key] = jax.jit(jax.vmap(one))
        if len(q) == 0:
            return {
                "T_C_E": np.zeros((0, 4, 4)),
                "uv": np.zeros((0, 9, 2)),
                "z": np.zeros((0, 9)),
                "in_image": np.zeros((0, 9), bool),
            }
        T, uv, z, ii = _CACHE[key](jnp.asarray(q, jnp.float64))
        return {
            "T_C_E": np.asarray(T, np.float64),
            "uv": np.asarray(uv, np.float64),
            "z": np.asarray(z, np.float64),
            "in_image": np.asarray(ii, bool),
        }
