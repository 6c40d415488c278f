"""A training run's log.jsonl and reward curve: the chunk lines, read back checked, plotted.

``chunk_line`` turns a chunk's metrics into its log line; ``read_log_lines`` reads every
line back (a torn last line dropped with a warning, any other bad line a ``RunError`` naming
the file and the line); ``plot_reward_curve`` draws the smoothed reward (the paper's Fig. 8
style, ``ema_curve``) through ``core.plotting``.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.core.schema import read_text
from squeeze_jax.rl.run_config import RunError

__all__ = ["chunk_line", "ema_curve", "read_log_lines", "read_log", "plot_reward_curve"]


def chunk_line(m: dict, elapsed: float) -> dict:
    """The log.jsonl line of a chunk: its metrics (``sac.make_train``'s, with the
    ``ep_*`` sums of ``runner``'s episode statistics) as plain numbers."""
    m = {k: float(np.asarray(v)) for k, v in m.items()}
    n = max(m.get("episodes", 0.0), 1.0)
    out = {
        "env_steps": int(m["env_steps"]),
        "updates": int(m["updates"]),
        "episodes": int(m["episodes"]),
        "mean_return": m["mean_episode_return"],
        "stop_rate": m.get("ep_stopped", 0.0) / n,
        "add_ratio": m.get("ep_add_ratio", 0.0) / n,
        "improved_rate": m.get("ep_improved", 0.0) / n,
        "mean_episode_length": m["mean_episode_length"],
        "critic_loss": m["critic_loss"],
        "policy_loss": m["policy_loss"],
        "alpha": m["alpha"],
        "entropy": m["entropy"],
        "elapsed_s": round(elapsed, 2),
    }
    return out


def ema_curve(y, ema: float) -> np.ndarray:
    """Exponential moving average ``s_i = ema s_(i-1) + (1 - ema) y_i``, ``s_0 = y_0``."""
    y = np.asarray(y, float)
    s = np.empty_like(y)
    acc = y[0] if len(y) else 0.0
    for i, v in enumerate(y):
        acc = ema * acc + (1 - ema) * v if i else v
        s[i] = acc
    return s


def read_log_lines(log_path: Path, *, warn: bool = True) -> list[dict]:
    """Every chunk line of a run's log.jsonl, checked.

    A last line without its newline that is not valid JSON is torn (the run was killed
    while writing it; its chunk has no checkpoint either): it is dropped, with a
    ``RuntimeWarning`` if ``warn``. Any other line that is not a JSON object with integer
    ``env_steps`` and ``episodes``, ``env_steps`` increasing, is a ``RunError`` naming the
    file and the line. Blank lines are skipped.
    """
    log_path = Path(log_path)
    *complete, tail = read_text(log_path, error=RunError).split("\n")
    rows, prev = [], -1
    for i, line in enumerate([*complete, tail], 1):
        if not line.strip():
            continue
        torn = i == len(complete) + 1  # the text after the last newline
        try:
            row = json.loads(line)
            ok = isinstance(row, dict) and all(
                isinstance(row.get(k), int) and not isinstance(row.get(k), bool) and row[k] >= 0
                for k in ("env_steps", "episodes")
            )
            why = "" if ok else "a JSON object with integer env_steps and episodes >= 0"
        except json.JSONDecodeError as e:
            why = f"not JSON ({e.msg} at column {e.colno})"
        if why and torn:
            if warn:
                warnings.warn(
                    f"{log_path}: line {i}: dropped a torn last line (no newline: the run was "
                    "killed while writing it)",
                    RuntimeWarning,
                    stacklevel=2,
                )
            continue
        if why:
            raise RunError(f"{log_path}: line {i}: {why}, got {line[:80]!r}")
        if row["env_steps"] <= prev:
            raise RunError(
                f"{log_path}: line {i}: env_steps {row['env_steps']} after {prev}: "
                "the lines are out of order"
            )
        prev = row["env_steps"]
        rows.append(row)
    return rows


def read_log(log_path: Path) -> list[dict]:
    """The chunk lines of a run's log.jsonl that saw at least one finished episode."""
    return [r for r in read_log_lines(log_path, warn=False) if r["episodes"] > 0]


def plot_reward_curve(log_path: Path, png_path: Path, ema: float | None = None) -> None:
    """Exponential moving average of the mean episode return per chunk (paper Fig. 8).

    ``ema`` defaults to ``1 - 5 / n_chunks`` (at least 0.5), a span of about a fifth of
    the run whatever the number of chunks.
    """
    plt = pyplot()
    rows = read_log(log_path)
    if not rows:
        return
    x = np.array([r["env_steps"] for r in rows])
    y = np.array([r["mean_return"] for r in rows])
    if ema is None:
        ema = max(0.5, 1.0 - 5.0 / len(y))
    s = ema_curve(y, ema)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(x, y, "o-", alpha=0.35, ms=3, label="mean per chunk")
    ax.plot(x, s, lw=2, label=f"EMA ({ema:.2f})")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.set_title("SAC-Discrete training reward")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, png_path, dpi=110, close=True)
