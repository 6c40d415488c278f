"""Image preprocessing of the keypoint network's inputs: windows, area downsampling, pixel maps.

The network reads two images cut from a 640x480 frame (``network``): the whole frame
area-downsampled by an integer factor (the coarse input), and a full-resolution square
window at an integer top-left pixel ``(x0, y0)``, zero outside the frame, area-downsampled
(the fine input). Training reads them from the dataset, which cuts them on the host when it
renders (``dataset.make_example``); inference cuts them inside the jitted forward pass
(``keypoints.predict``). Both cuts live here:

* host, numpy and OpenCV (the dataset's stored arrays, i.e. the training path):
  ``downsample`` and ``crop_window`` (``block_mean`` for uint8 at an integer factor, else
  ``cv2.INTER_AREA``: any dtype, any ratio);
* JAX, jittable (the inference path): ``block_mean`` (the f x f block mean of a uint8
  image, rounded half to even, also on numpy arrays), ``window_origin`` and
  ``fine_crops`` (windows of the zero-padded frame at traced origins, ``pad_frame`` and
  ``cut_window``, block-meaned);
* the pixel convention both use (OpenCV: pixel centres at integer coordinates):
  ``window_to_full`` / ``full_to_window`` (any array module), and the numpy float64 forms
  ``crop_to_full`` / ``full_to_crop`` / ``coarse_to_full`` / ``full_to_coarse``.

The two paths give the same pixels: for an integer factor a uint8 image is downsampled
by ``block_mean`` on both (the exact block mean, rounded half to even: OpenCV's area mean
at factor 4, and at factor 2 OpenCV would round exact halves up instead), and the window is
cut the same way (zero padding included). ``tests/perception/test_preprocess.py`` checks it bit for
bit on random and rendered frames. Other dtypes and ratios use ``cv2.INTER_AREA``.

Until this module, the dataset cut its 2x crops with ``cv2.INTER_AREA``, one grey level
above the inference crop at the exact halves that round to an even level (9.3 % of the
pixel values of the gripper windows in ``tests/perception/test_preprocess.py``'s rendered frames);
the shipped network (``models/keypoint_cnn``) was trained on those crops, and its reports
are measured with the inference path, which is unchanged.
"""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import check_int_in

__all__ = [
    "block_mean",
    "coarse_to_full",
    "crop_to_full",
    "crop_window",
    "cut_window",
    "downsample",
    "fine_crops",
    "full_to_coarse",
    "full_to_crop",
    "full_to_window",
    "pad_frame",
    "window_origin",
    "window_to_full",
]


# --------------------------------------------------------------------------- pixel maps


def window_to_full(uv, xy0, scale):
    """Pixels ``uv`` (..., 2) of an image area-resized by ``scale`` from a window at
    top-left ``xy0`` (None: the frame's origin) to full-resolution pixels:
    ``xy0 + scale (uv + 0.5) - 0.5``. Plain arithmetic on the arrays given (numpy or JAX,
    in their dtype)."""
    if xy0 is None:
        return scale * (uv + 0.5) - 0.5
    return xy0 + scale * (uv + 0.5) - 0.5


def full_to_window(uv, xy0, scale):
    """Inverse of ``window_to_full``: ``(uv - xy0 + 0.5) / scale - 0.5`` (``xy0`` None:
    ``(uv + 0.5) / scale - 0.5``)."""
    if xy0 is None:
        return (uv + 0.5) / scale - 0.5
    return (uv - xy0 + 0.5) / scale - 0.5


def _scale(size, out) -> float:
    if not (np.isfinite(size) and np.isfinite(out) and size > 0 and out > 0):
        raise ValueError(f"size: size and out must be positive, got {size}, {out}")
    return float(size) / float(out)


