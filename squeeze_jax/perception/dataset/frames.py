"""One rendered example: a frame at a pose in its nominal or randomised look, with the
colour noise, the occlusion flags and the two network inputs cut from it
(``make_example``); ``ExampleRenderer`` is one process's renderer and randomizer, which
renders a shard's examples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from squeeze_jax.perception.dataset.config import ARRAYS, NOMINAL_SIGMA, DatasetConfig
from squeeze_jax.perception.dataset.labels import scene32
from squeeze_jax.perception.dataset.randomize import (
    Randomizer,
    build_dr_model,
    camera_T_W,
    dr_frame,
)
from squeeze_jax.perception.preprocess import crop_window, downsample

__all__ = ["ExampleRenderer", "is_nominal", "make_example"]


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
    config: DatasetConfig = DatasetConfig(),  # noqa: B008 - frozen dataclass
    *,
    nominal: bool | None = None,
    keep_frame: bool = False,
) -> dict:
    """Render one example at joints ``q`` (n_joints,) with labels ``uv`` (9, 2), ``z`` (9,),
    ``in_image`` (9,) (``keypoint_labels``).

    The frame's ``seed`` draws (in order, from ``default_rng([seed, 1])``) whether it is
    nominal, the crop jitter, the DR look and its occluders (``Randomizer.occlude`` with
    ``config.plate_fraction`` and ``config.held_fraction``, on nominal frames too); the
    colour noise comes from ``default_rng(seed)`` exactly as ``Renderer.render(q, seed)``
    draws it, so a nominal example equals the nominal renderer's noisy frame with the same
    seed.

    Args:
      renderer: ``Renderer(scene, marker=False, mj_model=build_dr_model())`` (or a cell's,
        ``ExampleRenderer``).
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
        sigma = NOMINAL_SIGMA
    else:
        randomizer.randomize(rng, uv, z)
        sigma = float(rng.uniform(0.0, config.color_sigma_max))
    # The occluders come last in the stream: without them a frame draws what it drew before.
    randomizer.occlude(rng, config.plate_fraction, config.held_fraction)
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


def cell_dr_model(cell: str, n_distractors: int = 6, *, held: bool = False):
    """The DR model of the cell at path ``cell``: its MJCF with the cell's in-memory edits
    (camera pose, intrinsics, resolution, target), checked to compile to exactly the cell's
    ``scene.mj_model``, plus the DR geoms parked behind its camera (and the held occluders
    on its gripper with ``held``)."""
    from squeeze_jax.perception.dataset.config import dataset_cell
    from squeeze_jax.robot.cell_file import parse_cell

    c = dataset_cell(cell)
    mjcf = parse_cell(c.spec, Path(c.path).parent, str(c.path)).mjcf
    return build_dr_model(
        mjcf, n_distractors, like=c.scene.mj_model, camera=c.scene.names[1], held=held
    )


class ExampleRenderer:
    """One process's renderer and randomizer (built once): the shipped scene's, or with
    ``config.cell`` the cell's (its MJCF, camera and resolution; the light and the wall
    drawn around its data box as seen from its camera, ``dr_frame``)."""

    def __init__(self, config: DatasetConfig):
        from squeeze_jax.perception.render import Renderer

        self.config = config
        scene = scene32(config.cell)
        held = config.held_fraction > 0
        if config.cell is None:
            model = build_dr_model(n_distractors=config.n_distractors, held=held)
        else:
            model = cell_dr_model(config.cell, config.n_distractors, held=held)
        self.renderer = Renderer(scene, marker=False, mj_model=model)
        if config.cell is None:
            self.randomizer = Randomizer(self.renderer.model, np.asarray(scene.K), scene.image_size)
        else:
            m = self.renderer.model
            cam = scene.names[1]
            T_W_C = camera_T_W(m, cam)
            lo = np.asarray(config.ranges.low[:3], np.float64)
            hi = np.asarray(config.ranges.high[:3], np.float64)
            c_R = np.append((lo + hi) / 2, 1.0)
            c_W = (T_W_C @ np.asarray(scene.T_C_R, np.float64) @ c_R)[:3]
            self.randomizer = Randomizer(
                m, np.asarray(scene.K), scene.image_size, camera=cam, frame=dr_frame(T_W_C, c_W)
            )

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
