"""The error bar a set of poses predicts: the pixel refinement's camera covariance.

``predict_error(scene, T_R_E)`` sums the images' information blocks
(``planning.information``) with the weak prior and returns ``error_bar`` of the camera
block of the inverse: the covariance, per-axis sd and 95 % half-widths, the rms and mean
position error and the 95 % ellipsoid. ``default_target`` is the cell's ArUco marker as
the refinement sees it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.planning import information
from squeeze_jax.core.checks import check_real
from squeeze_jax.estimators.marker import T_M_ARUCO, marker_corners

__all__ = ["CHI2_3_95", "Z_95", "camera_cov64", "default_target", "error_bar", "predict_error"]

CHI2_3_95 = 7.814727903251178  # chi-square quantile, 3 dof, 0.95
Z_95 = 1.959963984540054


def default_target(scene) -> tuple[np.ndarray, np.ndarray]:
    """The cell's ArUco marker: its OpenCV frame A on the tool (``T_E_A``) and its four
    corners (4, 3) in A."""
    T_E_M = np.linalg.inv(np.asarray(scene.T_6_E, float)) @ np.asarray(scene.T_6_M, float)
    return T_E_M @ np.asarray(T_M_ARUCO, float), marker_corners(float(scene.marker_side))


def error_bar(cov) -> dict:
    """The error bar of a camera covariance (6, 6): ``cov``, ``sd``, ``half_width_95``,
    ``position_rms_m``, ``position_mean_m`` (200 000 draws, seeded), ``rotation_rms_rad``
    and ``ellipsoid_95_m`` (semi-axes, largest first), as ``Plan`` holds them."""
    cov = np.asarray(cov, float)
    sd = np.sqrt(np.diag(cov))
    ev = np.clip(np.linalg.eigvalsh(cov[:3, :3])[::-1], 0, None)
    draws = np.random.default_rng(0).multivariate_normal(np.zeros(3), cov[:3, :3], 200_000)
    return {
        "cov": cov,
        "sd": sd,
        "half_width_95": Z_95 * sd,
        "position_rms_m": float(np.sqrt(np.trace(cov[:3, :3]))),
        "position_mean_m": float(np.mean(np.linalg.norm(draws, axis=1))),
        "rotation_rms_rad": float(np.sqrt(np.trace(cov[3:, 3:]))),
        "ellipsoid_95_m": np.sqrt(CHI2_3_95 * ev),
    }


def predict_error(scene, T_R_E, *, sigma_px: float = 0.5, target=None, prior_sd=(1.0, 1.0)):
    """The error bar (``error_bar``) the pixel refinement predicts for images at tool poses
    ``T_R_E`` (n, 4, 4) of ``scene``: any set of poses, planned or not, with the plan's
    model (exact robot poses, Gaussian corners of ``sigma_px`` per coordinate)."""
    T_R_E = np.asarray(T_R_E, float)
    if T_R_E.ndim != 3 or T_R_E.shape[1:] != (4, 4) or len(T_R_E) < 1:
        raise ValueError(f"T_R_E: shape (n, 4, 4), got {T_R_E.shape}")
    sigma_px = check_real("sigma_px", sigma_px, positive=True)
    T_E_A, points_A = default_target(scene) if target is None else target
    dtype = scene.q_low.dtype
    A = information.image_information_unchecked(
        scene.T_R_C,
        scene.K,
        jnp.asarray(T_R_E, dtype),
        jnp.asarray(T_E_A, dtype),
        jnp.asarray(points_A, dtype),
        jnp.full(len(T_R_E), sigma_px**-2.0, dtype),
    )
    H = np.asarray(information.prior_information(*prior_sd, dtype), float)
    return error_bar(camera_cov64(H + np.asarray(A, float).sum(0)))


def camera_cov64(H: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.clip(np.diag(H), 1e-300, None))
    Hs = H / np.outer(d, d)
    try:
        Ci = np.linalg.inv(0.5 * (Hs + Hs.T)) / np.outer(d, d)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.nan)
    c = Ci[: information.N_CAMERA, : information.N_CAMERA]
    return 0.5 * (c + c.T)
