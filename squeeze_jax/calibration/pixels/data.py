"""The pixel refinement's data: ``PixelData``, ``pad_observations`` and the checks of
every input at the boundary (``check_inputs``, ``check_camera``, ``check_pose``).

Data are padded and masked (``pad_observations``): object points (S, N, 3), image points
(S, N, 2), a corner mask (S, N), robot poses (S, 4, 4) and sample weights (S,) (0: not
used, padding or left out; an integer m > 1: the sample counted m times, a bootstrap
multiplicity), with S and N rounded up to buckets so that different sample and corner
counts reuse one compiled program. The checks raise ``ValueError`` naming the argument.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.pixels.model import check_setup
from squeeze_jax.core.checks import check_finite, check_int, check_shape, check_transform
from squeeze_jax.geometry.camera_model import DIST_LENGTHS, pad_dist

__all__ = ["PixelData", "check_camera", "check_inputs", "check_pose", "pad_observations"]


class PixelData(NamedTuple):
    """A padded recording (``pad_observations``); S samples, N corners per sample."""

    object_points: jax.Array  # (S, N, 3) m, the corners in the target frame M (0 padded)
    image_points: jax.Array  # (S, N, 2) px, their detections (0 padded)
    corner_mask: jax.Array  # (S, N) bool, a detected corner
    T_R_E: jax.Array  # (S, 4, 4) robot poses (identity padded)
    sample_mask: jax.Array  # (S,) bool, a real sample with at least one corner
    # (S, 4, 4) each sample's own measured target pose (PnP) for leave_one_out's metric
    # error; None or identity where not measured.
    T_C_M: jax.Array | None = None


def _round_up(n, bucket):
    return max(bucket, -(-n // bucket) * bucket)


def pad_observations(
    observations,
    T_R_E,
    *,
    T_C_M=None,
    sample_bucket: int = 8,
    corner_bucket: int = 16,
) -> PixelData:
    """Padded, masked arrays of a recording: a ``PixelData`` (numpy float64).

    ``observations``: one entry per sample, ``(object_points (n_k, 3) m, image_points
    (n_k, 2) px)`` or ``None`` (no target found: a masked sample); ``T_R_E`` (K, 4, 4) the
    robot poses; ``T_C_M`` (K, 4, 4) optionally each sample's own measured target pose
    (PnP), which ``leave_one_out`` compares with. S is K rounded up to a multiple of
    ``sample_bucket`` and N the most corners of a sample rounded up to a multiple of
    ``corner_bucket``; padding is zeros (points), identity (poses) and False (masks).
    """
    sample_bucket = check_int("sample_bucket", sample_bucket, minimum=1)
    corner_bucket = check_int("corner_bucket", corner_bucket, minimum=1)
    T_R_E = np.asarray(check_transform("T_R_E", np.asarray(T_R_E, np.float64)))
    if T_R_E.ndim != 3:
        raise ValueError(f"T_R_E: expected shape (K, 4, 4), got {T_R_E.shape}")
    k = len(T_R_E)
    if len(observations) != k:
        raise ValueError(f"observations: {len(observations)} entries for {k} robot poses")
    if T_C_M is not None:
        T_C_M = np.asarray(check_transform("T_C_M", np.asarray(T_C_M, np.float64)))
        if T_C_M.shape != (k, 4, 4):
            raise ValueError(f"T_C_M: expected shape ({k}, 4, 4), got {T_C_M.shape}")
    obs = []
    for i, ob in enumerate(observations):
        if ob is None:
            obs.append(None)
            continue
        if len(ob) != 2:
            raise ValueError(f"observations[{i}]: a pair (object_points, image_points)")
        P = np.asarray(ob[0], np.float64).reshape(-1, 3) if np.size(ob[0]) else np.zeros((0, 3))
        uv = np.asarray(ob[1], np.float64).reshape(-1, 2) if np.size(ob[1]) else np.zeros((0, 2))
        if len(P) != len(uv):
            raise ValueError(
                f"observations[{i}]: {len(P)} object points for {len(uv)} image points"
            )
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(uv))):
            raise ValueError(f"observations[{i}]: contains NaN or inf")
        obs.append((P, uv))
    n_max = max([len(o[0]) for o in obs if o is not None] + [1])
    S, N = _round_up(k, sample_bucket), _round_up(n_max, corner_bucket)
    op, ip = np.zeros((S, N, 3)), np.zeros((S, N, 2))
    cm = np.zeros((S, N), bool)
    T = np.tile(np.eye(4), (S, 1, 1))
    T[:k] = T_R_E
    Tc = np.tile(np.eye(4), (S, 1, 1))
    if T_C_M is not None:
        Tc[:k] = T_C_M
    for i, o in enumerate(obs):
        if o is None:
            continue
        n = len(o[0])
        op[i, :n], ip[i, :n], cm[i, :n] = o[0], o[1], True
    sm = cm.any(axis=1)
    return PixelData(op, ip, cm, T, sm, Tc)


def _check_data(data) -> PixelData:
    if not isinstance(data, PixelData):
        raise ValueError(f"data: a PixelData (pad_observations), got {type(data).__name__}")
    op = np.asarray(check_shape("data.object_points", data.object_points, (None, None, 3)))
    if op.ndim != 3:
        raise ValueError(f"data.object_points: expected shape (S, N, 3), got {op.shape}")
    S, N = op.shape[:2]
    ip = np.asarray(check_shape("data.image_points", data.image_points, (S, N, 2)))
    cm = np.asarray(data.corner_mask)
    if cm.shape != (S, N):
        raise ValueError(f"data.corner_mask: expected shape ({S}, {N}), got {cm.shape}")
    sm = np.asarray(data.sample_mask)
    if sm.shape != (S,):
        raise ValueError(f"data.sample_mask: expected shape ({S},), got {sm.shape}")
    T_R_E = np.asarray(check_transform("data.T_R_E", data.T_R_E), np.float64)
    T_C_M = np.tile(np.eye(4), (S, 1, 1)) if data.T_C_M is None else data.T_C_M
    T_C_M = np.asarray(check_transform("data.T_C_M", T_C_M), np.float64)
    for name, T in (("data.T_R_E", T_R_E), ("data.T_C_M", T_C_M)):
        if T.shape != (S, 4, 4):
            raise ValueError(f"{name}: expected shape ({S}, 4, 4), got {T.shape}")
    check_finite("data.object_points", op)
    check_finite("data.image_points", ip)
    return PixelData(
        op.astype(np.float64),
        ip.astype(np.float64),
        cm.astype(bool),
        T_R_E,
        sm.astype(bool),
        T_C_M,
    )


def _check_weights(sample_weights, data: PixelData) -> np.ndarray:
    S = data.sample_mask.shape[0]
    if sample_weights is None:
        return data.sample_mask.astype(np.float64)
    w = np.asarray(check_shape("sample_weights", sample_weights, (None,)), np.float64)
    if w.shape[-1] != S:
        raise ValueError(f"sample_weights: expected {S} weights (S), got shape {w.shape}")
    check_finite("sample_weights", w)
    if np.any(w < 0):
        raise ValueError("sample_weights: must be >= 0")
    if np.any((w > 0) & ~data.sample_mask):
        bad = np.flatnonzero(np.any((w > 0) & ~data.sample_mask, axis=tuple(range(w.ndim - 1))))
        raise ValueError(
            f"sample_weights: non-zero weight on padded or empty sample(s) {bad.tolist()}"
        )
    return w


def check_camera(K, dist, intrinsics):
    K = np.asarray(check_shape("K", K, (3, 3)), np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
    check_finite("K", K)
    if K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != [0.0, 0.0, 1.0]):
        raise ValueError("K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError("K: the focal lengths fx, fy must be > 0")
    dist = np.zeros(0) if dist is None else np.asarray(dist, np.float64).reshape(-1)
    if dist.size not in DIST_LENGTHS:
        raise ValueError(f"dist: expected {DIST_LENGTHS} terms, got {dist.size}")
    check_finite("dist", dist)
    if dist.size == 14 and np.any(dist[12:] != 0):
        raise ValueError(
            f"dist: tilted sensors are not supported (tau_x, tau_y must be 0), got {dist[12:]}"
        )
    n_out = max(dist.size, 5) if intrinsics else dist.size
    return K, np.asarray(pad_dist(jnp.asarray(dist)), np.float64), n_out


def _check_static(setup, intrinsics, robust, iters, irls_rounds):
    check_setup(setup)
    for name, v in (("intrinsics", intrinsics), ("robust", robust)):
        if not isinstance(v, bool | np.bool_):
            raise ValueError(f"{name}: expected a bool, got {v!r}")
    check_int("iters", iters, minimum=1)
    check_int("irls_rounds", irls_rounds, minimum=1)


def check_pose(name, T):
    T = np.asarray(check_transform(name, T), np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected shape (4, 4), got {T.shape}")
    return T


def check_inputs(data, sample_weights, setup, intrinsics, robust, iters, irls_rounds):
    _check_static(setup, intrinsics, robust, iters, irls_rounds)
    data = _check_data(data)
    w = _check_weights(sample_weights, data)
    if w.ndim != 1 or not np.any(w > 0):
        raise ValueError(f"sample_weights: expected shape (S,) with a used sample, got {w.shape}")
    return data, w
