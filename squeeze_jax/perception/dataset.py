"""The keypoint dataset: rendered, domain-randomised views of the gripper with labels.

Each example is one rendered frame of the eye-to-hand camera at a sampled joint
configuration, stored as the two network inputs (not the 640x480 frame) and its labels:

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
``shard_size`` frames each, written atomically) and ``<out>/meta.json`` with every
generation parameter, the seeds, counts, the code version and the command. Splits
``train`` / ``val`` / ``test`` draw their poses and seeds from disjoint keys; the first
``n`` frames of a split (poses, seeds, images; the float64 labels to ~1e-13 px, as XLA
batches them) do not depend on the split's size. ``load_split`` reads one back.

Frames: C camera (OpenCV), E end-effector (tool frame), R robot base, W MuJoCo world.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import re
import sys
import time
import zipfile
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from squeeze_jax.robot import camera, kinematics, sampling
from squeeze_jax.robot.sampling import PoseRanges
from squeeze_jax.robot.scene import default_scene_path, load_scene

__all__ = [
    "DATA_RANGES",
    "SPLITS",
    "ARRAYS",
    "DatasetConfig",
    "DatasetError",
    "Randomizer",
    "build_dr_model",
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

_D = np.pi / 180.0
# The authors' data-generation ranges (wider than the episodes' PAPER_RANGES): pose6
# [x, y, z, rx, ry, rz] of E in R, metres and radians.
DATA_RANGES = PoseRanges(
    low=(0.2, -0.2, 0.1, -45 * _D, 140 * _D, -45 * _D),
    high=(0.4, 0.2, 0.3, 45 * _D, 220 * _D, 45 * _D),
)
SPLITS = ("train", "val", "test")
_SPLIT_STRIDE = 1000003  # split key seed = seed + _SPLIT_STRIDE * split index
_FRAME_BITS = 24  # frame seed = split key seed * 2**24 + frame index
_NOMINAL_SIGMA = 0.007  # paper IV-A colour noise (render.COLOR_SIGMA)
_HIDDEN_POS = (0.0, -50.0, 0.0)  # behind the camera (at y = -1, looking along +y)
_FORMAT = 1

# name: (per-frame shape, dtype, meaning); shapes for the default config.
ARRAYS = {
    "coarse": ((120, 160, 3), "uint8", "noisy frame, area-downsampled by coarse_factor"),
    "crop": ((112, 112, 3), "uint8", "crop_size window at crop_xy0, area-resized to crop_out"),
    "crop_xy0": ((2,), "int32", "full-res (x0, y0) of the crop window's top-left pixel"),
    "uv": ((9, 2), "float64", "keypoint pixels, full res, OpenCV (pixel centres at integers)"),
    "z": ((9,), "float64", "keypoint depth along the optical axis (m)"),
    "in_image": ((9,), "bool", "keypoint in front of the camera and inside the frame"),
    "occluded": ((9,), "bool", "rendered depth at the rounded pixel < z - occlusion_tol_m"),
    "T_C_E": ((4, 4), "float64", "end-effector E in camera C (true pose)"),
    "q": ((6,), "float64", "joint configuration (rad)"),
    "pose6": ((6,), "float64", "commanded pose6 of E in R [x, y, z, rx, ry, rz]"),
    "seed": ((), "int64", "frame seed (DR draws, crop jitter, colour noise)"),
    "nominal": ((), "bool", "nominal scene look (no DR, sigma 0.007, no distractors)"),
    "color_sigma": ((), "float32", "colour noise std (image in [0, 1])"),
}


class DatasetError(RuntimeError):
    """The dataset at a path is missing, incomplete or corrupt (the message says how to
    make it)."""


# --------------------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """Every parameter of a generated dataset (all recorded in ``meta.json``).

    Attributes:
      train, val, test: split sizes (frames).
      seed: base seed; split ``k`` uses key seed ``seed + 1000003 k`` (``split_key_seed``).
      shard_size: frames per shard file.
      nominal_fraction: probability that a frame is the nominal scene (no DR).
      n_distractors: distractor shapes in the DR model.
      coarse_factor: area-downsampling factor of ``coarse`` (must divide 640 and 480).
      crop_size, crop_out: the crop window side (full-res px) and its stored side.
      crop_jitter_px: std of the crop centre's jitter (full-res px, per axis).
      color_sigma_max: DR frames draw the colour noise std uniformly in [0, this].
      occlusion_tol_m: depth margin of the occlusion test (m).
      pose_block: poses are drawn in blocks of this many candidates (a split's first poses
        do not depend on its size).
      ranges: pose6 sampling box (``DATA_RANGES``).
    """

    train: int = 8000
    val: int = 500
    test: int = 500
    seed: int = 0
    shard_size: int = 500
    nominal_fraction: float = 0.25
    n_distractors: int = 6
    coarse_factor: int = 4
    crop_size: int = 224
    crop_out: int = 112
    crop_jitter_px: float = 6.0
    color_sigma_max: float = 0.02
    occlusion_tol_m: float = 0.02
    pose_block: int = 256
    ranges: PoseRanges = DATA_RANGES

    def __post_init__(self):
        for name in ("train", "val", "test"):
            _check_int(name, getattr(self, name), 0)
        if self.train + self.val + self.test < 1:
            raise ValueError("train: the splits hold no frames (train + val + test = 0)")
        _check_int("seed", self.seed, 0, 2**31 - 1)
        _check_int("shard_size", self.shard_size, 1)
        _check_int("n_distractors", self.n_distractors, 0, 64)
        _check_int("coarse_factor", self.coarse_factor, 1)
        if 640 % self.coarse_factor or 480 % self.coarse_factor:
            raise ValueError(f"coarse_factor: must divide 640 and 480, got {self.coarse_factor}")
        _check_int("crop_size", self.crop_size, 2)
        _check_int("crop_out", self.crop_out, 1, self.crop_size)
        _check_int("pose_block", self.pose_block, 1)
        for name, hi in (
            ("nominal_fraction", 1.0),
            ("crop_jitter_px", 1e3),
            ("color_sigma_max", 1.0),
            ("occlusion_tol_m", 10.0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float | np.floating) and 0.0 <= float(v) <= hi):
                raise ValueError(f"{name}: a number in [0, {hi}], got {v!r}")
        try:
            lo = np.asarray(self.ranges.low, float)
            hi = np.asarray(self.ranges.high, float)
        except (AttributeError, TypeError, ValueError) as e:
            raise ValueError("ranges: a PoseRanges of 6 lows and 6 highs") from e
        if lo.shape != (6,) or hi.shape != (6,) or not np.all(np.isfinite(lo) & (lo <= hi)):
            raise ValueError("ranges: 6 finite lows <= 6 finite highs")
        for name in ("train", "val", "test"):
            if getattr(self, name) >= 2**_FRAME_BITS:
                raise ValueError(f"{name}: at most {2**_FRAME_BITS - 1} frames per split")

    def sizes(self) -> dict[str, int]:
        return {"train": self.train, "val": self.val, "test": self.test}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["ranges"] = {
            "low": [float(v) for v in self.ranges.low],
            "high": [float(v) for v in self.ranges.high],
        }
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DatasetConfig:
        d = dict(d)
        r = d.pop("ranges")
        return cls(ranges=PoseRanges(tuple(r["low"]), tuple(r["high"])), **d)


def _check_int(name, v, lo=None, hi=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise ValueError(f"{name}: an integer, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(
            f"{name}: an integer in [{lo}, {hi if hi is not None else 'inf'}], got {v}"
        )
    return int(v)


# --------------------------------------------------------------------------- pixels


def _check_image(name, image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim not in (2, 3) or min(image.shape[:2]) < 1:
        raise ValueError(f"{name}: an image (H, W) or (H, W, C), got shape {image.shape}")
    return image


def crop_window(image, xy0, size: int, out: int) -> np.ndarray:
    """The window ``[x0, x0 + size) x [y0, y0 + size)`` of ``image``, area-resized to
    ``(out, out)``.

    Args:
      image: (H, W, C) or (H, W) array (uint8 for the dataset).
      xy0: integer full-resolution (x0, y0) of the window's top-left pixel; the window may
        reach outside the image, where it is zero (padding).
      size, out: window side and output side (pixels); ``cv2.INTER_AREA``.

    Returns:
      (out, out, C) (or (out, out)) array of ``image``'s dtype. Its pixel (i, j) is centred
      at full-res ``(x0 + s (j + 0.5) - 0.5, y0 + s (i + 0.5) - 0.5)``, ``s = size / out``
      (``crop_to_full``).
    """
    image = _check_image("image", image)
    x0, y0 = _check_xy0(xy0)
    size = _check_int("size", size, 1)
    out = _check_int("out", out, 1)
    H, W = image.shape[:2]
    win = np.zeros((size, size) + image.shape[2:], image.dtype)
    xa, xb = max(x0, 0), min(x0 + size, W)
    ya, yb = max(y0, 0), min(y0 + size, H)
    if xb > xa and yb > ya:
        win[ya - y0 : yb - y0, xa - x0 : xb - x0] = image[ya:yb, xa:xb]
    if out == size:
        return win
    res = cv2.resize(win, (out, out), interpolation=cv2.INTER_AREA)
    return res.reshape((out, out) + image.shape[2:])


def _check_xy0(xy0) -> tuple[int, int]:
    a = np.asarray(xy0)
    if a.shape != (2,) or not (np.issubdtype(a.dtype, np.integer) or np.all(a == np.round(a))):
        raise ValueError(f"xy0: two integers (x0, y0), got {xy0!r}")
    return int(a[0]), int(a[1])


def _scale(size, out) -> float:
    if not (np.isfinite(size) and np.isfinite(out) and size > 0 and out > 0):
        raise ValueError(f"size: size and out must be positive, got {size}, {out}")
    return float(size) / float(out)


def crop_to_full(uv_crop, xy0, size: int, out: int) -> np.ndarray:
    """Crop pixels (..., 2) (as cut by ``crop_window(image, xy0, size, out)``) to
    full-resolution pixels: ``xy0 + (size / out) (uv + 0.5) - 0.5``."""
    s = _scale(size, out)
    return np.asarray(xy0, np.float64) + s * (np.asarray(uv_crop, np.float64) + 0.5) - 0.5


def full_to_crop(uv_full, xy0, size: int, out: int) -> np.ndarray:
    """Inverse of ``crop_to_full``: full-resolution pixels (..., 2) to crop pixels."""
    s = _scale(size, out)
    return (np.asarray(uv_full, np.float64) - np.asarray(xy0, np.float64) + 0.5) / s - 0.5


def downsample(frame_rgb, factor: int = 4) -> np.ndarray:
    """Area-downsample a frame (H, W[, C]) by an integer ``factor`` dividing H and W
    (``cv2.INTER_AREA``, the mean of each factor x factor block, rounded for uint8).

    Pixel (i, j) of the result is centred at full-res ``(factor (j + 0.5) - 0.5,
    factor (i + 0.5) - 0.5)`` (``coarse_to_full``)."""
    frame_rgb = _check_image("frame_rgb", frame_rgb)
    factor = _check_int("factor", factor, 1)
    H, W = frame_rgb.shape[:2]
    if H % factor or W % factor:
        raise ValueError(f"factor: must divide the frame size {W}x{H}, got {factor}")
    if factor == 1:
        return frame_rgb.copy()
    res = cv2.resize(frame_rgb, (W // factor, H // factor), interpolation=cv2.INTER_AREA)
    return res.reshape((H // factor, W // factor) + frame_rgb.shape[2:])


def coarse_to_full(uv_coarse, factor: int = 4) -> np.ndarray:
    """Coarse pixels (..., 2) of ``downsample(frame, factor)`` to full-res pixels."""
    return crop_to_full(uv_coarse, (0, 0), factor, 1)


def full_to_coarse(uv_full, factor: int = 4) -> np.ndarray:
    """Full-res pixels (..., 2) to pixels of ``downsample(frame, factor)``."""
    return full_to_crop(uv_full, (0, 0), factor, 1)


# --------------------------------------------------------------------------- DR model


def build_dr_model(path=None, n_distractors: int = 6) -> mujoco.MjModel:
    """The scene's MjModel with a background wall and ``n_distractors`` distractor shapes.

    The extra geoms are world geoms named ``dr_wall`` and ``dr_distractor_<k>`` (box,
    sphere, cylinder, capsule in turn), group 0, colliding with nothing, parked behind the
    camera (invisible) until ``Randomizer`` places them. The joints, ``qpos`` layout and
    the model statistics (hence the renderer's near / far planes) are the scene's, so the
    nominal look renders exactly as ``scene.mj_model`` does.

    Args:
      path: the MJCF (default ``squeeze_jax.robot.scene.default_scene_path()``).
      n_distractors: number of distractor geoms.
    """
    n_distractors = _check_int("n_distractors", n_distractors, 0, 64)
    path = Path(path) if path is not None else default_scene_path()
    if not path.exists():
        raise ValueError(f"path: no MJCF at {path}")
    base = mujoco.MjModel.from_xml_path(str(path))
    spec = mujoco.MjSpec.from_file(str(path))
    world = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    common = dict(contype=0, conaffinity=0, group=0, pos=list(_HIDDEN_POS))
    world.add_geom(
        name="dr_wall", type=box, size=[3.0, 0.01, 2.0], rgba=[0.5, 0.5, 0.5, 1], **common
    )
    types = (
        box,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
    )
    for k in range(n_distractors):
        world.add_geom(
            name=f"dr_distractor_{k}",
            type=types[k % 4],
            size=[0.03, 0.03, 0.03],
            rgba=[0.5, 0.5, 0.5, 1],
            **common,
        )
    spec.stat.extent = base.stat.extent
    spec.stat.center = base.stat.center
    spec.stat.meansize = base.stat.meansize
    m = spec.compile()
    if m.nq != base.nq or m.njnt != base.njnt or m.nbody != base.nbody:
        raise RuntimeError("build_dr_model: the DR geoms changed the scene's joints or bodies")
    return m


def _rand_rotation_quat(rng) -> np.ndarray:
    q = rng.standard_normal(4)
    return q / np.linalg.norm(q)


def _yaw_quat(a) -> np.ndarray:
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


class Randomizer:
    """Sets the DR fields of a renderer's model (``Renderer(..., mj_model=build_dr_model())
    .model``) per frame: ``nominal()`` restores the scene's look, ``randomize(rng, uv, z)``
    draws a random one (every randomised field is written on every call).

    Args:
      model: the MjModel that is drawn (mutated in place).
      K: (3, 3) camera intrinsics (``scene.K``); the camera pose is read from ``model``.
      image_size: (W, H).
    """

    def __init__(self, model: mujoco.MjModel, K, image_size=(640, 480)):
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model: a mujoco.MjModel, got {type(model)}")
        m = self.model = model
        self.K = np.asarray(K, np.float64)
        self.image_size = tuple(int(v) for v in image_size)

        def gid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.wall = gid("dr_wall")
        if self.wall < 0:
            raise ValueError("model: no 'dr_wall' geom; build it with build_dr_model()")
        self.distractors = []
        while (g := gid(f"dr_distractor_{len(self.distractors)}")) >= 0:
            self.distractors.append(g)
        self.table = gid("table")
        self.table_mat = int(m.geom_matid[self.table]) if self.table >= 0 else -1
        dr = {self.wall, *self.distractors}
        self.arm = [
            g
            for g in range(m.ngeom)
            if m.geom_group[g] == 0 and m.geom_bodyid[g] != 0 and g not in dr
        ]
        self.gripper = [g for g in range(m.ngeom) if m.geom_group[g] == 1]
        self._nom = {
            f: getattr(m, f).copy()
            for f in (
                "geom_rgba",
                "geom_pos",
                "geom_quat",
                "geom_size",
                "mat_rgba",
                "light_pos",
                "light_dir",
                "light_diffuse",
                "light_ambient",
                "light_specular",
            )
        }
        hl = m.vis.headlight
        self._nom_head = (hl.ambient.copy(), hl.diffuse.copy(), hl.specular.copy())
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "realsense")
        T = np.eye(4)
        T[:3, :3] = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = d.cam_xpos[cam]
        self.T_W_C = T  # OpenCV camera frame C in the MuJoCo world W

    def nominal(self) -> None:
        """Write the scene's nominal look (DR geoms parked behind the camera)."""
        m = self.model
        for f, v in self._nom.items():
            getattr(m, f)[:] = v
        hl = m.vis.headlight
        hl.ambient[:], hl.diffuse[:], hl.specular[:] = self._nom_head

    def randomize(self, rng: np.random.Generator, uv=None, z=None, *, p_occlude=0.15) -> None:
        """Draw a random look from ``rng``.

        Args:
          rng: the frame's generator.
          uv, z: (9, 2) pixels and (9,) depths of the gripper keypoints; a distractor whose
            disc overlaps the gripper's and lies in front of it is kept with probability
            ``p_occlude``, else redrawn (so most frames show the whole gripper).
        """
        m = self.model
        self.nominal()
        # Light: direction from above, aimed at the workspace.
        for i in range(m.nlight):
            az, el = rng.uniform(0, 2 * np.pi), rng.uniform(20 * _D, 90 * _D)
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
            m.light_dir[i] = d
            m.light_pos[i] = np.array([0.3, 0.0, 0.2]) - rng.uniform(1.0, 2.5) * d
            m.light_diffuse[i] = rng.uniform(0.2, 1.2) * (1 + rng.uniform(-0.15, 0.15, 3))
            m.light_ambient[i] = rng.uniform(0.0, 0.3)
            m.light_specular[i] = rng.uniform(0.0, 0.5)
        hl = m.vis.headlight
        hl.ambient[:] = rng.uniform(0.0, 0.25)
        hl.diffuse[:] = rng.uniform(0.1, 0.6)
        hl.specular[:] = rng.uniform(0.0, 0.3)
        # Table: geom colour and material tint (the checker texture multiplies them).
        if self.table >= 0:
            m.geom_rgba[self.table, :3] = rng.uniform(0.05, 1.0, 3)
            if self.table_mat >= 0:
                m.mat_rgba[self.table_mat, :3] = rng.uniform(0.4, 1.0, 3)
        # Wall behind the robot, or the nominal black background.
        if rng.random() < 0.7:
            m.geom_pos[self.wall] = (rng.uniform(-0.2, 0.8), rng.uniform(0.6, 1.2), 0.0)
            m.geom_quat[self.wall] = _yaw_quat(rng.uniform(-25 * _D, 25 * _D))
            m.geom_rgba[self.wall, :3] = rng.uniform(0.0, 1.0, 3)
        # Arm links: one colour, each link perturbed.
        base = rng.uniform(0.0, 1.0, 3)
        for g in self.arm:
            m.geom_rgba[g, :3] = np.clip(base + rng.normal(0.0, 0.08, 3), 0.0, 1.0)
        # Gripper: moderate grey levels and tints around its nominal dark grey.
        scale, tint = rng.uniform(0.6, 1.8), rng.normal(0.0, 0.03, 3)
        for g in self.gripper:
            rgb = self._nom["geom_rgba"][g, :3] * scale + tint + rng.normal(0.0, 0.02, 3)
            m.geom_rgba[g, :3] = np.clip(rgb, 0.0, 1.0)
        # Distractors.
        for g in self.distractors:
            self._place_distractor(g, rng, uv, z, p_occlude)

    def _place_distractor(self, g, rng, uv, z, p_occlude) -> None:
        m = self.model
        visible = rng.random() < 0.6
        t = m.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            size = rng.uniform(0.015, 0.08, 3)
            rbound = float(np.linalg.norm(size))
        elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
            size = np.array([rng.uniform(0.015, 0.08), 0.0, 0.0])
            rbound = float(size[0])
        else:  # cylinder, capsule: radius, half-length
            size = np.array([rng.uniform(0.01, 0.05), rng.uniform(0.02, 0.1), 0.0])
            rbound = float(
                np.hypot(size[0], size[1])
                if t == mujoco.mjtGeom.mjGEOM_CYLINDER
                else size[0] + size[1]
            )
        quat = _rand_rotation_quat(rng)
        rgb = rng.uniform(0.0, 1.0, 3)
        W, H = self.image_size
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        if uv is not None and z is not None:
            uv_g = np.asarray(uv, float)[-1]
            r_g = float(np.max(np.linalg.norm(np.asarray(uv, float) - uv_g, axis=-1)))
            z_g = float(np.min(z))
        pos = None
        for _ in range(20):
            u, v = rng.uniform(-40, W + 40), rng.uniform(-40, H + 40)
            d = rng.uniform(0.3, 1.9)
            if uv is not None and z is not None:
                overlap = np.hypot(u - uv_g[0], v - uv_g[1]) < r_g + fx * rbound / d
                if overlap and d - rbound < z_g and rng.random() >= p_occlude:
                    continue
            p_C = np.array([(u - cx) * d / fx, (v - cy) * d / fy, d, 1.0])
            pos = (self.T_W_C @ p_C)[:3]
            pos[2] = max(pos[2], 0.5 * rbound)  # not (much) below the table
            break
        if visible and pos is not None:
            m.geom_size[g] = size
            m.geom_quat[g] = quat
            m.geom_pos[g] = pos
            m.geom_rgba[g, :3] = rgb


