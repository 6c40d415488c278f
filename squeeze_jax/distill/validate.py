"""Validation of a distilled surrogate against the real estimator on held-out poses.

Per pose: Spearman ρ between the surrogate's typical error at a pose (the median of
``n_draws`` draws, robust to its failure draws) and the real estimator's error on each of
its two images of that pose, for the end-effector εt and εr and the single-pose hand-eye
εt (Eq. 4). Per move: the same for the *change* of the hand-eye εt under each of the 12
moves from held-out episode starts (draw k at the moved pose minus draw k at the start),
the signal the agent learns from. Distribution: P50 / P90 / P99 and mean / median of the
hand-eye εt, the gross failure (end-effector εr > 10° or εt > 5 cm) and invalid
fractions, and the two-sample Kolmogorov-Smirnov statistic against its 5 % critical
value, on equal sample counts.
Repeatability: the systematic share of the error's variance, 1 - E[within-pose var] /
var, from two draws per pose, for the real estimator and the surrogate.

The real estimator's own draw-to-draw agreement bounds what any surrogate can reach:
with ``r12 = ρ(draw 1, draw 2)``, a noise-free predictor of the systematic part correlates
with one draw at most ``sqrt(r12)`` (the reliability bound of classical test theory).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import io
from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.core.stats import spearman
from squeeze_jax.distill import model as M
from squeeze_jax.distill.cell import scene_of
from squeeze_jax.distill.surrogate import sample_error

__all__ = [
    "ks_2samp",
    "ks_critical",
    "errors",
    "surrogate_draws",
    "validate",
    "validate_and_save",
    "TARGETS",
]

GROSS_R_DEG, GROSS_T_CM = 10.0, 5.0
TARGETS = {"rho": 0.6, "quantile_rel": 0.2}


def ks_2samp(a, b) -> float:
    """The two-sample Kolmogorov-Smirnov statistic sup |F_a - F_b|."""
    a, b = np.sort(np.asarray(a, np.float64)), np.sort(np.asarray(b, np.float64))
    if not len(a) or not len(b):
        return float("nan")
    x = np.concatenate([a, b])
    fa = np.searchsorted(a, x, side="right") / len(a)
    fb = np.searchsorted(b, x, side="right") / len(b)
    return float(np.max(np.abs(fa - fb)))


def ks_critical(n: int, m: int, alpha: float = 0.05) -> float:
    """The asymptotic two-sample KS critical value c(α) sqrt((n + m) / (n m))."""
    c = np.sqrt(-0.5 * np.log(alpha / 2))
    return float(c * np.sqrt((n + m) / (n * m)))


def _ceiling(r12: float) -> float:
    return float(np.sqrt(r12)) if r12 > 0 else float("nan")


def _pooled_rho(pred, draws) -> tuple[float, int]:
    """ρ between ``pred`` (P,) and each row of ``draws`` (2, P), pooled; NaNs dropped."""
    x = np.concatenate([pred, pred])
    y = np.concatenate([draws[0], draws[1]])
    ok = np.isfinite(x) & np.isfinite(y)
    return spearman(x[ok], y[ok]), int(ok.sum())


def median_valid(x, valid):
    """Median over axis 0 of ``x`` where ``valid`` (NaN where no draw is valid)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns are meant
        return np.nanmedian(np.where(valid, x, np.nan), 0)


def errors(T_C_E, T_hat, T_C_R):
    """(EE εt m, EE εr rad, hand-eye εt m) of estimates ``T_hat`` (..., 4, 4)."""
    T_C_E, T_hat = np.asarray(T_C_E, np.float64), np.asarray(T_hat, np.float64)
    T_C_R = np.asarray(T_C_R, np.float64)
    et = np.linalg.norm(T_hat[..., :3, 3] - T_C_E[..., :3, 3], axis=-1)
    dR = T_hat[..., :3, :3] @ np.swapaxes(T_C_E[..., :3, :3], -1, -2)
    cos = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    er = np.arccos(cos)
    # Single-pose calibration T_C_R_hat = T_hat inv(T_R_E), inv(T_R_E) = inv(T_C_E) T_C_R.
    T_E_R = np.linalg.inv(T_C_E) @ T_C_R
    t_he = (T_hat @ T_E_R)[..., :3, 3]
    he = np.linalg.norm(t_he - T_C_R[:3, 3], axis=-1)
    return et, er, he


