"""The dataset on disk: the shard plan of every split, ``generate`` (render and write the
shards, resumable, in spawned worker processes), ``load_split`` (read a split back) and
``make_examples`` (the same examples, rendered here without writing).

Layout: ``<out>/<split>/shard_000.npz`` ... (``core.io.ShardSet``; ``np.savez_compressed``
through ``core.io.write_npz``, written atomically) and ``<out>/meta.json``
(``core.io.write_json``) with every generation parameter, the seeds, counts, the code
version and the command.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import zipfile
from pathlib import Path

import cv2
import jax
import mujoco
import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.core.io import ShardSet, map_tasks, write_json, write_npz
from squeeze_jax.core.version import __version__
from squeeze_jax.perception.dataset.config import (
    ARRAYS,
    SPLITS,
    DatasetConfig,
    DatasetError,
    cell_record,
    frame_seeds,
    split_key_seed,
)
from squeeze_jax.perception.dataset.frames import ExampleRenderer, is_nominal
from squeeze_jax.perception.dataset.labels import keypoint_labels, sample_poses

__all__ = ["generate", "load_split", "make_examples", "plan_tasks"]

_FORMAT = 1
_WORKER: ExampleRenderer | None = None


def _init_worker(config_dict):
    global _WORKER
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    _WORKER = ExampleRenderer(DatasetConfig.from_dict(config_dict))


def _write_shard(task: dict, arrays: dict) -> None:
    write_npz(Path(task["path"]), arrays, compressed=True)


def _run_task(task: dict) -> tuple[str, int, int]:
    arrays = _WORKER.examples(task)
    _write_shard(task, arrays)
    return task["split"], task["index"], len(task["seed"])


def _make_cmd(path, cell=None) -> str:
    return f"python make_dataset.py --out {path}" + ("" if cell is None else f" --cell {cell}")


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


def plan_tasks(config: DatasetConfig, out: Path) -> list[dict]:
    """Shard tasks (poses, seeds and labels of each shard) for every split."""
    tasks = []
    for si, split in enumerate(SPLITS):
        n = config.sizes()[split]
        if n == 0:
            continue
        ks = split_key_seed(config.seed, si)
        q, pose6 = sample_poses(ks, n, config.ranges, config.pose_block, cell=config.cell)
        labels = keypoint_labels(q, config.cell)
        seeds = frame_seeds(config.seed, si, n)
        shards = ShardSet(out / split)
        for j, a in enumerate(range(0, n, config.shard_size)):
            sl = slice(a, min(a + config.shard_size, n))
            tasks.append(
                {
                    "split": split,
                    "index": j,
                    "path": str(shards.path(j)),
                    "q": q[sl],
                    "pose6": pose6[sl],
                    "seed": seeds[sl],
                    **{k: v[sl] for k, v in labels.items()},
                }
            )
    return tasks


def make_examples(
    config: DatasetConfig = DatasetConfig(),  # noqa: B008 - frozen dataclass
    split: str = "train",
    n: int = 8,
) -> dict[str, np.ndarray]:
    """The first ``n`` examples of ``split`` (as ``generate`` stores them: the same poses,
    seeds and images, labels to ~1e-13 px), rendered in this process without writing
    anything (e.g. for a preview)."""
    if split not in SPLITS:
        raise ValueError(f"split: one of {SPLITS}, got {split!r}")
    n = check_int_in("n", n, 1)
    cfg = dataclasses.replace(config, **{split: n})
    task = next(t for t in plan_tasks(cfg, Path(".")) if t["split"] == split)
    w = ExampleRenderer(cfg)
    try:
        return w.examples(task)
    finally:
        w.close()


def _meta(config, out, tasks, command, complete, run=None) -> dict:
    from squeeze_jax.perception.render import gl_backend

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
            "shards": [f"{split}/{Path(t['path']).name}" for t in st],
            "shard_counts": [len(t["seed"]) for t in st],
        }
    meta = {
        "format": _FORMAT,
        "complete": bool(complete),
        "version": __version__,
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
    shapes = config.array_shapes()
    for k in ("coarse", "crop", "q"):
        meta["arrays"][k]["shape"] = list(shapes[k])
    if config.cell is not None:  # (the shipped scene's meta is as it was before cells)
        meta["cell"] = cell_record(config.cell)
        meta["image_size"] = list(config.image_size)
    if run is not None:
        meta["run"] = run
    return meta


def generate(
    out,
    config: DatasetConfig = DatasetConfig(),  # noqa: B008 - frozen dataclass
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
    workers = check_int_in("workers", workers, 1, 256)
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
    tasks = plan_tasks(config, out)
    todo = []
    for split in SPLITS:
        st = [t for t in tasks if t["split"] == split]
        shards = ShardSet(out / split)
        Path(shards.folder).mkdir(parents=True, exist_ok=True)
        shards.clean(len(st))  # temp files of interrupted runs, shards of a bigger run
        if resume:
            todo += [
                st[i] for i in shards.todo(len(st), lambda p, i, st=st: _shard_valid(p, st[i]))
            ]
        else:
            todo += st
    write_json(meta_path, _meta(config, out, tasks, command, False))
    n_frames = sum(len(t["seed"]) for t in todo)
    from tqdm import tqdm

    bar = tqdm(total=n_frames, unit="frame", disable=not progress, desc=f"rendering {out}")

    def here(ts):  # one renderer in this process; the bar moves frame by frame
        if not ts:
            return
        w = ExampleRenderer(config)
        try:
            for t in ts:
                _write_shard(t, w.examples(t, bar.update))
                yield t["split"], t["index"], 0  # its frames are counted already
        finally:
            w.close()

    try:
        for _, _, n in map_tasks(
            _run_task,
            todo,
            workers=workers,
            initializer=_init_worker,
            initargs=(config.to_dict(),),
            local=here,
        ):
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
    write_json(meta_path, meta)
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
    params = meta.get("params")
    cell = params.get("cell") if isinstance(params, dict) else None
    if not meta.get("complete"):
        raise DatasetError(
            f"{path}: the dataset is incomplete (an interrupted run?); finish "
            f"it with `{_make_cmd(path, cell)} --resume`"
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
                f"regenerate it with `{_make_cmd(path, cell)} --resume`"
            ) from e
    if not info["shards"]:
        return {k: np.zeros((0,) + tuple(meta["arrays"][k]["shape"]), ARRAYS[k][1]) for k in keys}
    return {k: np.concatenate(v) for k, v in parts.items()}
