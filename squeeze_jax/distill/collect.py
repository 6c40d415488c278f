"""Render poses and run an image estimator on them: the samples a surrogate is fitted to.

Host code (MuJoCo's renderer, OpenCV, the keypoint network), in shards written atomically,
so an interrupted collection resumes where it stopped. Several estimators that read the
same kind of frame (``keypoint_cnn`` and ``keypoint_cnn_rgbd``: RGB-D without the marker
plate) share one render per sample.

An image estimator is any callable ``estimate(frame, scene) -> (T_C_E_hat (4, 4), valid)``
on a ``render.Frame``. What it does wrong is recorded, never raised: an estimator that
raises, returns a non-finite or wrongly shaped pose, or a rotation that is not one, gives
that sample ``valid = False`` with a status code (``STATUS``), and the collection goes on.
Two optional attributes say how to render for it: ``needs_depth`` (default True) and
``needs_marker`` (default False; the registered ``marker`` estimator sets it).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "STATUS",
    "CollectError",
    "resolve",
    "render_settings",
    "frame_seed",
    "collect",
    "load_samples",
]

# Status of one sample: why it is invalid (0: valid).
STATUS = {
    0: "valid",
    1: "estimator: invalid",
    2: "estimator raised",
    3: "non-finite pose",
    4: "wrong output (shape or type)",
    5: "not a rigid transform",
    6: "no renderer",
}
_SHARD_FORMAT = 1


class CollectError(ValueError):
    """A bad estimator spec, a bad sample set or a shard folder made for other samples."""


# --------------------------------------------------------------------------- estimators


def resolve(spec):
    """The image estimator named by ``spec``: a registered name (``IMAGE_ESTIMATORS``),
    ``"module:function"`` (imported; ``function`` may be an attribute path), or a callable.
    """
    if callable(spec):
        return spec
    if not isinstance(spec, str) or not spec:
        raise CollectError(f"image estimator: a name or 'module:function', got {spec!r}")
    from squeeze_jax.perception import image_estimators

    if spec in image_estimators.IMAGE_ESTIMATORS:
        return image_estimators.image_estimator(spec)
    if ":" not in spec:
        raise CollectError(
            f"image estimator: {spec!r} is neither one of {image_estimators.IMAGE_ESTIMATORS} "
            "nor 'module:function'"
        )
    mod_name, attr = spec.split(":", 1)
    try:
        obj = importlib.import_module(mod_name)
    except ImportError as e:
        raise CollectError(f"image estimator {spec!r}: cannot import {mod_name!r}: {e}") from e
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise CollectError(f"image estimator {spec!r}: {mod_name} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise CollectError(f"image estimator {spec!r}: {attr} is not callable")
    return obj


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


def _check_output(out) -> tuple[np.ndarray, bool, int]:
    try:
        T, valid = out
        T = np.asarray(T, np.float64)
        valid = bool(np.asarray(valid))
    except Exception:  # noqa: BLE001 - any malformed return is a malformed return
        return np.eye(4), False, 4
    if T.shape != (4, 4):
        return np.eye(4), False, 4
    if not np.all(np.isfinite(T)):
        return np.eye(4), False, 3
    R = T[:3, :3]
    if (
        np.abs(R @ R.T - np.eye(3)).max() > 1e-3
        or abs(np.linalg.det(R) - 1) > 1e-3
        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6
    ):
        return np.eye(4), False, 5
    if not valid:
        return T, False, 1
    return T, True, 0


def run_estimator(estimator, frame, scene) -> tuple[np.ndarray, bool, int, str]:
    """``estimator(frame, scene)`` made safe: (T_C_E_hat, valid, status, message)."""
    try:
        out = estimator(frame, scene)
    except Exception as e:  # noqa: BLE001 - a failing estimator is a sample, not a crash
        return np.eye(4), False, 2, f"{type(e).__name__}: {e}"[:200]
    T, valid, status = _check_output(out)
    return T, valid, status, "" if status in (0, 1) else STATUS[status]


# --------------------------------------------------------------------------- workers

_W: dict = {}


def _init_worker(specs, marker, depth, color_sigma, depth_sigma_m, renderer=None):
    """Per process: the scene, the estimators and a renderer (MuJoCo's unless given)."""
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    from squeeze_jax.perception.render import Renderer, RenderError
    from squeeze_jax.scene import load_scene

    _W["scene"] = load_scene()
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
                who = getattr(est, "name", getattr(est, "__name__", f"estimator {j}"))
                messages.append(f"sample {task['start'] + i} ({who}): {msg}")
    if r is None:
        messages.append(_W["error"])
    return task["index"], {"T_hat": T_hat, "valid": valid, "status": status}, messages


def _run_local(specs, marker, depth, noise, tasks, renderer=None):
    _init_worker(specs, marker, depth, *noise, renderer=renderer)
    for t in tasks:
        yield _run_shard(t)


# --------------------------------------------------------------------------- shards


def _save_npz_atomic(path: Path, arrays: dict) -> None:
    import io

    from squeeze_jax.training import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _shard_ok(path: Path, q, seeds) -> bool:
    try:
        with np.load(path) as z:
            return (
                int(z["format"]) == _SHARD_FORMAT
                and np.array_equal(z["q"], q)
                and np.array_equal(z["seeds"], seeds)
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
) -> list[dict]:
    """Render every ``q[i]`` with noise seed ``seeds[i]``, run each estimator of ``specs``
    on the frame, and write ``<out_dirs[j]>/samples/<split>_XXXX.npz`` shards.

    Shards already on disk for the same ``q`` and seeds are kept (resume). Returns, per
    estimator, the samples (``load_samples``). The estimators of ``specs`` must share
    ``render_settings``. ``workers`` > 1 renders in that many processes (each builds its
    own renderer and estimators, so specs must be names or ``module:function``).
    ``renderer``: an object with ``render(q, seed, color_sigma=, depth_sigma_m=, depth=)``
    to use instead of MuJoCo's (one process; tests use it to skip OpenGL).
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
    if T_C_E is None:
        T_C_E = _true_T_C_E(q)
    dirs = [Path(d) / "samples" for d in out_dirs]
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    tasks, done = [], 0
    for k, s in enumerate(range(0, len(q), shard_size)):
        qq, ss = q[s : s + shard_size], seeds[s : s + shard_size]
        paths = [d / f"{split}_{k:04d}.npz" for d in dirs]
        if all(_shard_ok(p, qq, ss) for p in paths):
            done += len(qq)
            continue
        tasks.append({"index": k, "start": s, "q": qq, "seeds": ss, "paths": paths})
    bar = None
    if progress and tasks:
        from tqdm import tqdm

        bar = tqdm(total=len(q), initial=done, desc=f"render+estimate {split}", unit="img")
    messages: list[str] = []
    by_index = {t["index"]: t for t in tasks}

    def write(index, res, msgs):
        t = by_index[index]
        sl = slice(t["start"], t["start"] + len(t["q"]))
        for j, p in enumerate(t["paths"]):
            _save_npz_atomic(
                p,
                {
                    "format": np.int64(_SHARD_FORMAT),
                    "q": t["q"],
                    "seeds": t["seeds"],
                    "T_C_E": T_C_E[sl],
                    "T_hat": res["T_hat"][j],
                    "valid": res["valid"][j],
                    "status": res["status"][j],
                },
            )
        messages.extend(msgs)
        if bar is not None:
            bar.update(len(t["q"]))

    specs_w = [s if isinstance(s, str) else e for s, e in zip(specs, ests)]
    parallel = workers > 1 and len(tasks) > 1 and renderer is None
    if parallel and all(isinstance(s, str) for s in specs):
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, _init_worker, (list(specs), marker, depth, *noise)) as pool:
            for out in pool.imap_unordered(_run_shard, tasks):
                write(*out)
    else:
        for out in _run_local(specs_w, marker, depth, noise, tasks, renderer):
            write(*out)
    if bar is not None:
        bar.close()
    for d in dirs:
        if messages:
            with open(d / f"{split}_messages.txt", "a") as f:
                f.write("\n".join(messages) + "\n")
    return [load_samples(Path(o), split) for o in out_dirs]


def _true_T_C_E(q) -> np.ndarray:
    import jax

    from squeeze_jax import kinematics
    from squeeze_jax.scene import load_scene

    scene = load_scene()
    fk = jax.jit(jax.vmap(lambda qq: scene.T_C_R @ kinematics._fk(scene, qq)))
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
