"""The MJCF and its compiled Scene against the published Gen3 Lite numbers."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

import squeeze_jax as sj
from squeeze_jax.robot.scene import default_scene_path, import_mjx

# Reference: kortex_description gen3_lite (joint limits, FK check values at q = 0).
LIMITS = [2.68, 2.61, 2.61, 2.60, 2.53, 2.60]
ORIGINS_Q0 = {
    "shoulder_link": (0, 0, 0.12825),
    "arm_link": (0, -0.03, 0.24325),
    "forearm_link": (0, -0.03, 0.52325),
    "lower_wrist_link": (0, -0.01, 0.66325),
    "upper_wrist_link": (0.0285, -0.01, 0.76825),
    "end_effector_link": (0.057, -0.01, 0.87325),
}


def test_mjcf_loads_in_mujoco_and_mjx():
    m = mujoco.MjModel.from_xml_path(str(default_scene_path()))
    mx = import_mjx().put_model(m)
    assert m.nq == 6 and mx.nq == 6
    names = [m.joint(i).name for i in range(m.njnt)]
    assert names == [f"joint_{i}" for i in range(1, 7)]
    np.testing.assert_allclose(m.jnt_range[:, 1], LIMITS)
    np.testing.assert_allclose(m.jnt_range[:, 0], -np.array(LIMITS))
    assert m.site("tool_frame").id >= 0 and m.camera("realsense").id >= 0
    assert m.geom("aruco_plate").size[:2].tolist() == [0.1, 0.1]  # 20 cm plate


def test_reference_check_values(scene):
    m = scene.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for body, xyz in ORIGINS_Q0.items():
        np.testing.assert_allclose(d.body(body).xpos, xyz, atol=1e-4)
    np.testing.assert_allclose(
        np.asarray(sj.fk(scene, np.zeros(6)))[:3, 3], (0.057, -0.01, 1.00325), atol=1e-5
    )
    home = np.asarray(sj.fk(scene, np.asarray(sj.Q_HOME)))
    np.testing.assert_allclose(home[:3, 3], (0.439, 0.194, 0.449), atol=1.5e-3)


def test_camera_extrinsic_matches_the_authors_placement(scene):
    # Gazebo link at (0.3, -1.0, 0.2), rpy (0, 0, pi/2); optical = link * rpy(-pi/2, 0, -pi/2).
    T_R_link = np.eye(4)
    T_R_link[:3, :3] = Rot.from_euler("xyz", [0, 0, np.pi / 2]).as_matrix()
    T_R_link[:3, 3] = (0.3, -1.0, 0.2)
    T_link_C = np.eye(4)
    T_link_C[:3, :3] = Rot.from_euler("xyz", [-np.pi / 2, 0, -np.pi / 2]).as_matrix()
    np.testing.assert_allclose(np.asarray(scene.T_R_C), T_R_link @ T_link_C, atol=1e-6)
    # Optical frame quaternion (w, x, y, z) = (0.5, -0.5, 0.5, -0.5) relative to the link.
    q = Rot.from_matrix(T_link_C[:3, :3]).as_quat()  # x, y, z, w
    np.testing.assert_allclose(np.abs([q[3], *q[:3]]), [0.5] * 4, atol=1e-12)
    K = np.asarray(scene.K)
    np.testing.assert_allclose(
        [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [614.0474, 614.0447, 320.4499, 244.8173], atol=1e-3
    )
    assert scene.image_size == (640, 480)


def test_model_points_lie_on_the_gripper_surface_and_are_seeded(scene):
    pts = np.asarray(scene.points_E)
    assert pts.shape == (500, 3) and np.all(np.isfinite(pts))
    m = scene.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    T_W_E = np.eye(4)
    T_W_E[:3, :3] = d.site("tool_frame").xmat.reshape(3, 3)
    T_W_E[:3, 3] = d.site("tool_frame").xpos
    p_W = pts @ T_W_E[:3, :3].T + T_W_E[:3, 3]
    # Distance of each point to the nearest gripper box surface (MuJoCo geom frames).
    dist = np.full(len(pts), np.inf)
    for name in ("gripper_base", "finger_left", "finger_right"):
        g = m.geom(name).id
        local = (p_W - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
        h = m.geom_size[g]
        outside = np.maximum(np.abs(local) - h, 0)
        inside = np.all(np.abs(local) <= h + 1e-7, axis=1)
        face = np.where(inside, np.min(h - np.abs(local), axis=1), np.linalg.norm(outside, axis=1))
        dist = np.minimum(dist, face)
    assert dist.max() < 1e-6
    n = np.asarray(scene.normals_E)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    # Each normal is one of the box axes (+-x, +-y or +-z of E).
    assert np.all(np.isclose(np.abs(n), 1.0, atol=1e-6).sum(axis=1) == 1)
    again = sj.load_scene(points_seed=0)
    other = sj.load_scene(points_seed=1, n_points=100)
    np.testing.assert_array_equal(np.asarray(again.points_E), pts)
    assert other.points_E.shape == (100, 3)
    assert not np.allclose(np.asarray(other.points_E), pts[:100])


def test_load_scene_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="path"):
        sj.load_scene(tmp_path / "missing.xml")
    with pytest.raises(ValueError, match="n_points"):
        sj.load_scene(n_points=0)
    with pytest.raises(ValueError, match="site"):
        sj.load_scene(site="nope")
