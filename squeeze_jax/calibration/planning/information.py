"""The information a calibration image brings: the pixel refinement's normal matrix.

The pixel refinement (``calibration.pixels``) estimates the camera pose (6 parameters)
and the target's pose on the tool (6 more) from every detected target point in every
image, with corner noise of ``sigma`` px per coordinate. At the true parameters the
Gauss-Newton normal matrix of a set of images is the sum of one 12x12 block per image,
``A_k = J_k^T J_k / sigma_k^2`` (``J_k`` (2N, 12): d pixels / d parameters of image k,
``calibration.pixels.model.predict_with_jacobian``, the refinement's own Jacobian), and
the covariance of the camera pose is the 6x6 camera block of ``(sum_k A_k)^-1`` (its
position in metres, in R, and its orientation in radians, the rotation vector in the
camera frame: the refinement's parameters, ``PARAM_NAMES``).

An image alone determines only the target in the camera (rank 6 of 12): two images with
different orientations of the tool are the least that separates camera and target, as
for AX=XB. A weak prior (``prior_sd``: 1 m, 1 rad by default) keeps the sum invertible
while a plan has fewer images than that.
"""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.calibration.pixels import model

__all__ = ["N_CAMERA", "camera_covariance", "image_information_unchecked", "prior_information"]

N_CAMERA = 6  # the camera block: position (3, m) and orientation (3, rad)


def image_information_unchecked(T_R_C, K, T_R_E, T_E_A, points_A, weight):
    """(S, 12, 12) normal-matrix blocks of images at tool poses ``T_R_E`` (S, 4, 4).

    ``T_R_C`` the camera in the base, ``K`` (3, 3) its intrinsics (no distortion: the plan
    is first order), ``T_E_A`` the target frame on the tool, ``points_A`` (N, 3) the
    target points, ``weight`` (S,) ``1 / sigma_k^2`` per image (px^-2; 0 leaves an image
    out)."""
    state = model.make_state(T_R_C, T_E_A, K, jnp.zeros(12, T_R_E.dtype))
    pts = jnp.broadcast_to(points_A, (T_R_E.shape[0],) + points_A.shape)
    _, _, J = model.predict_with_jacobian(state, T_R_E, pts, "eye_to_hand", False)
    J = J.reshape(J.shape[0], -1, J.shape[-1])  # (S, 2N, 12)
    return jnp.einsum("sri,srj->sij", J, J) * weight[:, None, None]


def prior_information(prior_sd_m: float, prior_sd_rad: float, dtype=jnp.float32):
    """(12, 12) diagonal prior: sd ``prior_sd_m`` on positions, ``prior_sd_rad`` on angles."""
    d = jnp.array([prior_sd_m] * 3 + [prior_sd_rad] * 3, dtype)
    return jnp.diag(jnp.concatenate([d, d]) ** -2.0)


def camera_covariance(H):
    """(..., 6, 6) camera block of ``H^-1`` for normal matrices H (..., 12, 12), computed on
    the diagonally equilibrated matrix (pixel Jacobians put 1e6-1e8 on its diagonal)."""
    d = jnp.sqrt(jnp.clip(jnp.diagonal(H, axis1=-2, axis2=-1), 1e-30))
    Hs = H / (d[..., :, None] * d[..., None, :])
    C = jnp.linalg.inv(0.5 * (Hs + jnp.swapaxes(Hs, -1, -2)))
    C = C / (d[..., :, None] * d[..., None, :])
    return C[..., :N_CAMERA, :N_CAMERA]
