"""Training of the two-stage keypoint network on rendered shards (``perception.dataset``).

``make_train_step(config)`` returns a pure, jitted ``step(state, data) -> (state,
metrics)``: it draws a batch from the in-memory training split, augments it (a random
96x96 cut of the stored 112x112 crop, i.e. a shift of up to 32 full-resolution pixels;
brightness and contrast), and takes one optax step on both stages at once. The loss is the
belief maps' cross-entropy (``network.belief_loss``) of the coarse centroid map plus that
of the 9 fine maps. The steps are separate jitted calls, not one ``lax.scan``: XLA's CPU
backend ran these convolutions about 60x slower inside a loop (0.68 s a step as one call,
45 s inside a scan, batch 32, on a 2-core CPU). ``run(config, data_dir, out)`` is the host
loop around it: a progress bar, validation, a JSONL log, atomic checkpoints (an
interrupted run resumes where it stopped), the loss curve PNG and the final weights file
(``keypoints.save_weights``).

The networks are fully convolutional: the coarse stage reads the dataset's ``coarse``
frames at whatever size they are stored (the frame downsampled 4x: 120x160 for 640x480),
its target map has the size its output has. The weights' meta (and ``config.json``)
record the frame shape (H, W) the data was rendered at (``frame_shape``, which
``KeypointEstimator`` then requires) and the dataset's cell (``cell``: None for the
shipped scene), and ``run(..., cell=FILE)`` refuses a dataset of another cell.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization, struct

from squeeze_jax.core.io import write_bytes, write_text
from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.perception import network as net
from squeeze_jax.perception.keypoints import KeypointWeights, save_weights
from squeeze_jax.perception.preprocess import full_to_window, window_to_full

__all__ = ["KeypointTrainConfig", "TrainState", "init_state", "make_train_step", "run"]

STORED_CROP = 112  # the dataset's crop side (a 224 px window downsampled 2x)
MAX_SHIFT = STORED_CROP - net.FINE_IN  # 16 stored = 32 full-resolution pixels of play


@dataclasses.dataclass(frozen=True)
class KeypointTrainConfig:
    steps: int = 2400
    batch: int = 32
    lr: float = 2e-3
    warmup: int = 200
    weight_decay: float = 1e-4
    coarse_width: int = 16
    fine_width: int = 16
    sigma_cells: float = 1.0  # the target Gaussian's std, in map cells
    chunk: int = 50  # optimiser steps per log line and progress-bar tick
    eval_every: int = 500
    seed: int = 0

    def validate(self):
        for f in ("steps", "batch", "warmup", "coarse_width", "fine_width", "chunk"):
            v = getattr(self, f)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{f}: a positive integer, got {v!r}")
        for f in ("lr", "sigma_cells"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{f}: finite and > 0, got {v!r}")
        if self.steps % self.chunk:
            raise ValueError(f"steps: a multiple of chunk ({self.chunk}), got {self.steps}")
        if self.eval_every % self.chunk:
            raise ValueError(f"eval_every: a multiple of chunk ({self.chunk})")


@struct.dataclass
class TrainState:
    params: Any  # {"coarse": ..., "fine": ...}
    opt_state: Any
    key: jax.Array
    step: jax.Array


def _optimizer(cfg: KeypointTrainConfig):
    warmup = min(cfg.warmup, cfg.steps // 2)
    sched = optax.warmup_cosine_decay_schedule(
        0.0, cfg.lr, warmup, cfg.steps, end_value=cfg.lr * 0.01
    )
    return optax.chain(
        optax.clip_by_global_norm(1.0), optax.adamw(sched, weight_decay=cfg.weight_decay)
    )


def _nets(cfg):
    return net.CoarseNet(cfg.coarse_width), net.FineNet(cfg.fine_width)


def init_state(cfg: KeypointTrainConfig) -> TrainState:
    cfg.validate()
    coarse, fine = _nets(cfg)
    k = jax.random.PRNGKey(cfg.seed)
    kc, kf, kt = jax.random.split(k, 3)
    params = {
        "coarse": coarse.init(kc, jnp.zeros((1, *net.COARSE_IN, 3), jnp.uint8)),
        "fine": fine.init(kf, jnp.zeros((1, net.FINE_IN, net.FINE_IN, 3), jnp.uint8)),
    }
    return TrainState(params, _optimizer(cfg).init(params), kt, jnp.array(0, jnp.int32))


def _coarse_map_shape(coarse_hw) -> tuple[int, int]:
    """The coarse net's output (H, W) for an input of ``coarse_hw``: two stride-2 'SAME'
    convolutions, ceil(ceil(h / 2) / 2) = ceil(h / 4) (30x40 for 120x160)."""
    return tuple((int(v) + 3) // 4 for v in coarse_hw)


def _targets(cfg, batch, offset):
    """Coarse and fine target maps and weights for a batch (offset: the 96 cut's (x, y))."""
    uv = batch["uv"]  # (B, 9, 2) full-resolution pixels
    seen = batch["in_image"].astype(jnp.float32)  # (B, 9)
    s = net.COARSE_STRIDE
    hc, wc = _coarse_map_shape(batch["coarse"].shape[1:3])
    c_cells = full_to_window(uv[:, 8], None, s)
    t_c = net.gaussian_targets(c_cells, (hc, wc), cfg.sigma_cells)
    w_c = seen[:, 8]
    xy0 = batch["crop_xy0"].astype(jnp.float32) + 2.0 * offset.astype(jnp.float32)
    f_cells = full_to_window(uv, xy0[:, None, :], net.FINE_STRIDE)
    n = net.FINE_IN // 2
    inside = jnp.all((f_cells >= -0.5) & (f_cells <= n - 0.5), -1)
    t_f = net.gaussian_targets(f_cells, (n, n), cfg.sigma_cells)
    return t_c, w_c, t_f, seen * inside.astype(jnp.float32)


def _cut(crop, offset):
    """The 96x96 cut of each stored crop at per-sample ``offset`` (B, 2) = (x, y)."""

    def one(c, o):
        return jax.lax.dynamic_slice(c, (o[1], o[0], 0), (net.FINE_IN, net.FINE_IN, 3))

    return jax.vmap(one)(crop, offset)


def _photometric(key, x):
    """Brightness and contrast jitter on uint8 images -> float32 in [0, 255]."""
    kb, kc = jax.random.split(key)
    shape = (x.shape[0],) + (1,) * (x.ndim - 1)
    gain = jax.random.uniform(kc, shape, minval=0.75, maxval=1.25)
    bias = jax.random.uniform(kb, shape, minval=-25.0, maxval=25.0)
    return jnp.clip(x.astype(jnp.float32) * gain + bias, 0.0, 255.0)


def _loss(cfg, params, batch, key, offset, augment: bool):
    coarse, fine = _nets(cfg)
    kc, kf = jax.random.split(key)
    img_c = batch["coarse"]
    img_f = _cut(batch["crop"], offset)
    if augment:
        img_c, img_f = _photometric(kc, img_c), _photometric(kf, img_f)
    t_c, w_c, t_f, w_f = _targets(cfg, batch, offset)
    l_c = net.belief_loss(coarse.apply(params["coarse"], img_c), t_c, w_c)
    logits_f = fine.apply(params["fine"], img_f)
    l_f = net.belief_loss(logits_f, t_f, w_f)
    return l_c + l_f, (l_c, l_f, logits_f, w_f)


def make_train_step(cfg: KeypointTrainConfig):
    """A pure, jitted ``step(state, data) -> (state, [loss, coarse, fine])``."""
    cfg.validate()
    opt = _optimizer(cfg)

    def step(state: TrainState, data):
        key, k_idx, k_off, k_aug = jax.random.split(state.key, 4)
        n = data["uv"].shape[0]
        idx = jax.random.randint(k_idx, (cfg.batch,), 0, n)
        batch = jax.tree.map(lambda a: a[idx], data)
        offset = jax.random.randint(k_off, (cfg.batch, 2), 0, MAX_SHIFT + 1)
        grad_fn = jax.value_and_grad(
            lambda p: _loss(cfg, p, batch, k_aug, offset, True), has_aux=True
        )
        (loss, (l_c, l_f, _, _)), g = grad_fn(state.params)
        upd, opt_state = opt.update(g, state.opt_state, state.params)
        params = optax.apply_updates(state.params, upd)
        new = TrainState(params, opt_state, key, state.step + 1)
        return new, jnp.stack([loss, l_c, l_f])

    return jax.jit(step)


def make_evaluate(cfg: KeypointTrainConfig, batch: int = 100):
    """``evaluate(params, data) -> dict``: losses and pixel errors on a split (centred cut)."""
    coarse, fine = _nets(cfg)

    @jax.jit
    def part(params, b):
        off = jnp.full((b["uv"].shape[0], 2), MAX_SHIFT // 2, jnp.int32)
        _, (l_c, l_f, logits_f, w_f) = _loss(cfg, params, b, jax.random.PRNGKey(0), off, False)
        c_cells, _ = net.decode(coarse.apply(params["coarse"], b["coarse"]))
        c_uv = window_to_full(c_cells, None, net.COARSE_STRIDE)
        kp, conf = net.decode(logits_f)
        xy0 = b["crop_xy0"].astype(jnp.float32) + 2.0 * off.astype(jnp.float32)
        uv = window_to_full(kp, xy0[:, None], net.FINE_STRIDE)
        e_f = jnp.linalg.norm(uv - b["uv"], axis=-1)
        e_c = jnp.linalg.norm(c_uv - b["uv"][:, 8], axis=-1)
        return l_c, l_f, e_f, w_f, e_c, conf

    def evaluate(params, data) -> dict:
        n = len(data["uv"])
        outs = []
        # Whole batches only (one compiled shape); a split smaller than a batch is one batch.
        for i in range(0, n - n % batch or n, batch):
            outs.append(part(params, {k: a[i : i + batch] for k, a in data.items()}))
        l_c = float(np.mean([o[0] for o in outs]))
        l_f = float(np.mean([o[1] for o in outs]))
        e_f = np.concatenate([np.asarray(o[2]) for o in outs])
        w_f = np.concatenate([np.asarray(o[3]) for o in outs]) > 0
        e_c = np.concatenate([np.asarray(o[4]) for o in outs])
        return {
            "loss_coarse": l_c,
            "loss_fine": l_f,
            "kp_err_px_median": float(np.median(e_f[w_f])),
            "kp_err_px_p90": float(np.percentile(e_f[w_f], 90)),
            "centroid_coarse_err_px_median": float(np.median(e_c)),
        }

    return evaluate


_KEYS = ("coarse", "crop", "crop_xy0", "uv", "in_image")


def _device_data(split: dict) -> dict:
    missing = [k for k in _KEYS if k not in split]
    if missing:
        raise ValueError(f"data: the split lacks {missing} (make it with make_dataset.py)")
    return {k: jnp.asarray(split[k]) for k in _KEYS}


def plot_losses(log: list[dict], path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    tr = [r for r in log if r["kind"] == "train"]
    va = [r for r in log if r["kind"] == "val"]
    s = [r["step"] for r in tr]
    ax[0].plot(s, [r["loss_coarse"] for r in tr], label="coarse (train)", lw=1)
    ax[0].plot(s, [r["loss_fine"] for r in tr], label="fine (train)", lw=1)
    if va:
        sv = [r["step"] for r in va]
        ax[0].plot(sv, [r["loss_coarse"] for r in va], "o-", label="coarse (val)")
        ax[0].plot(sv, [r["loss_fine"] for r in va], "o-", label="fine (val)")
        ax[1].plot(sv, [r["kp_err_px_median"] for r in va], "o-", label="keypoint median")
        ax[1].plot(sv, [r["kp_err_px_p90"] for r in va], "o-", label="keypoint P90")
        ax[1].plot(
            sv,
            [r["centroid_coarse_err_px_median"] for r in va],
            "o-",
            label="coarse centroid median",
        )
        ax[1].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("belief-map cross-entropy")
    ax[0].legend()
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("validation pixel error (full resolution)")
    ax[1].legend()
    fig.suptitle("Keypoint network training")
    fig.tight_layout()
    save_figure(fig, path)


def dataset_frame(data_dir) -> tuple[tuple[int, int], dict | None]:
    """The frame shape (H, W) and the cell record (None: the shipped scene) of the dataset
    at ``data_dir``, from its ``meta.json``."""
    from squeeze_jax.perception import dataset

    path = Path(data_dir) / "meta.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise dataset.DatasetError(
            f"{data_dir}: no readable keypoint dataset there ({e}); make it with "
            f"`python make_dataset.py --out {data_dir}`"
        ) from e
    cell = meta.get("cell")
    if cell is None:
        return (480, 640), None
    W, H = (int(v) for v in cell["image_size"])
    return (H, W), cell


def check_dataset_cell(data_dir, cell) -> dict | None:
    """The dataset's cell record; with ``cell`` (a cell file or a shipped cell's name) it
    must be the dataset's (same name and view: camera pose, intrinsics, resolution,
    keypoints), else ``ValueError`` naming both."""
    from squeeze_jax.perception import dataset

    (H, W), have = dataset_frame(data_dir)
    if cell is None:
        return have
    want = dataset.cell_record(dataset.cell_path(cell))
    what = f"{want['name']} ({want['file']}, {want['image_size'][0]}x{want['image_size'][1]})"
    if have is None:
        raise ValueError(
            f"cell: the dataset {data_dir} was rendered in the shipped scene ({W}x{H}), not "
            f"in the cell {what}; make it with `python make_dataset.py --cell {cell} --out "
            f"{data_dir}`"
        )
    if (have.get("name"), have.get("view_sha256")) != (want["name"], want["view_sha256"]):
        raise ValueError(
            f"cell: the dataset {data_dir} was rendered in the cell {have.get('name')} "
            f"({have.get('file')}, {W}x{H}), not in {what}"
        )
    return have


def run(
    cfg: KeypointTrainConfig,
    data_dir,
    out,
    *,
    progress: bool = True,
    command: str = "",
    cell=None,
) -> dict:
    """Train on ``data_dir`` (``make_dataset.py``'s output) into ``out``; resumes from
    ``out/checkpoint.msgpack`` if present. Returns the final validation metrics.

    ``cell``: a cell file (or shipped cell's name) the dataset must have been rendered in
    (``check_dataset_cell``); None trains on whatever the dataset records. The weights' meta
    records the frame shape (H, W) and the dataset's cell."""
    from squeeze_jax.perception import dataset

    cfg.validate()
    train = dataset.load_split(data_dir, "train")  # a missing dataset: its DatasetError
    val = dataset.load_split(data_dir, "val")
    cell_rec = check_dataset_cell(data_dir, cell)
    frame_shape, _ = dataset_frame(data_dir)
    train, val = _device_data(train), _device_data(val)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, log_path = out / "checkpoint.msgpack", out / "log.jsonl"
    cfg_d = dataclasses.asdict(cfg)
    state = init_state(cfg)
    log: list[dict] = []
    if ckpt.exists():
        blob = serialization.msgpack_restore(ckpt.read_bytes())
        if blob.get("config") != json.dumps(cfg_d, sort_keys=True):
            raise ValueError(f"{ckpt}: a checkpoint of another configuration; use a new --out")
        state = serialization.from_state_dict(state, blob["state"])
        log = [json.loads(x) for x in blob["log"]]
    step_fn = make_train_step(cfg)
    evaluate = make_evaluate(cfg)
    start = int(state.step)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.steps, initial=start, desc="keypoint net", unit="step")
    t0 = time.time() - (log[-1]["elapsed_s"] if log else 0.0)
    for _ in range(start, cfg.steps, cfg.chunk):
        ms = []
        for _ in range(cfg.chunk):
            state, m = step_fn(state, train)
            ms.append(m)
        m = np.asarray(jnp.stack(ms).mean(0))
        step = int(state.step)
        rec = {"kind": "train", "step": step, "loss": float(m[0]), "loss_coarse": float(m[1])}
        rec |= {"loss_fine": float(m[2]), "elapsed_s": time.time() - t0}
        log.append(rec)
        if step % cfg.eval_every == 0 or step == cfg.steps:
            v = evaluate(state.params, val)
            log.append({"kind": "val", "step": step, "elapsed_s": time.time() - t0, **v})
            if bar is not None:
                bar.set_postfix(val_px=f"{v['kp_err_px_median']:.2f}", loss=f"{m[0]:.3f}")
            blob = {
                "config": json.dumps(cfg_d, sort_keys=True),
                "state": serialization.to_state_dict(jax.tree.map(np.asarray, state)),
                "log": [json.dumps(r) for r in log],
            }
            write_bytes(ckpt, serialization.msgpack_serialize(blob))
            write_text(log_path, "".join(json.dumps(r) + "\n" for r in log))
        if bar is not None:
            bar.update(cfg.chunk)
    if bar is not None:
        bar.close()
    final = [r for r in log if r["kind"] == "val"][-1]
    meta = {
        "config": cfg_d,
        "data": str(data_dir),
        "command": command,
        "train_seconds": log[-1]["elapsed_s"],
        "val": {k: v for k, v in final.items() if k not in ("kind",)},
        "frame_shape": list(frame_shape),
        "cell": cell_rec,
    }
    w = KeypointWeights(
        state.params["coarse"], state.params["fine"], cfg.coarse_width, cfg.fine_width, meta
    )
    save_weights(out / "keypoint_net.msgpack", w)
    write_text(out / "config.json", json.dumps(meta, indent=2) + "\n")
    write_text(log_path, "".join(json.dumps(r) + "\n" for r in log))
    plot_losses(log, out / "loss_curve.png")
    return final
