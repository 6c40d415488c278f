"""The keypoint dataset: rendered, domain-randomised views of the gripper with labels.

Each example is one rendered frame of the eye-to-hand camera at a sampled joint
configuration, stored as the two network inputs (not the 640x480 frame) and its labels.
The shapes below are the shipped Gen3 Lite scene's; ``DatasetConfig(cell=FILE)`` renders a
cell instead (``make_dataset.py --cell FILE``): its scene, data box, camera (intrinsics,
resolution: ``coarse`` is (H / 4, W / 4, 3)) and joints (``q`` (n_joints,)), recorded in
``meta.json``'s ``params.cell`` and ``cell``.

* ``coarse`` (120, 160, 3) uint8: the noisy frame area-downsampled by 4 (``downsample``);
  a coarse stage finds the gripper on it.
* ``crop`` (112, 112, 3) uint8: the full-resolution 224 x 224 window at integer top-left
  ``crop_xy0`` around the true centroid pixel (plus N(0, 6 px) jitter per axis), zero
  outside the frame, area-downsampled by 2 (``crop_window``).
* labels: the 9 keypoints' full-resolution pixels ``uv`` (the 8 corners of the gripper's
  bounding box, index ``4 ix + 2 iy + iz``, then the centroid; ``scene.keypoints_E``),
  their depths ``z``, ``in_image``, ``occluded`` (the noise-free rendered depth at the
  rounded pixel is more than 2 cm in front of the keypoint), the true pose ``T_C_E``, the
  joints ``q``, the commanded ``pose6``, the frame's integer ``seed``, whether it is a
  ``nominal`` frame and its ``color_sigma``.

Pixel convention (OpenCV): pixel centres at integer coordinates. A pixel (i, j) of an
image area-resized by ``s = size / out`` from a window at top-left ``(x0, y0)`` has its
centre at full-resolution ``x = x0 + s (j + 0.5) - 0.5``, ``y = y0 + s (i + 0.5) - 0.5``
(``crop_to_full`` / ``full_to_crop``; ``coarse_to_full`` / ``full_to_coarse`` with
``x0 = y0 = 0``, ``s = factor``). The same functions cut the network inputs at test time.

Domain randomisation (DR): the scene's MJCF gets a background wall and distractor shapes
(world geoms that collide with nothing, group 0; ``build_dr_model``), and ``Randomizer``
draws per frame, from the frame's seed, the light (direction, position, diffuse, ambient,
specular, headlight), the colours of the table (geom and material), the wall (or no wall:
the nominal black background), the arm links and, moderately, the gripper boxes (grey
levels and small tints around their nominal dark grey), the distractors' shapes, sizes,
colours, poses (inside the camera's view; most avoid the gripper) and the colour noise
sigma (uniform in [0, 0.02]). A fraction ``nominal_fraction`` of frames is the nominal
scene exactly (no DR, sigma 0.007, no distractors), as the evaluation renders it.

Storage: ``<out>/<split>/shard_000.npz`` ... (``np.savez_compressed``, plain arrays,
``shard_size`` frames each, written atomically through ``core.io``) and
``<out>/meta.json`` with every generation parameter, the seeds, counts, the code version
and the command. Splits ``train`` / ``val`` / ``test`` draw their poses and seeds from
disjoint keys; the first ``n`` frames of a split (poses, seeds, images; the float64 labels
to ~1e-13 px, as XLA batches them) do not depend on the split's size. ``load_split``
reads one back.

Frames: C camera (OpenCV), E end-effector (tool frame), R robot base, W MuJoCo world.

The package, in the order a frame is made:

* ``config``: ``DatasetConfig``, the stored ``ARRAYS``, the splits and their seeds;
* ``labels``: the poses (``sample_poses``) and their keypoint labels;
* ``randomize``: the DR model and the ``Randomizer``;
* ``frames``: one rendered example (``make_example``);
* ``shards``: ``generate`` / ``load_split`` / ``make_examples`` (the files);
* ``preview``: the PNG grid;
* the crops and their pixel maps are ``perception.preprocess``'s (re-exported here).
"""

from squeeze_jax.perception.dataset.config import (
    ARRAYS,
    DATA_RANGES,
    SPLITS,
    DatasetConfig,
    DatasetError,
    cell_path,
    cell_record,
    frame_seeds,
    split_key_seed,
)
from squeeze_jax.perception.dataset.frames import is_nominal, make_example
from squeeze_jax.perception.dataset.labels import keypoint_labels, sample_poses
from squeeze_jax.perception.dataset.preview import preview_figure
from squeeze_jax.perception.dataset.randomize import Randomizer, build_dr_model
from squeeze_jax.perception.dataset.shards import generate, load_split, make_examples
from squeeze_jax.perception.preprocess import (
    coarse_to_full,
    crop_to_full,
    crop_window,
    downsample,
    full_to_coarse,
    full_to_crop,
)

__all__ = [
    "DATA_RANGES",
    "SPLITS",
    "ARRAYS",
    "DatasetConfig",
    "DatasetError",
    "Randomizer",
    "build_dr_model",
    "cell_path",
    "cell_record",
    "coarse_to_full",
    "crop_to_full",
    "crop_window",
    "downsample",
    "frame_seeds",
    "full_to_coarse",
    "full_to_crop",
    "generate",
    "is_nominal",
    "keypoint_labels",
    "load_split",
    "make_example",
    "make_examples",
    "preview_figure",
    "sample_poses",
    "split_key_seed",
]
