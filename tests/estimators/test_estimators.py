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


def test_marker_too_small_in_the_image_is_not_detected(scene, poses, compiled):
    """A camera 1000 times further away (its pose given in millimetres) sees the 20 cm
    marker as a dot inside the image: OpenCV's detector needs a perimeter of 3 % of the
    image's larger side, so the marker surrogate says invalid (it said valid, with an ADD
    of 599 m: issue 29, item 12)."""
    T_far = scene.T_C_R.at[:3, 3].multiply(1000.0)
    far = scene.replace(T_C_R=T_far)
    T, valid = compiled("marker")(jax.random.PRNGKey(0), poses.q)
    assert bool(jnp.all(valid))  # at the real distance: all 16 detected
    est = estimators.make("marker")
    m = est.measurements(jax.random.PRNGKey(0), far, poses.q)
    uv = m["uv"]
    perim = jnp.sum(jnp.linalg.norm(uv - jnp.roll(uv, 1, axis=-2), axis=-1), -1)
    assert bool(jnp.all(perim < 0.03 * 640)), perim
    T, valid = est(jax.random.PRNGKey(0), far, poses.q)
    chex.assert_tree_all_finite(T)
    assert not bool(jnp.any(valid))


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


def _bad_joint_rows(poses):
    """(2, 6): a seen pose with joint_1 = 5 rad (outside its limits), and with a NaN."""
    q = np.repeat(np.asarray(poses.q[:1]), 2, axis=0)
    q[0, 0] = 5.0
    q[1, 2] = np.nan
    return jnp.asarray(q)


@pytest.mark.parametrize("name", FAMILIES)
def test_out_of_limit_and_nan_joints_give_invalid_and_the_identity_under_jit(
    scene, poses, compiled, name
):
    """Issue 12: joint_1 = 5 rad gave valid=True (depth, marker); a NaN q gave a non-finite
    estimate (depth, zero_shot). Now valid False and the identity, and eagerly a ValueError."""
    q = _bad_joint_rows(poses)
    T, valid = compiled(name)(jax.random.PRNGKey(0), q)
    assert valid.tolist() == [False, False]
    np.testing.assert_array_equal(T, np.broadcast_to(np.eye(4), (2, 4, 4)))
    # (``__call__`` maps ``Estimator.single``, the env's estimate, which ANDs the flags.)
    est = estimators.make(name)
    with pytest.raises(ValueError, match="q: joint_1 = 5.0000 rad"):
        est(jax.random.PRNGKey(0), scene, q[0])
    with pytest.raises(ValueError, match="q: contains 1 NaN"):
        est(jax.random.PRNGKey(0), scene, q[1])


_X64_SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
import squeeze_jax as sj
jax.config.update("jax_enable_x64", True)  # set by user code, after the import
scene = sj.load_scene()
q = jnp.asarray(np.array(json.loads(sys.argv[1]), np.float32))
out = {}
for name in ("keypoint", "depth", "zero_shot", "marker"):
    est = sj.estimators.make(name)
    T, v = jax.jit(lambda k, q, est=est: est(k, scene, q))(jax.random.PRNGKey(0), q)
    out[name] = {"T": np.asarray(T).tolist(), "valid": np.asarray(v).tolist(),
                 "dtype": str(T.dtype)}
env = sj.make_env(sj.EnvConfig(estimator="zero_shot"), scene)
s, obs = jax.jit(env.reset)(jax.random.PRNGKey(0))
s1, obs1, r, done, info = jax.jit(env.step)(jax.random.PRNGKey(1), s, 0)
leaves = jax.tree_util.tree_leaves((s1, obs1, r, info))
out["env"] = {
    "reset_ok": bool(s.reset_ok), "valid": bool(info["valid"]),
    "infeasible": bool(info["infeasible"]),
    "finite": all(bool(np.all(np.isfinite(np.asarray(x)))) for x in leaves
                  if np.issubdtype(np.asarray(x).dtype, np.floating) and x is not info["add"]),
    "dtypes": sorted({str(np.asarray(x).dtype) for x in jax.tree_util.tree_leaves(s1)}),
    "moved": bool(np.any(np.asarray(s1.q) != np.asarray(s.q))),
}
print(json.dumps(out))
"""


def test_environment_and_estimators_work_with_x64_enabled(scene, poses, compiled):
    """Issue 12: with jax_enable_x64 set by the user, env.reset failed (while_loop dtypes)
    and keypoint gave valid=True at joint_1 = 5 rad. In a subprocess (x64 is global):
    each family on a good and an out-of-limit pose, one family's reset and step. The scene
    is float32, so everything stays float32 and equals the x64-off estimates."""
    import json
    import os
    import subprocess
    import sys

    q = np.asarray(poses.q[:2]).copy()
    q[1, 0] = 5.0
    proc = subprocess.run(
        [sys.executable, "-c", _X64_SCRIPT, json.dumps(q.tolist())],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in FAMILIES:
        assert out[name]["dtype"] == "float32", name
        assert out[name]["valid"] == [True, False], name
        T32, v32 = compiled(name)(jax.random.PRNGKey(0), jnp.asarray(q))
        assert v32.tolist() == [True, False]
        np.testing.assert_allclose(np.asarray(out[name]["T"]), T32, atol=1e-5, err_msg=name)
    e = out["env"]
    assert e["reset_ok"] and e["valid"] and e["finite"] and e["moved"] and not e["infeasible"]
    assert e["dtypes"] == ["bool", "float32", "int32"]


def test_registry_holds_every_name_in_registration_order():
    """The four families register where they are defined, in the paper's order; distilled
    and rendered register in distill/ and perception/ (``import squeeze_jax``)."""
    assert estimators.names()[:4] == FAMILIES
    assert set(estimators.names()) == set(FAMILIES) | {"distilled", "rendered"}
    assert tuple(estimators.FAMILIES) == FAMILIES
    for name in FAMILIES:
        assert estimators.family_of(name) == name
        assert estimators.make(name).params == estimators.FAMILIES[name][0]()
    assert estimators.family_of("dope") is None
    with pytest.raises(ValueError, match=r"choose from \[.*'distilled'.*'rendered'"):
        estimators.make("dope")


def test_a_registered_estimator_runs_in_the_env(scene):
    def build(seed: int = 0, **params):
        return estimators.make("zero_shot", seed, **params)

    estimators.register("test_zero_shot", build, family="zero_shot")
    try:
        estimators.register("test_zero_shot", build, family="zero_shot")  # the same: no-op
        with pytest.raises(ValueError, match="already registered"):
            estimators.register("test_zero_shot", lambda seed: None)
        assert estimators.family_of("test_zero_shot") == "zero_shot"
        env = sj.make_env(sj.EnvConfig(estimator="test_zero_shot"), scene)
        assert env.step_r == estimators.make("zero_shot").step_r
    finally:
        estimators.registry._ESTIMATORS._entries.pop("test_zero_shot", None)
    assert "test_zero_shot" not in estimators.names()