# --------------------------------------------------------------------------- poses, labels


def split_key_seed(seed: int, split_index: int) -> int:
    """Integer seed of split ``split_index``'s key: ``seed + 1000003 split_index``."""
    return int(seed) + _SPLIT_STRIDE * int(split_index)


def frame_seeds(seed: int, split_index: int, n: int, start: int = 0) -> np.ndarray:
    """(n,) int64 frame seeds ``split_key_seed * 2**24 + i``, i = start .. start + n - 1
    (disjoint between splits for fewer than 2**24 frames per split)."""
    i = np.arange(start, start + n, dtype=np.int64)
    return np.int64(split_key_seed(seed, split_index)) * np.int64(2**_FRAME_BITS) + i


_CACHE: dict = {}


def _scene32():
    if "scene" not in _CACHE:
        _CACHE["scene"] = load_scene()
    return _CACHE["scene"]


def _sampler(ranges: PoseRanges, block: int):
    k = ("sampler", tuple(ranges.low), tuple(ranges.high), block)
    if k not in _CACHE:
        scene = _scene32()
        _CACHE[k] = jax.jit(lambda key: sampling.sample_initial(scene, key, block, ranges=ranges))
    return _CACHE[k]


def sample_poses(
    key_seed: int,
    n: int,
    ranges: PoseRanges = DATA_RANGES,
    block: int = 256,
    max_blocks: int = 10000,
):
    """``n`` valid joint configurations of the shipped scene from
    ``sampling.sample_initial`` (samples with ``ok`` False are dropped, more are drawn).

    Candidates come in blocks of ``block``: block ``b`` uses
    ``fold_in(PRNGKey(key_seed), b)``, so the first poses do not depend on ``n``.

    Returns:
      q (n, 6) and pose6 (n, 6), float64 (the float32 samples, cast).
    """
    n = _check_int("n", n, 0)
    block = _check_int("block", block, 1)
    key = jax.random.PRNGKey(int(key_seed))
    f = _sampler(ranges, block)
    qs, ps, have, b = [], [], 0, 0
    while have < n:
        if b >= max_blocks:
            raise RuntimeError(f"sample_poses: fewer than {n} valid poses in {b} blocks")
        s = f(jax.random.fold_in(key, b))
        ok = np.asarray(s.ok)
        qs.append(np.asarray(s.q, np.float64)[ok])
        ps.append(np.asarray(s.pose6, np.float64)[ok])
        have += int(ok.sum())
        b += 1
    if n == 0:
        return np.zeros((0, 6)), np.zeros((0, 6))
    return np.concatenate(qs)[:n], np.concatenate(ps)[:n]


