"""Image estimators by name, and the wrapper that renders at ``q`` and then estimates.

An image estimator is a plain callable on one camera frame,
``estimate(frame, scene) -> (T_C_E_hat, valid)`` (``frame`` as ``Renderer.render`` returns
it), with ``detect(frame, scene)`` giving the same estimate with what it read off the image
(points for overlays, a ``reason`` when invalid). Four are registered:

=====================  ==================================================================
``marker``             cv2.aruco + IPPE_SQUARE PnP on the 20 cm plate (``aruco``)
``keypoint_cnn``       the learned two-stage keypoint network + our PnP (``keypoints``), the
                       DOPE analogue; RGB only
``keypoint_cnn_tta``   ``keypoint_cnn`` with test-time shift averaging: the fine stage reads
                       16 windows offset by -1..+2 px and averages the keypoints, so its error
                       is smoother in the pose (``keypoints.predict``)
``keypoint_cnn_rgbd``  ``keypoint_cnn``'s pose refined by ICP of the gripper's model points
                       against the depth image (``rgbd``, small_gicp), the DenseFusion
                       analogue
=====================  ==================================================================

Names are looked up in a registry (``core.registry``), never imported: these four, plus
what the running process registered itself (``register_image_estimator(NAME, estimate)``,
or the ``module:function`` a command-line ``--image-estimator`` imported,
``import_image_estimator``). A name read from a file (a run's or a surrogate's
``config.json``) resolves only through it (``resolve``), so a downloaded model folder
never runs its own code.

What an estimator does wrong is recorded, never raised, by ``run_estimator``: one that
raises, returns a non-finite or wrongly shaped pose, or a rotation that is not one, gives
an invalid estimate with a status code (``STATUS``). Two optional attributes say how to
render for it: ``needs_depth`` and ``needs_marker``.

``RenderedEstimator(scene, NAME)`` gives any of them the jitted estimators' signature,
``est(key, scene, q) -> (T_C_E_hat, valid)``: it renders configuration ``q`` with the
paper's image noise (from ``key``) and estimates from the frame. Host code, not jittable.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from typing import Any

import numpy as np

from squeeze_jax.core.registry import Registry
from squeeze_jax.perception import aruco
from squeeze_jax.perception.render import COLOR_SIGMA, DEPTH_SIGMA_M, ImageDetection, RendersAtQ
from squeeze_jax.robot.scene import Scene

__all__ = [
    "FAMILY_OF",
    "IMAGE_ESTIMATORS",
    "STATUS",
    "CallableEstimator",
    "CollectError",
    "ImageDetection",
    "MarkerImageEstimator",
    "RGBDKeypointEstimator",
    "RenderedEstimator",
    "image_estimator",
    "import_image_estimator",
    "imported_image_estimators",
    "is_registered",
    "register_image_estimator",
    "registered_image_estimators",
    "resolve",
    "run_estimator",
]

IMAGE_ESTIMATORS = ("marker", "keypoint_cnn", "keypoint_cnn_tta", "keypoint_cnn_rgbd")
# The jitted family whose action steps and agent recipe a registered estimator takes
# (any other name: "depth").
FAMILY_OF = {
    "marker": "marker",
    "keypoint_cnn": "keypoint",
    "keypoint_cnn_tta": "keypoint",
    "keypoint_cnn_rgbd": "depth",
}
TTA_SHIFTS = 4  # keypoint_cnn_tta: 4 x 4 window offsets
# Status of one estimate: why it is invalid (0: valid; 6: distill.collect had no renderer).
STATUS = {
    0: "valid",
    1: "estimator: invalid",
    2: "estimator raised",
    3: "non-finite pose",
    4: "wrong output (shape or type)",
    5: "not a rigid transform",
    6: "no renderer",
}


class CollectError(ValueError):
    """A bad estimator spec, a bad sample set or a shard folder made for other samples
    (``distill.collect`` raises the last two)."""


def _rgb(frame):
    return getattr(frame, "rgb", frame)


@dataclasses.dataclass(eq=False)
class MarkerImageEstimator:
    """``marker``: ArUco detection and IPPE_SQUARE PnP, then the nominal plate mounting.

    ``detect`` raises ``ValueError`` for a frame that is not of ``scene.image_size``: the
    scene's intrinsics K are for that size, and PnP with them on another resolution gives
    a confident pose tens of centimetres off (a caller's mistake, never the image's).
    """

    side_m: float | None = None  # None: the scene's marker side
    max_rms_px: float = 3.0
    name: str = "marker"
    needs_depth: bool = False

    def detect(self, frame, scene: Scene) -> ImageDetection:
        shape = np.shape(_rgb(frame))[:2]
        W, H = (int(v) for v in scene.image_size)
        if tuple(shape) != (H, W):
            size = "x".join(map(str, shape[::-1])) if len(shape) == 2 else f"shape {shape}"
            raise ValueError(
                f"frame: {size} pixels, but scene.image_size is {W}x{H} (its intrinsics K "
                "are for that size): use frames of that camera, or a scene for this one"
            )
        K = np.asarray(scene.K, np.float64)
        side = self.side_m if self.side_m is not None else scene.marker_side
        d = aruco.marker_from_image(_rgb(frame), K, side_m=side, max_rms_px=self.max_rms_px)
        T = d.T_C_A @ aruco.T_A_E(scene) if d.valid else np.eye(4)
        return ImageDetection(T, bool(d.valid), d.corners, d.reason)

    def __call__(self, frame, scene: Scene):
        d = self.detect(frame, scene)
        return d.T_C_E, d.valid


@dataclasses.dataclass(eq=False)
class RGBDKeypointEstimator:
    """``keypoint_cnn_rgbd``: the keypoint network's pose, refined by ICP on the depth.

    The RGB estimate seeds ``rgbd.refine`` (the gripper's model points registered to the
    depth pixels around it by small_gicp). Invalid if the RGB estimate is, or if the
    refinement fails (too few depth points, no convergence, a correction beyond its
    bounds); with ``fallback=True`` a failed refinement keeps the RGB pose instead.
    """

    keypoints: Any = None  # a KeypointEstimator (None: the shipped network)
    fallback: bool = False
    refine_kwargs: dict = dataclasses.field(default_factory=dict)
    name: str = "keypoint_cnn_rgbd"
    needs_depth: bool = True

    def __post_init__(self):
        if self.keypoints is None:
            from squeeze_jax.perception.keypoints import KeypointEstimator

            self.keypoints = KeypointEstimator()

    def detect(self, frame, scene: Scene) -> ImageDetection:
        if getattr(frame, "depth", None) is None:
            raise ValueError(
                "frame: keypoint_cnn_rgbd needs a depth image (render with depth=True)"
            )
        return self.refine_detection(frame, scene, self.keypoints.detect(frame, scene))

    def refine_detection(self, frame, scene: Scene, d) -> ImageDetection:
        """The refinement of the keypoint network's detection ``d`` of ``frame``."""
        from squeeze_jax.perception import rgbd

        if not d.valid:
            return ImageDetection(np.eye(4), False, d.uv, d.reason)
        r = rgbd.refine(
            frame.depth,
            np.asarray(scene.K, np.float64),
            d.T_C_E,
            np.asarray(scene.points_E, np.float64),
            normals_E=np.asarray(scene.normals_E, np.float64),
            **self.refine_kwargs,
        )
        if r.valid:
            return ImageDetection(np.asarray(r.T_C_E, np.float64), True, d.uv, "")
        if self.fallback:
            return ImageDetection(d.T_C_E, True, d.uv, "")
        return ImageDetection(np.eye(4), False, d.uv, f"depth refinement: {r.reason}")

    def __call__(self, frame, scene: Scene):
        d = self.detect(frame, scene)
        return d.T_C_E, d.valid


