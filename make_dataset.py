"""Render the keypoint dataset (squeeze_jax.perception.dataset) into shards.

    python make_dataset.py --out data/keypoints             # 8000 / 500 / 500 frames
    python make_dataset.py --out data/keypoints --resume    # finish an interrupted run
    python make_dataset.py --out data/keypoints --preview 8 # docs/figures/keypoint_dataset.png

A thin script over ``squeeze_jax.cli.make_dataset`` (installed as ``squeeze-make-dataset``);
``--help`` lists every flag.
"""

from __future__ import annotations

from squeeze_jax.cli.make_dataset import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
