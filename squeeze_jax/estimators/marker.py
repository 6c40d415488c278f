"""The ``marker`` family (ArUco 20 cm): 4 noisy corners and planar-square PnP.

The 4 corners are projected with sub-pixel noise that grows with foreshortening, plus blur;
planar-square PnP (``geometry.pnp_square``) with its real two-fold ambiguity; a marker seen
nearly edge-on, outside the image or too small is invalid. The seed picks the physical
setup (a residual lens-distortion field, the plate's mounting error), both off by default;
``PAPER_LEVEL_MARKER`` turns them on. Also the ArUco frame of the plate (``T_M_ARUCO``) and
the corners in it (``marker_corners``). Registered as ``"marker"``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax import geometry
from squeeze_jax.core import se3
from squeeze_jax.estimators.base import DEG, Estimator, make_family
from squeeze_jax.estimators.fields import eval_field, fourier_field
from squeeze_jax.estimators.registry import register
from squeeze_jax.robot import camera, kinematics
from squeeze_jax.robot.scene import Scene

__all__ = [
    "MarkerParams",
    "PAPER_LEVEL_MARKER",
    "T_M_ARUCO",
    "marker_corners",
    "STEP_T",
    "STEP_R",
    "build",
]

# The family's default action step sizes (paper IV-F2): metres, radians.
STEP_T, STEP_R = 0.002, 2.0 * DEG


@dataclasses.dataclass(frozen=True)
class MarkerParams:
    """ArUco DICT_4X4_50 id 1, 20 cm, corner detection + IPPE_SQUARE.

    The defaults follow the rendered pipeline (``squeeze_jax.render``: MuJoCo's renderer,
    cv2.aruco with sub-pixel refinement, 1000 initial poses, docs/rendering.md): its corners
    show no inward bias and its end-effector errors are matched in median by
    sigma_px + blur_px = 0.115 px of independent corner noise. The rendered camera is an
    ideal pinhole and the plate sits exactly where the MJCF puts it, so the distortion
    field and the mounting error are off; ``PAPER_LEVEL_MARKER`` restores the earlier
    setting that matched the paper's Gazebo errors (0.689 cm / 0.892° median).
    """

    side_m: float | None = None  # marker side (m); None: the scene's (``Scene.marker_side``)
    sigma_px: float = 0.10  # corner noise std, fronto-parallel
    foreshortening_gain: float = 1.0  # noise *= 1 + gain (1/cos - 1)
    blur_px: float = 0.015  # extra isotropic noise std
    shrink_px: float = 0.0  # corners detected this far inside the true quad (blur, threshold)
    distortion_px: float = 0.0  # rms of the residual lens distortion field over the image
    distortion_length: float = 0.3  # its correlation length, in image widths
    mount_error_m: float = 0.0  # rms of the plate's mounting error per axis
    mount_error_deg: float = 0.0
    max_view_deg: float = 80.0  # beyond this the marker is not detected
    margin_px: float = 2.0
    # Below this perimeter, as a share of the image's larger side, the marker is not
    # detected: OpenCV's ArucoDetector default (minMarkerPerimeterRate 0.03: 19 px at
    # 640x480). A marker far away (a camera pose given in millimetres) is then invalid.
    min_perimeter_rate: float = 0.03
    pnp_iters: int = 10
    max_rms_px: float = 3.0


# The marker setting that matched the paper's Gazebo error levels before the rendered
# pipeline existed: estimators.make("marker", **PAPER_LEVEL_MARKER).
PAPER_LEVEL_MARKER = {
    "sigma_px": 0.22,
    "blur_px": 0.1,
    "shrink_px": 0.7,
    "distortion_px": 0.3,
    "mount_error_m": 0.001,
    "mount_error_deg": 0.2,
}


# OpenCV's ArUco frame: z out of the printed face, toward a camera that sees it. The plate's
# MJCF frame M has +z toward the gripper, so the printed face (the side the camera sees) is
# its -z side: the detection frame is M rotated by pi about x.
T_M_ARUCO = np.diag([1.0, -1.0, -1.0, 1.0]).astype(np.float32)


def marker_corners(side: float) -> np.ndarray:
    """The 4 corners (4, 3) in the ArUco frame, in OpenCV's IPPE_SQUARE order."""
    h = side / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])


