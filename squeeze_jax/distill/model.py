"""The perception error model: an estimator's error as a function of the pose (flax).

An estimate ``T_C_E_hat`` is written as the true ``T_C_E`` perturbed in the camera frame,
``R_hat = exp(δr) R``, ``t_hat = t + δt`` (``estimators.se3_perturb``), and the error
``ξ = (δr [rad], δt [m])`` is modelled per pose ``x`` (the camera-frame pose of E and the
joints, normalised) as a mixture density network, as perception error models of driving
simulators are fitted to a real detector:

* ``p_invalid(x)``: the estimator says "no estimate";
* ``p_fail(x)``: the estimate is a gross failure, drawn from a wide Gaussian
  ``N(μ_f(x), σ_f(x)²)``;
* otherwise ``ξ ~ N(μ(x), σ(x)²)``: ``μ`` is the systematic field (the same at every
  image of that pose), ``σ`` the residual, draw-to-draw noise.

All Gaussians are diagonal in ξ scaled per axis by the valid errors' robust spread
(``scale``). Fitted by maximum likelihood (mixture NLL on the valid samples, Bernoulli
likelihood of validity on all) with Adam.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from squeeze_jax.core import io

__all__ = [
    "ErrorModel",
    "SurrogateError",
    "errors_from_samples",
    "features",
    "fit",
    "fit_and_save",
    "load",
    "split_poses",
    "FORMAT",
]

FORMAT = 1
N_FEATURES = 18  # t_C (3), R_C_E (9), q (6); an arm of n joints has 12 + n


class SurrogateError(ValueError):
    """A missing, incomplete or corrupt surrogate folder."""


class ErrorModel(nn.Module):
    """x (..., 18) normalised -> the mixture's parameters (in scaled ξ units)."""

    hidden: tuple = (256, 256, 256)

    @nn.compact
    def __call__(self, x):
        h = x
        for w in self.hidden:
            h = nn.silu(nn.Dense(w)(h))
        mu = nn.Dense(6, kernel_init=nn.initializers.zeros)(h)
        log_sigma = nn.Dense(6, kernel_init=nn.initializers.zeros)(h)
        mu_f = nn.Dense(6, kernel_init=nn.initializers.zeros)(h)
        log_sigma_f = nn.Dense(
            6, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.constant(2.0)
        )(h)
        logits = nn.Dense(
            2, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.constant(-4.0)
        )(h)
        return {
            "mu": mu,
            "log_sigma": jnp.clip(log_sigma, -6.0, 4.0),
            "mu_f": mu_f,
            "log_sigma_f": jnp.clip(log_sigma_f, -2.0, 6.0),
            "logit_fail": logits[..., 0],
            "logit_invalid": logits[..., 1],
        }


def features(T_C_E, q):
    """The model's raw input (..., 18): E's position in the camera, R_C_E, the joints."""
    lead = T_C_E.shape[:-2]
    return jnp.concatenate([T_C_E[..., :3, 3], T_C_E[..., :3, :3].reshape(lead + (9,)), q], axis=-1)


def errors_from_samples(T_C_E, T_hat) -> np.ndarray:
    """ξ (N, 6) = (δr, δt) with R_hat = exp(δr) R and t_hat = t + δt (camera frame).

    Host-side numpy (float64; the rotation log by scipy): it runs on sample sets of every
    size, where a jitted log would compile once per size and an eager one dispatch per op.
    """
    from scipy.spatial.transform import Rotation

    T_C_E = np.asarray(T_C_E, np.float64)
    T_hat = np.asarray(T_hat, np.float64)
    lead = T_C_E.shape[:-2]
    if T_hat.shape != T_C_E.shape:
        raise ValueError(f"T_hat: shape {T_hat.shape}, expected {T_C_E.shape} like T_C_E")
    if int(np.prod(lead)) == 0:  # an empty sample set (a single pose has lead ())
        return np.zeros(lead + (6,))
    dR = T_hat[..., :3, :3] @ np.swapaxes(T_C_E[..., :3, :3], -1, -2)
    dr = Rotation.from_matrix(dR.reshape(-1, 3, 3)).as_rotvec().reshape(lead + (3,))
    dt = T_hat[..., :3, 3] - T_C_E[..., :3, 3]
    return np.concatenate([dr, dt], -1)


def _gauss_logpdf(x, mu, log_sigma):
    return jnp.sum(
        -0.5 * ((x - mu) * jnp.exp(-log_sigma)) ** 2 - log_sigma - 0.5 * math.log(2 * math.pi),
        -1,
    )


