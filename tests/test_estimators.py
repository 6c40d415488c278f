"""Estimator surrogates: signature, determinism, seeds, degenerate input, jit."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax import estimators

FAMILIES = ("keypoint", "depth", "zero_shot", "marker")


@pytest.fixture(scope="module")
def poses(scene):
    return jax.jit(lambda k: sj.sample_initial(scene, k, 16))(jax.random.PRNGKey(99))


@pytest.fixture(scope="module")
def compiled(scene):
    """One jitted estimate per family (and seed), shared by the tests of this module."""
    cache = {}

    def get(name, seed=0):
        if (name, seed) not in cache:
            est = estimators.make(name, seed=seed)
            cache[name, seed] = jax.jit(lambda k, q, est=est: est(k, scene, q))
        return cache[name, seed]

    return get


@pytest.mark.parametrize("name", FAMILIES)
def test_estimates_are_close_finite_and_valid(scene, poses, compiled, name):
    f = compiled(name)
    T, valid = f(jax.random.PRNGKey(0), poses.q)
    chex.assert_shape([T, valid], [(16, 4, 4), (16,)])
    chex.assert_tree_all_finite(T)
    assert bool(jnp.all(valid))
    et, er = sj.pose_error(scene.T_C_R @ poses.T_R_E, T)
    assert float(jnp.median(et)) < 0.05 and float(jnp.median(er)) < np.deg2rad(15)
    assert float(jnp.median(et)) > 1e-5  # the surrogate does err


def test_no_retrace_on_new_values(scene, poses):
    est = estimators.make("marker")
    chex.clear_trace_counter()
    f = jax.jit(chex.assert_max_traces(lambda k, q: est(k, scene, q), n=1))
    f(jax.random.PRNGKey(0), poses.q)
    f(jax.random.PRNGKey(1), poses.q + 0.001)


@pytest.mark.parametrize("name", FAMILIES)
def test_same_seed_and_key_reproduce_bit_for_bit_and_seed_changes_the_field(
    scene, poses, compiled, name
):
    k = jax.random.PRNGKey(5)
    T1, _ = compiled(name)(k, poses.q)
    T2, _ = compiled(name)(k, poses.q)
    np.testing.assert_array_equal(np.asarray(T1), np.asarray(T2))
    T3, _ = compiled(name, seed=1)(k, poses.q)
    if name == "marker":
        # The default marker rig is ideal (no distortion field, no mounting error, as the
        # rendered pipeline): the seed has nothing to pick. With them on, it does.
        np.testing.assert_array_equal(np.asarray(T1), np.asarray(T3))
        p = estimators.PAPER_LEVEL_MARKER
        T1 = estimators.make("marker", seed=0, **p)(k, scene, poses.q)[0]
        T3 = estimators.make("marker", seed=1, **p)(k, scene, poses.q)[0]
    assert not np.allclose(np.asarray(T1), np.asarray(T3), atol=1e-6)


def test_eager_equals_jit_and_batch_shapes(scene, poses, compiled):
    est = estimators.make("zero_shot", seed=0)
    k = jax.random.PRNGKey(2)
    T_jit, v_jit = compiled("zero_shot")(k, poses.q)
    T_eager, v_eager = est(k, scene, poses.q)
    np.testing.assert_allclose(np.asarray(T_eager), np.asarray(T_jit), atol=1e-6)
    assert v_eager.tolist() == v_jit.tolist()
    T, v = est(k, scene, poses.q[:4].reshape(2, 2, 6))
    chex.assert_shape([T, v], [(2, 2, 4, 4), (2, 2)])
    T, v = est(k, scene, poses.q[0])
    chex.assert_shape([T, v], [(4, 4), ()])


def test_step_sizes_follow_the_paper():
    d = np.deg2rad
    assert estimators.make("keypoint").step_r == pytest.approx(d(1.0))
    assert estimators.make("depth").step_r == pytest.approx(d(2.0))
    assert estimators.make("marker").step_r == pytest.approx(d(2.0))
    assert estimators.make("zero_shot").step_r == pytest.approx(d(4.0))
    assert {estimators.make(n).step_t for n in FAMILIES} == {0.002}
    assert estimators.make("depth", step_r=d(1.0)).step_r == pytest.approx(d(1.0))


@pytest.mark.parametrize("name", FAMILIES)
def test_out_of_view_gives_invalid_and_finite(scene, compiled, name):
    # Joint 1 turned far: the gripper points away from the camera, out of the image.
    q = jnp.array([[2.6, 0.0, 0.0, 0.0, 0.0, 0.0], [-2.6, -1.0, 1.0, 0.0, 1.0, 0.0]], jnp.float32)
    assert not bool(jnp.any(sj.validity.validity(scene, q).in_view))
    T, valid = compiled(name)(jax.random.PRNGKey(0), q)
    chex.assert_tree_all_finite(T)
    assert not bool(jnp.any(valid))


def test_marker_seen_edge_on_is_not_detected(scene, poses):
    est = estimators.make("marker", max_view_deg=10.0)  # only near-frontal views count
    T, valid = est(jax.random.PRNGKey(0), scene, poses.q)
    chex.assert_tree_all_finite(T)
    m = est.measurements(jax.random.PRNGKey(0), scene, poses.q)
    assert valid.tolist() == (m["detected"] & valid).tolist()
    assert not bool(jnp.all(valid))


def test_keypoint_occlusion_raises_the_noise_of_hidden_corners(scene, poses):
    est = estimators.make("keypoint")
    m = est.measurements(jax.random.PRNGKey(0), scene, poses.q)
    occ = np.asarray(m["occluded"])
    chex.assert_shape(m["uv"], (16, 9, 2))
    # A convex box seen from outside hides at least one corner and shows at least four.
    assert np.all(occ[:, :8].sum(1) >= 1) and np.all((~occ[:, :8]).sum(1) >= 4)
    assert not occ[:, 8].any()  # the centroid is virtual


def test_make_rejects_bad_configuration():
    with pytest.raises(ValueError, match="name: unknown estimator 'dope'"):
        estimators.make("dope")
    with pytest.raises(ValueError, match="seed"):
        estimators.make("depth", seed=-1)
    with pytest.raises(ValueError, match="params: depth has no parameter"):
        estimators.make("depth", bias_px=1.0)
    with pytest.raises(ValueError, match="sigma_px must be finite"):
        estimators.make("keypoint", sigma_px=float("nan"))


def test_estimators_reject_bad_joints(scene):
    est = estimators.make("depth")
    with pytest.raises(ValueError, match="q: joint_1"):
        est(jax.random.PRNGKey(0), scene, np.array([3.0, 0, 0, 0, 0, 0]))
