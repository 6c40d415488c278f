"""Images out of ROS messages: ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` to
the grey ``uint8`` image the target detectors read, and a sharpness number.

``ENCODINGS`` are the raw encodings read (``sensor_msgs/image_encodings``): 8-bit mono,
colour (RGB / BGR, with or without alpha), 16-bit mono (scaled to 8 bits by its own
range), Bayer mosaics (demosaiced with OpenCV) and YUV 4:2:2. Another encoding raises
``ImageEncodingError`` naming it and the ones read. Rows may be padded (``step`` larger
than ``width x bytes per pixel``); 16-bit data honour ``is_bigendian``. A compressed image
is decoded by OpenCV (JPEG, PNG, ...).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["ENCODINGS", "ImageEncodingError", "decode", "sharpness"]


class ImageEncodingError(ValueError):
    """An image message this reader cannot turn into pixels."""


# encoding -> (channels, bytes per channel, conversion to grey or None)
_RAW = {
    "mono8": (1, 1, None),
    "8uc1": (1, 1, None),
    "mono16": (1, 2, None),
    "16uc1": (1, 2, None),
    "rgb8": (3, 1, cv2.COLOR_RGB2GRAY),
    "bgr8": (3, 1, cv2.COLOR_BGR2GRAY),
    "8uc3": (3, 1, cv2.COLOR_BGR2GRAY),
    "rgba8": (4, 1, cv2.COLOR_RGBA2GRAY),
    "bgra8": (4, 1, cv2.COLOR_BGRA2GRAY),
    "8uc4": (4, 1, cv2.COLOR_BGRA2GRAY),
    # ROS names the Bayer pattern by its first row; OpenCV by the second row's pair.
    "bayer_rggb8": (1, 1, cv2.COLOR_BayerBG2GRAY),
    "bayer_bggr8": (1, 1, cv2.COLOR_BayerRG2GRAY),
    "bayer_gbrg8": (1, 1, cv2.COLOR_BayerGR2GRAY),
    "bayer_grbg8": (1, 1, cv2.COLOR_BayerGB2GRAY),
    "yuv422": (2, 1, cv2.COLOR_YUV2GRAY_UYVY),
    "uyvy": (2, 1, cv2.COLOR_YUV2GRAY_UYVY),
    "yuv422_yuy2": (2, 1, cv2.COLOR_YUV2GRAY_YUY2),
    "yuyv": (2, 1, cv2.COLOR_YUV2GRAY_YUY2),
}
ENCODINGS = tuple(_RAW)


def _raw(msg) -> np.ndarray:
    enc = str(msg.encoding).lower()
    if enc not in _RAW:
        raise ImageEncodingError(
            f"image encoding {msg.encoding!r} cannot be read (read: {', '.join(ENCODINGS)})"
        )
    ch, nb, conv = _RAW[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * nb or data.size < h * step:
        raise ImageEncodingError(
            f"image message of {w}x{h} {msg.encoding} with step {step} holds {data.size} "
            f"bytes (need {h} rows of at least {w * ch * nb})"
        )
    rows = data[: h * step].reshape(h, step)[:, : w * ch * nb]
    if nb == 2:
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        img16 = rows.copy().view(dt).reshape(h, w).astype(np.float64)
        lo, hi = float(img16.min()), float(img16.max())
        return np.round(255.0 * (img16 - lo) / max(hi - lo, 1.0)).astype(np.uint8)
    img = np.ascontiguousarray(rows.reshape(h, w, ch) if ch > 1 else rows)
    return img if conv is None else cv2.cvtColor(img, conv)


def decode(msg) -> np.ndarray:
    """The grey uint8 image (H, W) of a ``sensor_msgs/Image`` or ``CompressedImage``."""
    if hasattr(msg, "encoding"):
        return _raw(msg)
    data = np.asarray(msg.data, np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if img is None:
        raise ImageEncodingError(
            f"compressed image (format {getattr(msg, 'format', '?')!r}, {data.size} bytes) "
            "is not one OpenCV decodes"
        )
    return img


def sharpness(img: np.ndarray) -> float:
    """The variance of the image's Laplacian (Pech-Pacheco et al., ICPR 2000): falls as
    motion or defocus blur removes the edges."""
    return float(cv2.Laplacian(img, cv2.CV_64F).var())
