"""The learned keypoint estimator: image -> 9 keypoints -> PnP -> ``(T_C_E_hat, valid)``.

The DOPE analogue (Tremblay et al., CoRL 2018; paper Sec. IV-A): ``network.CoarseNet``
finds the gripper in the whole frame, ``network.FineNet`` reads the 8 corners of the
gripper's box and its centroid (``scene.keypoints_E``) off belief maps in a full-resolution
window around it, and our PnP (``geometry.pnp``) turns the confident keypoints into the
end-effector pose. The estimate sees only the image: no true pose, no robot pose.

* ``predict(weights, rgb)``: the batched, jittable forward pass, (B, H, W, 3) uint8 ->
  keypoints (B, 9, 2) full-resolution pixels, their confidences (B, 9) and the centroid's
  coarse confidence (B,). (H, W) is the network's frame shape, ``weights.frame_shape``:
  the one its training data was rendered at (the weights' meta ``frame_shape``; 480x640
  for the shipped network and for weights that do not record one). The networks are
  fully convolutional; a network trained on one resolution refuses frames and scenes of
  another. Its inputs are cut by ``perception.preprocess`` (``block_mean``,
  ``fine_crops``), the module whose host functions cut the dataset's training crops.
* ``KeypointEstimator(weights)``: the image-level estimator,
  ``est(frame, scene) -> (T_C_E_hat, valid)`` (``frame`` as ``Renderer.render`` returns
  it); ``est.detect(frame, scene)`` also gives the keypoints and a reason when invalid.
* ``load_weights(path)`` / ``save_weights``: the network file (flax msgpack), with a clear
  error naming the file and the command that makes it.

The shipped network is ``models/keypoint_cnn/keypoint_net.msgpack``, made by the command in
``models/keypoint_cnn/TRAIN_COMMAND``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import numbers
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from squeeze_jax.core.io import write_bytes
from squeeze_jax.perception import network as net
from squeeze_jax.perception import preprocess

__all__ = [
    "DEFAULT_WEIGHTS",
    "KeypointDetection",
    "KeypointEstimator",
    "KeypointWeights",
    "MAKE_COMMAND",
    "load_weights",
    "predict",
    "save_weights",
]

_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_WEIGHTS = _ROOT / "models" / "keypoint_cnn" / "keypoint_net.msgpack"
MAKE_COMMAND = "python make_dataset.py && python train_keypoints.py"
FRAME_SHAPE = (480, 640, 3)  # the default frame (H, W, 3): the shipped Gen3 Lite camera's


@dataclasses.dataclass(frozen=True)
class KeypointWeights:
    """Both stages' parameters and the architecture that reads them."""

    coarse: Any
    fine: Any
    coarse_width: int = 16
    fine_width: int = 16
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def nets(self):
        return net.CoarseNet(self.coarse_width), net.FineNet(self.fine_width)

    def n_params(self) -> int:
        return int(sum(np.size(p) for p in jax.tree.leaves((self.coarse, self.fine))))

    @property
    def frame_shape(self) -> tuple[int, int]:
        """(H, W) of the frames the network reads: ``meta["frame_shape"]``, else 480x640."""
        return _frame_shape(self.meta)


def _frame_shape(meta) -> tuple[int, int]:
    fs = meta.get("frame_shape") if isinstance(meta, dict) else None
    if fs is None:
        return tuple(FRAME_SHAPE[:2])
    ok = isinstance(fs, list | tuple) and len(fs) == 2
    ok = ok and all(isinstance(v, numbers.Integral) and 16 <= v <= 8192 for v in fs)
    if not ok:
        raise ValueError(f"meta: frame_shape: (H, W) in pixels, got {fs!r}")
    return (int(fs[0]), int(fs[1]))


# --------------------------------------------------------------------------- files


def _missing(path, why: str) -> str:
    return (
        f"{path}: {why}. The keypoint network is made by `{MAKE_COMMAND}` "
        "(models/keypoint_cnn/TRAIN_COMMAND has the exact command of the shipped one)."
    )


def save_weights(path, w: KeypointWeights) -> None:
    """Write ``w`` to ``path`` atomically (flax msgpack)."""
    blob = {
        "format": "squeeze_jax.keypoint_net/1",
        "coarse_width": w.coarse_width,
        "fine_width": w.fine_width,
        "meta": json.dumps(w.meta),
        "coarse": jax.tree.map(np.asarray, w.coarse),
        "fine": jax.tree.map(np.asarray, w.fine),
    }
    write_bytes(Path(path), serialization.msgpack_serialize(blob))