def keypoint_labels(q) -> dict[str, np.ndarray]:
    """Float64 labels of joint configurations ``q`` (n, 6) in the shipped scene.

    Returns ``T_C_E`` (n, 4, 4) = ``scene.T_C_R @ fk(scene, q)``, the keypoints' pixels
    ``uv`` (n, 9, 2) and depths ``z`` (n, 9) from ``camera.project_unchecked(scene.K, T_C_E,
    scene.keypoints_E)`` and ``in_image`` (n, 9), all computed under ``jax.enable_x64``.
    """
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or q.shape[1] != 6 or not np.all(np.isfinite(q)):
        raise ValueError(f"q: a finite (n, 6) array, got shape {q.shape}")
    with jax.enable_x64(True):
        if "labels" not in _CACHE:
            s64 = load_scene(dtype=jnp.float64)

            def one(qi):
                T_C_E = s64.T_C_R @ kinematics.fk(s64, qi)
                uv, z = camera.project_unchecked(s64.K, T_C_E, s64.keypoints_E)
                return T_C_E, uv, z, camera.in_image(uv, z, s64.image_size)

            _CACHE["labels"] = jax.jit(jax.vmap(one))
        if len(q) == 0:
            return {
                "T_C_E": np.zeros((0, 4, 4)),
                "uv": np.zeros((0, 9, 2)),
                "z": np.zeros((0, 9)),
                "in_image": np.zeros((0, 9), bool),
            }
        T, uv, z, ii = _CACHE["labels"](jnp.asarray(q, jnp.float64))
        return {
            "T_C_E": np.asarray(T, np.float64),
            "uv": np.asarray(uv, np.float64),
            "z": np.asarray(z, np.float64),
            "in_image": np.asarray(ii, bool),
        }