def nll(out, xi, valid):
    """Per-sample negative log-likelihood (the fit's loss, before averaging)."""
    log_pf = jax.nn.log_sigmoid(out["logit_fail"])
    log_pok = jax.nn.log_sigmoid(-out["logit_fail"])
    lp = jnp.logaddexp(
        log_pok + _gauss_logpdf(xi, out["mu"], out["log_sigma"]),
        log_pf + _gauss_logpdf(xi, out["mu_f"], out["log_sigma_f"]),
    )
    lv = jnp.where(
        valid,
        jax.nn.log_sigmoid(-out["logit_invalid"]),
        jax.nn.log_sigmoid(out["logit_invalid"]),
    )
    return -(jnp.where(valid, lp, 0.0) + lv)


def _robust_scale(xi) -> np.ndarray:
    med = np.median(xi, 0)
    mad = 1.4826 * np.median(np.abs(xi - med), 0)
    return np.maximum(mad, np.array([1e-5] * 3 + [1e-5] * 3))


def split_poses(pose_index, val_fraction: float = 0.1):
    """(fit rows, held-out rows): the poses with the top ``val_fraction`` of the
    non-negative pose indices are held out, with every draw at them. Negative indices
    (samples along an agent's trajectories, ``along.along_set``) always stay in the fit."""
    pidx = np.asarray(pose_index)
    base = pidx[pidx >= 0]
    cut = np.quantile(base, 1 - val_fraction) if val_fraction > 0 and len(base) else np.inf
    is_val = (pidx >= 0) & (pidx > cut)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


LOG_EVERY = 250  # fit: a log row (train and held-out NLL) every this many steps


