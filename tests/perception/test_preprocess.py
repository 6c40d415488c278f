"""Tests for squeeze_jax.perception.preprocess: the training and inference paths cut the
same pixels.

The training path is the host one the dataset stores (``downsample``, ``crop_window``:
numpy and ``cv2.INTER_AREA``); the inference path is the jitted one
``keypoints.predict`` runs (``block_mean``, ``fine_crops``). Oracles: an integer block
sum in numpy (the exact area mean, rounded either way) and numpy slicing of a
zero-padded frame.

What is equal, and how exactly:

* the coarse input (uint8, factor 4): bit for bit;
* the window a crop is cut from (zero padding outside the frame included): bit for bit;
* the 2x area mean of the crop: bit for bit, the exact block mean rounded half to even
  (``cv2.INTER_AREA`` would round the exact halves up: the skew the dataset had before
  it used ``block_mean``, shown below).
"""

from __future__ import annotations

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from squeeze_jax.perception import dataset, keypoints, network, preprocess, render

FRAME_HW = (480, 640)
WINDOW, FACTOR = network.FINE_WINDOW, network.FINE_WINDOW // network.FINE_IN  # 192, 2

_fine_jit = jax.jit(preprocess.fine_crops, static_argnums=(3, 4, 5))
_block_mean_jit = jax.jit(preprocess.block_mean, static_argnums=1)


def _random_frames(n=3):
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (*FRAME_HW, 3), dtype=np.uint8) for _ in range(n)]


@pytest.fixture(scope="module")
def rendered(scene):
    """Two rendered frames (the paper's noise) and the full-resolution centroid pixel of
    the gripper in each."""
    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(f"no headless OpenGL backend: {e}")
    q, _ = dataset.sample_poses(21, 2, dataset.DATA_RANGES)
    uv = dataset.keypoint_labels(q)["uv"][:, -1]
    with render.Renderer(scene, marker=False) as r:
        frames = [r.render(qi, 40 + i, depth=False).rgb for i, qi in enumerate(q)]
    return frames, uv


