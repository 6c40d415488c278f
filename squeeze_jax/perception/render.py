"""Rendered camera views of the scene (host code, not jittable).

MuJoCo's offscreen renderer draws what the eye-to-hand camera sees (RGB and depth at
640x480, the MJCF camera's intrinsics, i.e. ``scene.K``), with the ArUco DICT_4X4_50 id 1
image drawn into the plate's texture by ``cv2.aruco`` when the renderer is built (the MJCF
ships no image). The paper's image noise (IV-A: Gaussian, σ 0.007 on colour in [0, 1],
σ 0.1 m on depth) is added per frame from a key. The estimators that read these frames
live beside this module (``aruco``, ``keypoints``, ``rgbd``).

Headless rendering needs EGL (Mesa's software EGL works on CPU-only machines) or OSMesa.
The backend is picked from ``MUJOCO_GL`` if set to ``egl`` / ``osmesa``, else EGL, else
OSMesa with a warning; with neither, ``RenderError`` says what to install.

Frames: C camera (OpenCV: x right, y down, z forward), A the ArUco detection frame (z out
of the printed face, toward the camera), M the plate's MJCF frame, E the end-effector.
"""

from __future__ import annotations

import copy
import ctypes.util
import os
import warnings
from typing import NamedTuple

import cv2
import jax
import mujoco
import numpy as np

from squeeze_jax.robot.scene import Scene

__all__ = [
    "COLOR_SIGMA",
    "DEPTH_SIGMA_M",
    "RenderError",
    "Frame",
    "ImageDetection",
    "Renderer",
    "aruco_texture",
    "gl_backend",
]

COLOR_SIGMA = 0.007  # paper IV-A: colour noise std (image in [0, 1])
DEPTH_SIGMA_M = 0.1  # paper IV-A: depth noise std (m)
ARUCO_DICT = cv2.aruco.DICT_4X4_50
ARUCO_ID = 1
T_M_ARUCO = np.diag([1.0, -1.0, -1.0, 1.0])  # as estimators.marker.T_M_ARUCO (see there)


class RenderError(RuntimeError):
    """No usable headless OpenGL backend, or the renderer could not be built."""


class ImageDetection(NamedTuple):
    """One image estimator's reading of one frame (``perception.image_estimators``)."""

    T_C_E: np.ndarray  # (4, 4) the end-effector in the camera; identity if invalid
    valid: bool
    uv: np.ndarray  # (N, 2) the image points it used (marker corners, keypoints)
    reason: str  # "" if valid


class Frame(NamedTuple):
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray | None  # (H, W) float32, metres along the optical axis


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

    ``render(q, key)`` draws configuration ``q`` (n,) and adds the image noise. Sites and
    the gripper's collision capsule are hidden; shadows and the table's reflection are off
    by default (on, they cost ~5x on a software renderer).

    Args:
      scene: ``sj.load_scene()``; its MjModel is copied (the texture is written into the
        copy).
      width, height: image size; default the scene camera's resolution, at which
        ``scene.K`` holds.
      backend: "egl" or "osmesa"; None picks one (``gl_backend``).
      texture: the plate image, uint8 (S, S[, 3]) as printed; default ``aruco_texture()``.
      marker: draw the ArUco plate (geom group 4).
      shadows, reflections: MuJoCo's shadow and reflection passes.
      samples: multisample anti-aliasing samples (MuJoCo's ``offsamples``).
      mj_model: draw this MjModel instead of ``scene.mj_model`` (copied); it must have the
        scene's joints first in ``qpos`` (e.g. the scene with distractor geoms added, as
        ``perception.dataset`` builds it).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        width: int | None = None,
        height: int | None = None,
        backend: str | None = None,
        texture=None,
        marker: bool = True,
        shadows: bool = False,
        reflections: bool = False,
        samples: int = 4,
        marker_id: int = ARUCO_ID,
        dictionary: int = ARUCO_DICT,
        mj_model=None,
    ):
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: a squeeze_jax Scene (sj.load_scene()), got {type(scene)}")
        width = scene.image_size[0] if width is None else width
        height = scene.image_size[1] if height is None else height
        for name, v in (("width", width), ("height", height)):
            if not (isinstance(v, int | np.integer) and 16 <= v <= 4096):
                raise ValueError(f"{name}: an integer in [16, 4096], got {v!r}")
        self.scene = scene
        self.width, self.height = int(width), int(height)
        self.backend = gl_backend(backend)
        base = scene.mj_model if mj_model is None else mj_model
        if not isinstance(base, mujoco.MjModel) or base.nq != scene.n_joints:
            raise ValueError(f"mj_model: a mujoco.MjModel with the scene's {scene.n_joints} joints")
        m = copy.deepcopy(base)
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
        self._cam.fixedcamid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, scene.names[1])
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
        """Render configuration ``q`` (n,). ``key`` (a JAX key or an int) seeds the noise;
        None renders noise-free."""
        if self._con is None:
            raise RenderError("render: this renderer was closed")
        q = np.asarray(q, np.float64)
        n = self.model.nq
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q: a finite ({n},) joint vector, got shape {q.shape}")
        for name, v in (("color_sigma", color_sigma), ("depth_sigma_m", depth_sigma_m)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: finite and >= 0, got {v}")
        self.data.qpos[:] = q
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


class RendersAtQ:
    """Shared by the estimators that render at ``q`` and then estimate (``RenderedMarker``,
    ``RenderedEstimator``): a renderer built on first use, and the loop over configurations.

    Subclasses are dataclasses with the fields ``scene``, ``strict``, ``renderer_kwargs``,
    ``_renderer`` and ``_error``, and a method ``_estimate(key, q) -> (frame, detection,
    T_C_E_hat, valid)`` for one configuration. Without an OpenGL backend the first use warns
    and every estimate is invalid (``strict=True`` raises instead).
    """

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

    def details(self, key, q):
        """Per configuration in ``q`` (..., n_joints): (frames, detections, T_C_E_hat,
        valid)."""
        q = np.asarray(q, np.float64)
        n = self.scene.n_joints
        if q.ndim < 1 or q.shape[-1] != n:
            raise ValueError(f"q: shape (..., {n}) for this scene's {n} joints, got {q.shape}")
        flat = q.reshape(-1, n)
        keys = jax.random.split(key, max(len(flat), 1))[: len(flat)]
        out = [self._estimate(k, qq) for k, qq in zip(keys, flat)]
        frames = [o[0] for o in out]
        dets = [o[1] for o in out]
        T = np.stack([o[2] for o in out]) if out else np.zeros((0, 4, 4))
        valid = np.array([o[3] for o in out], bool)
        return frames, dets, T.reshape(q.shape[:-1] + (4, 4)), valid.reshape(q.shape[:-1])

    def __call__(self, key, scene: Scene, q):
        if scene is not self.scene:
            raise ValueError(f"scene: this {type(self).__name__} was built for another scene")
        _, _, T, valid = self.details(key, q)
        return T, valid

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _rng(key) -> np.random.Generator:
    if isinstance(key, int | np.integer):
        return np.random.default_rng(int(key))
    data = np.asarray(
        jax.random.key_data(key)
        if jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key)
        else key
    )
    return np.random.default_rng(data.astype(np.uint32).ravel().tolist())