def _build_builtin(name: str, **kwargs):
    """The built-in image estimator ``name`` built with ``kwargs`` (``image_estimator``)."""
    if name == "marker":
        return MarkerImageEstimator(**kwargs)
    from squeeze_jax.perception.keypoints import KeypointEstimator

    rgbd_kw = {k: kwargs.pop(k) for k in ("fallback", "refine_kwargs") if k in kwargs}
    if name != "keypoint_cnn_rgbd" and rgbd_kw:
        raise ValueError(f"{name}: unknown arguments {sorted(rgbd_kw)}")
    if name == "keypoint_cnn_tta":
        kwargs = {"shifts": TTA_SHIFTS, "name": name, **kwargs}
    kp = KeypointEstimator(**kwargs)
    if name == "keypoint_cnn_tta":
        kp.needs_depth = False  # RGB only; distill.py need not render depth for it
    return RGBDKeypointEstimator(kp, **rgbd_kw) if name == "keypoint_cnn_rgbd" else kp


def _new_registry() -> Registry:
    """A registry holding the four built-ins: each entry's ``build`` is its constructor and
    its ``family`` the jitted family it follows (``FAMILY_OF``). A name the process
    registers holds the ``estimate`` itself (family None)."""
    reg = Registry("image estimator")
    for name in IMAGE_ESTIMATORS:
        reg.register(name, functools.partial(_build_builtin, name), family=FAMILY_OF[name])
    return reg