# --------------------------------------------------------------------------- frames


def _dr_rng(seed: int) -> np.random.Generator:
    # A stream independent of the colour noise's default_rng(seed) (render._rng).
    return np.random.default_rng([int(seed), 1])


def is_nominal(seed: int, nominal_fraction: float) -> bool:
    """Whether frame ``seed`` is a nominal frame (the first draw of its DR stream)."""
    return bool(_dr_rng(seed).random() < nominal_fraction)


def _color_noise(rgb: np.ndarray, seed: int, sigma: float) -> np.ndarray:
    """As ``Renderer.render(q, seed, color_sigma=sigma)`` adds it (same stream, float64)."""
    if sigma <= 0:
        return rgb.copy()
    rng = np.random.default_rng(int(seed))
    noisy = rgb / 255.0 + rng.normal(0.0, sigma, rgb.shape)
    return np.clip(np.rint(noisy * 255.0), 0, 255).astype(np.uint8)


def make_example(
    renderer,
    randomizer: Randomizer,
    q,
    seed: int,
    uv,
    z,
    in_image,
    config: DatasetConfig = DatasetConfig(),
    *,
    nominal: bool | None = None,
    keep_frame: bool = False,
) -> dict:
    """Render one example at joints ``q`` (6,) with labels ``uv`` (9, 2), ``z`` (9,),
    ``in_image`` (9,) (``keypoint_labels``).

    The frame's ``seed`` draws (in order, from ``default_rng([seed, 1])``) whether it is
    nominal, the crop jitter and the DR look; the colour noise comes from
    ``default_rng(seed)`` exactly as ``Renderer.render(q, seed)`` draws it, so a nominal
    example equals the nominal renderer's noisy frame with the same seed.

    Args:
      renderer: ``Renderer(scene, marker=False, mj_model=build_dr_model())``.
      randomizer: ``Randomizer(renderer.model, scene.K)``.
      nominal: force (True / False) or draw (None) the nominal look.
      keep_frame: also return the full noisy ``rgb`` and the noise-free ``depth``.

    Returns:
      dict with ``coarse``, ``crop``, ``crop_xy0``, ``occluded``, ``nominal``,
      ``color_sigma`` (and ``rgb``, ``depth``).
    """
    uv = np.asarray(uv, np.float64)
    z = np.asarray(z, np.float64)
    in_image = np.asarray(in_image, bool)
    if uv.shape != (9, 2) or z.shape != (9,) or in_image.shape != (9,):
        raise ValueError(
            f"uv: labels (9, 2), (9,), (9,), got {uv.shape}, {z.shape}, {in_image.shape}"
        )
    rng = _dr_rng(seed)
    draw_nominal = bool(rng.random() < config.nominal_fraction)
    nominal = draw_nominal if nominal is None else bool(nominal)
    jitter = rng.normal(0.0, config.crop_jitter_px, 2)
    if nominal:
        randomizer.nominal()
        sigma = _NOMINAL_SIGMA
    else:
        randomizer.randomize(rng, uv, z)
        sigma = float(rng.uniform(0.0, config.color_sigma_max))
    frame = renderer.render(q, None, depth=True)
    rgb = _color_noise(frame.rgb, seed, sigma)
    H, W = rgb.shape[:2]
    ij = np.clip(np.rint(uv[:, ::-1]).astype(int), 0, [H - 1, W - 1])
    occluded = in_image & (frame.depth[ij[:, 0], ij[:, 1]] < z - config.occlusion_tol_m)
    xy0 = np.rint(uv[-1] - config.crop_size / 2 + jitter).astype(np.int32)
    ex = {
        "coarse": downsample(rgb, config.coarse_factor),
        "crop": crop_window(rgb, xy0, config.crop_size, config.crop_out),
        "crop_xy0": xy0,
        "occluded": occluded,
        "nominal": nominal,
        "color_sigma": np.float32(sigma),
    }
    if keep_frame:
        ex["rgb"], ex["depth"] = rgb, frame.depth
    return ex


