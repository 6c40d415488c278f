"""Rendered camera views and the image-based ArUco pipeline (host code, not jittable).

MuJoCo's offscreen renderer draws what the eye-to-hand camera sees (RGB and depth at
640x480, the MJCF camera's intrinsics, i.e. ``scene.K``), with the ArUco DICT_4X4_50 id 1
image drawn into the plate's texture by ``cv2.aruco`` when the renderer is built (the MJCF
ships no image). The paper's image noise (IV-A: Gaussian, σ 0.007 on colour in [0, 1],
σ 0.1 m on depth) is added per frame from a key. ``marker_from_image`` then runs what a
real ArUco pipeline does: ``cv2.aruco`` detection with sub-pixel corner refinement and
``cv2.solvePnP`` with ``SOLVEPNP_IPPE_SQUARE``.

``RenderedMarker`` puts the two together behind the jitted estimators' signature,
``estimate(key, scene, q) -> (T_C_E_hat, valid)``, so it plugs into the same evaluation
code; it runs on the host (OpenGL and OpenCV), so it cannot be traced by ``jax.jit``.

Headless rendering needs EGL (Mesa's software EGL works on CPU-only machines) or OSMesa.
The backend is picked from ``MUJOCO_GL`` if set to ``egl`` / ``osmesa``, else EGL, else
OSMesa with a warning; with neither, ``RenderError`` says what to install.

Frames: C camera (OpenCV: x right, y down, z forward), A the ArUco detection frame (z out
of the printed face, toward the camera), M the plate's MJCF frame, E the end-effector.
"""

from __future__ import annotations

import copy
import ctypes.util
import dataclasses
import os
import warnings
from typing import Any, NamedTuple

import cv2
import jax
import mujoco
import numpy as np

from squeeze_jax.scene import Scene

__all__ = [
    "COLOR_SIGMA",
    "DEPTH_SIGMA_M",
    "RenderError",
    "Frame",
    "MarkerDetection",
    "Renderer",
    "RenderedMarker",
    "aruco_texture",
    "gl_backend",
    "marker_from_image",
    "T_A_E",
]

COLOR_SIGMA = 0.007  # paper IV-A: colour noise std (image in [0, 1])
DEPTH_SIGMA_M = 0.1  # paper IV-A: depth noise std (m)
ARUCO_DICT = cv2.aruco.DICT_4X4_50
ARUCO_ID = 1
_T_M_ARUCO = np.diag([1.0, -1.0, -1.0, 1.0])  # as estimators._T_M_ARUCO (see there)


class RenderError(RuntimeError):
    """No usable headless OpenGL backend, or the renderer could not be built."""


class Frame(NamedTuple):
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray | None  # (H, W) float32, metres along the optical axis


class MarkerDetection(NamedTuple):
    """Result of ``marker_from_image``. ``valid`` False comes with a ``reason``."""

    T_C_A: np.ndarray  # (4, 4) marker (detection frame) in the camera; identity if invalid
    valid: bool
    corners: np.ndarray  # (4, 2) refined corners in IPPE_SQUARE order; NaN if not detected
    rms_px: float  # reprojection rms of the PnP solution; NaN if invalid
    reason: str  # "" if valid


# --------------------------------------------------------------------------- backend


def _loadable(name: str) -> bool:
    path = ctypes.util.find_library(name)
    if path is None:
        return False
    try:
        ctypes.CDLL(path)
    except OSError:
        return False
    return True