_REGISTRY = _new_registry()
# The specs import_image_estimator imported (a spawned worker imports them again).
_IMPORTED: set = set()


def register_image_estimator(name: str, estimate) -> None:
    """Register ``estimate(frame, scene) -> (T_C_E_hat, valid)`` under ``name`` for this
    process, so that names in files (a run's ``config.json``: ``estimators.make("rendered",
    image_estimator=NAME)``, ``sj.make_env``, ``sj.deploy``) and ``image_estimator(NAME)``
    find it. The four built-in names cannot be replaced; registering the same callable
    twice is a no-op, another callable under a taken name an error."""
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ValueError(f"name: a non-empty name without surrounding spaces, got {name!r}")
    if name in IMAGE_ESTIMATORS:
        raise ValueError(f"name: {name!r} is a built-in image estimator; choose another name")
    if not callable(estimate):
        raise ValueError(
            "estimate: a callable (frame, scene) -> (T_C_E_hat, valid), "
            f"got {type(estimate).__name__}"
        )
    if name in _REGISTRY and _REGISTRY.entry(name).build is not estimate:
        raise ValueError(f"name: {name!r} is already registered to another estimator")
    _REGISTRY.register(name, estimate)


def is_registered(name) -> bool:
    """Whether ``name`` is a built-in or registered image estimator of this process."""
    return name in _REGISTRY


def registered_image_estimators() -> tuple[str, ...]:
    """The built-in names, then those this process registered (in order)."""
    return _REGISTRY.names()


def imported_image_estimators() -> tuple[str, ...]:
    """The ``module:function`` specs that ``import_image_estimator`` imported in this
    process (a spawned worker imports them again to find them by name)."""
    return tuple(sorted(_IMPORTED))


def image_estimator(name: str, **kwargs):
    """The image-level estimator ``NAME`` (one of ``IMAGE_ESTIMATORS``, or a name this
    process registered, ``register_image_estimator``; never imported):
    ``estimate(frame, scene) -> (T_C_E_hat, valid)``.

    ``kwargs`` go to its constructor: ``MarkerImageEstimator`` for ``marker``;
    ``KeypointEstimator`` (``weights=`` a path or ``KeypointWeights``, thresholds) for
    ``keypoint_cnn`` and ``keypoint_cnn_tta``; for ``keypoint_cnn_rgbd``, ``weights=`` and
    the thresholds go to the keypoint network and ``fallback=`` / ``refine_kwargs=`` to
    ``RGBDKeypointEstimator``.
    """
    if name in IMAGE_ESTIMATORS:
        return _REGISTRY.make(name, **kwargs)
    if is_registered(name):
        if kwargs:
            raise ValueError(f"{name}: a registered estimator takes no arguments: {sorted(kwargs)}")
        return _REGISTRY.entry(name).build
    raise ValueError(f"name: one of {registered_image_estimators()}, got {name!r}")


# --------------------------------------------------------------------------- specs