def load_weights(path=None) -> KeypointWeights:
    """Read a keypoint network file (default ``DEFAULT_WEIGHTS``).

    A missing, unreadable or corrupt file raises ``FileNotFoundError`` / ``ValueError``
    naming the file and the command that makes it.
    """
    path = Path(DEFAULT_WEIGHTS if path is None else path)
    if not path.is_file():
        raise FileNotFoundError(_missing(path, "no such file"))
    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        if not isinstance(blob, dict) or blob.get("format") != "squeeze_jax.keypoint_net/1":
            raise ValueError("not a squeeze_jax keypoint network file")
        w = KeypointWeights(
            coarse=jax.tree.map(jnp.asarray, blob["coarse"]),
            fine=jax.tree.map(jnp.asarray, blob["fine"]),
            coarse_width=int(blob["coarse_width"]),
            fine_width=int(blob["fine_width"]),
            meta=json.loads(blob["meta"]),
        )
        _check_params(w)
        _frame_shape(w.meta)
    except Exception as e:  # noqa: BLE001 - any failure to read means a corrupt file
        raise ValueError(_missing(path, f"unreadable or corrupt ({type(e).__name__}: {e})")) from e
    return w


def _check_params(w: KeypointWeights) -> None:
    """The parameters have the shapes the architecture expects."""
    coarse, fine = w.nets
    ref_c = jax.eval_shape(coarse.init, jax.random.PRNGKey(0), jnp.zeros((1, *net.COARSE_IN, 3)))
    ref_f = jax.eval_shape(
        fine.init, jax.random.PRNGKey(0), jnp.zeros((1, net.FINE_IN, net.FINE_IN, 3))
    )
    for name, got, ref in (("coarse", w.coarse, ref_c), ("fine", w.fine, ref_f)):
        gs = jax.tree.map(np.shape, got)
        rs = jax.tree.map(lambda s: s.shape, ref)
        if gs != rs:
            raise ValueError(f"{name} stage parameters do not match the architecture")


# --------------------------------------------------------------------------- forward pass


def window_origin(center_xy):
    """Integer top-left (x0, y0) of the fine window centred at ``center_xy`` (..., 2)
    (``preprocess.window_origin`` of ``network.FINE_WINDOW``)."""
    return preprocess.window_origin(center_xy, net.FINE_WINDOW)


def shift_offsets(shifts: int):
    """(shifts**2, 2) integer window offsets in full-resolution pixels: the s x s grid of
    one-pixel steps around (0, 0), -(s-1)//2 .. s//2 per axis (s = 4: -1..2; s = 1: the
    single window)."""
    ok = isinstance(shifts, numbers.Integral) and not isinstance(shifts, bool)
    if not ok or not 1 <= shifts <= 16:
        raise ValueError(f"shifts: an int in 1..16, got {shifts!r}")
    g = np.arange(int(shifts)) - (int(shifts) - 1) // 2
    return np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2).astype(np.int32)


def _predict_one(w: KeypointWeights, rgb, shifts: int = 1):
    # (H, W) = rgb.shape[:2], checked against the weights' frame shape by ``predict``.
    coarse, fine = w.nets
    small = preprocess.block_mean(rgb, 4)
    logits_c = coarse.apply(w.coarse, small[None])[0]
    c_cells, c_conf = net.decode(logits_c)
    center = preprocess.window_to_full(c_cells, None, net.COARSE_STRIDE)
    xy0 = window_origin(center)
    crops, origins = preprocess.fine_crops(
        rgb,
        xy0,
        jnp.asarray(shift_offsets(shifts)),
        net.FINE_WINDOW,
        net.FINE_WINDOW // net.FINE_IN,
        tuple(rgb.shape[:2]),
    )
    logits_f = fine.apply(w.fine, crops)
    kp_cells, conf = net.decode(logits_f)  # (n, 9, 2), (n, 9)
    uv = preprocess.window_to_full(
        kp_cells, origins[:, None, :].astype(jnp.float32), net.FINE_STRIDE
    )
    return jnp.mean(uv, 0), jnp.mean(conf, 0), c_conf, center


