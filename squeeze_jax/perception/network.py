"""A DOPE-like keypoint network in two stages: find the gripper, then its 9 keypoints.

DOPE (Tremblay et al., CoRL 2018) predicts one belief map per cuboid keypoint (the 8
corners of the object's box and its centroid) and reads each keypoint off the map's peak;
PnP then gives the pose. A full-resolution network trains too slowly on a laptop CPU, so
ours runs in two stages, both pure ``flax.linen`` functions of the image alone:

* ``CoarseNet`` sees the whole 640x480 frame downsampled 4x (160x120) and predicts one
  belief map for the gripper's centroid at 40x30 (16 full-resolution pixels a cell).
* ``FineNet`` sees a 192x192 full-resolution window around that centroid, downsampled 2x
  (96x96), and predicts 9 belief maps at 48x48 (4 full-resolution pixels a cell): a small
  U-Net (encoder to 12x12, decoder with skip connections). Every convolution after the
  first has stride 1 or 2 at half the input's resolution or less: on a laptop CPU a
  full-resolution first layer would cost 4x.

A belief map is a spatial softmax over the map's cells, trained by cross-entropy against
a Gaussian centred on the true keypoint (sigma one cell), i.e. the heat-map-as-distribution
form of DOPE's belief maps. ``decode`` reads a keypoint off a map as DOPE does: the peak
cell, refined to sub-cell precision by the probability-weighted mean of the 5x5 cells
around it; the probability mass in that window is the peak's ``confidence`` (1 for a
single sharp peak, low for a weak or split one, e.g. a corner that "flips" between two
places).

Pixel convention: OpenCV (pixel centres at integer coordinates). A map cell (i, j) of a
stage with stride s over an input window whose top-left full-resolution pixel is (x0, y0)
covers full-resolution x = x0 + s (j + 0.5) - 0.5, y = y0 + s (i + 0.5) - 0.5.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = [
    "COARSE_IN",
    "COARSE_STRIDE",
    "FINE_IN",
    "FINE_STRIDE",
    "FINE_WINDOW",
    "CoarseNet",
    "FineNet",
    "belief_loss",
    "decode",
    "gaussian_targets",
    "normalize",
]

COARSE_IN = (120, 160)  # coarse input (H, W): the full frame downsampled 4x
COARSE_STRIDE = 16  # full-resolution pixels per coarse map cell (4x downsample, 4x in net)
FINE_WINDOW = 192  # full-resolution window of the fine stage (pixels)
FINE_IN = 96  # fine input side: the window downsampled 2x
FINE_STRIDE = 4  # full-resolution pixels per fine map cell (2x downsample, 2x in net)
N_KEYPOINTS = 9


def normalize(image):
    """uint8 (..., H, W, 3) RGB -> float32 in about [-1, 1]."""
    return image.astype(jnp.float32) * (2.0 / 255.0) - 1.0


class _Conv(nn.Module):
    features: int
    stride: int = 1
    dilation: int = 1

    @nn.compact
    def __call__(self, x):
        x = nn.Conv(
            self.features,
            (3, 3),
            strides=(self.stride, self.stride),
            kernel_dilation=(self.dilation, self.dilation),
            padding="SAME",
        )(x)
        return nn.relu(x)


def _up(x, skip):
    """Bilinear 2x upsampling of ``x`` to ``skip``'s grid, concatenated with it."""
    x = jax.image.resize(x, skip.shape[:-1] + (x.shape[-1],), "bilinear")
    return jnp.concatenate([x, skip], -1)


class CoarseNet(nn.Module):
    """(B, 120, 160, 3) uint8 -> (B, 30, 40) centroid belief logits."""

    width: int = 16

    @nn.compact
    def __call__(self, image):
        w = self.width
        x = normalize(image)
        x = _Conv(w, stride=2)(x)  # 60x80
        x = _Conv(w)(x)
        x = _Conv(2 * w, stride=2)(x)  # 30x40
        x = _Conv(2 * w)(x)
        x = _Conv(2 * w, dilation=2)(x)
        x = _Conv(2 * w)(x)
        x = _Conv(2 * w)(x)
        return nn.Conv(1, (1, 1))(x)[..., 0]