def _not_registered(spec: str) -> str:
    return (
        f"{spec!r} is not a registered image estimator; names in files never import code. "
        f"To use your own estimator, pass --image-estimator {spec} (eval.py, train.py, "
        "distill.py) or register it in Python "
        "(sj.perception.image_estimators.register_image_estimator)"
    )


def resolve(spec):
    """The image estimator named by ``spec``: a callable (returned as is) or a name
    registered in this process (``registered_image_estimators()``: the four built-ins,
    ``register_image_estimator``, or a ``module:function`` that ``import_image_estimator``
    imported). Never imports anything: ``spec`` may come from a file (a run's or a
    surrogate's ``config.json``)."""
    if callable(spec):
        return spec
    if not isinstance(spec, str) or not spec:
        raise CollectError(f"image estimator: a name or 'module:function', got {spec!r}")
    if is_registered(spec):
        return image_estimator(spec)
    if ":" in spec:
        raise CollectError(f"image estimator: {_not_registered(spec)}")
    raise CollectError(
        f"image estimator: {spec!r} is neither one of {registered_image_estimators()} "
        "nor 'module:function'"
    )


def _split_spec(spec) -> tuple[str, str]:
    """(module, attribute path) of ``"module:function"``; both dotted Python names."""
    if not isinstance(spec, str) or ":" not in spec:
        raise CollectError(f"image estimator: a name or 'module:function', got {spec!r}")
    mod_name, attr = spec.split(":", 1)
    for what, name in (("module", mod_name), ("function", attr)):
        if not name:
            raise CollectError(f"image estimator {spec!r}: the {what} name is empty")
        if not all(part.isidentifier() for part in name.split(".")):
            raise CollectError(
                f"image estimator {spec!r}: {name!r} is not a dotted {what} name"
                + (" (relative imports are refused)" if name.startswith(".") else "")
            )
    return mod_name, attr


def import_image_estimator(spec):
    """Import the image estimator ``"module:function"`` (``function`` may be an attribute
    path) and register it under ``spec`` for this process, so that ``resolve`` and
    ``estimators.make("rendered", image_estimator=spec)`` find it; a registered name is
    returned as ``resolve`` gives it. The explicit act of a caller: the CLIs call it for
    their own ``--image-estimator`` argument, never for a name read from a file. Whatever
    the import does wrong (no such module, a syntax error, an exception the module raises,
    a missing or non-callable attribute) is a ``CollectError`` naming ``spec`` and the
    cause."""
    if is_registered(spec) or callable(spec):
        return resolve(spec)
    if isinstance(spec, str) and ":" not in spec:
        return resolve(spec)  # the "neither one of" error
    mod_name, attr = _split_spec(spec)
    try:
        obj = importlib.import_module(mod_name)
    except (Exception, SystemExit) as e:  # noqa: BLE001 - any failure of user code on import
        what = "cannot import" if isinstance(e, ImportError) else "importing raised"
        raise CollectError(
            f"image estimator {spec!r}: {what} {mod_name!r}: {type(e).__name__}: {e}"
        ) from e
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except Exception as e:  # noqa: BLE001 - AttributeError or a module's __getattr__
            raise CollectError(f"image estimator {spec!r}: {mod_name} has no {attr!r}") from e
    if not callable(obj):
        raise CollectError(f"image estimator {spec!r}: {attr} is not callable")
    register_image_estimator(spec, obj)
    _IMPORTED.add(spec)
    return obj


def _check_output(out) -> tuple[np.ndarray, bool, int]:
    try:
        T, valid = out
        T = np.asarray(T, np.float64)
        valid = bool(np.asarray(valid))
    except Exception:  # noqa: BLE001 - any malformed return is a malformed return
        return np.eye(4), False, 4
    if T.shape != (4, 4):
        return np.eye(4), False, 4
    if not np.all(np.isfinite(T)):
        return np.eye(4), False, 3
    R = T[:3, :3]
    if (
        np.abs(R @ R.T - np.eye(3)).max() > 1e-3
        or abs(np.linalg.det(R) - 1) > 1e-3
        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6
    ):
        return np.eye(4), False, 5
    if not valid:
        return T, False, 1
    return T, True, 0