def crop_to_full(uv_crop, xy0, size: int, out: int) -> np.ndarray:
    """Crop pixels (..., 2) (as cut by ``crop_window(image, xy0, size, out)``) to
    full-resolution pixels: ``xy0 + (size / out) (uv + 0.5) - 0.5``."""
    s = _scale(size, out)
    return window_to_full(np.asarray(uv_crop, np.float64), np.asarray(xy0, np.float64), s)


def full_to_crop(uv_full, xy0, size: int, out: int) -> np.ndarray:
    """Inverse of ``crop_to_full``: full-resolution pixels (..., 2) to crop pixels."""
    s = _scale(size, out)
    return full_to_window(np.asarray(uv_full, np.float64), np.asarray(xy0, np.float64), s)


def coarse_to_full(uv_coarse, factor: int = 4) -> np.ndarray:
    """Coarse pixels (..., 2) of ``downsample(frame, factor)`` to full-res pixels."""
    return crop_to_full(uv_coarse, (0, 0), factor, 1)


def full_to_coarse(uv_full, factor: int = 4) -> np.ndarray:
    """Full-res pixels (..., 2) to pixels of ``downsample(frame, factor)``."""
    return full_to_crop(uv_full, (0, 0), factor, 1)


# --------------------------------------------------------------------------- host (training)


