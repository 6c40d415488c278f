"""Tests for squeeze_jax.calibration.planning: which poses to visit for a calibration.

Oracles: MuJoCo C (``mj_forward`` contacts for collisions, ``mj_kinematics`` through
``sj.fk``'s own tests), ``cv2.projectPoints`` (the target in view; a finite-difference
Jacobian of the projected corners for each image's information block), numpy (the
covariance of the summed blocks) and brute force (the visiting order on a small set).

One candidate set (``N_CAND``) is compiled once for the module; the plans reuse it.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.calibration.planning import (
    PlanError,
    default_target,
    draw_candidates,
    greedy,
    information,
    order,
    plan_poses,
)
from squeeze_jax.calibration.planning import files as plan_files
from squeeze_jax.calibration.planning.prediction import camera_cov64 as _camera_cov64
from squeeze_jax.deployment.poses import check_starts

N_CAND = 512
N_POSES = 8


@pytest.fixture(scope="module")
def cell():
    return sj.load_cell("gen3_lite")


@pytest.fixture(scope="module")
def plan(cell):
    return plan_poses(cell, N_POSES, key=jax.random.PRNGKey(7), n_candidates=N_CAND)


def _project_cv(T_C_A, points_A, K):
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(T_C_A[:3, :3]))
    uv, _ = cv2.projectPoints(points_A, rvec, T_C_A[:3, 3], K, np.zeros(5))
    return uv.reshape(-1, 2)


def _pixels_cv(theta, T_R_C, T_E_A, T_R_E, points_A, K):
    """The refinement's model through OpenCV: camera t + dt, R exp(w); target likewise."""
    Rc = T_R_C[:3, :3] @ Rotation.from_rotvec(theta[3:6]).as_matrix()
    tc = T_R_C[:3, 3] + theta[0:3]
    Ra = T_E_A[:3, :3] @ Rotation.from_rotvec(theta[9:12]).as_matrix()
    ta = T_E_A[:3, 3] + theta[6:9]
    T_R_Cn, T_E_An = np.eye(4), np.eye(4)
    T_R_Cn[:3, :3], T_R_Cn[:3, 3] = Rc, tc
    T_E_An[:3, :3], T_E_An[:3, 3] = Ra, ta
    return _project_cv(np.linalg.inv(T_R_Cn) @ T_R_E @ T_E_An, points_A, K).reshape(-1)


def test_information_block_equals_opencv_finite_differences(cell, plan):
    scene = cell.scene
    T_E_A, pts = default_target(scene)
    K = np.asarray(scene.K, float)
    T_R_C = np.asarray(scene.T_R_C, float)
    T_R_E = plan.T_R_E[:3]
    A = information.image_information_unchecked(
        jnp.asarray(T_R_C, jnp.float32),
        jnp.asarray(K, jnp.float32),
        jnp.asarray(T_R_E, jnp.float32),
        jnp.asarray(T_E_A, jnp.float32),
        jnp.asarray(pts, jnp.float32),
        jnp.ones(3, jnp.float32),
    )
    assert A.shape == (3, 12, 12) and A.dtype == jnp.float32
    h = 1e-6
    for k in range(3):
        J = np.zeros((8, 12))
        for i in range(12):
            e = np.zeros(12)
            e[i] = h
            J[:, i] = (
                _pixels_cv(e, T_R_C, T_E_A, T_R_E[k], pts, K)
                - _pixels_cv(-e, T_R_C, T_E_A, T_R_E[k], pts, K)
            ) / (2 * h)
        ref = J.T @ J
        scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
        np.testing.assert_allclose(np.asarray(A[k]) / scale, ref / scale, atol=2e-4)


def test_plan_is_reachable_collision_free_and_in_view_by_mujoco_and_opencv(cell, plan):
    scene = cell.scene
    m = scene.mj_model
    d = mujoco.MjData(m)
    T_E_A, pts = default_target(scene)
    K = np.asarray(scene.K, float)
    W, H = scene.image_size
    assert plan.T_R_E.shape == (N_POSES, 4, 4) and plan.q.shape == (N_POSES, scene.n_joints)
    lo, hi = np.asarray(scene.q_low), np.asarray(scene.q_high)
    for k in range(N_POSES):
        q = plan.q[k]
        assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
        # MuJoCo C: the configuration is collision-free and reaches the planned pose.
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        assert d.ncon == 0, f"pose {k}: MuJoCo reports {d.ncon} contacts"
        T = np.asarray(sj.fk(scene, jnp.asarray(q, jnp.float32)), float)
        np.testing.assert_allclose(T, plan.T_R_E[k], atol=2e-5)
        # The commanded pose6 is reached within IK's tolerances.
        T_cmd = np.eye(4)
        T_cmd[:3, :3] = Rotation.from_euler("xyz", plan.pose6[k, 3:]).as_matrix()
        T_cmd[:3, 3] = plan.pose6[k, :3]
        assert np.linalg.norm(T[:3, 3] - T_cmd[:3, 3]) < 2e-4
        # OpenCV: the marker's corners inside the image, its face turned to the camera.
        T_C_A = np.asarray(scene.T_C_R, float) @ T @ T_E_A
        uv = _project_cv(T_C_A, pts, K)
        assert np.all((uv >= 10) & (uv <= np.array([W, H]) - 11)), uv
        to_cam = -T_C_A[:3, 3] / np.linalg.norm(T_C_A[:3, 3])
        assert T_C_A[:3, 2] @ to_cam >= np.cos(np.radians(60)) - 1e-6
    assert plan.candidates["drawn"] == N_CAND
    assert 0 < plan.candidates["valid"] <= plan.candidates["target_visible"]