class FineNet(nn.Module):
    """(B, 96, 96, 3) uint8 -> (B, 9, 48, 48) keypoint belief logits (a small U-Net)."""

    width: int = 16
    n_keypoints: int = N_KEYPOINTS

    @nn.compact
    def __call__(self, image):
        w = self.width
        x = normalize(image)
        x = _Conv(w, stride=2)(x)  # 48
        s48 = _Conv(w)(x)
        x = _Conv(2 * w, stride=2)(s48)  # 24
        s24 = _Conv(2 * w)(x)
        x = _Conv(4 * w, stride=2)(s24)  # 12
        x = _Conv(4 * w, dilation=2)(x)
        x = _Conv(4 * w)(x)
        x = _Conv(2 * w)(_up(x, s24))  # 24
        x = _Conv(2 * w)(x)
        x = _Conv(2 * w)(_up(x, s48))  # 48
        x = nn.Conv(self.n_keypoints, (1, 1))(x)
        return jnp.moveaxis(x, -1, -3)


def gaussian_targets(uv_cells, shape, sigma=1.0):
    """Target distributions (..., H, W): a Gaussian at map coordinates ``uv_cells``
    (..., 2) (x = column, y = row; cell centres at integers), normalised to sum 1."""
    h, w = shape
    ys = jnp.arange(h, dtype=jnp.float32)
    xs = jnp.arange(w, dtype=jnp.float32)
    dx = xs - uv_cells[..., 0:1]
    dy = ys - uv_cells[..., 1:2]
    g = jnp.exp(-0.5 * (dy[..., :, None] ** 2 + dx[..., None, :] ** 2) / sigma**2)
    return g / jnp.maximum(jnp.sum(g, axis=(-2, -1), keepdims=True), 1e-12)


def belief_loss(logits, targets, weights):
    """Cross-entropy of the spatial softmax of ``logits`` (..., H, W) against ``targets``
    (..., H, W), weighted per map by ``weights`` (...,) (0 for a keypoint off the window)
    and averaged over the weighted maps."""
    flat = logits.reshape(logits.shape[:-2] + (-1,))
    logp = jax.nn.log_softmax(flat, axis=-1)
    ce = -jnp.sum(targets.reshape(flat.shape) * logp, axis=-1)
    return jnp.sum(ce * weights) / jnp.maximum(jnp.sum(weights), 1.0)


def decode(logits, radius: int = 2):
    """Keypoints from belief logits (..., H, W): ``(uv_cells (..., 2), confidence (...,))``.

    The peak cell, refined by the softmax-weighted mean of the (2r+1)^2 cells around it;
    ``confidence`` is the softmax mass in that window. Map coordinates: x = column,
    y = row, cell centres at integers.
    """
    h, w = logits.shape[-2:]
    flat = logits.reshape(logits.shape[:-2] + (-1,))
    p = jax.nn.softmax(flat, axis=-1).reshape(logits.shape)
    idx = jnp.argmax(flat, axis=-1)
    py, px = idx // w, idx % w
    ys = jnp.arange(h)
    xs = jnp.arange(w)
    my = (jnp.abs(ys - py[..., None]) <= radius).astype(p.dtype)
    mx = (jnp.abs(xs - px[..., None]) <= radius).astype(p.dtype)
    win = p * my[..., :, None] * mx[..., None, :]
    mass = jnp.sum(win, axis=(-2, -1))
    safe = jnp.maximum(mass, 1e-12)
    u = jnp.sum(win * xs.astype(p.dtype), axis=(-2, -1)) / safe
    v = jnp.sum(win * ys.astype(p.dtype)[:, None], axis=(-2, -1)) / safe
    return jnp.stack([u, v], -1), mass
