"""Collision and view checks against MuJoCo's own collision detection and OpenCV."""

from __future__ import annotations

import chex
import cv2
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax.robot.validity import segment_distance


def test_pairs_are_the_ones_mujoco_tests(scene):
    names = scene.capsule_names
    pairs = {tuple(sorted((names[i], names[j]))) for i, j in np.asarray(scene.capsule_pairs)}
    # Parent/child bodies are never tested; e.g. base-arm (two apart) is.
    assert ("base_link", "shoulder_link") in pairs  # the base is welded to the world
    assert ("arm_link", "shoulder_link") not in pairs
    assert ("arm_link", "base_link") in pairs
    assert "base_link" not in [names[k] for k in np.asarray(scene.plane_capsules)]


def test_distances_equal_mj_geomDistance(scene, random_q):
    m = scene.mj_model
    d = mujoco.MjData(m)
    q = random_q[:40]
    d_cc, d_cp = jax.jit(lambda q: sj.validity.pair_distances(scene, q))(
        jnp.asarray(q, jnp.float32)
    )
    gid = [m.geom(n).id for n in scene.capsule_names]
    table = m.geom("table").id
    fromto = np.zeros(6)
    for b in range(len(q)):
        d.qpos[:] = q[b]
        mujoco.mj_kinematics(m, d)
        for p, (i, j) in enumerate(np.asarray(scene.capsule_pairs)):
            ref = mujoco.mj_geomDistance(m, d, gid[i], gid[j], 10.0, fromto)
            assert abs(float(d_cc[b, p]) - ref) < 2e-5, (
                scene.capsule_names[i],
                scene.capsule_names[j],
            )
        for p, k in enumerate(np.asarray(scene.plane_capsules)):
            ref = mujoco.mj_geomDistance(m, d, gid[k], table, 10.0, fromto)
            assert abs(float(d_cp[b, p]) - ref) < 2e-5


def test_collision_flag_equals_mujoco_contacts_on_1000_configurations(scene, random_q, jitted):
    m = scene.mj_model
    d = mujoco.MjData(m)
    v = jitted["validity"](jnp.asarray(random_q, jnp.float32))
    contact = np.zeros(len(random_q), bool)
    for b, q in enumerate(random_q):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        contact[b] = d.ncon > 0
    # Configurations within float32 noise of touching may differ; none should otherwise.
    clear = np.abs(np.asarray(v.clearance)) > 1e-5
    assert 0.2 < contact.mean() < 0.8  # the sample exercises both outcomes
    np.testing.assert_array_equal(~np.asarray(v.collision_free)[clear], contact[clear])


def test_in_view_matches_opencv_projection(scene, random_q):
    q = jnp.asarray(random_q[:200], jnp.float32)
    T_R_E = sj.fk(scene, q)
    T_C_E = np.asarray(scene.T_C_R @ T_R_E, np.float64)
    K = np.asarray(scene.K, np.float64)
    kp = np.asarray(scene.keypoints_E, np.float64)
    uv, z = sj.camera.project(scene.K, scene.T_C_R @ T_R_E, scene.keypoints_E)
    expect = np.zeros(len(q), bool)
    for b in range(len(q)):
        rvec, _ = cv2.Rodrigues(T_C_E[b, :3, :3])
        px, _ = cv2.projectPoints(kp, rvec, T_C_E[b, :3, 3], K, None)
        px = px.reshape(-1, 2)
        depth = kp @ T_C_E[b, :3, :3].T[:, 2] + T_C_E[b, 2, 3]
        front = depth > 0
        np.testing.assert_allclose(np.asarray(uv[b])[front], px[front], atol=2e-2)
        inside = (px[:, 0] >= 10) & (px[:, 0] <= 629) & (px[:, 1] >= 10) & (px[:, 1] <= 469)
        expect[b] = np.all(front & inside)
    got = np.asarray(sj.validity.in_view(scene, T_R_E))
    np.testing.assert_array_equal(got, expect)
    assert 0 < got.mean() < 1


def test_segment_distance_hand_computed():
    p = lambda *x: jnp.array(x, jnp.float32)  # noqa: E731
    # Crossing segments 1 apart in z.
    assert float(segment_distance(p(-1, 0, 0), p(1, 0, 0), p(0, -1, 1), p(0, 1, 1))) == 1.0
    # Parallel, overlapping: distance between the lines.
    np.testing.assert_allclose(
        segment_distance(p(0, 0, 0), p(2, 0, 0), p(1, 3, 0), p(3, 3, 0)), 3.0
    )
    # Collinear, disjoint: gap between endpoints.
    np.testing.assert_allclose(
        segment_distance(p(0, 0, 0), p(1, 0, 0), p(3, 0, 0), p(4, 0, 0)), 2.0
    )
    # Endpoint to interior.
    np.testing.assert_allclose(
        segment_distance(p(0, 0, 0), p(0, 0, 1), p(-1, 2, 0.5), p(1, 2, 0.5)), 2.0
    )
    # A point (a sphere's zero-length segment) against a segment, in either order, and
    # two points: distance to the segment's nearest point, not to its first endpoint.
    np.testing.assert_allclose(
        segment_distance(p(0, 0, 0), p(4, 0, 0), p(3, 1, 0), p(3, 1, 0)), 1.0
    )
    np.testing.assert_allclose(
        segment_distance(p(3, 1, 0), p(3, 1, 0), p(0, 0, 0), p(4, 0, 0)), 1.0
    )
    np.testing.assert_allclose(
        segment_distance(p(1, 2, 3), p(1, 2, 3), p(1, 2, 5), p(1, 2, 5)), 2.0
    )


@pytest.mark.parametrize("mode", ["eager", "jit"])
def test_validity_shapes_flags_and_no_retrace(scene, random_q, mode):
    chex.clear_trace_counter()
    fn = chex.assert_max_traces(lambda q: sj.validity.validity(scene, q), n=1)
    f = jax.jit(fn) if mode == "jit" else fn
    q = jnp.asarray(random_q[:6].reshape(2, 3, 6), jnp.float32)
    v = f(q)
    for x in v:
        chex.assert_shape(x, (2, 3))
    chex.assert_tree_all_finite(v.clearance)
    if mode == "jit":
        f(q + 0.01)
    # Outside the limits is a flag here, not an error.
    out = sj.validity.validity(scene, np.array([0, 0, 0, 0, 2.9, 0.0]))
    assert not bool(out.within_limits) and not bool(out.valid)
    with pytest.raises(ValueError, match="q: contains"):
        sj.validity.validity(scene, np.array([np.nan] * 6))
