"""Initial-pose sampling in the paper's ranges, with rejection."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import squeeze_jax as sj


@pytest.fixture(scope="module")
def sample(scene):
    chex.clear_trace_counter()
    fn = chex.assert_max_traces(lambda k, r: sj.sample_initial(scene, k, 256, ranges=r), n=1)
    return jax.jit(fn, static_argnums=1)


def test_samples_are_valid_and_in_range(scene, sample):
    s = sample(jax.random.PRNGKey(0), sj.PAPER_RANGES)
    chex.assert_shape(
        [s.q, s.pose6, s.T_R_E, s.ok, s.tries], [(256, 6), (256, 6), (256, 4, 4), (256,), (256,)]
    )
    assert bool(jnp.all(s.ok))
    lo, hi = np.asarray(sj.PAPER_RANGES.low), np.asarray(sj.PAPER_RANGES.high)
    p = np.asarray(s.pose6)
    assert np.all((p >= lo - 1e-6) & (p <= hi + 1e-6))
    # The joints reach the sampled pose and pass every check.
    et, er = sj.pose_error(sj.se3.from_pose6(s.pose6), sj.fk(scene, s.q))
    assert float(et.max()) < 1e-4 and float(er.max()) < np.deg2rad(0.05)
    assert bool(jnp.all(sj.validity.validity(scene, s.q).valid))
    # Rejection statistics are reported through `tries`.
    rejected = 1 - 256 / int(s.tries.sum())
    assert 0.0 <= rejected < 1.0


def test_sampling_is_seeded_and_does_not_retrace(sample):
    a = sample(jax.random.PRNGKey(1), sj.PAPER_RANGES)
    b = sample(jax.random.PRNGKey(1), sj.PAPER_RANGES)
    c = sample(jax.random.PRNGKey(2), sj.PAPER_RANGES)
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.allclose(a.q, c.q)


def test_rejection_redraws_out_of_view_and_unreachable_poses(scene):
    # Half of this box lies beyond the image edge (x up to 0.8 m), so many draws are redrawn.
    wide = sj.PoseRanges(
        low=(0.2, -0.2, 0.2, 0.0, np.pi, 0.0), high=(0.8, 0.2, 0.3, 0.0, np.pi, 0.0)
    )
    s = jax.jit(lambda k: sj.sample_initial(scene, k, 64, ranges=wide, max_tries=32))(
        jax.random.PRNGKey(3)
    )
    assert int(s.tries.sum()) > 64  # some candidates were rejected
    assert bool(jnp.all(sj.validity.validity(scene, s.q).valid[s.ok]))
    # An impossible box: nothing valid, flagged, still finite.
    far = sj.PoseRanges(low=(2.0, 2.0, 2.0, 0, 0, 0), high=(2.1, 2.1, 2.1, 0, 0, 0))
    s = sj.sample_initial(scene, jax.random.PRNGKey(4), 4, ranges=far, max_tries=3)
    assert not bool(jnp.any(s.ok)) and s.tries.tolist() == [3] * 4
    chex.assert_tree_all_finite(s.q)


def test_sampling_rejects_bad_arguments(scene):
    with pytest.raises(ValueError, match="n:"):
        sj.sample_initial(scene, jax.random.PRNGKey(0), 0)
    with pytest.raises(ValueError, match="ranges"):
        sj.sample_initial(scene, jax.random.PRNGKey(0), 2, ranges=sj.PoseRanges((1,) * 6, (0,) * 6))