def fit(
    train: dict,
    *,
    steps: int | None = None,
    batch: int = 1024,
    lr: float = 2e-3,
    hidden=(256, 256, 256),
    seed: int = 0,
    val_fraction: float = 0.1,
    progress: bool = True,
):
    """Fit the error model to collected samples (``collect.load_samples`` + pose_index).

    The last ``val_fraction`` of the poses (by pose index) are kept out of the fit to
    report a held-out likelihood. Returns (params, norm dict, log rows).
    """
    valid = np.asarray(train["valid"], bool)
    if valid.sum() < 20:
        raise SurrogateError(f"fit: only {int(valid.sum())} valid samples; need >= 20")
    T_C_E = np.asarray(train["T_C_E"], np.float64)
    q = np.asarray(train["q"], np.float64)
    xi = np.zeros((len(valid), 6))
    xi[valid] = errors_from_samples(T_C_E[valid], np.asarray(train["T_hat"])[valid])
    x = np.asarray(features(jnp.asarray(T_C_E), jnp.asarray(q)), np.float64)
    x_mean, x_std = x.mean(0), np.maximum(x.std(0), 1e-6)
    scale = _robust_scale(xi[valid])
    xs = ((x - x_mean) / x_std).astype(np.float32)
    zs = (xi / scale).astype(np.float32)
    tr, va = split_poses(train.get("pose_index", np.arange(len(valid))), val_fraction)
    n = len(tr)
    steps = steps or int(np.clip(40 * n // batch * 5, 2000, 6000))
    model = ErrorModel(tuple(hidden))
    params = model.init(jax.random.PRNGKey(seed), jnp.zeros((1, x.shape[1])))
    sched = optax.cosine_decay_schedule(lr, steps, alpha=0.02)
    opt = optax.adam(sched)
    opt_state = opt.init(params)

    def loss_fn(p, xb, zb, vb):
        return jnp.mean(nll(model.apply(p, xb), zb, vb))

    @jax.jit
    def run_chunk(p, s, xs, zs, v, idx):
        """``len(idx)`` Adam steps, one per row of batch indices (a ``lax.scan``)."""

        def one(carry, b):
            p, s = carry
            loss, g = jax.value_and_grad(loss_fn)(p, xs[b], zs[b], v[b])
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (p, s), losses = jax.lax.scan(one, (p, s), idx)
        return p, s, losses[-1]

    eval_loss = jax.jit(loss_fn)
    rng = np.random.default_rng(seed)
    log, t0 = [], time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc="fit error model", unit="step")
    xs_j, zs_j, v_j = jnp.asarray(xs), jnp.asarray(zs), jnp.asarray(valid)
    done = 0
    while done < steps:
        # Chunks end at each logged step (every LOG_EVERY and the last); the batches are
        # drawn on the host in step order, as one step per call would draw them.
        m = min(LOG_EVERY - done % LOG_EVERY, steps - done)
        idx = tr[rng.integers(0, n, (m, min(batch, n)))]
        params, opt_state, loss = run_chunk(params, opt_state, xs_j, zs_j, v_j, idx)
        done += m
        row = {"step": done, "train_nll": float(loss), "seconds": time.time() - t0}
        if len(va):
            row["val_nll"] = float(eval_loss(params, xs_j[va], zs_j[va], v_j[va]))
        log.append(row)
        if bar is not None:
            bar.update(m)
    if bar is not None:
        bar.close()
    norm = {
        "x_mean": x_mean.tolist(),
        "x_std": x_std.tolist(),
        "scale": scale.tolist(),
        "hidden": list(hidden),
    }
    return params, norm, log


def fit_and_save(folder, train: dict, settings: dict, *, steps=None, progress=True, **kw):
    """Fit, then write ``surrogate.msgpack``, ``config.json``, ``fit_log.jsonl`` (atomic)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    params, norm, log = fit(train, steps=steps, progress=progress, **kw)
    valid = np.asarray(train["valid"], bool)
    cfg = {
        "format": FORMAT,
        "kind": "distilled",
        **settings,
        "model": norm,
        "fit": {
            "samples": int(len(valid)),
            "valid_samples": int(valid.sum()),
            "steps": log[-1]["step"],
            "final_train_nll": log[-1]["train_nll"],
            "final_val_nll": log[-1].get("val_nll"),
            "seconds": time.time() - t0,
        },
    }
    io.write_bytes(folder / "surrogate.msgpack", serialization.to_bytes(params))
    io.write_text(folder / "fit_log.jsonl", "".join(json.dumps(r) + "\n" for r in log))
    io.write_json(folder / "config.json", cfg)
    print(
        f"{folder}: fitted {cfg['fit']['steps']} steps in {cfg['fit']['seconds']:.0f} s, "
        f"NLL train {cfg['fit']['final_train_nll']:.3f} held-out "
        f"{cfg['fit']['final_val_nll'] if cfg['fit']['final_val_nll'] is not None else 'n/a'}",
        flush=True,
    )
    return load(folder)


class Surrogate:
    """A loaded surrogate: ``params``, ``config``; ``predict(T_C_E, q)`` gives the mixture
    in SI units (ξ in rad and m), jittable and batched over leading axes."""

    def __init__(self, folder, config, params):
        self.folder = Path(folder)
        self.config = config
        self.params = params
        m = config["model"]
        self.model = ErrorModel(tuple(m["hidden"]))
        self.x_mean = np.asarray(m["x_mean"], np.float32)
        self.x_std = np.asarray(m["x_std"], np.float32)
        self.scale = np.asarray(m["scale"], np.float32)

    def predict(self, T_C_E, q):
        x = (features(T_C_E, q).astype(jnp.float32) - self.x_mean) / self.x_std
        out = self.model.apply(self.params, x)
        ls = jnp.log(jnp.asarray(self.scale))
        return {
            "mu": out["mu"] * self.scale,
            "log_sigma": out["log_sigma"] + ls,
            "mu_f": out["mu_f"] * self.scale,
            "log_sigma_f": out["log_sigma_f"] + ls,
            "p_fail": jax.nn.sigmoid(out["logit_fail"]),
            "p_invalid": jax.nn.sigmoid(out["logit_invalid"]),
        }


def load(folder) -> Surrogate:
    """Read a surrogate folder; a missing or corrupt one raises ``SurrogateError`` naming it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SurrogateError(f"{folder}: no such surrogate folder (make one with distill.py)")
    cfg_path, w_path = folder / "config.json", folder / "surrogate.msgpack"
    for p in (cfg_path, w_path):
        if not p.is_file():
            raise SurrogateError(f"{folder}: not a surrogate folder, {p.name} is missing")
    try:
        cfg = json.loads(cfg_path.read_text())
        m = cfg["model"]
        ok = (
            cfg.get("format") == FORMAT
            and cfg.get("kind") == "distilled"
            and len(m["x_mean"]) >= N_FEATURES  # 12 + the arm's joints (6 or more)
            and len(m["x_std"]) == len(m["x_mean"])
            and len(m["scale"]) == 6
        )
    except (ValueError, KeyError, TypeError) as e:
        raise SurrogateError(f"{cfg_path}: corrupt surrogate config ({e})") from e
    if not ok:
        raise SurrogateError(f"{cfg_path}: not a distilled-surrogate config of format {FORMAT}")
    template = ErrorModel(tuple(m["hidden"])).init(
        jax.random.PRNGKey(0), jnp.zeros((1, len(m["x_mean"])))
    )
    try:
        params = serialization.from_bytes(template, w_path.read_bytes())
        leaves = jax.tree_util.tree_leaves(params)
        t_leaves = jax.tree_util.tree_leaves(template)
        if len(leaves) != len(t_leaves) or any(
            np.shape(a) != np.shape(b) for a, b in zip(leaves, t_leaves)
        ):
            raise ValueError("parameter shapes differ from the config's network")
        if not all(np.all(np.isfinite(np.asarray(a))) for a in leaves):
            raise ValueError("non-finite parameters")
    except Exception as e:  # noqa: BLE001 - msgpack raises many kinds
        raise SurrogateError(f"{w_path}: corrupt surrogate weights ({e})") from e
    return Surrogate(folder, cfg, params)