def _draw_fn(sur: M.Surrogate):
    """The jitted (draws, poses) sampler of ``sur``, built once per surrogate."""
    if "_draw_fn" not in sur.__dict__:
        from squeeze_jax.estimators import se3_perturb

        def one(k, T, qq):
            xi, ok = sample_error(sur, k, T, qq)
            return se3_perturb(T, xi[:3], xi[3:]), ok

        sur._draw_fn = jax.jit(jax.vmap(jax.vmap(one, (0, 0, 0)), (0, None, None)))
    return sur._draw_fn


def surrogate_draws(sur: M.Surrogate, key, T_C_E, q, n_draws: int):
    """``n_draws`` surrogate estimates at each pose: T_hat (n_draws, N, 4, 4), valid."""
    T_C_E = jnp.asarray(T_C_E, jnp.float32)
    q = jnp.asarray(q, jnp.float32)
    f = _draw_fn(sur)
    n = T_C_E.shape[0]
    keys = jax.random.split(key, n_draws * n).reshape(n_draws, n, -1)
    T, ok = f(keys, T_C_E, q)
    return np.asarray(T, np.float64), np.asarray(ok, bool)


def _by_draw(vals, valid, pose_index, draw, n_pose):
    """(2, n_pose): each pose's value at draw 0 and at draw 1 (NaN where invalid)."""
    d = np.full((2, n_pose), np.nan)
    for k in (0, 1):
        s = (draw == k) & valid
        d[k, pose_index[s]] = vals[s]
    return d


def _gross(et, er):
    return (np.rad2deg(er) > GROSS_R_DEG) | (et * 100 > GROSS_T_CM)


def _dist(he_cm, valid_frac, gross_frac):
    p50, p90, p99 = np.percentile(he_cm, [50, 90, 99])
    return {
        "p50_cm": float(p50),
        "p90_cm": float(p90),
        "p99_cm": float(p99),
        "mean_cm": float(he_cm.mean()),
        "mean_over_median": float(he_cm.mean() / p50),
        "invalid": float(1 - valid_frac),
        "gross": float(gross_frac),
        "n": int(len(he_cm)),
    }


def _share(x1, x2):
    """Systematic share of variance from paired draws (rows: poses, columns: axes)."""
    within = 0.5 * np.mean((x1 - x2) ** 2, 0)
    total = np.var(np.concatenate([x1, x2]), 0)
    return float(np.mean(1 - within / np.maximum(total, 1e-30)))


