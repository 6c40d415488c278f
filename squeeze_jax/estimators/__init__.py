"""Pose-estimator surrogates: pure, jittable ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

The paper's estimators are networks trained on synthetic images (DOPE, DenseFusion,
FoundationPose) and an ArUco marker pipeline. Here each family's error depends on the
end-effector pose for the same physical reasons (DESIGN §5), and never on what an agent
does:

* ``keypoint`` (DOPE-like): the 8 corners and the centroid of the gripper's box are
  projected with the intrinsics; each gets a smooth, seeded pixel bias (the network's
  systematic error, a random Fourier field over viewing direction and distance) plus noise
  that grows when the keypoint is hidden by the gripper itself or by an arm link (ray tests
  against the arm's capsules); then a real PnP solve (``geometry.pnp``).
* ``depth`` (DenseFusion-like): the visible model points are measured along their camera
  rays with depth noise whose bias grows with incidence angle and distance, then
  registered to the model (``geometry.register``); the network's regression bias is a
  smooth seeded SE(3) field on top.
* ``zero_shot`` (FoundationPose-like): a smooth seeded SE(3) bias field plus noise.
* ``marker`` (ArUco 20 cm): the 4 corners projected with sub-pixel noise that grows with
  foreshortening, plus blur; planar-square PnP (``geometry.pnp_square``) with its real
  two-fold ambiguity; a marker seen nearly edge-on or outside the image is invalid.

``seed`` picks the "network instance" (the bias fields); ``key`` draws the per-image noise.
The same seed and key give the same estimate bit for bit.

Every name ``make`` takes is registered where it is defined (``estimators.registry``): the
four families in their modules here (``base`` holds the ``Estimator`` protocol, ``fields``
the seeded bias fields, ``visibility`` the occlusion tests), ``"distilled"`` (a surrogate
fitted to an image estimator) in ``squeeze_jax.distill`` and ``"rendered"`` (a real image
estimator on rendered images) in ``squeeze_jax.perception``; ``import squeeze_jax``
registers them all::

    import squeeze_jax as sj
    est = sj.estimators.make("marker", seed=0)
    T_C_E_hat, valid = est(key, scene, q)
    sj.estimators.names()   # ('keypoint', 'depth', 'zero_shot', 'marker', 'distilled', ...)
"""

# The four families register themselves on import, in the paper's order (``names()``
# keeps it): keypoint, depth, zero_shot, marker.
# isort: off
from squeeze_jax.estimators import registry
from squeeze_jax.estimators.keypoint import KeypointParams
from squeeze_jax.estimators.depth import DepthParams
from squeeze_jax.estimators.zero_shot import ZeroShotParams
from squeeze_jax.estimators.marker import (
    PAPER_LEVEL_MARKER,
    T_M_ARUCO,
    MarkerParams,
    marker_corners,
)

# isort: on
from squeeze_jax.estimators.base import DEG, Estimator, make_family
from squeeze_jax.estimators.families import FAMILIES
from squeeze_jax.estimators.fields import eval_field, fourier_field, se3_perturb, view_features
from squeeze_jax.estimators.registry import family_of, make, names, register
from squeeze_jax.estimators.visibility import arm_occluded, corner_self_hidden, gripper_capsules

__all__ = [
    "registry",
    "make",
    "names",
    "register",
    "family_of",
    "Estimator",
    "make_family",
    "DEG",
    "KeypointParams",
    "DepthParams",
    "ZeroShotParams",
    "MarkerParams",
    "FAMILIES",
    "PAPER_LEVEL_MARKER",
    "T_M_ARUCO",
    "marker_corners",
    "fourier_field",
    "eval_field",
    "view_features",
    "se3_perturb",
    "arm_occluded",
    "gripper_capsules",
    "corner_self_hidden",
]