def predict(w: KeypointWeights, rgb, shifts: int = 1):
    """The forward pass on a batch of frames (jittable; vmapped over the batch).

    ``rgb``: (B, H, W, 3) uint8, (H, W) = ``w.frame_shape`` (480x640 by default; another
    size raises ``ValueError`` naming both). Returns ``(uv (B, 9, 2), confidence (B, 9),
    coarse_confidence (B,), center (B, 2))``: keypoints in full-resolution pixels (OpenCV
    convention), the belief mass at each keypoint's peak, and the centroid belief mass and
    position of the coarse stage.

    ``shifts`` = s > 1 is test-time shift averaging: the fine stage reads s x s windows
    offset by whole pixels (``shift_offsets``) and the keypoints and confidences are their
    means. A strided network is not shift-equivariant below its stride, so its error jumps
    as the image moves by a pixel; averaging over the phases of the 2x block mean and the
    4-px map cells (s = 4) smooths that (``examples/keypoint_error_roughness.py``).
    """
    hw = w.frame_shape
    if rgb.ndim != 4 or tuple(rgb.shape[1:3]) != hw:
        raise ValueError(
            f"rgb: the network reads (B, {hw[0]}, {hw[1]}, 3) frames ({hw[1]}x{hw[0]}), got "
            f"shape {tuple(rgb.shape)}"
        )
    return jax.vmap(lambda im: _predict_one(w, im, shifts))(rgb)


@functools.partial(jax.jit, static_argnums=(2, 3, 4, 5))
def _forward(coarse, fine, coarse_width, fine_width, shifts, frame_shape, rgb):
    """``predict``, compiled once per architecture and shared by every estimator."""
    meta = {"frame_shape": list(frame_shape)}
    return predict(KeypointWeights(coarse, fine, coarse_width, fine_width, meta), rgb, shifts)


def _check_frame_rgb(frame, hw=FRAME_SHAPE[:2]) -> np.ndarray:
    rgb = getattr(frame, "rgb", frame)
    rgb = np.asarray(rgb)
    want = f"uint8 ({hw[0]}, {hw[1]}, 3)"
    if rgb.dtype != np.uint8:
        raise ValueError(f"frame.rgb: {want}, got dtype {rgb.dtype}")
    if rgb.shape != (*hw, 3):
        raise ValueError(f"frame.rgb: {want}, got shape {rgb.shape}")
    return rgb


# --------------------------------------------------------------------------- estimator


class KeypointDetection(NamedTuple):
    """What ``KeypointEstimator.detect`` read off one frame."""

    T_C_E: np.ndarray  # (4, 4) the estimate; identity if invalid
    valid: bool
    uv: np.ndarray  # (9, 2) keypoints (full-resolution pixels)
    confidence: np.ndarray  # (9,) belief mass at each peak
    used: np.ndarray  # (9,) keypoints given to PnP
    rms_px: float  # PnP reprojection rms over the used keypoints; NaN if invalid
    reason: str  # "" if valid


@functools.lru_cache(maxsize=8)
def _pnp_fn(iters: int, max_rms_px: float):
    from squeeze_jax.geometry.pnp import pnp_unchecked
    from squeeze_jax.geometry.points import reproject

    def f(K, P, uv, w):
        T, ok = pnp_unchecked(K, P, uv, w, max_rms_px, iters=iters, fast=False)
        e = jnp.linalg.norm(reproject(K, T[:3, :3], T[:3, 3], P)[0] - uv, axis=-1)
        rms = jnp.sqrt(jnp.sum(w * e**2) / jnp.maximum(jnp.sum(w), 1.0))
        return T, ok, rms

    return jax.jit(jax.vmap(f, in_axes=(None, None, 0, 0)))


