"""Distil an image estimator into a jitted surrogate: ``python distill.py --help``.

A thin script over ``squeeze_jax.cli.distill`` (installed as ``squeeze-distill``); the
distillation itself is ``squeeze_jax.distill``.
"""

import sys

import numpy as np

from squeeze_jax.cli.distill import main, parser  # noqa: F401 - the script's API

if __name__ == "__main__":
    np.set_printoptions(precision=4, suppress=True)
    sys.exit(main())
