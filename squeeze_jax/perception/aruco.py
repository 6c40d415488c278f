"""The image-based ArUco pipeline: cv2.aruco detection, sub-pixel corners, IPPE_SQUARE PnP.

``marker_from_image`` runs what a real ArUco pipeline does on one image;
``RenderedMarker`` puts it behind the jitted estimators' signature
``estimate(key, scene, q) -> (T_C_E_hat, valid)`` (render at ``q``, then detect and
solve), so it plugs into the same evaluation code. ``true_marker_corners_px`` gives where
the true plate's corners project. ``evaluation.surrogate_study.compare_surrogate``
measures the jitted ``marker`` surrogate against it pose by pose (docs/rendering.md).

Frames: C camera (OpenCV), A the ArUco detection frame (z out of the printed face, toward
the camera), M the plate's MJCF frame, E the end-effector.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import cv2
import jax
import numpy as np

from squeeze_jax.perception.render import (
    ARUCO_DICT,
    ARUCO_ID,
    COLOR_SIGMA,
    T_M_ARUCO,
    ImageDetection,
    RendersAtQ,
)
from squeeze_jax.robot.scene import Scene

__all__ = [
    "MarkerDetection",
    "RenderedMarker",
    "T_A_E",
    "marker_from_image",
    "true_marker_corners_px",
]


class MarkerDetection(NamedTuple):
    """Result of ``marker_from_image``. ``valid`` False comes with a ``reason``."""

    T_C_A: np.ndarray  # (4, 4) marker (detection frame) in the camera; identity if invalid
    valid: bool
    corners: np.ndarray  # (4, 2) refined corners in IPPE_SQUARE order; NaN if not detected
    rms_px: float  # reprojection rms of the PnP solution; NaN if invalid
    reason: str  # "" if valid


# --------------------------------------------------------------------------- estimation


def T_A_E(scene: Scene) -> np.ndarray:
    """The end-effector in the ArUco detection frame A, for the nominal plate mounting."""
    T_6_E = np.asarray(scene.T_6_E, np.float64)
    T_6_M = np.asarray(scene.T_6_M, np.float64)
    return np.linalg.inv(np.linalg.inv(T_6_E) @ T_6_M @ T_M_ARUCO)


def marker_from_image(
    image,
    K,
    *,
    side_m: float = 0.2,
    marker_id: int = ARUCO_ID,
    dictionary: int = ARUCO_DICT,
    max_rms_px: float = 3.0,
) -> MarkerDetection:
    """ArUco pose from one image: detection, sub-pixel corners, IPPE_SQUARE PnP.

    ``image``: uint8 (H, W, 3) RGB or (H, W) grey. ``K``: (3, 3) intrinsics (no distortion:
    the renderer is a pinhole camera). Bad arrays raise ``ValueError``; an image in which
    the marker is not found, or whose PnP fails, gives ``valid=False`` with a ``reason``.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"image: uint8 (H, W, 3) RGB or (H, W) grey, got {img.dtype} {img.shape}")
    if min(img.shape[:2]) < 16:
        raise ValueError(f"image: at least 16x16 pixels, got {img.shape[:2]}")
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: finite (3, 3) intrinsics with fx, fy > 0, got {K.shape}")
    nan4 = np.full((4, 2), np.nan)

    def invalid(reason, corners=nan4):
        return MarkerDetection(np.eye(4), False, corners, float("nan"), reason)

    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), params)
    try:
        corners, ids, _ = det.detectMarkers(np.ascontiguousarray(gray))
    except cv2.error as e:
        return invalid(f"ArUco detection failed in OpenCV: {e.err}")
    found = [] if ids is None else ids.ravel().tolist()
    if marker_id not in found:
        return invalid(f"marker id {marker_id} not detected (found {found or 'none'})")
    c = np.asarray(corners[found.index(marker_id)], np.float64).reshape(4, 2)
    h = side_m / 2.0
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, c, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    except cv2.error as e:
        return invalid(f"solvePnP failed in OpenCV: {e.err}", c)
    if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return invalid("solvePnP found no solution", c)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - c) ** 2, -1))))
    if rms > max_rms_px:
        return invalid(f"reprojection rms {rms:.2f} px > {max_rms_px} px", c)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return MarkerDetection(T, True, c, rms, "")


