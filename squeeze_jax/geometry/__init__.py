"""Geometry: pose solvers in JAX: general PnP, planar-square PnP (IPPE) and rigid registration.

Modules: ``pnp`` (general PnP: DLT and POSIT starts), ``ippe`` (homographies, IPPE,
``pnp_square``), ``lm`` (the Levenberg-Marquardt refinement both use), ``registration``
(``register``), ``points`` (weighted point sets, the pinhole, the placeholder pose),
``inputs`` (the checks at the Python boundary) and ``metrics`` (ADD and pose errors).

Conventions follow the rest of the library: ``T_a_b`` is the 4x4 pose of frame ``b`` in
frame ``a``; points are batched ``(..., N, 3)``; the camera is an OpenCV pinhole with
intrinsics ``K`` (3, 3) (or batched (..., 3, 3)), no distortion, pixels ``(u, v)``.
Every solver is pure, broadcasts over leading batch dimensions, works under ``jax.jit`` /
``jax.vmap`` and keeps the input dtype (float32 by default, float64 under
``jax.enable_x64``).

Solvers never return NaN. Each returns a boolean ``valid`` flag (shape = batch shape);
where it is False the pose is a finite placeholder (identity rotation, ``t = (0, 0, 1)``)
and must not be used.

Each public function checks shapes (always) and values (on concrete input) at the Python
boundary, raising ``ValueError`` naming the argument, then calls an unchecked jitted twin
(``pnp_unchecked``, ``pnp_square_unchecked``, ``register_unchecked``) that does no checks and is
meant for other library modules' jitted code. The twins take a fixed ``iters`` (static) so
compiled code has a fixed cost.

Methods
-------
* ``pnp``: four linear starts, each refined by Levenberg-Marquardt (LM) on the pixel
  reprojection error, the lowest final error kept: a Hartley-conditioned DLT (>= 6
  non-coplanar points), POSIT (DeMenthon & Davis, "Model-Based Object Pose in 25 Lines
  of Code", IJCV 1995; >= 4 non-coplanar points, robust for N = 4, 5), and both IPPE
  poses (Collins & Bartoli, "Infinitesimal Plane-Based Pose Estimation", IJCV 2014) of
  the points' best-fit plane, which cover planar and near-planar sets and their two-fold
  ambiguity. (EPnP, Lepetit et al. 2009, was tried as a fifth start: next to POSIT it
  changed the result only in < 0.5% of close-range 4-5 point cases, at ~4x the compiled
  size of the DLT, so it was left out.)
* ``pnp_square``: IPPE for a square marker with OpenCV's ``SOLVEPNP_IPPE_SQUARE`` corner
  order (exact square-to-quad homography), both solutions refined by LM.
* ``register``: weighted rigid registration (Kabsch 1976; Umeyama 1991 without scale),
  determinant-corrected SVD.

The LM (``lm.lm``) works over the local 6-vector [rotation vector, translation]; see
``squeeze_jax.geometry.lm``.
"""

from squeeze_jax.geometry.camera_model import project_points
from squeeze_jax.geometry.ippe import pnp_square
from squeeze_jax.geometry.metrics import add, pose_error
from squeeze_jax.geometry.pnp import pnp
from squeeze_jax.geometry.registration import register

__all__ = ["pnp", "pnp_square", "register", "add", "pose_error", "project_points"]
