"""assets/ur5e_scene.xml against UR's published UR5e numbers (MuJoCo and numpy only).

Standard DH (UR's DH page): frame_i = frame_{i-1} @ Rz(q_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i),
frame 0 the robot base R (the DH base; UR's URDF base_link is Rz(pi) from it), frame 6 the
flange (tool0). Joint limits: +-360 deg on every joint (UR5e datasheet).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from squeeze_jax.testing import ur5e_dh_flange

XML = Path(__file__).resolve().parents[2] / "assets" / "ur5e_scene.xml"

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
LIMIT = 2 * np.pi  # +-360 deg


def _pose(pos, mat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(mat).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _local_site(m: mujoco.MjModel, name: str) -> np.ndarray:
    """Pose of a site in its body frame, from the compiled model."""
    s = m.site(name)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, s.quat)
    return _pose(s.pos, R)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(XML))


def test_fk_equals_standard_dh(model):
    m = model
    d = mujoco.MjData(m)
    flange, tool = m.site("flange"), m.site("tool_frame")
    assert flange.bodyid[0] == tool.bodyid[0] == m.body("wrist_3_link").id
    # Fixed flange -> tool transform, read from the model (both sites on the wrist_3 body).
    T_F_E = np.linalg.inv(_local_site(m, "flange")) @ _local_site(m, "tool_frame")
    rng = np.random.default_rng(20240)
    qs = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1], size=(200, 6))
    err_f = err_e = 0.0
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        T_dh = ur5e_dh_flange(q)
        T_f = _pose(d.site_xpos[flange.id], d.site_xmat[flange.id])
        T_e = _pose(d.site_xpos[tool.id], d.site_xmat[tool.id])
        err_f = max(err_f, np.abs(T_f - T_dh).max())
        err_e = max(err_e, np.abs(T_e - T_dh @ T_F_E).max())
    assert err_f < 1e-9, err_f
    assert err_e < 1e-9, err_e
    # The TCP is 0.15 m beyond the flange along the flange z.
    np.testing.assert_allclose(T_F_E[:3, 3], [0.0, 0.0, 0.15], atol=1e-12)


def test_joint_names_and_datasheet_limits(model):
    m = model
    assert m.njnt == 6 and m.nq == 6
    assert tuple(m.joint(i).name for i in range(m.njnt)) == JOINT_NAMES
    assert np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    assert np.all(m.jnt_limited == 1)
    np.testing.assert_array_equal(m.jnt_range[:, 0], -LIMIT)
    np.testing.assert_array_equal(m.jnt_range[:, 1], LIMIT)
    # DH layout: every joint about its body's local z, at the body origin, qpos0 = 0.
    np.testing.assert_array_equal(m.jnt_axis, np.tile([0.0, 0.0, 1.0], (6, 1)))
    np.testing.assert_array_equal(m.jnt_pos, np.zeros((6, 3)))
    np.testing.assert_array_equal(m.qpos0, np.zeros(6))


def test_arm_collision_geoms_are_capsules(model):
    m = model
    arm = [
        g
        for g in range(m.ngeom)
        if m.geom_bodyid[g] != 0 and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    assert len(arm) >= 7  # base, one or more per link, the gripper capsule
    for g in arm:
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE, m.geom(g).name
        assert m.geom_group[g] in (0, 3), m.geom(g).name  # 0 arm, 3 gripper capsule
    # Everything else on the robot (gripper boxes, plate) takes part in no collision.
    for name in ("gripper_base", "finger_left", "finger_right", "aruco_plate", "aruco_backing"):
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0, name
