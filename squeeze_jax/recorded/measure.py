"""A recording as arrays: the target found in each image, the samples not used and why.

``measure(manifest)`` reads each image (a file that cannot be read, of another size than
the others, or whose target is not found is a sample not used, with the reason) and checks
the intrinsics against the images' size (``schema.intrinsics_problem``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Measurements", "measure"]


@dataclasses.dataclass
class Measurements:
    """A recording as arrays: the samples whose target pose is known.

    ``observations[k]``: ``(object_points (N, 3) m in M, image_points (N, 2) px)`` of
    sample k's detection, or None for a sample that gave ``camera_target``."""

    T_R_E: np.ndarray  # (K, 4, 4)
    T_C_M: np.ndarray  # (K, 4, 4)
    names: list
    failed: list  # [{"sample": name, "reason": str}]: samples not used
    observations: list
    image_size: tuple[int, int] | None  # (width, height) of the images, if any


def measure(manifest, *, progress: bool = False, check_intrinsics: bool = True) -> Measurements:
    """Read every sample of ``manifest`` (``recorded.Manifest``): the given target poses,
    or the target detected in each image (``targets.detect``).

    A sample whose image cannot be read is not used (its reason says why); so is one
    whose image size differs from ``camera.resolution`` or, without it, from the size most
    images have. The intrinsics must be plausible for that size
    (``schema.intrinsics_problem``), else ``ManifestError`` at ``camera`` with the likely
    cause (images resized after the intrinsics were measured, an order mix-up);
    ``check_intrinsics=False`` skips that check (a camera whose principal point is really
    far off centre; the plausibility gate still applies).
    """
    from collections import Counter

    from tqdm.auto import tqdm

    from squeeze_jax.core.schema import intrinsics_problem
    from squeeze_jax.recorded.manifest import ManifestError
    from squeeze_jax.recorded.targets import detect, read_image

    failed, seen = [], {}  # seen: name -> (image size, Detection)
    for s in tqdm(manifest.samples, desc="detect", unit="image", disable=not progress or None):
        if s.T_C_M is None:
            img, why = (s.pixels, "") if s.pixels is not None else read_image(s.image)
            if img is None:
                failed.append({"sample": s.name, "reason": why})
            else:
                wh = (img.shape[1], img.shape[0])
                seen[s.name] = wh, detect(img, manifest.target, manifest.K, manifest.dist)
    size = None
    if seen:
        size = manifest.resolution or Counter(wh for wh, _ in seen.values()).most_common(1)[0][0]
        src = "camera.resolution" if manifest.resolution else "most images"
        for n, (wh, _) in list(seen.items()):
            if wh != size:
                why = f"image is {wh[0]}x{wh[1]}; {src}: {size[0]}x{size[1]}"
                failed.append({"sample": n, "reason": why})
                del seen[n]
        K = manifest.K
        why = intrinsics_problem(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *size)
        if why and check_intrinsics:
            raise ManifestError(f"{manifest.source}: camera: {why} (images: {size[0]}x{size[1]})")
    T_R_E, T_C_M, names, obs = [], [], [], []
    for s in manifest.samples:
        if s.T_C_M is not None:
            T_R_E.append(s.T_R_E), T_C_M.append(s.T_C_M), names.append(s.name), obs.append(None)
        elif s.name in seen:
            d = seen[s.name][1]
            if d.ok:
                T_R_E.append(s.T_R_E), T_C_M.append(d.T_C_M), names.append(s.name)
                obs.append((d.object_points, d.image_points))
            else:
                failed.append({"sample": s.name, "reason": d.reason})
    order = {s.name: i for i, s in enumerate(manifest.samples)}
    failed.sort(key=lambda f: order[f["sample"]])
    return Measurements(
        np.array(T_R_E).reshape(-1, 4, 4),
        np.array(T_C_M).reshape(-1, 4, 4),
        names,
        failed,
        obs,
        size,
    )
