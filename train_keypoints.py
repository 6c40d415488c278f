"""Train the two-stage keypoint network (the DOPE analogue) on rendered shards.

    python make_dataset.py                      # data/keypoints: 8000 / 500 / 500 frames
    python train_keypoints.py                   # -> models/keypoint_cnn (the shipped network)
    python train_keypoints.py --steps 200 --out /tmp/kp-test   # a quick try

A thin script over ``squeeze_jax.cli.train_keypoints`` (installed as
``squeeze-train-keypoints``); ``--help`` lists every flag and what --out holds.
"""

from __future__ import annotations

import sys

from squeeze_jax.cli.train_keypoints import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