class _Worker:
    """One process's renderer and randomizer (built once)."""

    def __init__(self, config: DatasetConfig):
        from squeeze_jax.perception.render import Renderer

        self.config = config
        scene = _scene32()
        self.renderer = Renderer(
            scene, marker=False, mj_model=build_dr_model(n_distractors=config.n_distractors)
        )
        self.randomizer = Randomizer(self.renderer.model, np.asarray(scene.K), scene.image_size)

    def examples(self, task: dict, progress=None) -> dict[str, np.ndarray]:
        rows = []
        for i in range(len(task["seed"])):
            rows.append(
                make_example(
                    self.renderer,
                    self.randomizer,
                    task["q"][i],
                    int(task["seed"][i]),
                    task["uv"][i],
                    task["z"][i],
                    task["in_image"][i],
                    self.config,
                )
            )
            if progress is not None:
                progress(1)
        out = {k: task[k] for k in ("uv", "z", "in_image", "T_C_E", "q", "pose6", "seed")}
        for k in ("coarse", "crop", "crop_xy0", "occluded", "nominal", "color_sigma"):
            out[k] = np.stack([r[k] for r in rows])
        return {k: np.ascontiguousarray(out[k], dtype=ARRAYS[k][1]) for k in ARRAYS}

    def close(self):
        self.renderer.close()


