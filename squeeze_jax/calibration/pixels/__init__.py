"""Hand-eye calibration refined in pixels: every target corner of every image, jointly.

Model (frames as everywhere: ``T_a_b`` is b in a; metres, radians):

* eye-to-hand (camera C fixed, target M on the tool E):
  ``T_C_M_k = inv(T_R_C) @ T_R_E_k @ T_E_M``; unknowns ``T_fixed = T_R_C``,
  ``T_moving = T_E_M``;
* eye-in-hand (camera on the tool, target fixed in the base R):
  ``T_C_M_k = inv(T_E_C) @ inv(T_R_E_k) @ T_R_M``; unknowns ``T_fixed = T_E_C``,
  ``T_moving = T_R_M``.

Each detected corner ``p`` (in M) of sample k is predicted at
``project_points(K, dist, T_C_M_k, p)`` (OpenCV's camera model,
``squeeze_jax.geometry.camera_model``), and the residual is that prediction minus the
detected pixel. The unknowns are both poses (12 parameters) and, with ``intrinsics=True``,
fx, fy, cx, cy and k1 k2 p1 p2 k3 (21), fitted by a robust (skipped-Huber), equilibrated
Levenberg-Marquardt with the Gauss-Newton covariance at the solution.

The public functions (``refine_pixels``, ``leave_one_out``, ``bootstrap_pixels``,
``validate_pixels`` = both of those in one batch, ``refine_and_validate`` = all three in
one batch) check their inputs, raise ``ValueError`` naming the argument, run in float64
whatever JAX's x64 setting (``jax.enable_x64`` at the boundary) and return numpy float64
arrays. Each distinct batch shape is one compile (~3-8 s on 2 CPU cores).

The modules, bottom to top:

- ``model``: the constants (``SETUPS``, ``PARAM_NAMES``, ``COND_LIMIT``, the Huber
  constants), ``chain``, the parameters (state, retraction) and the predicted pixels
  with their analytic Jacobian.
- ``results``: the NamedTuples ``PixelFit``, ``LeaveOneOut``, ``PixelBootstrap``.
- ``solve``: the robust weights, the equilibration and the LM loop of one problem
  (``fit_one``), batched and jitted in ``refine_pixels_unchecked``.
- ``data``: ``PixelData``, ``pad_observations`` and the boundary checks of the inputs.
- ``uncertainty``: ``camera_error``, ``camera_intervals``, ``camera_coverage``,
  ``interval_width_ratio``, ``widths_disagree``, ``Z_95``, ``CHI2_3DOF_95``.
- ``refine``: ``refine_pixels``, checked and in float64, and the steps it shares with
  ``validation``.
- ``validation``: ``leave_one_out``, ``bootstrap_pixels``, ``validate_pixels``,
  ``refine_and_validate``, ``loo_weights``, ``bootstrap_weights``.
"""

from squeeze_jax.calibration.pixels.data import PixelData, pad_observations
from squeeze_jax.calibration.pixels.model import (
    COND_LIMIT,
    HUBER_CONSISTENCY,
    PARAM_NAMES,
    SETUPS,
    K_of,
    chain,
    make_state,
    predict_with_jacobian,
    retract,
)
from squeeze_jax.calibration.pixels.refine import compile_ahead, refine_pixels
from squeeze_jax.calibration.pixels.results import LeaveOneOut, PixelBootstrap, PixelFit
from squeeze_jax.calibration.pixels.solve import refine_pixels_unchecked
from squeeze_jax.calibration.pixels.uncertainty import (
    CHI2_3DOF_95,
    Z_95,
    camera_coverage,
    camera_error,
    camera_intervals,
    interval_width_ratio,
    widths_disagree,
)
from squeeze_jax.calibration.pixels.validation import (
    bootstrap_pixels,
    bootstrap_weights,
    leave_one_out,
    loo_weights,
    refine_and_validate,
    validate_pixels,
)

__all__ = [
    "CHI2_3DOF_95",
    "COND_LIMIT",
    "HUBER_CONSISTENCY",
    "LeaveOneOut",
    "PARAM_NAMES",
    "PixelBootstrap",
    "PixelData",
    "PixelFit",
    "SETUPS",
    "Z_95",
    "bootstrap_pixels",
    "bootstrap_weights",
    "camera_coverage",
    "camera_error",
    "camera_intervals",
    "chain",
    "interval_width_ratio",
    "leave_one_out",
    "loo_weights",
    "pad_observations",
    "refine_and_validate",
    "refine_pixels",
    "refine_pixels_unchecked",
    "compile_ahead",
    "validate_pixels",
    "widths_disagree",
    # The model's parts, for white-box tests.
    "K_of",
    "make_state",
    "predict_with_jacobian",
    "retract",
]