def _measure_solve(seed: int, p: MarkerParams):
    # The seed picks the physical setup: a residual lens-distortion field over the image
    # (what remains after intrinsic calibration) and the plate's mounting error on the tool.
    k_dist, k_mount = jax.random.split(jax.random.PRNGKey(seed))
    distortion = fourier_field(k_dist, 2, 2, 16)

    @jax.jit  # one compiled call, not one per op
    def mounting(k):
        mount = jax.random.normal(k, (6,), jnp.float32)
        return se3.make_unchecked(
            se3.exp_so3_unchecked(p.mount_error_deg * DEG * mount[:3]), p.mount_error_m * mount[3:]
        )

    T_mount = mounting(k_mount)  # true plate pose in the nominal plate frame
    cos_max = float(np.cos(p.max_view_deg * DEG))

    def side_of(scene: Scene) -> float:
        return float(p.side_m if p.side_m is not None else scene.marker_side)

    def measure(key, scene: Scene, q):
        corners = jnp.asarray(marker_corners(side_of(scene)), jnp.float32)
        T_R_M = kinematics.fk_marker_unchecked(scene, q)
        T_C_A = scene.T_C_R @ T_R_M @ T_mount.astype(T_R_M.dtype) @ T_M_ARUCO
        uv, z = camera.project_unchecked(scene.K, T_C_A, corners)
        W = scene.image_size[0]
        uv = uv + p.distortion_px * eval_field(distortion, uv / (W * p.distortion_length))
        t = T_C_A[:3, 3]
        cos_view = -(T_C_A[:3, 2] @ t) / jnp.linalg.norm(t)
        sigma = p.sigma_px * (1 + p.foreshortening_gain * (1 / jnp.maximum(cos_view, 1e-3) - 1))
        sigma = sigma + p.blur_px
        centre = jnp.mean(uv, axis=0)
        inward = (centre - uv) / jnp.maximum(
            jnp.linalg.norm(centre - uv, axis=-1, keepdims=True), 1e-6
        )
        uv_hat = uv + p.shrink_px * inward + sigma * jax.random.normal(key, uv.shape, uv.dtype)
        seen = jnp.all(camera.in_image(uv_hat, z, scene.image_size, p.margin_px))
        perimeter = jnp.sum(jnp.linalg.norm(uv_hat - jnp.roll(uv_hat, 1, axis=0), axis=-1))
        big = perimeter >= p.min_perimeter_rate * max(scene.image_size)
        return {"uv": uv_hat, "detected": seen & big & (cos_view > cos_max)}

    def solve(scene: Scene, q, m):
        del q
        T_C_A_hat, _, ok = geometry.pnp_square(
            scene.K, side_of(scene), m["uv"], iters=p.pnp_iters, max_rms_px=p.max_rms_px
        )
        T_E_M = se3.inverse_unchecked(scene.T_6_E) @ scene.T_6_M
        T_A_E = se3.inverse_unchecked(T_E_M @ jnp.asarray(T_M_ARUCO, T_E_M.dtype))
        return T_C_A_hat @ T_A_E, ok & m["detected"]

    return measure, solve


def build(seed: int = 0, **params) -> Estimator:
    """The marker estimator of setup ``seed``; ``params`` override ``MarkerParams`` and
    ``step_t`` / ``step_r`` (use ``estimators.make("marker")``)."""
    return make_family("marker", MarkerParams, STEP_T, STEP_R, _measure_solve, seed, params)


register("marker", build, family="marker")
