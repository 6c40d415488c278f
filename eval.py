"""Evaluate a trained agent with the paper's protocol (IV-C): Tables I-IV, Fig. 5, baselines.

    python eval.py --model models/depth                 # 100 held-out episodes -> models/depth/eval
    python eval.py --model models/marker --render       # estimates from rendered images

A thin script over ``squeeze_jax.cli.eval`` (installed as ``squeeze-eval``); ``--help``
lists every flag.
"""

from __future__ import annotations

import sys

from squeeze_jax.cli.eval import evaluation_env_config, main

__all__ = ["main", "evaluation_env_config"]

if __name__ == "__main__":
    sys.exit(main())