def test_predicted_covariance_is_the_inverse_of_the_summed_information(cell, plan):
    """The plan's covariance, recomputed from the OpenCV-checked blocks in float64."""
    scene = cell.scene
    T_E_A, pts = default_target(scene)
    A = np.asarray(
        information.image_information_unchecked(
            scene.T_R_C,
            scene.K,
            jnp.asarray(plan.T_R_E, jnp.float32),
            jnp.asarray(T_E_A, jnp.float32),
            jnp.asarray(pts, jnp.float32),
            jnp.full(N_POSES, plan.sigma_px**-2, jnp.float32),
        ),
        float,
    )
    H = np.diag(np.ones(12)) + A.sum(0)  # the default prior: 1 m, 1 rad
    cov = np.linalg.inv(H)[:6, :6]
    np.testing.assert_allclose(plan.cov, cov, rtol=2e-3, atol=1e-12)
    np.testing.assert_allclose(plan.half_width_95, 1.959964 * np.sqrt(np.diag(cov)), rtol=2e-3)
    assert plan.position_rms_m == pytest.approx(np.sqrt(np.trace(cov[:3, :3])), rel=2e-3)
    # E|e| of a 3-D Gaussian lies between sqrt(2/pi)*rms (one axis) and rms.
    assert np.sqrt(2 / np.pi) * plan.position_rms_m < plan.position_mean_m < plan.position_rms_m


def test_the_plan_beats_random_sets_of_the_same_candidates(cell, plan):
    """The chosen set's criterion against 200 random sets of as many valid candidates;
    the greedy's criterion falls at each step and the exchange passes only lower it."""
    scene = cell.scene
    T_E_A, pts = default_target(scene)
    cand = draw_candidates(scene, jax.random.PRNGKey(7), N_CAND, cell.data_ranges)
    valid = np.flatnonzero(np.asarray(cand.valid))
    A = np.asarray(
        information.image_information_unchecked(
            scene.T_R_C,
            scene.K,
            cand.T_R_E,
            jnp.asarray(T_E_A, jnp.float32),
            jnp.asarray(pts, jnp.float32),
            jnp.full(N_CAND, plan.sigma_px**-2, jnp.float32),
        ),
        float,
    )
    rng = np.random.default_rng(0)
    logdets = []
    for _ in range(200):
        idx = rng.choice(valid, N_POSES, replace=False)
        logdets.append(np.linalg.slogdet(_camera_cov64(np.eye(12) + A[idx].sum(0)))[1])
    ours = np.linalg.slogdet(plan.cov)[1]
    assert ours < min(logdets)
    assert np.all(np.diff(plan.greedy_score) < 0)
    assert plan.score <= plan.greedy_score[-1] + 1e-3


@pytest.mark.parametrize("use_jit", [True, False])
def test_select_unchecked_on_hand_made_blocks(use_jit):
    """Diagonal 'images': with a diagonal normal matrix the camera block of its inverse
    sees only the camera's six entries, so the pair to take is the two images that
    inform the camera (not the one that informs only the target, nor the invalid one)."""
    eye = np.eye(12)
    A = np.stack(
        [
            np.diag(np.r_[np.full(6, 100.0), np.zeros(6)]),
            np.diag(np.r_[np.zeros(6), np.full(6, 100.0)]),
            np.diag(np.r_[np.full(6, 10.0), np.zeros(6)]),
            np.diag(np.full(12, 1000.0)),  # the best, but not valid
        ]
    ).astype(np.float32)
    valid = np.array([True, True, True, False])
    f = greedy.select_unchecked
    if use_jit:
        f = jax.jit(f, static_argnames=("n", "criterion", "rounds"))
    sel = f(jnp.asarray(A), jnp.asarray(valid), jnp.asarray(eye, jnp.float32), n=2)
    assert sorted(np.asarray(sel.index).tolist()) == [0, 2]
    # The camera block of (I + A0 + A2)^-1: 1/111 on each of its six axes.
    assert float(sel.score) == pytest.approx(6 * np.log(1 / 111.0), rel=1e-4)