def gl_backend(prefer: str | None = None) -> str:
    """The headless OpenGL backend to use: "egl" or "osmesa".

    ``prefer`` (or ``MUJOCO_GL`` when it is "egl" / "osmesa") is tried first; otherwise EGL,
    then OSMesa with a warning. Raises ``RenderError`` naming what to install if neither
    library loads.
    """
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    first = prefer or (env if env in ("egl", "osmesa") else None)
    if first is not None and first not in ("egl", "osmesa"):
        raise ValueError(f"backend: 'egl' or 'osmesa', got {first!r}")
    libs = {"egl": "EGL", "osmesa": "OSMesa"}
    if first is not None:
        if _loadable(libs[first]):
            return first
        other = "osmesa" if first == "egl" else "egl"
        if prefer is None and _loadable(libs[other]):
            warnings.warn(
                f"MUJOCO_GL={first} but lib{libs[first]} is missing; using {other}",
                stacklevel=2,
            )
            return other
        raise RenderError(_missing_message(first))
    if _loadable("EGL"):
        return "egl"
    if _loadable("OSMesa"):
        warnings.warn(
            "libEGL not found; falling back to OSMesa (software rendering, slower). "
            "Install EGL for speed (Debian/Ubuntu: apt install libegl1 libgl1-mesa-dri).",
            stacklevel=2,
        )
        return "osmesa"
    raise RenderError(_missing_message(None))


def _missing_message(which) -> str:
    what = "no headless OpenGL backend" if which is None else f"the {which} backend is missing"
    return (
        f"cannot render: {what} (libEGL and libOSMesa not found or not loadable). "
        "Install one: Debian/Ubuntu `apt install libegl1 libgl1-mesa-dri` (EGL, preferred) "
        "or `apt install libosmesa6` (OSMesa); then optionally set MUJOCO_GL=egl."
    )


def _gl_context(backend: str, width: int, height: int):
    # PyOpenGL reads PYOPENGL_PLATFORM once, at its first import.
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    if os.environ["PYOPENGL_PLATFORM"] != backend:
        raise RenderError(
            f"cannot use the {backend} backend: PYOPENGL_PLATFORM is already "
            f"{os.environ['PYOPENGL_PLATFORM']!r} in this process"
        )
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as e:  # noqa: BLE001 - any failure here means "cannot render"
        raise RenderError(
            f"cannot create a {backend} OpenGL context ({type(e).__name__}: {e}). "
            + _missing_message(backend).split(": ", 1)[1]
        ) from e
    return ctx


# --------------------------------------------------------------------------- texture


def aruco_texture(size: int = 480, marker_id: int = ARUCO_ID, dictionary: int = ARUCO_DICT):
    """The ArUco image (size, size, 3) uint8, black border to black border, from cv2.aruco.

    Returned as the printed marker looks; ``Renderer`` mirrors it into MuJoCo's texture
    layout (MuJoCo maps a box face's texture so that it would otherwise appear mirrored).
    """
    if not (isinstance(size, int | np.integer) and size >= 6):
        raise ValueError(f"size: an integer >= 6 pixels, got {size!r}")
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    if not 0 <= marker_id < d.bytesList.shape[0]:
        raise ValueError(f"marker_id: 0..{d.bytesList.shape[0] - 1}, got {marker_id}")
    img = cv2.aruco.generateImageMarker(d, int(marker_id), int(size))
    return np.repeat(img[:, :, None], 3, axis=2)


def _check_texture(tex, marker_id: int, dictionary: int) -> np.ndarray:
    """Validate a user texture: uint8 (S, S) or (S, S, 3) that decodes as ``marker_id``."""
    tex = np.asarray(tex)
    if tex.dtype != np.uint8 or tex.ndim not in (2, 3) or tex.shape[0] != tex.shape[1]:
        raise ValueError(
            f"texture: a square uint8 image (S, S) or (S, S, 3), got {tex.dtype} {tex.shape}"
        )
    if tex.ndim == 3 and tex.shape[2] != 3:
        raise ValueError(f"texture: 3 colour channels, got {tex.shape[2]}")
    if tex.ndim == 2:
        tex = np.repeat(tex[:, :, None], 3, axis=2)
    gray = cv2.cvtColor(tex, cv2.COLOR_RGB2GRAY)
    pad = max(tex.shape[0] // 6, 4)
    gray = cv2.copyMakeBorder(gray, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary))
    _, ids, _ = det.detectMarkers(gray)
    found = [] if ids is None else ids.ravel().tolist()
    if marker_id not in found:
        warnings.warn(
            f"texture: the image does not decode as ArUco id {marker_id} "
            f"(found {found or 'no marker'}); rendered frames will give valid=False",
            stacklevel=3,
        )
    return tex


