"""Tests for squeeze_jax.perception.rgbd: ICP refinement of a gripper pose on depth.

Oracles: the scene's forward kinematics for the true pose of a rendered frame, numpy for
the noise statistics and for the geometry of the correction. One renderer and one nominal
pose are shared by the module (sample_initial compiles once, ~4 s).
"""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.perception import rgbd
from squeeze_jax.perception.render import Renderer, RenderError


@pytest.fixture(scope="module")
def scene():
    return sj.load_scene()


@pytest.fixture(scope="module")
def model(scene):
    return np.asarray(scene.points_E, np.float64), np.asarray(scene.normals_E, np.float64)


@pytest.fixture(scope="module")
def pose(scene):
    """The nominal pose: joint vector and the true T_C_E (from FK)."""
    s = jax.jit(lambda k: sj.sample_initial(scene, k, 1))(jax.random.PRNGKey(5))
    assert bool(s.ok[0])
    T = np.asarray(scene.T_C_R, np.float64) @ np.asarray(s.T_R_E[0], np.float64)
    return np.asarray(s.q[0], np.float64), T


@pytest.fixture(scope="module")
def frames(scene, pose):
    """Noise-free and noisy (paper: depth sigma 0.1 m) depth at the nominal pose."""
    try:
        r = Renderer(scene, marker=False)
    except RenderError as e:
        pytest.skip(f"no OpenGL backend: {e}")
    with r:
        clean = r.render(pose[0], None).depth
        noisy = r.render(pose[0], jax.random.PRNGKey(1)).depth
    return clean, noisy


def _perturb(T, centre_E, along_m=0.015, lateral_m=0.003, deg=4.0):
    """An RGB-estimator-like error: the centroid moved along its viewing ray and sideways,
    the pose rotated about the centroid."""
    c = T[:3, :3] @ centre_E + T[:3, 3]
    ray = c / np.linalg.norm(c)
    side = np.cross(ray, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    dR = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
    out = np.eye(4)
    out[:3, :3] = dR @ T[:3, :3]
    out[:3, 3] = dR @ (T[:3, 3] - c) + c + along_m * ray + lateral_m * side
    return out


def _errors(T, T_true, points_E):
    """ADD (m), rotation angle (deg) and the centroid's error along its viewing ray (m)."""
    add = np.mean(
        np.linalg.norm(points_E @ (T[:3, :3] - T_true[:3, :3]).T + T[:3, 3] - T_true[:3, 3], axis=1)
    )
    ang = np.degrees(Rotation.from_matrix(T[:3, :3].T @ T_true[:3, :3]).magnitude())
    c = points_E.mean(0)
    ct = T_true[:3, :3] @ c + T_true[:3, 3]
    along = abs((T[:3, :3] @ c + T[:3, 3] - ct) @ ct) / np.linalg.norm(ct)
    return add, ang, along


def test_noise_free_frame_pulls_the_start_to_the_truth(scene, model, pose, frames):
    P, N = model
    T_true = pose[1]
    T0 = _perturb(T_true, P.mean(0))
    res = rgbd.refine(frames[0], scene.K, T0, P, normals_E=N)
    assert res.valid, res.reason
    chex.assert_shape(res.T_C_E, (4, 4))
    assert res.dof == "6" and res.depth_sigma_m < 1e-3
    add0, ang0, _ = _errors(T0, T_true, P)
    add, ang, _ = _errors(res.T_C_E, T_true, P)
    assert add < 0.3 * add0 and add < 3e-3, (add0, add)
    assert ang < 0.3 * ang0 and ang < 1.0, (ang0, ang)
    assert res.n_points > 1000 and 0.5 < res.fitness <= 1.0 and res.rmse_m < 5e-3
    np.testing.assert_allclose(
        res.delta_t_m,
        np.linalg.norm((res.T_C_E[:3, :3] - T0[:3, :3]) @ P.mean(0) + res.T_C_E[:3, 3] - T0[:3, 3]),
    )


def test_noisy_frame_corrects_the_distance_along_the_ray(scene, model, pose, frames):
    """At the paper's 0.1 m the depth fixes the distance; the orientation is kept."""
    P, N = model
    T_true = pose[1]
    T0 = _perturb(T_true, P.mean(0))
    res = rgbd.refine(frames[1], scene.K, T0, P, normals_E=N)
    assert res.valid, res.reason
    assert res.dof == "ray"
    assert abs(res.depth_sigma_m - 0.1) < 0.015  # the renderer's noise (numpy oracle below)
    add0, _, along0 = _errors(T0, T_true, P)
    add, _, along = _errors(res.T_C_E, T_true, P)
    assert along < 0.4 * along0 and add < add0, (along0, along, add0, add)
    np.testing.assert_array_equal(res.T_C_E[:3, :3], T0[:3, :3])
    # The correction is a shift along the initial centroid's viewing ray.
    c0 = T0[:3, :3] @ P.mean(0) + T0[:3, 3]
    shift = res.T_C_E[:3, 3] - T0[:3, 3]
    np.testing.assert_allclose(np.cross(shift, c0 / np.linalg.norm(c0)), 0.0, atol=1e-9)


def test_estimate_depth_sigma_matches_numpy():
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:120, 0:160]
    plane = 0.8 + 1e-3 * u + 5e-4 * v  # tilted: second differences cancel it
    ok = np.ones(plane.shape, bool)
    for sigma in (0.005, 0.1):
        noise = rng.normal(0.0, sigma, plane.shape)
        est = rgbd.estimate_depth_sigma(plane + noise, ok)
        assert abs(est / np.std(noise) - 1.0) < 0.05, (sigma, est)
    assert rgbd.estimate_depth_sigma(plane, ok) < 1e-9
    assert np.isnan(rgbd.estimate_depth_sigma(plane, np.zeros_like(ok)))


