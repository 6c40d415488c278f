"""Compiler options for programs that are compiled often and run briefly.

The closed-form hand-eye solvers and the pose-space refinement run in microseconds on a
few dozen poses, but XLA spends seconds compiling each (hundreds of kB of HLO: SVDs,
eigen-decompositions, the conditioning checks, an unrolled LM), and a new sample count,
batch or method compiles again: in ``calibrate.py`` on the 15-sample ChArUco recording
the solvers' compiles were 30 of its 50 s. Compiled without LLVM's optimisation passes
(``xla_backend_optimization_level=0``) and with XLA's loop emitters instead of its fusion
emitters (``xla_cpu_use_fusion_emitters=False``, a CPU option that other backends
ignore), the seven solvers compile 4x faster (``benchmarks/compile_options.py``) and agree
with the default compile to rounding. The pixel refinement's batched fits run long enough
to keep LLVM's passes; with the loop emitters alone (``LOOP_EMITTERS``) they compile 1.5x
faster and run as fast.

JAX takes compiler options on a top-level ``jax.jit`` only, never on one called inside
another. So the library's functions stay plain ``jax.jit`` (a user's own ``jit`` can call
them), and the numpy-facing drivers that call them at the top (``recorded.solve``,
``calibration.pixels.refine``) wrap them with ``top_level``.
"""

from __future__ import annotations

import functools

import jax

__all__ = ["LOOP_EMITTERS", "QUICK_COMPILE", "top_level"]

LOOP_EMITTERS = {"xla_cpu_use_fusion_emitters": False}
QUICK_COMPILE = {"xla_backend_optimization_level": 0, **LOOP_EMITTERS}


def top_level(fun, options, static_argnames=()):
    """``fun`` (jitted or not) as a top-level ``jax.jit`` compiled with ``options`` (a
    dict of XLA debug options); ``static_argnames`` as ``jax.jit``'s, passed by keyword.

    >>> import jax.numpy as jnp
    >>> f = top_level(jnp.linalg.svd, QUICK_COMPILE, static_argnames=("full_matrices",))
    >>> f(jnp.eye(3), full_matrices=False)[1].tolist()
    [1.0, 1.0, 1.0]
    """

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return fun(*args, **kwargs)

    return jax.jit(call, static_argnames=tuple(static_argnames), compiler_options=dict(options))