# --------------------------------------------------------------------------- renderer


class Renderer:
    """Offscreen RGB(-D) renderer of the scene camera (``with Renderer(scene) as r:``).

    ``render(q, key)`` draws configuration ``q`` (6,) and adds the image noise. Sites and
    the gripper's collision capsule are hidden; shadows and the table's reflection are off
    by default (on, they cost ~5x on a software renderer).

    Args:
      scene: ``sj.load_scene()``; its MjModel is copied (the texture is written into the
        copy).
      width, height: image size; the intrinsics are the MJCF camera's (``scene.K`` at
        640x480).
      backend: "egl" or "osmesa"; None picks one (``gl_backend``).
      texture: the plate image, uint8 (S, S[, 3]) as printed; default ``aruco_texture()``.
      marker: draw the ArUco plate (geom group 4).
      shadows, reflections: MuJoCo's shadow and reflection passes.
      samples: multisample anti-aliasing samples (MuJoCo's ``offsamples``).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        width: int = 640,
        height: int = 480,
        backend: str | None = None,
        texture=None,
        marker: bool = True,
        shadows: bool = False,
        reflections: bool = False,
        samples: int = 4,
        marker_id: int = ARUCO_ID,
        dictionary: int = ARUCO_DICT,
    ):
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: a squeeze_jax Scene (sj.load_scene()), got {type(scene)}")
        for name, v in (("width", width), ("height", height)):
            if not (isinstance(v, int | np.integer) and 16 <= v <= 4096):
                raise ValueError(f"{name}: an integer in [16, 4096], got {v!r}")
        self.scene = scene
        self.width, self.height = int(width), int(height)
        self.backend = gl_backend(backend)
        m = copy.deepcopy(scene.mj_model)
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, self.height)
        m.vis.quality.offsamples = int(samples)
        self._write_texture(m, texture, marker_id, dictionary)
        self.model = m
        self.data = mujoco.MjData(m)
        self._ctx = _gl_context(self.backend, self.width, self.height)
        try:
            self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        except Exception as e:  # noqa: BLE001
            self._ctx.free()
            raise RenderError(f"cannot build MuJoCo's render context: {e}") from e
        self._scn = mujoco.MjvScene(m, maxgeom=1000)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = [1, 1, 1, 0, int(marker), 0]
        self._opt.sitegroup[:] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "realsense")
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._z = np.empty((self.height, self.width), np.float32)
        extent = m.stat.extent
        self._near, self._far = m.vis.map.znear * extent, m.vis.map.zfar * extent

    @staticmethod
    def _write_texture(m, texture, marker_id, dictionary):
        tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXTURE, "aruco")
        if tid < 0:
            raise ValueError("scene: the MJCF has no 'aruco' texture for the plate")
        w, h, nc = int(m.tex_width[tid]), int(m.tex_height[tid]), int(m.tex_nchannel[tid])
        if texture is None:
            tex = aruco_texture(w, marker_id, dictionary)
        else:
            tex = _check_texture(texture, marker_id, dictionary)
            tex = cv2.resize(tex, (w, h), interpolation=cv2.INTER_AREA)
        tex = np.ascontiguousarray(tex[::-1])  # MuJoCo stores texture rows bottom-up
        if nc == 4:
            tex = np.concatenate([tex, np.full(tex.shape[:2] + (1,), 255, np.uint8)], -1)
        adr = int(m.tex_adr[tid])
        m.tex_data[adr : adr + w * h * nc] = tex.reshape(-1)

    def render(
        self,
        q,
        key=None,
        *,
        color_sigma=COLOR_SIGMA,
        depth_sigma_m=DEPTH_SIGMA_M,
        depth: bool = True,
    ) -> Frame:
        """Render configuration ``q`` (6,). ``key`` (a JAX key or an int) seeds the noise;
        None renders noise-free."""
        if self._con is None:
            raise RenderError("render: this renderer was closed")
        q = np.asarray(q, np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q: a finite (6,) joint vector, got shape {q.shape}")
        for name, v in (("color_sigma", color_sigma), ("depth_sigma_m", depth_sigma_m)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: finite and >= 0, got {v}")
        self.data.qpos[:] = 0.0
        self.data.qpos[:6] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self._ctx.make_current()
        mujoco.mjv_updateScene(
            self.model,
            self.data,
            self._opt,
            None,
            self._cam,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scn,
        )
        mujoco.mjr_render(self._rect, self._scn, self._con)
        mujoco.mjr_readPixels(self._rgb, self._z if depth else None, self._rect, self._con)
        rgb = np.flipud(self._rgb)
        d = None
        if depth:
            z = np.flipud(self._z)
            d = (self._near / (1.0 - z * (1.0 - self._near / self._far))).astype(np.float32)
        if key is None:
            return Frame(rgb.copy(), d)
        rng = _rng(key)
        if color_sigma > 0:
            noisy = rgb / 255.0 + rng.normal(0.0, color_sigma, rgb.shape)
            rgb = np.clip(np.rint(noisy * 255.0), 0, 255).astype(np.uint8)
        else:
            rgb = rgb.copy()
        if depth and depth_sigma_m > 0:
            d = (d + rng.normal(0.0, depth_sigma_m, d.shape)).astype(np.float32)
        return Frame(rgb, d)

    def close(self) -> None:
        if getattr(self, "_con", None) is not None:
            self._ctx.make_current()
            self._con.free()
            self._con = None
            self._ctx.free()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def _rng(key) -> np.random.Generator:
    if isinstance(key, int | np.integer):
        return np.random.default_rng(int(key))
    data = np.asarray(
        jax.random.key_data(key)
        if jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key)
        else key
    )
    return np.random.default_rng(data.astype(np.uint32).ravel().tolist())


# --------------------------------------------------------------------------- estimation


def T_A_E(scene: Scene) -> np.ndarray:
    """The end-effector in the ArUco detection frame A, for the nominal plate mounting."""
    T_6_E = np.asarray(scene.T_6_E, np.float64)
    T_6_M = np.asarray(scene.T_6_M, np.float64)
    return np.linalg.inv(np.linalg.inv(T_6_E) @ T_6_M @ _T_M_ARUCO)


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
class RenderedMarker:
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
    side_m: float = 0.2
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

    @property
    def renderer(self) -> Renderer | None:
        if self._renderer is None and self._error is None:
            try:
                self._renderer = Renderer(self.scene, **self.renderer_kwargs)
            except RenderError as e:
                if self.strict:
                    raise
                self._error = str(e)
                warnings.warn(f"{e} All rendered estimates are invalid.", stacklevel=3)
        return self._renderer

    def _one(self, key, q):
        r = self.renderer
        if r is None:
            return None, MarkerDetection(
                np.eye(4), False, np.full((4, 2), np.nan), float("nan"), self._error or ""
            )
        frame = r.render(q, key, color_sigma=self.color_sigma, depth=False)
        det = marker_from_image(frame.rgb, self.K, side_m=self.side_m, max_rms_px=self.max_rms_px)
        return frame, det

    def details(self, key, q):
        """Per configuration in ``q`` (..., 6): (frames, detections, T_C_E_hat, valid)."""
        q = np.asarray(q, np.float64)
        if q.ndim < 1 or q.shape[-1] != 6:
            raise ValueError(f"q: shape (..., 6), got {q.shape}")
        flat = q.reshape(-1, 6)
        keys = jax.random.split(key, max(len(flat), 1))[: len(flat)]
        frames, dets = [], []
        for k, qq in zip(keys, flat):
            f, d = self._one(k, qq)
            frames.append(f)
            dets.append(d)
        T = np.stack([d.T_C_A @ self.T_A_E if d.valid else np.eye(4) for d in dets])
        valid = np.array([d.valid for d in dets], bool)
        return frames, dets, T.reshape(q.shape[:-1] + (4, 4)), valid.reshape(q.shape[:-1])

    def __call__(self, key, scene: Scene, q):
        if scene is not self.scene:
            raise ValueError("scene: RenderedMarker was built for another scene")
        _, _, T, valid = self.details(key, q)
        return T, valid

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --------------------------------------------------------------------------- comparison


def true_marker_corners_px(scene: Scene, q) -> tuple[np.ndarray, np.ndarray]:
    """Projected true plate corners (..., 4, 2) (IPPE_SQUARE order, nominal mounting) and
    the cosine of the viewing angle (...,) for configurations ``q`` (..., 6)."""
    from squeeze_jax import camera, kinematics
    from squeeze_jax.estimators import marker_corners

    q = jax.numpy.asarray(q)
    T_C_A = scene.T_C_R @ kinematics._fk_marker(scene, q) @ jax.numpy.asarray(_T_M_ARUCO, q.dtype)
    corners = jax.numpy.asarray(marker_corners(0.2), q.dtype)
    uv, _ = jax.vmap(lambda T: camera._project(scene.K, T, corners))(T_C_A.reshape(-1, 4, 4))
    t = T_C_A[..., :3, 3]
    cos_view = -jax.numpy.sum(T_C_A[..., :3, 2] * t, -1) / jax.numpy.linalg.norm(t, axis=-1)
    return np.asarray(uv).reshape(q.shape[:-1] + (4, 2)), np.asarray(cos_view)


def spearman(x, y) -> float:
    """Spearman's rank correlation of two 1-D samples (average ranks for ties)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.shape != y.shape or x.ndim != 1 or len(x) < 3:
        raise ValueError(f"x, y: equal 1-D samples of >= 3, got {x.shape} and {y.shape}")

    def ranks(a):
        order = np.argsort(a, kind="mergesort")
        r = np.empty(len(a))
        r[order] = np.arange(len(a), dtype=np.float64)
        _, inv, counts = np.unique(a, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, weights=r)
        return (sums / counts)[inv]

    return float(np.corrcoef(ranks(x), ranks(y))[0, 1])