def test_visiting_order_is_a_short_permutation():
    rng = np.random.default_rng(3)
    q = rng.uniform(-2, 2, (7, 6))
    start = np.zeros(6)
    o = order.visiting_order(q, start)
    assert sorted(o.tolist()) == list(range(7))
    best = min(order.path_length(q[list(p)], start) for p in itertools.permutations(range(7)))
    got = order.path_length(q[o], start)
    assert got <= order.path_length(q, start) + 1e-12
    assert got <= 1.25 * best  # 2-opt from the nearest neighbour: within 25 % here
    assert order.visiting_order(q[:1], start).tolist() == [0]


def test_plan_files_round_trip_and_deploy_takes_a_plan(cell, plan, tmp_path):
    paths = plan_files.write_plan(plan, tmp_path / "p", scene=cell.scene)
    assert {p.name for p in paths.values()} == {"plan.json", "plan.yaml", "preview.png"}
    for name, tol in (("plan.json", 1e-12), ("plan.yaml", 1e-6)):  # yaml: via a quaternion
        d = plan_files.read_plan(tmp_path / "p" / name)
        np.testing.assert_allclose(d["T_R_E"], plan.T_R_E, atol=tol)
        np.testing.assert_allclose(d["q"], plan.q, atol=1e-12)
    np.testing.assert_allclose(check_starts(plan), plan.T_R_E)
    np.testing.assert_allclose(check_starts(tmp_path / "p"), plan.T_R_E, atol=1e-12)
    with pytest.raises(ValueError, match="not a calibration plan"):
        check_starts(tmp_path / "nothing")


def test_bad_input_names_the_cause(cell):
    key = jax.random.PRNGKey(7)
    with pytest.raises(PlanError, match="at least 3 poses"):
        plan_poses(cell, 2, key=key, n_candidates=N_CAND)
    with pytest.raises(PlanError, match=r"poses asked but only \d+ candidates are valid"):
        plan_poses(cell, 600, key=key, n_candidates=N_CAND)
    with pytest.raises(PlanError, match="beyond 90"):
        plan_poses(cell, 5, key=key, n_candidates=N_CAND, max_view_angle=80.0)
    # The camera turned 90° away (about the base's z axis, around its own position).
    scene = cell.scene
    T_R_C = np.asarray(scene.T_R_C, float)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    T_R_C2 = T_R_C.copy()
    T_R_C2[:3, :3] = turn[:3, :3] @ T_R_C[:3, :3]
    away = scene.replace(T_C_R=jnp.asarray(np.linalg.inv(T_R_C2), jnp.float32))
    with pytest.raises(PlanError, match="the camera sees too little of the box"):
        plan_poses(away, 5, key=key, n_candidates=N_CAND, ranges=cell.data_ranges)
    with pytest.raises(PlanError, match="a Scene has no data box"):
        plan_poses(scene, 5, key=key, n_candidates=N_CAND)


def test_calibrate_py_plan_writes_the_plan(tmp_path, capsys):
    from squeeze_jax.cli.calibrate import main

    out = tmp_path / "plan"
    rc = main(
        [
            "plan",
            "--cell",
            "gen3_lite",
            "--poses",
            "5",
            "--candidates",
            str(N_CAND),
            "--out",
            str(out),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    assert (out / "plan.yaml").is_file() and (out / "preview.png").is_file()
    assert "predicted 95 % error bar" in text
    d = plan_files.read_plan(out)
    assert d["n_poses"] == 5 and len(d["poses"]) == 5
    rc = main(
        [
            "plan",
            "--cell",
            "gen3_lite",
            "--poses",
            "900",
            "--candidates",
            str(N_CAND),
            "--out",
            str(out),
        ]
    )
    assert rc == 2
    assert "candidates are valid" in capsys.readouterr().err


def test_a_distilled_surrogate_weighs_the_poses(cell):
    """With the shipped marker surrogate as the error model, every pose's information is
    divided by its predicted error squared: the plan's error bar changes, and the
    per-candidate weights are not all alike (they would be for a constant model)."""
    from squeeze_jax.calibration.planning import surrogate_error_model

    folder = str(Path(__file__).resolve().parents[2] / "models" / "distilled" / "marker")
    scale = surrogate_error_model(folder)
    cand = draw_candidates(cell.scene, jax.random.PRNGKey(7), N_CAND, cell.data_ranges)
    s = np.asarray(scale(jnp.asarray(cand.T_R_E), jnp.asarray(cand.q), cell.scene.T_C_R))
    s = s[cand.valid]
    assert np.all(np.isfinite(s)) and np.all(s > 0)
    assert s.std() / np.median(s) > 0.05
    key = jax.random.PRNGKey(7)
    plain = plan_poses(cell, N_POSES, key=key, n_candidates=N_CAND)
    weighted = plan_poses(cell, N_POSES, key=key, n_candidates=N_CAND, error_model=folder)
    assert weighted.settings["error_model"] == folder
    assert not np.allclose(weighted.cov, plain.cov)
