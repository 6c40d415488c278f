"""Which cell a surrogate was distilled in, and the refusal to use it in another.

A distilled surrogate is an image estimator's error as a function of the pose *in one
cell*: its camera (placement, intrinsics, resolution), its arm and its marker. In another
cell the same pose gives other images, and the surrogate would train an agent against
another camera's errors. ``distill.py --cell FILE`` records the cell in the surrogate's
``config.json`` (``cell_record``: name, file, image size, boxes and ``view_sha256``); a
surrogate without that record was distilled in the shipped Gen3 Lite scene
(``sj.load_scene()``), as every surrogate before cells were.

``view_sha256(scene)`` (``squeeze_jax.robot.view``, re-exported here) hashes what the
rendered image and the detector depend on; a run's copy of its cell (``cell.yaml`` in the
run folder) has its original's hash.

``check_scene(config, scene)`` refuses (``SurrogateError``) a scene whose hash differs
from the one the surrogate was distilled in. The distilled estimator runs it on the
first concrete scene it is called with (``surrogate.make_estimator``), so ``make_env``,
``train.py`` and ``eval.py`` all refuse a surrogate of another cell.
"""

from __future__ import annotations

from pathlib import Path

from squeeze_jax.distill.model import SurrogateError
from squeeze_jax.robot.view import MODEL_FIELDS, VIEW_FIELDS, view_sha256

__all__ = [
    "VIEW_FIELDS",
    "MODEL_FIELDS",
    "cell_record",
    "check_scene",
    "describe",
    "fitted_in",
    "load",
    "scene_of",
    "view_sha256",
]


def load(cell):
    """The ``Cell`` of a cell file or a shipped cell's name (``sj.load_cell``, checked);
    a ``Cell`` is returned as it is."""
    if hasattr(cell, "scene") and hasattr(cell, "data_ranges"):
        return cell
    from squeeze_jax.robot.cell import load_cell

    return load_cell(cell)


def scene_of(cell, *, check: bool = False):
    """The scene of ``cell`` (a cell file, a shipped cell's name or a ``Cell``), or the
    shipped Gen3 Lite scene for ``None``."""
    if cell is None:
        from squeeze_jax.robot.scene import load_scene

        return load_scene()
    if hasattr(cell, "scene"):
        return cell.scene
    from squeeze_jax.robot.cell import load_cell

    return load_cell(cell, check=check).scene


def _ranges(r) -> dict:
    return {"low": [float(x) for x in r.low], "high": [float(x) for x in r.high]}


def cell_record(cell, given=None) -> dict:
    """What a surrogate's ``config.json`` records of the cell it was distilled in:
    ``name``, ``file`` (``given``, as the command line named it, else the cell's file),
    ``image_size``, ``marker_side``, the ``data`` and ``episode`` boxes and
    ``view_sha256``."""
    cell = load(cell)
    file = given if given is not None and Path(given).exists() else cell.path
    return {
        "name": cell.name,
        "file": None if file is None else str(file),
        "image_size": [int(v) for v in cell.scene.image_size],
        "marker_side": float(cell.scene.marker_side),
        "data": _ranges(cell.data_ranges),
        "episode": _ranges(cell.ranges),
        "view_sha256": view_sha256(cell.scene),
    }


def fitted_in(config: dict) -> tuple[str, str]:
    """(view_sha256, description) of the cell the surrogate of ``config`` was distilled
    in: its ``cell`` record, or the shipped Gen3 Lite scene where it has none."""
    rec = config.get("cell")
    if rec is None:
        return _shipped_hash(), "the shipped Gen3 Lite scene (no --cell)"
    return str(rec["view_sha256"]), describe(rec)


_SHIPPED: list[str] = []


def _shipped_hash() -> str:
    """``view_sha256`` of ``sj.load_scene()`` (computed once per process)."""
    if not _SHIPPED:
        from squeeze_jax.robot.scene import load_scene

        _SHIPPED.append(view_sha256(load_scene()))
    return _SHIPPED[0]


def describe(rec: dict) -> str:
    """A cell record in words: ``cell NAME (FILE, WxH, marker S m)``."""
    w, h = rec.get("image_size", ("?", "?"))
    where = f"{rec['file']}, " if rec.get("file") else ""
    return f"cell {rec.get('name')!r} ({where}{w}x{h}, marker {rec.get('marker_side')} m)"


def check_scene(
    config: dict, scene, *, where: str = "surrogate", scene_name: str = "", cell_file=None
) -> None:
    """Refuse (``SurrogateError``) ``scene`` unless the surrogate of ``config`` was
    distilled in it (the same ``view_sha256``). ``where`` names the surrogate (its folder),
    ``scene_name`` the scene asked for and ``cell_file`` its cell file (for the message)."""
    want, what = fitted_in(config)
    got = view_sha256(scene)
    if got == want:
        return
    w, h = scene.image_size
    here = scene_name or "this scene"
    spec = config.get("spec", "marker")
    raise SurrogateError(
        f"{where}: this surrogate was distilled in {what}, not in {here} ({w}x{h}, marker "
        f"{float(scene.marker_side):g} m; view_sha256 {got[:12]} where the surrogate's is "
        f"{want[:12]}): it models another camera's detector errors. Distil one in this "
        f"cell: python distill.py{'' if cell_file is None else f' --cell {cell_file}'} "
        f"--image-estimator {spec} --out DIR"
    )