@dataclasses.dataclass(eq=False)
class RenderedMarker(RendersAtQ):
    """The image-based marker estimator: render, detect, solve. Not jittable (host code).

    ``estimate(key, scene, q) -> (T_C_E_hat, valid)`` with numpy outputs (..., 4, 4) and
    (...,), the signature of the jitted estimators (``key`` seeds the image noise, one
    subkey per configuration, as ``Estimator.__call__`` splits it). ``details`` also returns
    the frames and detections, for videos and debugging.

    If no OpenGL backend is available, the first call warns with ``RenderError``'s message
    and every estimate is invalid (``strict=True`` raises instead).
    """

    scene: Scene
    color_sigma: float = COLOR_SIGMA
    side_m: float | None = None  # None: the scene's marker side
    max_rms_px: float = 3.0
    strict: bool = False
    renderer_kwargs: dict = dataclasses.field(default_factory=dict)
    _renderer: Any = dataclasses.field(default=None, repr=False)
    _error: str | None = dataclasses.field(default=None, repr=False)
    name: str = "marker_rendered"

    def __post_init__(self):
        # T_A_E: the nominal plate mounting, as the jitted marker estimator uses it.
        self.T_A_E = T_A_E(self.scene)
        self.K = np.asarray(self.scene.K, np.float64)
        if self.side_m is None:
            self.side_m = float(self.scene.marker_side)

    def _one(self, key, q):
        r = self.renderer
        if r is None:
            return None, MarkerDetection(
                np.eye(4), False, np.full((4, 2), np.nan), float("nan"), self._error or ""
            )
        frame = r.render(q, key, color_sigma=self.color_sigma, depth=False)
        det = marker_from_image(frame.rgb, self.K, side_m=self.side_m, max_rms_px=self.max_rms_px)
        return frame, det

    def estimate_one(self, key, q):
        """Render ``q`` (n,) and estimate: ``(frame, ImageDetection)`` (for rollouts)."""
        frame, d = self._one(key, q)
        T = d.T_C_A @ self.T_A_E if d.valid else np.eye(4)
        return frame, ImageDetection(T, bool(d.valid), d.corners, d.reason)

    def _estimate(self, key, q):
        frame, d = self._one(key, q)
        return frame, d, (d.T_C_A @ self.T_A_E if d.valid else np.eye(4)), bool(d.valid)


# --------------------------------------------------------------------------- ground truth


def true_marker_corners_px(scene: Scene, q) -> tuple[np.ndarray, np.ndarray]:
    """Projected true plate corners (..., 4, 2) (IPPE_SQUARE order, nominal mounting) and
    the cosine of the viewing angle (...,) for configurations ``q`` (..., n)."""
    from squeeze_jax.estimators.marker import marker_corners
    from squeeze_jax.robot import camera, kinematics

    q = jax.numpy.asarray(q)
    T_C_A = (
        scene.T_C_R
        @ kinematics.fk_marker_unchecked(scene, q)
        @ jax.numpy.asarray(T_M_ARUCO, q.dtype)
    )
    corners = jax.numpy.asarray(marker_corners(scene.marker_side), q.dtype)
    uv, _ = jax.vmap(lambda T: camera.project_unchecked(scene.K, T, corners))(
        T_C_A.reshape(-1, 4, 4)
    )
    t = T_C_A[..., :3, 3]
    cos_view = -jax.numpy.sum(T_C_A[..., :3, 2] * t, -1) / jax.numpy.linalg.norm(t, axis=-1)
    return np.asarray(uv).reshape(q.shape[:-1] + (4, 2)), np.asarray(cos_view)
