"""The dataset's parameters and format: ``DatasetConfig``, the stored arrays, the splits and
their seeds.

Seeds: split ``k`` of ``DatasetConfig(seed=s)`` draws its poses from the key seed
``split_key_seed(s, k) = s + 1000003 k`` and its frames from the frame seeds
``frame_seeds(s, k, n) = split_key_seed * 2**24 + i`` (disjoint between splits for fewer
than 2**24 frames a split).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.robot.sampling import PoseRanges

__all__ = [
    "ARRAYS",
    "DATA_RANGES",
    "NOMINAL_SIGMA",
    "SPLITS",
    "DatasetConfig",
    "DatasetError",
    "cell_path",
    "cell_record",
    "dataset_cell",
    "frame_seeds",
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
NOMINAL_SIGMA = 0.007  # paper IV-A colour noise (render.COLOR_SIGMA)

# name: (per-frame shape, dtype, meaning); shapes for the default config (a cell's dataset
# has coarse (H / f, W / f, 3) at its resolution and q (n_joints,): ``array_shapes``).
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
      plate_fraction: probability that a frame (nominal or randomised) draws the target
        plate on the gripper, as the marker estimators' frames show it.
      held_fraction: probability that a frame draws one occluder held across the gripper
        (a plate, a cylinder or a box; ``Randomizer.occlude``). With both 0 (the default,
        the shipped network's dataset) frames are drawn as before occluders existed.
      pose_block: poses are drawn in blocks of this many candidates (a split's first poses
        do not depend on its size).
      ranges: pose6 sampling box (default ``DATA_RANGES``, or the cell's data box
        ``cell.data_ranges`` when ``cell`` is given).
      cell: None (the shipped Gen3 Lite scene at 640x480) or a cell file's path (a
        shipped cell's name is stored as its file's path): poses, labels and frames are
        then the cell's (its scene, data box, intrinsics, resolution, joints, MJCF).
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
    plate_fraction: float = 0.0
    held_fraction: float = 0.0
    pose_block: int = 256
    ranges: PoseRanges | None = None
    cell: str | None = None

    def __post_init__(self):
        if self.cell is not None:
            object.__setattr__(self, "cell", cell_path(self.cell))
        if self.ranges is None:
            rng = DATA_RANGES if self.cell is None else dataset_cell(self.cell).data_ranges
            object.__setattr__(self, "ranges", rng)
        for name in ("train", "val", "test"):
            check_int_in(name, getattr(self, name), 0)
        if self.train + self.val + self.test < 1:
            raise ValueError("train: the splits hold no frames (train + val + test = 0)")
        check_int_in("seed", self.seed, 0, 2**31 - 1)
        check_int_in("shard_size", self.shard_size, 1)
        check_int_in("n_distractors", self.n_distractors, 0, 64)
        check_int_in("coarse_factor", self.coarse_factor, 1)
        W, H = self.image_size
        if W % self.coarse_factor or H % self.coarse_factor:
            raise ValueError(
                f"coarse_factor: must divide the frame's width {W} and height {H}"
                f"{'' if self.cell is None else f' (cell {self.cell})'}, got {self.coarse_factor}"
            )
        check_int_in("crop_size", self.crop_size, 2)
        check_int_in("crop_out", self.crop_out, 1, self.crop_size)
        check_int_in("pose_block", self.pose_block, 1)
        for name, hi in (
            ("nominal_fraction", 1.0),
            ("crop_jitter_px", 1e3),
            ("color_sigma_max", 1.0),
            ("occlusion_tol_m", 10.0),
            ("plate_fraction", 1.0),
            ("held_fraction", 1.0),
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

    @property
    def image_size(self) -> tuple[int, int]:
        """The full-resolution frame's (W, H): 640x480, or the cell's camera's."""
        if self.cell is None:
            return (640, 480)
        return tuple(int(v) for v in dataset_cell(self.cell).scene.image_size)

    @property
    def n_joints(self) -> int:
        return 6 if self.cell is None else int(dataset_cell(self.cell).scene.n_joints)

    def array_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-frame shape of every stored array (``ARRAYS``'s for the default config)."""
        W, H = self.image_size
        f = self.coarse_factor
        shapes = {k: tuple(v[0]) for k, v in ARRAYS.items()}
        shapes["coarse"] = (H // f, W // f, 3)
        shapes["crop"] = (self.crop_out, self.crop_out, 3)
        shapes["q"] = (self.n_joints,)
        return shapes

    def sizes(self) -> dict[str, int]:
        return {"train": self.train, "val": self.val, "test": self.test}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["ranges"] = {
            "low": [float(v) for v in self.ranges.low],
            "high": [float(v) for v in self.ranges.high],
        }
        if self.cell is None:  # the shipped scene: the parameters as before cells existed
            del d["cell"]
        if self.plate_fraction == 0 and self.held_fraction == 0:  # as before occluders
            del d["plate_fraction"], d["held_fraction"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DatasetConfig:
        d = dict(d)
        r = d.pop("ranges")
        return cls(ranges=PoseRanges(tuple(r["low"]), tuple(r["high"])), **d)


def cell_path(cell) -> str:
    """The path string a config stores for ``cell`` (a file's path, or a shipped cell's
    name, which becomes its file's path)."""
    from squeeze_jax.robot.cell import shipped_cells

    if not isinstance(cell, str | Path) or not str(cell):
        raise ValueError(f"cell: a cell file's path or a shipped cell's name, got {cell!r}")
    p = Path(cell)
    if not p.exists() and p.suffix == "" and str(cell) in shipped_cells():
        p = shipped_cells()[str(cell)]
    return str(p)


def dataset_cell(cell, dtype=None):
    """The compiled cell at path ``cell`` (``load_cell`` without its IK check: the CLIs
    check it once; worker processes only rebuild it); float32 unless ``dtype``."""
    import jax.numpy as jnp

    from squeeze_jax.robot.cell import load_cell

    return load_cell(cell, check=False, dtype=jnp.float32 if dtype is None else dtype)


def split_key_seed(seed: int, split_index: int) -> int:
    """Integer seed of split ``split_index``'s key: ``seed + 1000003 split_index``."""
    return int(seed) + _SPLIT_STRIDE * int(split_index)


def frame_seeds(seed: int, split_index: int, n: int, start: int = 0) -> np.ndarray:
    """(n,) int64 frame seeds ``split_key_seed * 2**24 + i``, i = start .. start + n - 1
    (disjoint between splits for fewer than 2**24 frames per split)."""
    i = np.arange(start, start + n, dtype=np.int64)
    return np.int64(split_key_seed(seed, split_index)) * np.int64(2**_FRAME_BITS) + i


def cell_record(cell) -> dict:
    """What ``meta.json`` (and the keypoint network's meta) records of the cell at path
    ``cell``: its name, file, resolution ``image_size`` (W, H), joints, intrinsics and
    ``view_sha256`` (``robot.view``: the hash of what its camera sees), by which two
    records are the same cell."""
    from squeeze_jax.robot.view import view_sha256

    c = dataset_cell(cell)
    s = c.scene
    return {
        "name": c.name,
        "file": str(cell),
        "image_size": [int(v) for v in s.image_size],
        "n_joints": int(s.n_joints),
        "K": [[float(v) for v in row] for row in np.asarray(s.K, np.float64)],
        "view_sha256": view_sha256(s),
    }