def _pose_errors(T, T_true):
    et = np.linalg.norm(T[..., :3, 3] - T_true[..., :3, 3], axis=-1)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    c = np.clip((np.trace(Rt, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return et, np.arccos(c)


def compare_surrogate(
    scene: Scene,
    n: int = 1000,
    key=None,
    *,
    estimator=None,
    draws: int = 16,
    progress: bool = True,
) -> dict:
    """The rendered pipeline against the jitted ``marker`` surrogate on the same poses.

    ``n`` initial poses (``sj.sample_initial`` with ``key``; default PRNGKey(3_000_017), a
    key used for nothing else) are rendered and estimated once, and estimated by the
    surrogate (``estimator``, default ``estimators.make("marker")``) once and ``draws``
    times. Returns per-pose end-effector errors (m, rad) of both, their medians and IQRs,
    the rank correlation of the two single draws and of the render against the
    surrogate's mean over draws (its expected error at that pose), and corner statistics.
    """
    from squeeze_jax import estimators as est_lib
    from squeeze_jax import sampling

    key = jax.random.PRNGKey(3_000_017) if key is None else key
    est = estimator if estimator is not None else est_lib.make("marker")
    k_pose, k_render, k_sur = jax.random.split(key, 3)
    s = jax.jit(lambda k: sampling.sample_initial(scene, k, n))(k_pose)
    ok = np.asarray(s.ok)
    q = np.asarray(s.q)[ok]
    T_true = np.asarray(scene.T_C_R @ s.T_R_E)[ok]
    rm = RenderedMarker(scene, strict=True)
    keys = jax.random.split(k_render, len(q))
    it = range(len(q))
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="render + detect", unit="frame")
    T_r, v_r, C = np.empty((len(q), 4, 4)), np.empty(len(q), bool), np.empty((len(q), 4, 2))
    for i in it:
        _, d = rm._one(keys[i], q[i])
        T_r[i] = d.T_C_A @ rm.T_A_E if d.valid else np.eye(4)
        v_r[i], C[i] = d.valid, d.corners
    rm.close()
    f = jax.jit(lambda k, qq: est(k, scene, qq))
    qj = jax.numpy.asarray(q)
    T_s, v_s = (np.asarray(x) for x in f(k_sur, qj))
    draws_out = [f(k, qj) for k in jax.random.split(k_sur, draws)]
    T_d = np.stack([np.asarray(T) for T, _ in draws_out])
    v_d = np.stack([np.asarray(v) for _, v in draws_out])
    et_r, er_r = _pose_errors(T_r, T_true)
    et_s, er_s = _pose_errors(T_s, T_true)
    et_d, er_d = _pose_errors(T_d, T_true[None])
    both = v_r & v_s & v_d.all(0)
    uv, cos_view = true_marker_corners_px(scene, q)
    dr = (C - uv)[v_r]
    m = est.measurements(k_sur, scene, qj) if hasattr(est, "measurements") else None
    out = {
        "n": int(len(q)),
        "valid_render": float(v_r.mean()),
        "valid_surrogate": float(v_s.mean()),
        "both": both,
        "et_render": et_r,
        "er_render": er_r,
        "et_surrogate": et_s,
        "er_surrogate": er_s,
        "et_surrogate_mean": et_d.mean(0),
        "er_surrogate_mean": er_d.mean(0),
        "corner_rms_render_px": float(np.sqrt(np.mean(dr**2))),
        "corner_bias_render_px": np.mean(dr, axis=(0, 1)),
        "cos_view": cos_view,
    }
    if m is not None and "uv" in m:
        out["corner_rms_surrogate_px"] = float(np.sqrt(np.mean((np.asarray(m["uv"]) - uv) ** 2)))
    for k in ("et", "er"):
        r, s_ = out[f"{k}_render"][both], out[f"{k}_surrogate"][both]
        out[f"{k}_median_render"] = float(np.median(r))
        out[f"{k}_median_surrogate"] = float(np.median(s_))
        out[f"{k}_iqr_render"] = float(np.subtract(*np.percentile(r, [75, 25])))
        out[f"{k}_iqr_surrogate"] = float(np.subtract(*np.percentile(s_, [75, 25])))
        out[f"{k}_spearman"] = spearman(r, s_)
        out[f"{k}_spearman_expected"] = spearman(r, out[f"{k}_surrogate_mean"][both])
    return out


def plot_comparison(cmp: dict, path) -> None:
    """Scatter of rendered vs surrogate end-effector errors (εt cm, εr °) per pose."""
    from squeeze_jax.report import _plt, _save

    plt = _plt()
    b = cmp["both"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    for ax, k, scale, unit in ((axes[0], "et", 100.0, "cm"), (axes[1], "er", 180 / np.pi, "°")):
        r, s = cmp[f"{k}_render"][b] * scale, cmp[f"{k}_surrogate"][b] * scale
        ax.scatter(r, s, s=6, alpha=0.5, label="one surrogate draw")
        ax.scatter(
            r,
            cmp[f"{k}_surrogate_mean"][b] * scale,
            s=6,
            alpha=0.5,
            label="surrogate mean of draws",
        )
        hi = float(np.percentile(np.concatenate([r, s]), 99.5))
        ax.plot([0, hi], [0, hi], "k--", lw=1, label="equal")
        ax.axvline(np.median(r), color="C2", lw=1, label="render median")
        ax.axhline(np.median(s), color="C3", lw=1, label="surrogate median")
        ax.set_xlim(0, hi)
        ax.set_ylim(0, hi)
        sym = "εt" if k == "et" else "εr"
        ax.set_xlabel(f"rendered pipeline {sym} ({unit})")
        ax.set_ylabel(f"jitted surrogate {sym} ({unit})")
        ax.set_title(
            f"{sym}: Spearman ρ {cmp[f'{k}_spearman']:.2f} (mean of draws "
            f"{cmp[f'{k}_spearman_expected']:.2f})",
            fontsize=10,
        )
        ax.legend(fontsize=7)
    fig.suptitle(f"End-effector error per pose, {int(b.sum())} poses: rendered ArUco vs surrogate")
    fig.tight_layout()
    _save(fig, path)


# --------------------------------------------------------------------------- rollouts


def _draw_overlay(frame_rgb, det: MarkerDetection, T_C_A_true, K, text_lines):
    """BGR image with the detected corners, true (thin) and estimated (thick) axes, text."""
    img = np.ascontiguousarray(frame_rgb[:, :, ::-1])
    if np.all(np.isfinite(det.corners)):
        cv2.aruco.drawDetectedMarkers(
            img, [det.corners.reshape(1, 4, 2).astype(np.float32)], np.array([[ARUCO_ID]])
        )
    for T, thick in ((T_C_A_true, 1), (det.T_C_A if det.valid else None, 3)):
        if T is None or T[2, 3] <= 0:
            continue
        rvec = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0]
        cv2.drawFrameAxes(img, K, None, rvec, T[:3, 3].reshape(3, 1), 0.08, thick)
    y = 22
    for line in text_lines:
        cv2.putText(img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(
            img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA
        )
        y += 22
    return img


def rollout(
    env,
    act,
    key,
    episodes: int,
    estimator: RenderedMarker,
    *,
    video_dir=None,
    video_episodes: int = 0,
    fps: float = 2.0,
    progress: bool = True,
):
    """``evaluation.rollout`` with every estimate taken from a rendered image (host loop).

    The initial poses are ``env.reset``'s for ``key`` (the same as the jitted rollout's
    with that key); the estimate there and after every move comes from ``estimator``
    (``RenderedMarker``) instead of the surrogate. ``act(obs, key) -> action`` is vmapped
    and jitted; moves use ``env.move`` (IK and validity, jitted). Returns an
    ``evaluation.Rollout`` whose states hold the rendered estimates (and ``add_0`` / ``add_n``
    the reward's ADD of them, ``env.reward_add``), so the report code
    applies unchanged. With ``video_dir``, the first ``video_episodes`` episodes are
    written as ``episode_XXX.mp4`` (overlays: detected corners, true axes thin, estimated
    axes thick, the action and the single-pose hand-eye error).
    """
    import jax.numpy as jnp

    from squeeze_jax.calibration import _calibrate
    from squeeze_jax.env import STOP
    from squeeze_jax.evaluation import Rollout
    from squeeze_jax.report import ACTION_NAMES

    if estimator.scene is not env.scene:
        raise ValueError("estimator: built for another scene than env.scene")
    scene = env.scene
    k_reset, k_run = jax.random.split(key)
    state, _ = jax.jit(jax.vmap(env.reset))(jax.random.split(k_reset, episodes))
    observe = jax.jit(jax.vmap(env.observe))
    move = jax.jit(jax.vmap(env.move))
    policy = jax.jit(jax.vmap(act))
    T_C_R = np.asarray(scene.T_C_R, np.float64)
    T_E_A = np.linalg.inv(estimator.T_A_E)
    K = estimator.K
    n_video = min(int(video_episodes), episodes) if video_dir is not None else 0
    writers = {}
    if n_video:
        from pathlib import Path

        vdir = Path(video_dir)
        vdir.mkdir(parents=True, exist_ok=True)
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        for e in range(n_video):
            w = cv2.VideoWriter(
                str(vdir / f"episode_{e:03d}.mp4"),
                fourcc,
                fps,
                (estimator.renderer.width, estimator.renderer.height),
            )
            if not w.isOpened():
                raise RenderError(f"cannot open a video writer for {vdir}")
            writers[e] = w

    def he_error_cm(T_hat, T_R_E):
        T = np.asarray(_calibrate(jnp.asarray(T_hat), jnp.asarray(T_R_E)))
        return float(np.linalg.norm(T[:3, 3] - T_C_R[:3, 3]) * 100)

    def estimate(k, qs, T_R_Es, idx, step, actions):
        """Rendered estimates for episodes ``idx``; writes their video frames."""
        keys = jax.random.split(k, episodes)
        T = np.tile(np.eye(4), (len(idx), 1, 1))
        ok = np.zeros(len(idx), bool)
        for j, e in enumerate(idx):
            frame, det = estimator._one(keys[e], qs[e])
            ok[j] = det.valid
            T[j] = det.T_C_A @ estimator.T_A_E if det.valid else np.eye(4)
            if e in writers and frame is not None:
                T_R_E = np.asarray(T_R_Es[e], np.float64)
                a = actions[e] if actions is not None else None
                he = he_error_cm(T[j], T_R_E) if det.valid else float("nan")
                lines = [
                    f"episode {e}  step {step}  action {ACTION_NAMES[a] if a is not None else '-'}",
                    f"hand-eye et {he:.2f} cm" if det.valid else f"invalid: {det.reason}"[:70],
                    "thin axes: truth  thick axes: estimate",
                ]
                img = _draw_overlay(frame.rgb, det, T_C_R @ T_R_E @ T_E_A, K, lines)
                writers[e].write(img)
        return T, ok

    reward_add = jax.jit(jax.vmap(env.reward_add))

    def with_estimates(st, idx, T, ok):
        T_all = np.array(st.T_C_E_hat, np.float64)
        ok_all = np.array(st.est_valid)
        T_all[idx], ok_all[idx] = T, ok
        T_j = jnp.asarray(T_all, st.T_C_E_hat.dtype)
        ok_j = jnp.asarray(ok_all)
        return T_j, ok_j

    qs = np.asarray(state.q, np.float64)
    all_idx = np.arange(episodes)
    k_run, k0 = jax.random.split(k_run)
    T0, ok0 = estimate(k0, qs, np.asarray(state.T_R_E), all_idx, 0, None)
    T_j, ok_j = with_estimates(state, all_idx, T0, ok0)
    add0 = reward_add(state.T_R_E, T_j, ok_j)
    state = state.replace(T_C_E_hat=T_j, est_valid=ok_j, add_0=add0, add_n=add0)
    initial = state
    obs = observe(state)
    done = np.zeros(episodes, bool)
    stopped = np.zeros(episodes, bool)
    length = np.zeros(episodes, np.int32)
    actions_log = np.full((episodes, env.config.max_steps), -1, np.int32)
    steps = range(env.config.max_steps)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="rendered rollout", unit="step")
    for n, k in zip(steps, jax.random.split(k_run, env.config.max_steps)):
        if done.all():
            break
        k_act, k_img = jax.random.split(k)
        a = np.asarray(policy(obs, jax.random.split(k_act, episodes)))
        a = np.where(done, STOP, a)
        mv = move(state, jnp.asarray(a))
        moved = np.asarray(mv.moved) & ~done
        active = ~done
        actions_log[active, n] = a[active]
        length += active
        stopped |= active & (a == STOP)
        q_new = np.where(moved[:, None], np.asarray(mv.q), np.asarray(state.q))
        state = state.replace(
            q=jnp.asarray(q_new, state.q.dtype),
            T_R_E=jnp.where(moved[:, None, None], mv.T_R_E, state.T_R_E),
            pose6_cmd=jnp.where(moved[:, None], mv.pose6_cmd, state.pose6_cmd),
            n=jnp.where(active, state.n + 1, state.n).astype(state.n.dtype),
        )
        idx = np.flatnonzero(moved)
        if len(idx):
            T, ok = estimate(k_img, q_new, np.asarray(state.T_R_E), idx, n + 1, a)
            T_j, ok_j = with_estimates(state, idx, T, ok)
            add = reward_add(state.T_R_E, T_j, ok_j)
            add_n = jnp.where(jnp.asarray(moved), add, state.add_n)
            state = state.replace(T_C_E_hat=T_j, est_valid=ok_j, add_n=add_n)
        obs = observe(state)
        done = done | (a == STOP) | (np.asarray(state.n) >= env.config.max_steps)
    for w in writers.values():
        w.release()
    return Rollout(
        initial, state, jnp.asarray(actions_log), jnp.asarray(stopped), jnp.asarray(length)
    )
