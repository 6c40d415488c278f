"""squeeze_jax.core.jit: compiler options on a top-level program, results as jax.jit's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from squeeze_jax.core.jit import LOOP_EMITTERS, QUICK_COMPILE, top_level


def _f(A, *, k):
    """An SVD, a solve and a reduction: the kind of program the solvers are made of."""
    U, s, Vt = jnp.linalg.svd(A)
    x = jnp.linalg.solve(A + k * jnp.eye(A.shape[-1]), s[..., None])[..., 0]
    return U @ Vt, jnp.sum(x**2)


@pytest.mark.parametrize("options", [QUICK_COMPILE, LOOP_EMITTERS], ids=["quick", "loops"])
def test_top_level_gives_jax_jit_s_results_in_float64(options):
    A = np.random.default_rng(0).normal(size=(7, 5, 5))
    with jax.enable_x64(True):
        ref = jax.jit(_f, static_argnames=("k",))(jnp.asarray(A), k=2.0)
        got = top_level(_f, options, ("k",))(jnp.asarray(A), k=2.0)
        eager = _f(jnp.asarray(A), k=2.0)
    for r, g, e in zip(ref, got, eager):
        assert g.dtype == jnp.float64 and g.shape == r.shape
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(np.asarray(g), np.asarray(e), rtol=1e-12, atol=1e-13)


def test_top_level_keeps_the_name_and_static_arguments():
    f = top_level(_f, QUICK_COMPILE, ("k",))
    assert f.__name__ == "_f"
    A = jnp.eye(3)
    f(A, k=1.0)
    f(A, k=1.0)
    assert f._cache_size() == 1
    f(A, k=3.0)  # a new static value compiles anew
    assert f._cache_size() == 2


def test_the_wrapped_library_function_stays_embeddable():
    """Compiler options live on the wrapper only: the function it wraps can still be
    called inside a user's own jit (JAX refuses options on a nested jit)."""
    inner = jax.jit(_f, static_argnames=("k",))
    wrapped = top_level(inner, QUICK_COMPILE, ("k",))
    A = jnp.eye(4) * 2.0
    outer = jax.jit(lambda A: inner(A, k=1.0)[1] + 1.0)
    np.testing.assert_allclose(outer(A), wrapped(A, k=1.0)[1] + 1.0, rtol=1e-6)
