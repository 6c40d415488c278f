"""Render poses and run an image estimator on them: the samples a surrogate is fitted to.

Host code (MuJoCo's renderer, OpenCV, the keypoint network), in shards written atomically,
so an interrupted collection resumes where it stopped. Several estimators that read the
same kind of frame (``keypoint_cnn`` and ``keypoint_cnn_rgbd``: RGB-D without the marker
plate) share one render per sample.

An image estimator is any callable ``estimate(frame, scene) -> (T_C_E_hat (4, 4), valid)``
on a ``render.Frame``, named as ``perception.image_estimators.resolve`` takes it. What it
does wrong is recorded, never raised: an estimator that raises, returns a non-finite or
wrongly shaped pose, or a rotation that is not one, gives that sample ``valid = False``
with a status code (``STATUS``, ``image_estimators.run_estimator``), and the collection
goes on. Two optional attributes say how to render for it: ``needs_depth`` (default True)
and ``needs_marker`` (default False; the registered ``marker`` estimator sets it).

``cell`` (a cell file or a shipped cell's name, ``distill.py --cell``): the frames are
rendered in that cell's scene (its camera pose, intrinsics and resolution, arm and
marker) and the estimators read them with that scene (its K and marker side); the
shards record the cell's ``view_sha256`` and resume only for it. Without one, the
shipped Gen3 Lite scene.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from squeeze_jax.core import io
from squeeze_jax.distill.cell import scene_of, view_sha256
from squeeze_jax.perception.image_estimators import (
    IMAGE_ESTIMATORS,
    STATUS,
    CollectError,
    import_image_estimator,
    imported_image_estimators,
    resolve,
    run_estimator,
)

__all__ = [
    "STATUS",
    "CollectError",
    "STOP_INVALID",
    "resolve",
    "import_image_estimator",
    "render_settings",
    "frame_seed",
    "collect",
    "load_samples",
]

# STATUS, CollectError, resolve and import_image_estimator are perception's
# (image_estimators), named here too as the collector's vocabulary.
_SHARD_FORMAT = 1
# Collection stops when the first STOP_INVALID frames of a split are all invalid for an
# estimator. An estimator valid on a fraction p of the poses passes with probability
# 1 - (1 - p)**200: a false stop has odds below 1e-4 for p >= 5 % (the shipped surrogates'
# fit samples are 95-99 % valid: models/distilled/*/config.json, fit), and one valid on
# fewer poses gives too few valid samples for a useful fit anyway. 200 frames are 1 % of
# the default 21 000 of the fit set.
STOP_INVALID = 200


# --------------------------------------------------------------------------- estimators


def spec_name(spec) -> str:
    """A folder-friendly name for ``spec``."""
    if isinstance(spec, str):
        return spec.replace(":", "_").replace(".", "_")
    return str(getattr(spec, "name", getattr(spec, "__name__", "image_estimator")))


def render_settings(estimator) -> tuple[bool, bool]:
    """(marker plate drawn, depth rendered) for ``estimator``."""
    marker = bool(getattr(estimator, "needs_marker", getattr(estimator, "name", "") == "marker"))
    return marker, bool(getattr(estimator, "needs_depth", True))


def frame_seed(seed: int, split: int, index, draw) -> np.ndarray:
    """Integer noise seed of sample (``index``, ``draw``) of split ``split`` (train 0,
    held-out 1, moves 2): disjoint between splits, indices < 2**20 and draws < 16."""
    base = (int(seed) * 8 + int(split)) * 2**24
    return np.int64(base) + np.asarray(index, np.int64) * 16 + np.asarray(draw, np.int64)


# --------------------------------------------------------------------------- workers

_W: dict = {}


def _init_worker(
    specs,
    marker,
    depth,
    color_sigma,
    depth_sigma_m,
    renderer=None,
    imports=(),
    cell=None,
    scene=None,
):
    """Per process: the scene, the estimators and a renderer (MuJoCo's unless given).
    ``imports``: the specs the parent imported explicitly (``import_image_estimator``),
    imported again in a spawned worker, whose registry starts empty. The scene is
    ``scene`` if given (one process), else ``cell``'s (a spawned worker loads the cell
    file), else the shipped one."""
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    from squeeze_jax.perception.render import Renderer, RenderError

    for spec in imports:
        import_image_estimator(spec)
    _W["scene"] = scene if scene is not None else scene_of(cell)
    _W["estimators"] = [resolve(s) for s in specs]
    _W["depth"] = depth
    _W["noise"] = (color_sigma, depth_sigma_m)
    _W["renderer"], _W["error"] = renderer, ""
    if renderer is None:
        try:
            _W["renderer"] = Renderer(_W["scene"], marker=marker)
        except RenderError as e:
            _W["error"] = str(e)


def _run_shard(task):
    q, seeds = task["q"], task["seeds"]
    n, m = len(q), len(_W["estimators"])
    T_hat = np.tile(np.eye(4), (m, n, 1, 1))
    valid = np.zeros((m, n), bool)
    status = np.full((m, n), 6, np.int8)
    messages = []
    r = _W["renderer"]
    for i in range(n):
        if r is None:
            continue
        frame = r.render(
            q[i],
            int(seeds[i]),
            color_sigma=_W["noise"][0],
            depth_sigma_m=_W["noise"][1],
            depth=_W["depth"],
        )
        for j, est in enumerate(_W["estimators"]):
            T, ok, st, msg = run_estimator(est, frame, _W["scene"])
            T_hat[j, i], valid[j, i], status[j, i] = T, ok, st
            if msg and len(messages) < 20:
                messages.append(f"sample {task['start'] + i} ({_label(est, j)}): {msg}")
    if r is None:
        messages.append(_W["error"])
    return task["index"], {"T_hat": T_hat, "valid": valid, "status": status}, messages


def _run_local(specs, marker, depth, noise, tasks, renderer=None, scene=None):
    _init_worker(specs, marker, depth, *noise, renderer=renderer, scene=scene)
    for t in tasks:
        yield _run_shard(t)


# --------------------------------------------------------------------------- shards


def _shard_ok(path: Path, q, seeds, marker: bool, depth: bool, view: str | None = None) -> bool:
    """Whether ``path`` holds the samples of ``q`` and ``seeds`` rendered with (``marker``,
    ``depth``) (a shard written before the render settings were stored passes on q and
    seeds alone) in the cell of ``view_sha256`` ``view`` (``None``: the shipped scene, whose
    shards store none)."""
    try:
        with np.load(path) as z:
            rendered = all(
                k not in z.files or bool(z[k]) == v
                for k, v in (("marker", marker), ("depth", depth))
            )
            same_cell = (
                "view_sha256" not in z.files
                if view is None
                else "view_sha256" in z.files and str(z["view_sha256"]) == view
            )
            return (
                int(z["format"]) == _SHARD_FORMAT
                and np.array_equal(z["q"], q)
                and np.array_equal(z["seeds"], seeds)
                and rendered
                and same_cell
            )
    except Exception:  # noqa: BLE001 - a torn or foreign file is redone
        return False


def collect(
    specs: Sequence,
    q,
    seeds,
    out_dirs: Sequence[Path],
    split: str,
    *,
    T_C_E=None,
    shard_size: int = 200,
    workers: int = 1,
    color_sigma: float | None = None,
    depth_sigma_m: float | None = None,
    progress: bool = True,
    renderer=None,
    stop_invalid: int | None = STOP_INVALID,
    cell=None,
) -> list[dict]:
    """Render every ``q[i]`` with noise seed ``seeds[i]``, run each estimator of ``specs``
    on the frame, and write ``<out_dirs[j]>/samples/<split>_XXXX.npz`` shards.

    Shards already on disk for the same ``q`` and seeds are kept (resume). Returns, per
    estimator, the samples (``load_samples``). The estimators of ``specs`` must share
    ``render_settings``. ``workers`` > 1 renders in that many processes (each builds its
    own renderer and estimators, so specs must be names or ``module:function``).
    ``renderer``: an object with ``render(q, seed, color_sigma=, depth_sigma_m=, depth=)``
    to use instead of MuJoCo's (one process; tests use it to skip OpenGL).

    ``stop_invalid`` (None: never): when the first that many frames rendered are all
    invalid for an estimator, the collection stops with a ``CollectError`` that gives the
    statuses seen and the likely cause (an estimator that reads the marker plate or the
    depth image rendered without it: ``needs_marker`` / ``needs_depth``); that estimator's
    shards written by this call are removed, so that a fixed estimator is rerun on them.

    ``cell``: render and estimate in that cell (a cell file or a shipped cell's name; see
    the module docstring); ``T_C_E`` defaults to the truth in its scene.
    """
    from squeeze_jax.perception.render import COLOR_SIGMA, DEPTH_SIGMA_M

    q = np.asarray(q, np.float64)
    seeds = np.asarray(seeds, np.int64)
    if q.ndim != 2 or q.shape[1] < 6 or not np.all(np.isfinite(q)):
        raise CollectError(f"q: a finite (N, n_joints) array, got shape {q.shape}")
    if seeds.shape != (len(q),):
        raise CollectError(f"seeds: shape ({len(q)},), got {seeds.shape}")
    if len(specs) != len(out_dirs) or not specs:
        raise CollectError("specs and out_dirs: one folder per estimator")
    ests = [resolve(s) for s in specs]
    settings = {render_settings(e) for e in ests}
    if len(settings) != 1:
        raise CollectError(f"specs: estimators that render differently {settings}; collect apart")
    marker, depth = settings.pop()
    noise = (
        COLOR_SIGMA if color_sigma is None else float(color_sigma),
        DEPTH_SIGMA_M if depth_sigma_m is None else float(depth_sigma_m),
    )
    scene = scene_of(cell, check=True)
    view = None if cell is None else view_sha256(scene)
    if q.shape[1] != scene.n_joints:
        raise CollectError(f"q: {scene.n_joints} joints per row for this scene, got {q.shape[1]}")
    if T_C_E is None:
        T_C_E = true_T_C_E(q, scene)
    shards = [io.ShardSet(Path(d) / "samples", prefix=f"{split}_", digits=4) for d in out_dirs]
    dirs = [Path(sh.folder) for sh in shards]
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    tasks, done = [], 0
    for k, s in enumerate(range(0, len(q), shard_size)):
        qq, ss = q[s : s + shard_size], seeds[s : s + shard_size]
        paths = [sh.path(k) for sh in shards]
        if all(_shard_ok(p, qq, ss, marker, depth, view) for p in paths):
            done += len(qq)
            continue
        tasks.append({"index": k, "start": s, "q": qq, "seeds": ss, "paths": paths})
    bar = None
    if progress and tasks:
        from tqdm import tqdm

        bar = tqdm(total=len(q), initial=done, desc=f"render+estimate {split}", unit="img")
    messages: list[str] = []
    by_index = {t["index"]: t for t in tasks}
    seen = {"frames": 0, "valid": np.zeros(len(specs), np.int64), "checked": not stop_invalid}
    seen["status"] = np.zeros((len(specs), len(STATUS)), np.int64)
    written: list[list[Path]] = [[] for _ in specs]

    def check(res, msgs):
        """Stop when the first ``stop_invalid`` frames are all invalid for an estimator."""
        if seen["checked"]:
            return
        seen["frames"] += res["valid"].shape[1]
        seen["valid"] += res["valid"].sum(1)
        for j in range(len(specs)):
            seen["status"][j] += np.bincount(res["status"][j], minlength=len(STATUS))
        if seen["frames"] < stop_invalid:
            return
        seen["checked"] = True
        dead = [j for j in range(len(specs)) if seen["valid"][j] == 0]
        if not dead:
            return
        for j in dead:
            for p in written[j]:
                p.unlink(missing_ok=True)
        if bar is not None:
            bar.close()
        j = dead[0]
        raise CollectError(
            _all_invalid_message(
                specs[j],
                ests[j],
                j,
                seen["frames"],
                seen["status"][j],
                marker,
                depth,
                messages + msgs,
            )
        )

    def write(index, res, msgs):
        t = by_index[index]
        sl = slice(t["start"], t["start"] + len(t["q"]))
        check(res, msgs)
        for j, p in enumerate(t["paths"]):
            shards[j].write(
                index,
                {
                    "format": np.int64(_SHARD_FORMAT),
                    "q": t["q"],
                    "seeds": t["seeds"],
                    "T_C_E": T_C_E[sl],
                    "T_hat": res["T_hat"][j],
                    "valid": res["valid"][j],
                    "status": res["status"][j],
                    "marker": np.bool_(marker),
                    "depth": np.bool_(depth),
                    **({} if view is None else {"view_sha256": np.str_(view)}),
                },
            )
            written[j].append(p)
        messages.extend(msgs)
        if bar is not None:
            bar.update(len(t["q"]))

    specs_w = [s if isinstance(s, str) else e for s, e in zip(specs, ests)]
    # A spawned worker builds its estimators from their names: the built-in ones and those
    # imported by import_image_estimator (imported again there); anything registered
    # otherwise (a Python object), or a given renderer, is run here, in one process.
    imported = imported_image_estimators()
    by_name = all(isinstance(s, str) and (s in IMAGE_ESTIMATORS or s in imported) for s in specs)
    imports = [s for s in specs if s in imported]
    results = io.map_tasks(
        _run_shard,
        tasks,
        workers=workers if renderer is None and by_name else 1,
        initializer=_init_worker,
        initargs=(list(specs), marker, depth, *noise, None, imports, _cell_arg(cell)),
        local=lambda ts: _run_local(specs_w, marker, depth, noise, ts, renderer, scene),
    )
    with contextlib.closing(results):  # a stop ends the worker processes at once
        for out in results:
            write(*out)
    if bar is not None:
        bar.close()
    for d in dirs:
        if messages:
            io.append_bytes(d / f"{split}_messages.txt", ("\n".join(messages) + "\n").encode())
    return [load_samples(Path(o), split) for o in out_dirs]


def render_hint(marker: bool, depth: bool) -> str:
    """The likely cause of an estimator that finds nothing on frames rendered with
    (``marker``, ``depth``): what it may read that was not drawn ("" if both were)."""
    lines = []
    if not marker:
        lines.append(
            "The frames were rendered without the marker plate: an estimator that reads the "
            "marker must say so with needs_marker = True (an attribute of its function or "
            "object)."
        )
    if not depth:
        lines.append(
            "They were rendered without a depth image (needs_depth = False): one that reads "
            "frame.depth must not set needs_depth = False."
        )
    return " ".join(lines)


def _label(est, j: int) -> str:
    """How the messages name estimator ``j`` (``sample i (LABEL): ...``)."""
    return str(getattr(est, "name", getattr(est, "__name__", f"estimator {j}")))


def _all_invalid_message(spec, est, j, n, status, marker, depth, messages) -> str:
    """Why the first ``n`` frames were all invalid for estimator ``j`` (``spec``), with the
    likely cause: the statuses seen, the render settings and its first failure message."""
    who = spec if isinstance(spec, str) else _label(est, j)
    seen = ", ".join(f"{STATUS[k]} {int(v)}" for k, v in enumerate(status) if v)
    lines = [
        f"image estimator {who}: all of the first {n} frames are invalid ({seen}); the "
        "collection stopped there and removed the samples this run wrote for it."
    ]
    if status[6] == n:  # nothing was rendered: the renderer's error says why
        return " ".join(lines + [m for m in messages if not m.startswith("sample ")][:1])
    hint = render_hint(marker, depth)
    if hint:
        lines.append(hint)
    first = [m for m in messages if f"({_label(est, j)}): " in m][:1]
    if first:
        lines.append(f"First failure: {first[0]}.")
    return " ".join(lines)


def _cell_arg(cell):
    """``cell`` as a spawned worker can load it: the file's path (or the name given)."""
    if cell is None or isinstance(cell, str | os.PathLike):
        return None if cell is None else str(cell)
    if getattr(cell, "path", None) is None:
        raise CollectError("cell: a cell file or a shipped cell's name (a worker loads it)")
    return str(cell.path)


def true_T_C_E(q, scene=None) -> np.ndarray:
    """``T_C_R @ fk(q)`` (N, 4, 4) float64 in ``scene`` (default: the shipped one)."""
    import jax

    from squeeze_jax.robot import kinematics

    scene = scene_of(None) if scene is None else scene
    fk = jax.jit(jax.vmap(lambda qq: scene.T_C_R @ kinematics.fk_unchecked(scene, qq)))
    return np.asarray(fk(np.asarray(q, np.float32)), np.float64)


def load_samples(folder: Path, split: str) -> dict:
    """All ``<folder>/samples/<split>_*.npz`` shards, concatenated in order."""
    paths = sorted((Path(folder) / "samples").glob(f"{split}_[0-9][0-9][0-9][0-9].npz"))
    if not paths:
        raise CollectError(f"{folder}: no {split} samples in {folder}/samples")
    parts = []
    for p in paths:
        try:
            with np.load(p) as z:
                parts.append({k: z[k] for k in ("q", "seeds", "T_C_E", "T_hat", "valid", "status")})
        except Exception as e:  # noqa: BLE001
            raise CollectError(f"{p}: unreadable sample shard ({e})") from e
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