def run_estimator(estimator, frame, scene) -> tuple[np.ndarray, bool, int, str]:
    """``estimator(frame, scene)`` made safe: (T_C_E_hat, valid, status, message)."""
    try:
        out = estimator(frame, scene)
    except Exception as e:  # noqa: BLE001 - a failing estimator is a sample, not a crash
        return np.eye(4), False, 2, f"{type(e).__name__}: {e}"[:200]
    T, valid, status = _check_output(out)
    return T, valid, status, "" if status in (0, 1) else STATUS[status]


# --------------------------------------------------------------------------- wrappers


@dataclasses.dataclass(eq=False)
class CallableEstimator:
    """A plain ``estimate(frame, scene) -> (T_C_E_hat, valid)`` given ``detect``: an
    estimate that raises, is not finite, is not a rigid transform or has the wrong shape is
    an invalid detection whose ``reason`` says why (``run_estimator``)."""

    fn: Any
    name: str = ""
    needs_depth: bool = True
    needs_marker: bool = False

    def __post_init__(self):
        self.name = self.name or getattr(self.fn, "__name__", "image_estimator")
        self.needs_depth = bool(getattr(self.fn, "needs_depth", self.needs_depth))
        self.needs_marker = bool(getattr(self.fn, "needs_marker", self.needs_marker))

    def detect(self, frame, scene: Scene) -> ImageDetection:
        T, valid, status, msg = run_estimator(self.fn, frame, scene)
        return ImageDetection(T, valid, np.zeros((0, 2)), msg or ("" if valid else "invalid"))

    def __call__(self, frame, scene: Scene):
        d = self.detect(frame, scene)
        return d.T_C_E, d.valid


@dataclasses.dataclass(eq=False)
class RenderedEstimator(RendersAtQ):
    """Render at ``q``, then estimate: ``est(key, scene, q) -> (T_C_E_hat, valid)``.

    The signature of the jitted estimators, on the host: ``q`` (..., 6); ``key`` seeds the
    image noise, one subkey per configuration (as ``Estimator.__call__`` splits it).
    ``estimator`` is a name in ``IMAGE_ESTIMATORS`` or an image estimator object. If no
    OpenGL backend is available the first call warns and every estimate is invalid
    (``strict=True`` raises instead).
    """

    scene: Scene
    estimator: Any = "marker"
    color_sigma: float = COLOR_SIGMA
    depth_sigma_m: float = DEPTH_SIGMA_M
    strict: bool = False
    renderer_kwargs: dict = dataclasses.field(default_factory=dict)
    _renderer: Any = dataclasses.field(default=None, repr=False)
    _error: str | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self):
        if isinstance(self.estimator, str):
            self.estimator = image_estimator(self.estimator)
        if not hasattr(self.estimator, "detect"):
            self.estimator = CallableEstimator(self.estimator)
        self.name = f"{getattr(self.estimator, 'name', 'image')}_rendered"
        self.K = np.asarray(self.scene.K, np.float64)
        marker = bool(getattr(self.estimator, "needs_marker", self.estimator.name == "marker"))
        self.renderer_kwargs = {"marker": marker, **self.renderer_kwargs}

    def estimate_one(self, key, q):
        """Render ``q`` (6,) and estimate: ``(frame, ImageDetection)``."""
        r = self.renderer
        if r is None:
            return None, ImageDetection(np.eye(4), False, np.zeros((0, 2)), self._error or "")
        depth = bool(getattr(self.estimator, "needs_depth", False))
        frame = r.render(
            q, key, color_sigma=self.color_sigma, depth_sigma_m=self.depth_sigma_m, depth=depth
        )
        d = self.estimator.detect(frame, self.scene)
        return frame, ImageDetection(np.asarray(d.T_C_E, np.float64), bool(d.valid), d.uv, d.reason)

    def _estimate(self, key, q):
        frame, d = self.estimate_one(key, q)
        return frame, d, d.T_C_E, d.valid