def validate(
    sur: M.Surrogate, data: dict, steps, *, n_draws: int = 32, seed: int = 0, scene=None
) -> dict:
    """Validation numbers (see module doc) from collected ``heldout`` and ``moves`` samples
    in ``scene`` (default: the shipped one; a cell's for ``distill.py --cell``)."""
    T_C_R = np.asarray(scene_of(None).T_C_R if scene is None else scene.T_C_R, np.float64)
    key = jax.random.PRNGKey(9_100_000 + seed)
    k_pose, k_dist, k_move = jax.random.split(key, 3)
    out: dict = {}

    # ---------------------------------------------------------------- per pose
    h = data["heldout"]
    pidx, draw = np.asarray(h["pose_index"]), np.asarray(h["draw"])
    n_pose = int(pidx.max()) + 1
    first = draw == 0
    T_pose = np.zeros((n_pose, 4, 4))
    q_pose = np.zeros((n_pose, np.shape(h["q"])[1]))
    T_pose[pidx[first]] = h["T_C_E"][first]
    q_pose[pidx[first]] = h["q"][first]
    et, er, he = errors(h["T_C_E"], h["T_hat"], T_C_R)
    v = np.asarray(h["valid"], bool)
    Ts, vs = surrogate_draws(sur, k_pose, T_pose, q_pose, n_draws)
    set_, ser, she = errors(T_pose[None], Ts, T_C_R)
    typical = {n: median_valid(x, vs) for n, x in (("et", set_), ("er", ser), ("he", she))}
    per_pose = {}
    for name, vals in (("ee_et", et), ("ee_er", er), ("hand_eye_et", he)):
        d = _by_draw(vals, v, pidx, draw, n_pose)
        s = typical[{"ee_et": "et", "ee_er": "er", "hand_eye_et": "he"}[name]]
        both = np.all(np.isfinite(d), 0)
        r12 = spearman(d[0, both], d[1, both])
        rho, n = _pooled_rho(s, d)
        per_pose[name] = {
            "rho": rho,
            "real_draw_to_draw": r12,
            "ceiling": _ceiling(r12),
            "n": n,
        }
    out["per_pose"] = per_pose

    # ---------------------------------------------------------------- distribution
    # Equal counts: two surrogate draws per held-out pose, like the real estimator's.
    Ts2, vs2 = surrogate_draws(sur, k_dist, T_pose, q_pose, 2)
    s_et, s_er, s_he = errors(T_pose[None], Ts2, T_C_R)
    real_d = _dist(he[v] * 100, v.mean(), _gross(et[v], er[v]).mean())
    sur_d = _dist(s_he[vs2] * 100, vs2.mean(), _gross(s_et[vs2], s_er[vs2]).mean())
    rel = {
        k: float(sur_d[k] / real_d[k] - 1)
        for k in ("p50_cm", "p90_cm", "p99_cm", "mean_over_median")
    }
    D = ks_2samp(he[v], s_he[vs2])
    out["distribution"] = {
        "real": real_d,
        "surrogate": sur_d,
        "relative_difference": rel,
        "ks": D,
        "ks_critical_5pct": ks_critical(int(v.sum()), int(vs2.sum())),
    }

    # ---------------------------------------------------------------- repeatability
    xi_real = np.full((2, n_pose, 6), np.nan)
    for k in (0, 1):
        s = (draw == k) & v
        xi_real[k, pidx[s]] = M.errors_from_samples(h["T_C_E"][s], h["T_hat"][s])
    g = _gross(et, er)
    ok = np.all(np.isfinite(xi_real), (0, 2))
    for k in (0, 1):
        bad = np.zeros(n_pose, bool)
        bad[pidx[(draw == k) & g]] = True
        ok &= ~bad
    xi_s = np.stack(
        [M.errors_from_samples(np.broadcast_to(T_pose, Ts2[k].shape), Ts2[k]) for k in (0, 1)]
    )
    ok_s = vs2.all(0) & ~(_gross(s_et, s_er).any(0))
    out["repeatability"] = {
        "real": _share(xi_real[0, ok], xi_real[1, ok]),
        "surrogate": _share(xi_s[0, ok_s], xi_s[1, ok_s]),
        "note": "systematic share of the 6 error axes' variance, gross failures excluded",
    }

    # ---------------------------------------------------------------- per move
    mv = data["moves"]
    plan_m = data["moves_plan"].extra
    configs, feasible = plan_m["configs"], plan_m["feasible"]
    S, Cn = feasible.shape
    cols = plan_m["moves"][tuple(float(x) for x in steps)]
    mp = np.asarray(mv["pose_index"])
    mdraw = np.asarray(mv["draw"])
    _, _, mhe = errors(mv["T_C_E"], mv["T_hat"], T_C_R)
    mv_valid = np.asarray(mv["valid"], bool)
    d = _by_draw(mhe, mv_valid, mp, mdraw, S * Cn).reshape(2, S, Cn)
    first = mdraw == 0
    T_cfg = np.zeros((S * Cn, 4, 4))
    T_cfg[mp[first]] = mv["T_C_E"][first]
    Tm, vm = surrogate_draws(sur, k_move, T_cfg, configs.reshape(-1, configs.shape[-1]), n_draws)
    _, _, she_m = errors(T_cfg[None], Tm, T_C_R)
    s_typ = median_valid(she_m, vm).reshape(S, Cn)
    real_m = np.nanmean(d, 0)
    dr = real_m[:, cols] - real_m[:, :1]
    ds = s_typ[:, cols] - s_typ[:, :1]
    d1 = d[0][:, cols] - d[0][:, :1]
    d2 = d[1][:, cols] - d[1][:, :1]
    mv_ok = feasible[:, cols] & feasible[:, :1]
    ok = mv_ok & np.isfinite(dr) & np.isfinite(ds)
    okd = mv_ok & np.isfinite(d1) & np.isfinite(d2)
    r12 = spearman(d1[okd], d2[okd])
    rho_m, n_m = _pooled_rho(
        np.where(mv_ok, ds, np.nan).ravel(),
        np.stack([np.where(mv_ok, d1, np.nan).ravel(), np.where(mv_ok, d2, np.nan).ravel()]),
    )
    # Within a start: do the two agree on which move is best?
    inf = np.inf
    best = [
        float(np.argmin(np.where(ok[i], ds[i], inf)) == np.argmin(np.where(ok[i], dr[i], inf)))
        for i in range(S)
        if ok[i].sum() >= 2
    ]
    out["per_move"] = {
        "rho": rho_m,
        "real_draw_to_draw": r12,
        "ceiling": _ceiling(r12),
        "n_moves": int(mv_ok.sum()),
        "n_pairs": n_m,
        "n_starts": int(S),
        "best_move_agreement": float(np.mean(best)) if best else float("nan"),
        "chance_best_move": float(np.mean([1 / max(o.sum(), 1) for o in ok if o.sum() >= 2]))
        if best
        else float("nan"),
    }

    # ---------------------------------------------------------------- targets
    t = TARGETS
    out["targets"] = {
        "per_pose_rho_ee_et": per_pose["ee_et"]["rho"] >= t["rho"],
        "per_pose_rho_ee_er": per_pose["ee_er"]["rho"] >= t["rho"],
        "per_move_rho": out["per_move"]["rho"] >= t["rho"],
        "quantiles_and_ratio": all(abs(x) <= t["quantile_rel"] for x in rel.values()),
        "ks": D < out["distribution"]["ks_critical_5pct"],
    }
    return out