def test_gripper_absent_is_invalid_with_a_reason(scene, model, pose):
    P, N = model
    T0 = _perturb(pose[1], P.mean(0))
    far = np.full((480, 640), 10.0, np.float32)
    res = rgbd.refine(far, scene.K, T0, P, normals_E=N)
    assert not res.valid and "too few depth points" in res.reason
    assert res.n_points == 0
    np.testing.assert_array_equal(res.T_C_E, T0)
    nan = np.full((480, 640), np.nan, np.float32)
    assert "too few" in rgbd.refine(nan, scene.K, T0, P, normals_E=N).reason


def test_correction_beyond_the_bound_is_invalid(scene, model, pose, frames):
    P, N = model
    T0 = _perturb(pose[1], P.mean(0))
    res = rgbd.refine(frames[0], scene.K, T0, P, normals_E=N, max_correction_m=1e-4)
    assert not res.valid and "beyond the bound" in res.reason
    np.testing.assert_array_equal(res.T_C_E, T0)
    assert res.delta_t_m > 1e-4  # the rejected correction is still reported


def test_no_convergence_is_invalid(scene, model, pose, frames):
    P, N = model
    T0 = _perturb(pose[1], P.mean(0))
    res = rgbd.refine(frames[1], scene.K, T0, P, normals_E=N, max_iterations=1)
    assert not res.valid and "did not converge" in res.reason
    np.testing.assert_array_equal(res.T_C_E, T0)


def test_missing_pixels_and_estimated_normals(scene, model, pose, frames):
    """NaN depth is missing data, not an error; without normals_E the model's normals are
    estimated (small_gicp) and the refinement still works at this pose."""
    P, N = model
    T_true = pose[1]
    T0 = _perturb(T_true, P.mean(0))
    holes = frames[0].copy()
    holes[np.random.default_rng(0).random(holes.shape) < 0.3] = np.nan
    for depth, normals in ((holes, N), (frames[0], None)):
        res = rgbd.refine(depth, scene.K, T0, P, normals_E=normals)
        assert res.valid, res.reason
        add, ang, _ = _errors(res.T_C_E, T_true, P)
        assert add < 3e-3 and ang < 1.0, (add, ang)


def test_depends_only_on_its_inputs(scene, model, pose, frames):
    P, N = model
    T0 = _perturb(pose[1], P.mean(0))
    depth = frames[1].copy()
    args = (depth, np.asarray(scene.K), T0.copy(), P.copy())
    a = rgbd.refine(*args, normals_E=N)
    b = rgbd.refine(*args, normals_E=N)
    np.testing.assert_array_equal(a.T_C_E, b.T_C_E)
    assert a[1:] == b[1:]
    np.testing.assert_array_equal(depth, frames[1])  # inputs are not written to
    np.testing.assert_array_equal(args[2], T0)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(depth=np.zeros((480,), np.float32)), "^depth"),
        (dict(depth=np.zeros((480, 640), np.uint16)), "^depth"),
        (dict(K=np.full((3, 3), np.nan)), "^K"),
        (dict(K=np.eye(4)), "^K"),
        (dict(K=np.diag([600.0, -600.0, 1.0])), "^K"),
        (dict(T_C_E_init=np.diag([1.1, 1.0, 1.0, 1.0])), "^T_C_E_init"),
        (dict(T_C_E_init=np.eye(3)), "^T_C_E_init"),
        (dict(T_C_E_init=np.full((4, 4), np.nan)), "^T_C_E_init"),
        (dict(points_E=np.zeros((10, 2))), "^points_E"),
        (dict(points_E=np.full((10, 3), np.inf)), "^points_E"),
        (dict(normals_E=np.zeros((3, 3))), "^normals_E"),
        (dict(method="NDT"), "^method"),
        (dict(direction="sideways"), "^direction"),
        (dict(dof="xyz"), "^dof"),
        (dict(stages_m=(0.02, -0.01)), "^stages_m"),
        (dict(stages_m=()), "^stages_m"),
        (dict(smooth_px=-1.0), "^smooth_px"),
        (dict(median_ksize=7), "^median_ksize"),
        (dict(min_points=True), "^min_points"),
        (dict(depth_sigma_m=float("nan")), "^depth_sigma_m"),
        (dict(max_correction_m=0.0), "^max_correction_m"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(scene, model, pose, change, match):
    P, N = model
    kw = dict(
        depth=np.ones((480, 640), np.float32),
        K=np.asarray(scene.K),
        T_C_E_init=pose[1],
        points_E=P,
        normals_E=N,
    )
    kw.update(change)
    with pytest.raises(ValueError, match=match):
        rgbd.refine(kw.pop("depth"), kw.pop("K"), kw.pop("T_C_E_init"), kw.pop("points_E"), **kw)