@dataclasses.dataclass(eq=False)
class KeypointEstimator:
    """The learned keypoint estimator on images: ``est(frame, scene) -> (T_C_E_hat, valid)``.

    Keypoints whose belief mass at the peak is below ``min_confidence`` are left out of
    PnP; the estimate is invalid (``reason`` says why) if the coarse stage's centroid
    belief is below ``min_coarse_confidence`` (no gripper found), fewer than
    ``min_keypoints`` keypoints are confident, or PnP fails (reprojection rms above
    ``max_rms_px``, or no solution). ``weights``: a ``KeypointWeights``, a path, or None for
    the shipped network. ``shifts``: test-time shift averaging of the fine stage
    (``predict``; 1 = off, the ``keypoint_cnn`` estimator; 4 = ``keypoint_cnn_tta``).
    """

    weights: Any = None
    min_confidence: float = 0.3
    min_coarse_confidence: float = 0.3
    min_keypoints: int = 6
    max_rms_px: float = 8.0
    pnp_iters: int = 15
    shifts: int = 1
    name: str = "keypoint_cnn"

    def __post_init__(self):
        shift_offsets(self.shifts)  # validates
        self.shifts = int(self.shifts)  # a static argument of the compiled forward pass
        if not isinstance(self.weights, KeypointWeights):
            self.weights = load_weights(self.weights)

    @property
    def frame_shape(self) -> tuple[int, int]:
        """(H, W) of the frames the network reads (``KeypointWeights.frame_shape``)."""
        return self.weights.frame_shape

    def forward(self, rgb):
        """The jitted batched forward pass on (B, H, W, 3) uint8 frames (numpy out),
        (H, W) = ``frame_shape`` (480x640 for the shipped network)."""
        rgb = np.asarray(rgb)
        hw = self.frame_shape
        if rgb.ndim != 4 or rgb.shape[1:] != (*hw, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"rgb: uint8 (B, {hw[0]}, {hw[1]}, 3), got {rgb.dtype} {rgb.shape}")
        w = self.weights
        out = _forward(
            w.coarse, w.fine, w.coarse_width, w.fine_width, self.shifts, hw, jnp.asarray(rgb)
        )
        return tuple(np.asarray(x) for x in out)

    def detect_batch(self, rgb, scene) -> list[KeypointDetection]:
        """``detect`` for a batch of frames (B, H, W, 3) uint8, one forward pass."""
        _check_scene(scene, self.frame_shape)
        uv, conf, c_conf, _ = self.forward(rgb)
        used = conf >= self.min_confidence
        K = jnp.asarray(scene.K, jnp.float32)
        P = jnp.asarray(scene.keypoints_E, jnp.float32)
        T, ok, rms = _pnp_fn(int(self.pnp_iters), float(self.max_rms_px))(
            K, P, jnp.asarray(uv, jnp.float32), jnp.asarray(used, jnp.float32)
        )
        T, ok, rms = np.asarray(T, np.float64), np.asarray(ok), np.asarray(rms)
        out = []
        for b in range(len(uv)):
            n_used = int(used[b].sum())
            if c_conf[b] < self.min_coarse_confidence:
                reason = f"no gripper found (centroid belief {c_conf[b]:.2f})"
            elif n_used < self.min_keypoints:
                reason = f"{n_used} confident keypoints < {self.min_keypoints}"
            elif not ok[b]:
                reason = f"PnP failed (reprojection rms {rms[b]:.1f} px)"
            else:
                reason = ""
            valid = reason == ""
            out.append(
                KeypointDetection(
                    T[b] if valid else np.eye(4),
                    valid,
                    uv[b].astype(np.float64),
                    conf[b].astype(np.float64),
                    used[b],
                    float(rms[b]) if valid else float("nan"),
                    reason,
                )
            )
        return out

    def detect(self, frame, scene) -> KeypointDetection:
        """Keypoints and pose from one frame (``Frame`` or uint8 (H, W, 3) RGB at the
        network's ``frame_shape``); the scene's ``image_size`` must be the network's."""
        _check_scene(scene, self.frame_shape)
        rgb = _check_frame_rgb(frame, self.frame_shape)
        return self.detect_batch(rgb[None], scene)[0]

    def __call__(self, frame, scene):
        d = self.detect(frame, scene)
        return d.T_C_E, d.valid


def _check_scene(scene, hw=FRAME_SHAPE[:2]) -> None:
    from squeeze_jax.robot.scene import Scene

    if not isinstance(scene, Scene):
        raise ValueError(f"scene: a squeeze_jax Scene (sj.load_scene()), got {type(scene)}")
    if tuple(scene.image_size) != (hw[1], hw[0]):
        W, H = (int(v) for v in scene.image_size)
        raise ValueError(
            f"scene: the network reads {hw[1]}x{hw[0]} frames, the scene's camera is "
            f"{W}x{H} (image_size {(W, H)}); use a network trained on this camera's "
            "frames (make_dataset.py --cell FILE, then train_keypoints.py --cell FILE)"
        )
