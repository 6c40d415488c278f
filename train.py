"""Train a SAC-Discrete pose-tuning agent (paper IV-B) on the jitted simulator.

    python train.py                                  # the shipped depth recipe (~3 min, CPU)
    python train.py --estimator keypoint --out models/keypoint
    python train.py --out models/depth --resume      # continue an interrupted run

A thin script over ``squeeze_jax.cli.train`` (installed as ``squeeze-train``); ``--help``
lists every flag.
"""

from __future__ import annotations

import sys

from squeeze_jax.cli.train import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