_WORKER: _Worker | None = None


def _init_worker(config_dict):
    global _WORKER
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    _WORKER = _Worker(DatasetConfig.from_dict(config_dict))


def _run_task(task: dict) -> tuple[str, int, int]:
    arrays = _WORKER.examples(task)
    _save_npz_atomic(Path(task["path"]), arrays)
    return task["split"], task["index"], len(task["seed"])


# --------------------------------------------------------------------------- files


def _save_npz_atomic(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def _shard_name(i: int) -> str:
    return f"shard_{i:03d}.npz"


def _make_cmd(path) -> str:
    return f"python make_dataset.py --out {path}"


def _read_shard(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        missing = set(ARRAYS) - set(z.files)
        if missing:
            raise KeyError(f"arrays {sorted(missing)} missing")
        return {k: z[k] for k in ARRAYS}


def _shard_valid(path: Path, task: dict) -> bool:
    if not path.exists():
        return False
    try:
        a = _read_shard(path)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return False
    n = len(task["seed"])
    return (
        all(len(v) == n for v in a.values())
        and np.array_equal(a["seed"], task["seed"])
        and np.array_equal(a["q"], task["q"])
    )


def _plan(config: DatasetConfig, out: Path) -> list[dict]:
    """Shard tasks (poses, seeds and labels of each shard) for every split."""
    tasks = []
    for si, split in enumerate(SPLITS):
        n = config.sizes()[split]
        if n == 0:
            continue
        ks = split_key_seed(config.seed, si)
        q, pose6 = sample_poses(ks, n, config.ranges, config.pose_block)
        labels = keypoint_labels(q)
        seeds = frame_seeds(config.seed, si, n)
        for j, a in enumerate(range(0, n, config.shard_size)):
            sl = slice(a, min(a + config.shard_size, n))
            tasks.append(
                {
                    "split": split,
                    "index": j,
                    "path": str(out / split / _shard_name(j)),
                    "q": q[sl],
                    "pose6": pose6[sl],
                    "seed": seeds[sl],
                    **{k: v[sl] for k, v in labels.items()},
                }
            )
    return tasks


def make_examples(
    config: DatasetConfig = DatasetConfig(), split: str = "train", n: int = 8
) -> dict[str, np.ndarray]:
    """The first ``n`` examples of ``split`` (as ``generate`` stores them: the same poses,
    seeds and images, labels to ~1e-13 px), rendered in this process without writing
    anything (e.g. for a preview)."""
    if split not in SPLITS:
        raise ValueError(f"split: one of {SPLITS}, got {split!r}")
    n = _check_int("n", n, 1)
    cfg = dataclasses.replace(config, **{split: n})
    task = next(t for t in _plan(cfg, Path(".")) if t["split"] == split)
    w = _Worker(cfg)
    try:
        return w.examples(task)
    finally:
        w.close()


def _meta(config, out, tasks, command, complete, run=None) -> dict:
    from squeeze_jax.perception.render import gl_backend

    try:
        from squeeze_jax import __version__ as version
    except ImportError:  # pragma: no cover - circular import during package init
        version = None
    splits = {}
    for si, split in enumerate(SPLITS):
        n = config.sizes()[split]
        st = [t for t in tasks if t["split"] == split]
        splits[split] = {
            "index": si,
            "count": n,
            "key_seed": split_key_seed(config.seed, si),
            "frame_seeds": {
                "rule": "key_seed * 2**24 + i, i = 0 .. count - 1",
                "first": int(st[0]["seed"][0]) if st else None,
                "last": int(st[-1]["seed"][-1]) if st else None,
            },
            "shards": [f"{split}/{_shard_name(t['index'])}" for t in st],
            "shard_counts": [len(t["seed"]) for t in st],
        }
    meta = {
        "format": _FORMAT,
        "complete": bool(complete),
        "version": version,
        "command": command,
        "params": config.to_dict(),
        "splits": splits,
        "arrays": {
            k: {
                "shape": list(v[0]) if k not in ("coarse", "crop") else None,
                "dtype": v[1],
                "meaning": v[2],
            }
            for k, v in ARRAYS.items()
        },
        "conventions": {
            "pixels": "OpenCV: pixel centres at integer coordinates, x right, y down",
            "coarse_to_full": "x = f (j + 0.5) - 0.5, y = f (i + 0.5) - 0.5, f = coarse_factor",
            "crop_to_full": "x = x0 + s (j + 0.5) - 0.5, y = y0 + s (i + 0.5) - 0.5, "
            "s = crop_size / crop_out, (x0, y0) = crop_xy0",
            "keypoints": "scene.keypoints_E: 8 bounding-box corners of the gripper (index "
            "4 ix + 2 iy + iz) then the centroid, in the end-effector frame E",
            "splits": "train/val/test poses from PRNGKey(key_seed) blocks, disjoint seeds",
        },
        "render": {
            "backend": gl_backend(),
            "mujoco": mujoco.__version__,
            "opencv": cv2.__version__,
            "numpy": np.__version__,
            "jax": jax.__version__,
        },
    }
    meta["arrays"]["coarse"]["shape"] = [
        480 // config.coarse_factor,
        640 // config.coarse_factor,
        3,
    ]
    meta["arrays"]["crop"]["shape"] = [config.crop_out, config.crop_out, 3]
    if run is not None:
        meta["run"] = run
    return meta


def generate(
    out,
    config: DatasetConfig = DatasetConfig(),
    *,
    workers: int = 2,
    resume: bool = False,
    command: str | None = None,
    progress: bool = True,
) -> dict:
    """Render the dataset into ``out`` (``<out>/<split>/shard_XXX.npz`` and
    ``<out>/meta.json``) and return the metadata.

    Args:
      out: output folder (created).
      config: ``DatasetConfig``.
      workers: processes (each its own renderer; a shard is one unit of work); 1 renders in
        this process.
      resume: keep shards already present and valid (same seeds and poses) and render only
        the others; ``meta.json`` must record the same parameters. Without it every shard
        is rendered again.
      command: the command line to record (default ``sys.argv``).
      progress: a tqdm progress bar.
    """
    if not isinstance(config, DatasetConfig):
        raise ValueError(f"config: a DatasetConfig, got {type(config)}")
    workers = _check_int("workers", workers, 1, 256)
    out = Path(out)
    command = command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
    meta_path = out / "meta.json"
    if resume and meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())["params"]
        except (OSError, ValueError, KeyError) as e:
            raise DatasetError(f"{meta_path}: unreadable ({e}); run without --resume") from e
        if old != config.to_dict():
            diff = sorted(
                k
                for k in old.keys() | config.to_dict().keys()
                if old.get(k) != config.to_dict().get(k)
            )
            raise ValueError(
                f"resume: {out} was made with other parameters ({', '.join(diff)})"
                "; run without --resume to regenerate it"
            )
    t0 = time.perf_counter()
    tasks = _plan(config, out)
    for split in SPLITS:
        d = out / split
        d.mkdir(parents=True, exist_ok=True)
        keep = {Path(t["path"]).name for t in tasks if t["split"] == split}
        for f in d.iterdir():  # temp files of interrupted runs, shards of a bigger run
            if re.fullmatch(r"\.shard_\d+\.npz\.tmp-\d+", f.name) or (
                re.fullmatch(r"shard_\d+\.npz", f.name) and f.name not in keep
            ):
                f.unlink()
    _write_json_atomic(meta_path, _meta(config, out, tasks, command, False))
    todo = [t for t in tasks if not (resume and _shard_valid(Path(t["path"]), t))]
    n_frames = sum(len(t["seed"]) for t in todo)
    from tqdm import tqdm

    bar = tqdm(total=n_frames, unit="frame", disable=not progress, desc=f"rendering {out}")
    try:
        if workers == 1 or len(todo) <= 1:
            if todo:
                w = _Worker(config)
                try:
                    for t in todo:
                        _save_npz_atomic(Path(t["path"]), w.examples(t, bar.update))
                finally:
                    w.close()
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(
                min(workers, len(todo)), initializer=_init_worker, initargs=(config.to_dict(),)
            ) as pool:
                for _, _, n in pool.imap_unordered(_run_task, todo):
                    bar.update(n)
    finally:
        bar.close()
    run = {
        "workers": workers,
        "shards_written": len(todo),
        "shards_kept": len(tasks) - len(todo),
        "frames_written": n_frames,
        "elapsed_s": round(time.perf_counter() - t0, 1),
    }
    meta = _meta(config, out, tasks, command, True, run)
    meta["nominal_frames"] = {
        split: sum(
            is_nominal(s, config.nominal_fraction)
            for t in tasks
            if t["split"] == split
            for s in t["seed"]
        )
        for split in SPLITS
    }
    _write_json_atomic(meta_path, meta)
    return meta


def load_split(path, split: str, keys=None) -> dict[str, np.ndarray]:
    """The arrays of one split of the dataset at ``path``, shards concatenated.

    Args:
      path: the dataset folder (``generate``'s ``out``).
      split: "train", "val" or "test".
      keys: names to load (default all of ``ARRAYS``).

    Raises:
      DatasetError: the dataset is missing, incomplete or a shard is corrupt (the message
        names the path and the command that makes it).
    """
    if split not in SPLITS:
        raise ValueError(f"split: one of {SPLITS}, got {split!r}")
    keys = list(ARRAYS) if keys is None else list(keys)
    bad = [k for k in keys if k not in ARRAYS]
    if bad:
        raise ValueError(f"keys: unknown arrays {bad}; known: {list(ARRAYS)}")
    path = Path(path)
    meta_path = path / "meta.json"
    if not meta_path.exists():
        raise DatasetError(
            f"{path}: no keypoint dataset there (no meta.json); make it with `{_make_cmd(path)}`"
        )
    try:
        meta = json.loads(meta_path.read_text())
        info = meta["splits"][split]
    except (OSError, ValueError, KeyError) as e:
        raise DatasetError(
            f"{meta_path}: unreadable ({e}); make the dataset again with `{_make_cmd(path)}`"
        ) from e
    if not meta.get("complete"):
        raise DatasetError(
            f"{path}: the dataset is incomplete (an interrupted run?); finish "
            f"it with `{_make_cmd(path)} --resume`"
        )
    parts = {k: [] for k in keys}
    for name, n in zip(info["shards"], info["shard_counts"]):
        f = path / name
        try:
            with np.load(f, allow_pickle=False) as z:
                for k in keys:
                    a = z[k]
                    if len(a) != n:
                        raise ValueError(f"{k} has {len(a)} frames, expected {n}")
                    parts[k].append(a)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise DatasetError(
                f"{f}: missing or corrupt shard ({type(e).__name__}: {e}); "
                f"regenerate it with `{_make_cmd(path)} --resume`"
            ) from e
    if not info["shards"]:
        return {k: np.zeros((0,) + tuple(meta["arrays"][k]["shape"]), ARRAYS[k][1]) for k in keys}
    return {k: np.concatenate(v) for k, v in parts.items()}


# --------------------------------------------------------------------------- preview


def preview_figure(
    examples: dict, path, n: int = 8, config: DatasetConfig = DatasetConfig(), cols: int = 4
):
    """Save a PNG grid of ``n`` examples: each coarse frame beside its crop, keypoints drawn
    (filled: visible, hollow: occluded; the centroid in red).

    Args:
      examples: arrays as ``load_split`` or ``make_examples`` return them.
      path: PNG file to write (folders created).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(_check_int("n", n, 1), len(examples["seed"]))
    rows = -(-n // cols)
    fig, axes = plt.subplots(
        rows,
        2 * cols,
        figsize=(3.2 * cols, 1.35 * rows),
        squeeze=False,
        gridspec_kw={"width_ratios": [4 / 3, 1] * cols},
    )
    for ax in axes.ravel():
        ax.axis("off")
    for i in range(n):
        a_c, a_k = axes[i // cols, 2 * (i % cols)], axes[i // cols, 2 * (i % cols) + 1]
        uv, vis = examples["uv"][i], examples["in_image"][i] & ~examples["occluded"][i]
        for ax, img, p in (
            (a_c, examples["coarse"][i], full_to_coarse(uv, config.coarse_factor)),
            (
                a_k,
                examples["crop"][i],
                full_to_crop(uv, examples["crop_xy0"][i], config.crop_size, config.crop_out),
            ),
        ):
            ax.imshow(img, interpolation="nearest")
            col = ["#00e5ff"] * 8 + ["#ff2d2d"]
            for k in range(9):
                ax.scatter(
                    p[k, 0],
                    p[k, 1],
                    s=9,
                    marker="o",
                    linewidths=0.8,
                    facecolors=col[k] if vis[k] else "none",
                    edgecolors=col[k],
                )
            ax.set_xlim(-0.5, img.shape[1] - 0.5)
            ax.set_ylim(img.shape[0] - 0.5, -0.5)
        tag = "nominal" if examples["nominal"][i] else "DR"
        a_c.set_title(f"seed …{int(examples['seed'][i]) % 10000} {tag}", fontsize=6, pad=1.5)
    fig.subplots_adjust(left=0.005, right=0.995, top=0.96, bottom=0.005, wspace=0.03, hspace=0.15)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
