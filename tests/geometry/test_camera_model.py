"""Tests for squeeze_jax.geometry.camera_model: OpenCV's camera model in JAX.

The oracle is ``cv2.projectPoints`` (float64) on the same points, pose, intrinsics and
distortion: random strong distortion (every term ~ N(0, 0.3^2) scaled by its order, so
that the rational and thin-prism terms matter), points in front of the camera, every
length of OpenCV's distortion vector (0 / 4 / 5 / 8 / 12 / 14 with zero tilt), jitted and
under ``jax.disable_jit``. Measured: max |uv - cv2| ~1.5e-13 px (float64); the tolerance
is the brief's 1e-9 px.
"""

from __future__ import annotations

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from squeeze_jax.geometry import camera_model

K = np.array([[614.0474, 0.0, 320.4499], [0.0, 610.0447, 244.8173], [0.0, 0.0, 1.0]])
TOL_PX = 1e-9
N_POINTS = 40
# Per-term scale of the random distortion: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tau_x tau_y.
DIST_SCALE = np.array([0.3, 0.3, 0.02, 0.02, 0.3, 0.3, 0.3, 0.3, 0.02, 0.02, 0.02, 0.02, 0, 0])


def _case(rng, n_dist, batch=()):
    """Random pose (rotation vector ~ N(0, 0.5^2)), points in front, distortion of n_dist."""
    rvec = rng.normal(0.0, 0.5, batch + (3,))
    tvec = np.concatenate(
        [rng.uniform(-0.1, 0.1, batch + (2,)), rng.uniform(0.8, 1.2, batch + (1,))], -1
    )
    # Points within a 0.6 m cube centred 1 m in front: every depth >= 0.5 m.
    P_C = np.concatenate(
        [
            rng.uniform(-0.3, 0.3, batch + (N_POINTS, 2)),
            rng.uniform(-0.3, 0.3, batch + (N_POINTS, 1)),
        ],
        -1,
    )
    T = np.tile(np.eye(4), batch + (1, 1))
    R = np.array([cv2.Rodrigues(r)[0] for r in rvec.reshape(-1, 3)]).reshape(batch + (3, 3))
    T[..., :3, :3], T[..., :3, 3] = R, tvec
    # Points given in M: p_M = R^T (p_C' - t) with p_C' = p_C + (0, 0, 1) in front.
    P_M = np.einsum("...ji,...nj->...ni", R, P_C + np.array([0.0, 0.0, 1.0]) - tvec[..., None, :])
    dist = rng.normal(0.0, 1.0, batch + (n_dist,)) * DIST_SCALE[:n_dist]
    return rvec, tvec, T, P_M, dist


def _cv2(rvec, tvec, P_M, dist):
    return cv2.projectPoints(P_M, rvec, tvec, K, dist if dist.size else None)[0].reshape(-1, 2)


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


@pytest.mark.parametrize("n_dist", camera_model.DIST_LENGTHS)
@pytest.mark.parametrize("jit", [True, False], ids=["jit", "nojit"])
def test_matches_opencv(x64, n_dist, jit):
    rng = np.random.default_rng(n_dist + 100 * jit)
    rvec, tvec, T, P_M, dist = _case(rng, n_dist)
    if jit:
        uv, z = camera_model.project_points(K, dist, T, P_M)
    else:
        with jax.disable_jit():
            uv, z = camera_model.project_points(K, dist, T, P_M)
    chex.assert_shape(uv, (N_POINTS, 2))
    chex.assert_shape(z, (N_POINTS,))
    chex.assert_type([uv, z], jnp.float64)
    chex.assert_tree_all_finite((uv, z))
    ref = _cv2(rvec, tvec, P_M, dist)
    assert np.max(np.abs(np.asarray(uv) - ref)) < TOL_PX
    np.testing.assert_allclose(z, (P_M @ T[:3, :3].T + T[:3, 3])[:, 2], rtol=1e-14)


def test_batched_and_one_program(x64):
    """Leading dims broadcast (a batch of poses and distortions, one K), and every length
    4 / 5 / 8 / 12 runs the same compiled program (dist padded to 12 outside it)."""
    rng = np.random.default_rng(7)
    rvec, tvec, T, P_M, dist = _case(rng, 12, batch=(3,))
    uv, _ = camera_model.project_points(K, dist, T, P_M)
    chex.assert_shape(uv, (3, N_POINTS, 2))
    for b in range(3):
        assert np.max(np.abs(np.asarray(uv[b]) - _cv2(rvec[b], tvec[b], P_M[b], dist[b]))) < TOL_PX
    rvec, tvec, T, P_M, dist = _case(rng, 12)
    camera_model.project_points(K, dist[:4], T, P_M)
    before = camera_model._project12._cache_size()
    for n in (5, 8, 12):
        camera_model.project_points(K, dist[:n], T, P_M)
    assert camera_model._project12._cache_size() == before


def test_zero_depth_like_opencv(x64):
    """A point at Z = 0 uses 1 / Z = 1, as OpenCV does: finite and equal to cv2 (relative:
    the distortion polynomial of such a point reaches ~1e104 px)."""
    rng = np.random.default_rng(3)
    rvec, tvec, T, P_M, dist = _case(rng, 5)
    P_C = np.array([[0.1, -0.05, 0.0], [0.2, 0.1, 1.0]])
    P_M = (P_C - tvec) @ T[:3, :3]  # so that R p_M + t = p_C
    uv, z = camera_model.project_points(K, dist, T, P_M)
    chex.assert_tree_all_finite(uv)
    assert abs(float(z[0])) < 1e-15
    np.testing.assert_allclose(uv, _cv2(rvec, tvec, P_M, dist), rtol=1e-12)


def test_boundary_errors(x64):
    rng = np.random.default_rng(5)
    _, _, T, P_M, dist = _case(rng, 14)
    tilted = dist.copy()
    tilted[12] = 0.01
    with pytest.raises(ValueError, match="tilted sensors are not supported"):
        camera_model.project_points(K, tilted, T, P_M)
    with pytest.raises(ValueError, match="dist: expected"):
        camera_model.project_points(K, dist[:6], T, P_M)
    skew = K.copy()
    skew[0, 1] = 1.0
    with pytest.raises(ValueError, match="skew"):
        camera_model.project_points(skew, dist[:5], T, P_M)
    with pytest.raises(ValueError, match="focal"):
        camera_model.project_points(np.diag([-1.0, 1.0, 1.0]), dist[:5], T, P_M)
    bad = P_M.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="points_M"):
        camera_model.project_points(K, dist[:5], T, bad)
    with pytest.raises(ValueError, match="T_C_M"):
        camera_model.project_points(K, dist[:5], 2.0 * T, P_M)
    with pytest.raises(ValueError, match="points_M"):
        camera_model.project_points(K, dist[:5], T, P_M[:, :2])