def _check_image(name, image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim not in (2, 3) or min(image.shape[:2]) < 1:
        raise ValueError(f"{name}: an image (H, W) or (H, W, C), got shape {image.shape}")
    return image


def _check_xy0(xy0) -> tuple[int, int]:
    a = np.asarray(xy0)
    if a.shape != (2,) or not (np.issubdtype(a.dtype, np.integer) or np.all(a == np.round(a))):
        raise ValueError(f"xy0: two integers (x0, y0), got {xy0!r}")
    return int(a[0]), int(a[1])


def crop_window(image, xy0, size: int, out: int) -> np.ndarray:
    """The window ``[x0, x0 + size) x [y0, y0 + size)`` of ``image``, area-resized to
    ``(out, out)``.

    Args:
      image: (H, W, C) or (H, W) array (uint8 for the dataset).
      xy0: integer full-resolution (x0, y0) of the window's top-left pixel; the window may
        reach outside the image, where it is zero (padding).
      size, out: window side and output side (pixels); as ``downsample``.

    Returns:
      (out, out, C) (or (out, out)) array of ``image``'s dtype. Its pixel (i, j) is centred
      at full-res ``(x0 + s (j + 0.5) - 0.5, y0 + s (i + 0.5) - 0.5)``, ``s = size / out``
      (``crop_to_full``).
    """
    image = _check_image("image", image)
    x0, y0 = _check_xy0(xy0)
    size = check_int_in("size", size, 1)
    out = check_int_in("out", out, 1)
    H, W = image.shape[:2]
    win = np.zeros((size, size) + image.shape[2:], image.dtype)
    xa, xb = max(x0, 0), min(x0 + size, W)
    ya, yb = max(y0, 0), min(y0 + size, H)
    if xb > xa and yb > ya:
        win[ya - y0 : yb - y0, xa - x0 : xb - x0] = image[ya:yb, xa:xb]
    if out == size:
        return win
    if size % out == 0 and win.dtype == np.uint8 and win.ndim == 3:
        return block_mean(win, size // out)  # the inference path's pixels (fine_crops)
    res = cv2.resize(win, (out, out), interpolation=cv2.INTER_AREA)
    return res.reshape((out, out) + image.shape[2:])


def downsample(frame_rgb, factor: int = 4) -> np.ndarray:
    """Area-downsample a frame (H, W[, C]) by an integer ``factor`` dividing H and W
    (``cv2.INTER_AREA``, the mean of each factor x factor block, rounded for uint8).

    Pixel (i, j) of the result is centred at full-res ``(factor (j + 0.5) - 0.5,
    factor (i + 0.5) - 0.5)`` (``coarse_to_full``)."""
    frame_rgb = _check_image("frame_rgb", frame_rgb)
    factor = check_int_in("factor", factor, 1)
    H, W = frame_rgb.shape[:2]
    if H % factor or W % factor:
        raise ValueError(f"factor: must divide the frame size {W}x{H}, got {factor}")
    if factor == 1:
        return frame_rgb.copy()
    if frame_rgb.dtype == np.uint8 and frame_rgb.ndim == 3:
        return block_mean(frame_rgb, factor)  # the inference path's pixels
    res = cv2.resize(frame_rgb, (W // factor, H // factor), interpolation=cv2.INTER_AREA)
    return res.reshape((H // factor, W // factor) + frame_rgb.shape[2:])


# --------------------------------------------------------------------------- JAX (inference)


def block_mean(x, f: int):
    """(..., H, W, C) -> (..., H/f, W/f, C): the f x f block mean (cv2.INTER_AREA for an
    integer factor), rounded back to uint8 as the dataset's images are.

    Computed in float32 (exact for uint8 input: the block sums are integers below 2**24)
    and rounded half to even. JAX arrays and tracers give a JAX array; a numpy array gives
    the same values with numpy."""
    xp = np if isinstance(x, np.ndarray) else jnp
    *b, h, w, c = x.shape
    y = x.astype(xp.float32).reshape(*b, h // f, f, w // f, f, c).mean(axis=(-4, -2))
    return xp.clip(xp.round(y), 0, 255).astype(xp.uint8)


def window_origin(center_xy, window: int):
    """Integer top-left (x0, y0) of the ``window`` x ``window`` window centred at
    ``center_xy`` (..., 2): ``round(center - (window - 1) / 2)`` (half to even)."""
    return jnp.round(center_xy - (window - 1) / 2.0).astype(jnp.int32)


def pad_frame(rgb, pad: int):
    """(H, W, C) -> (H + 2 pad, W + 2 pad, C): the frame with ``pad`` zero pixels around it
    (so that any window with its top-left in ``[-pad, W - size + pad]`` can be cut)."""
    return jnp.pad(rgb, ((pad, pad), (pad, pad), (0, 0)))


def cut_window(padded, xy0, size: int, pad: int, frame_hw):
    """The ``size`` x ``size`` window at full-resolution top-left ``xy0`` (2,) (traced
    integers) of a frame of ``frame_hw`` = (H, W) padded by ``pad_frame(rgb, pad)``.

    The origin is clipped to ``[-pad, W - size + pad]`` x ``[-pad, H - size + pad]``
    (with ``pad >= size`` a window clipped there is still all zero, as one further out
    would be). Returns ``(window (size, size, C), clipped origin (2,) int32)``."""
    lo = -pad
    hi = jnp.array([frame_hw[1], frame_hw[0]]) - size + pad
    o = jnp.clip(xy0, lo, hi)
    win = jax.lax.dynamic_slice(padded, (o[1] + pad, o[0] + pad, 0), (size, size, padded.shape[-1]))
    return win, o


def fine_crops(rgb, xy0, offsets, window: int, factor: int, frame_hw):
    """The fine inputs of one frame at inference: the ``window`` x ``window`` windows at
    top-left ``xy0 + offsets[k]`` (offsets (n, 2) int32; zero outside the frame), each
    ``block_mean``-ed by ``factor``. ``rgb``: (H, W, C) uint8 with (H, W) = ``frame_hw``.
    Each crop equals the dataset's ``crop_window(rgb, origin, window, window // factor)``.

    Returns ``(crops (n, window / factor, window / factor, C) uint8, origins (n, 2) int32)``
    (the origins as cut: clipped to ``[-window, W]`` x ``[-window, H]``, which leaves the
    pixels unchanged)."""
    padded = pad_frame(rgb, window)

    def crop(offset):
        win, o = cut_window(padded, xy0 + offset, window, window, frame_hw)
        return block_mean(win, factor), o

    return jax.vmap(crop)(offsets)
