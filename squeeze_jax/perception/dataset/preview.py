"""The dataset preview: a PNG grid of examples, each coarse frame beside its crop, with the
keypoint labels drawn (``make_dataset.py --preview N``)."""

from __future__ import annotations

from pathlib import Path

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.perception.dataset.config import DatasetConfig
from squeeze_jax.perception.preprocess import full_to_coarse, full_to_crop

__all__ = ["preview_figure"]


def preview_figure(
    examples: dict,
    path,
    n: int = 8,
    config: DatasetConfig = DatasetConfig(),  # noqa: B008 - frozen dataclass
    cols: int = 4,
):
    """Save a PNG grid of ``n`` examples: each coarse frame beside its crop, keypoints drawn
    (filled: visible, hollow: occluded; the centroid in red).

    Args:
      examples: arrays as ``load_split`` or ``make_examples`` return them.
      path: PNG file to write (folders created).
    """
    plt = pyplot()

    n = min(check_int_in("n", n, 1), len(examples["seed"]))
    rows = -(-n // cols)
    fig, axes = plt.subplots(
        rows,
        2 * cols,
        figsize=(3.2 * cols, 1.35 * rows),
        squeeze=False,
        gridspec_kw={"width_ratios": [4 / 3, 1] * cols},
    )
    for ax in axes.ravel():
        ax.axis("off")
    for i in range(n):
        a_c, a_k = axes[i // cols, 2 * (i % cols)], axes[i // cols, 2 * (i % cols) + 1]
        uv, vis = examples["uv"][i], examples["in_image"][i] & ~examples["occluded"][i]
        for ax, img, p in (
            (a_c, examples["coarse"][i], full_to_coarse(uv, config.coarse_factor)),
            (
                a_k,
                examples["crop"][i],
                full_to_crop(uv, examples["crop_xy0"][i], config.crop_size, config.crop_out),
            ),
        ):
            ax.imshow(img, interpolation="nearest")
            col = ["#00e5ff"] * 8 + ["#ff2d2d"]
            for k in range(9):
                ax.scatter(
                    p[k, 0],
                    p[k, 1],
                    s=9,
                    marker="o",
                    linewidths=0.8,
                    facecolors=col[k] if vis[k] else "none",
                    edgecolors=col[k],
                )
            ax.set_xlim(-0.5, img.shape[1] - 0.5)
            ax.set_ylim(img.shape[0] - 0.5, -0.5)
        tag = "nominal" if examples["nominal"][i] else "DR"
        a_c.set_title(f"seed …{int(examples['seed'][i]) % 10000} {tag}", fontsize=6, pad=1.5)
    fig.subplots_adjust(left=0.005, right=0.995, top=0.96, bottom=0.005, wspace=0.03, hspace=0.15)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path, dpi=110, close=True)