def to_markdown(name: str, val: dict) -> str:
    pp, pm, di, rp = val["per_pose"], val["per_move"], val["distribution"], val["repeatability"]
    tick = {True: "yes", False: "**no**"}
    tg = val["targets"]
    lines = [
        f"# Distilled surrogate of `{name}`: validation on held-out poses",
        "",
        "| Spearman ρ | surrogate vs real | real draw vs draw | ceiling | target ≥ 0.6 |",
        "|---|---|---|---|---|",
    ]
    for k, lab, tk in (
        ("ee_et", "end-effector εt", "per_pose_rho_ee_et"),
        ("ee_er", "end-effector εr", "per_pose_rho_ee_er"),
        ("hand_eye_et", "hand-eye εt", None),
    ):
        r = pp[k]
        lines.append(
            f"| {lab} ({r['n']} poses) | {r['rho']:.3f} | {r['real_draw_to_draw']:.3f} | "
            f"{r['ceiling']:.3f} | {tick[tg[tk]] if tk else ''} |"
        )
    lines += [
        f"| per move: Δ hand-eye εt ({pm['n_moves']} moves from {pm['n_starts']} starts) | "
        f"{pm['rho']:.3f} | {pm['real_draw_to_draw']:.3f} | {pm['ceiling']:.3f} | "
        f"{tick[tg['per_move_rho']]} |",
        "",
        f"Best move from a start agreed on: {100 * pm['best_move_agreement']:.1f} % "
        f"(chance {100 * pm['chance_best_move']:.1f} %).",
        "",
        "| hand-eye εt | P50 cm | P90 cm | P99 cm | mean cm | mean / median | gross | invalid |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k in ("real", "surrogate"):
        d = di[k]
        lines.append(
            f"| {k} (n {d['n']}) | {d['p50_cm']:.3f} | {d['p90_cm']:.3f} | {d['p99_cm']:.3f} | "
            f"{d['mean_cm']:.3f} | {d['mean_over_median']:.3f} | {100 * d['gross']:.2f} % | "
            f"{100 * d['invalid']:.2f} % |"
        )
    rel = di["relative_difference"]
    lines += [
        f"| relative difference | {100 * rel['p50_cm']:+.1f} % | {100 * rel['p90_cm']:+.1f} % | "
        f"{100 * rel['p99_cm']:+.1f} % | | {100 * rel['mean_over_median']:+.1f} % | | |",
        "",
        f"Quantiles and ratio within 20 %: {tick[tg['quantiles_and_ratio']]}. "
        f"KS statistic {di['ks']:.4f}, 5 % critical value {di['ks_critical_5pct']:.4f}: "
        f"{tick[tg['ks']]}.",
        "",
        f"Repeatability (systematic share of variance): real {rp['real']:.3f}, "
        f"surrogate {rp['surrogate']:.3f}.",
    ]
    return "\n".join(lines) + "\n"


def plot(folder: Path, sur: M.Surrogate, data: dict, val: dict, scene=None) -> None:
    """fit.png: the fit's NLL curve, and real vs surrogate hand-eye εt distributions."""
    plt = pyplot()

    rows = [json.loads(x) for x in (folder / "fit_log.jsonl").read_text().splitlines() if x]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].plot([r["step"] for r in rows], [r["train_nll"] for r in rows], label="fit batch")
    if "val_nll" in rows[0]:
        ax[0].plot([r["step"] for r in rows], [r["val_nll"] for r in rows], label="held-out 10 %")
    ax[0].set_xlabel("optimizer step")
    ax[0].set_ylabel("NLL per sample (scaled ξ)")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    h = data["heldout"]
    T_C_R = np.asarray(scene_of(None).T_C_R if scene is None else scene.T_C_R, np.float64)
    _, _, he = errors(h["T_C_E"], h["T_hat"], T_C_R)
    v = np.asarray(h["valid"], bool)
    first = np.asarray(h["draw"]) == 0
    Ts, vs = surrogate_draws(sur, jax.random.PRNGKey(1), h["T_C_E"][first], h["q"][first], 2)
    _, _, she = errors(h["T_C_E"][first][None], Ts, T_C_R)
    for x, lab in ((he[v], "real (rendered)"), (she[vs], "surrogate")):
        x = np.sort(x * 100)
        ax[1].plot(x, np.arange(1, len(x) + 1) / len(x), label=lab)
    ax[1].set_xscale("log")
    ax[1].set_xlabel("single-pose hand-eye εt (cm)")
    ax[1].set_ylabel("fraction of held-out samples")
    ax[1].set_title(f"KS {val['distribution']['ks']:.3f}")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.suptitle(f"distilled {sur.config.get('name', '')}")
    fig.tight_layout()
    save_figure(fig, folder / "fit.png")
    plt.close(fig)


def validate_and_save(folder, sur: M.Surrogate, data: dict, steps, scene=None) -> dict:
    """``validate`` (in ``scene``, default the shipped one), then validation.json,
    validation.md and fit.png in ``folder``."""
    folder = Path(folder)
    val = validate(sur, data, steps, scene=scene)
    name = sur.config.get("name", folder.name)
    io.write_json(folder / "validation.json", val)
    md = to_markdown(name, val)
    io.write_text(folder / "validation.md", md)
    plot(folder, sur, data, val, scene)
    print(md, flush=True)
    return val