def _block_sums(img, f):
    h, w, c = img.shape
    return img.astype(np.int64).reshape(h // f, f, w // f, f, c).sum(axis=(1, 3))


def _inference_crop(rgb, xy0, *, jit: bool, window=WINDOW, factor=FACTOR):
    fn = _fine_jit if jit else preprocess.fine_crops
    offsets = jnp.zeros((1, 2), jnp.int32)
    crops, origins = fn(
        jnp.asarray(rgb), jnp.asarray(xy0, jnp.int32), offsets, window, factor, FRAME_HW
    )
    chex.assert_shape([crops, origins], [(1, window // factor, window // factor, 3), (1, 2)])
    chex.assert_type([crops, origins], [jnp.uint8, jnp.int32])
    return np.asarray(crops[0]), np.asarray(origins[0])


def _origins(uv=None):
    """Window top-lefts: inside the frame, partly outside on every side, far outside."""
    xs = [(100, 50), (0, 0), (-60, 300), (500, -80), (600, 400), (-300, -300), (900, 100)]
    if uv is not None:
        xs += [tuple(int(v) for v in keypoints.window_origin(jnp.asarray(u))) for u in uv]
    return xs


@pytest.mark.parametrize("jit", [False, True])
def test_coarse_input_is_bit_identical(jit, rendered):
    frames, _ = rendered
    for img in _random_frames() + frames:
        train = dataset.downsample(img, 4)  # what the dataset stores
        infer = (_block_mean_jit if jit else preprocess.block_mean)(jnp.asarray(img), 4)
        chex.assert_shape([train, infer], [(120, 160, 3)] * 2)
        chex.assert_type([train, infer], [np.uint8, jnp.uint8])
        np.testing.assert_array_equal(train, np.asarray(infer))
        # Both are the exact block mean, rounded half to even; so is block_mean on numpy.
        want = np.round(_block_sums(img, 4) / 16.0).astype(np.uint8)
        np.testing.assert_array_equal(train, want)
        np.testing.assert_array_equal(preprocess.block_mean(img, 4), want)
        assert isinstance(preprocess.block_mean(img, 4), np.ndarray)


@pytest.mark.parametrize("jit", [False, True])
def test_fine_window_is_bit_identical(jit, rendered):
    """The window before downsampling: the same pixels, zeros outside the frame."""
    frames, uv = rendered
    for k, img in enumerate(_random_frames(2) + frames):
        for xy0 in _origins(uv if k >= 2 else None):
            train = dataset.crop_window(img, xy0, WINDOW, WINDOW)
            infer, origin = _inference_crop(img, xy0, jit=jit, factor=1)
            np.testing.assert_array_equal(train, infer, err_msg=str(xy0))
            # A clipped origin (far outside) cuts the same (all-zero) window.
            np.testing.assert_array_equal(dataset.crop_window(img, origin, WINDOW, WINDOW), train)


@pytest.mark.parametrize("jit", [False, True])
def test_fine_crop_is_bit_identical(jit, rendered):
    """crop_window (training) and fine_crops (inference) of the same window: the exact 2x2
    block mean rounded half to even, on both paths. OpenCV's area resize, which the
    dataset used before, rounds the exact halves up: it differs on about a tenth of the pixel values
    of rendered gripper windows, so the check can tell the two apart."""
    frames, uv = rendered
    n_skew = n_px = 0
    for k, img in enumerate(_random_frames(2) + frames):
        for xy0 in _origins(uv if k >= 2 else None):
            train = dataset.crop_window(img, xy0, WINDOW, WINDOW // FACTOR)
            infer, _ = _inference_crop(img, xy0, jit=jit)
            chex.assert_shape(train, (96, 96, 3))
            assert train.dtype == np.uint8
            s = _block_sums(dataset.crop_window(img, xy0, WINDOW, WINDOW), FACTOR)
            np.testing.assert_array_equal(train, np.round(s / 4.0))  # half to even
            np.testing.assert_array_equal(train, infer)
            if k >= 2:
                window = dataset.crop_window(img, xy0, WINDOW, WINDOW)
                opencv = cv2.resize(window, (96, 96), interpolation=cv2.INTER_AREA)
                np.testing.assert_array_equal(opencv, (s + 2) // 4)  # OpenCV: halves up
                n_skew += int((opencv != train).sum())
                n_px += train.size
    print(f"rendered crops: OpenCV's area resize would differ on {n_skew / n_px:.1%}")
    assert 0.05 * n_px < n_skew < 0.25 * n_px


def test_dataset_crops_are_preprocess_crops(rendered):
    """The dataset's stored inputs are preprocess's host functions (one definition): the
    names the dataset exports are preprocess's, and the pixel maps agree with
    window_to_full / full_to_window in JAX (float32) up to float32 rounding."""
    for name in ("crop_window", "downsample", "crop_to_full", "full_to_crop"):
        assert getattr(dataset, name) is getattr(preprocess, name)
    frames, uv = rendered
    xy0 = np.array([37, -12], np.int32)
    uv_c = dataset.full_to_crop(uv, xy0, 224, 112)
    back = preprocess.window_to_full(
        jnp.asarray(uv_c, jnp.float32), jnp.asarray(xy0, jnp.float32), 2
    )
    np.testing.assert_allclose(np.asarray(back), uv, atol=1e-3)
    cells = jax.jit(lambda u: preprocess.full_to_window(u, None, network.COARSE_STRIDE))(
        jnp.asarray(uv, jnp.float32)
    )
    np.testing.assert_allclose(
        np.asarray(cells), dataset.full_to_coarse(uv, network.COARSE_STRIDE), atol=1e-4
    )


def test_window_origin_centres_the_window():
    c = jnp.array([[300.0, 200.0], [95.5, 95.5], [10.2, -3.7]])
    o = np.asarray(jax.jit(lambda x: preprocess.window_origin(x, WINDOW))(c))
    chex.assert_shape(o, (3, 2))
    assert o.dtype == np.int32
    np.testing.assert_array_equal(o, np.round(np.asarray(c) - 95.5).astype(np.int32))
    np.testing.assert_array_equal(o, np.asarray(keypoints.window_origin(c)))
