"""Cells from YAML (squeeze_jax.robot.cell), any serial hinge chain, and the MJX backend.

Oracles: MuJoCo C (``mj_kinematics``, ``mj_jacSite``, ``mj_forward`` contacts,
``mj_geomDistance``), the UR5e's published DH parameters, OpenCV's ArUco detector on
rendered frames, and the compiled chain against ``mjx.kinematics``.
"""

from __future__ import annotations

from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import yaml

import squeeze_jax as sj
from squeeze_jax.robot import kinematics, validity
from squeeze_jax.robot.cell import CellError, cell_from_dict, load_cell, shipped_cells
from squeeze_jax.robot.sampling import PAPER_RANGES, sample_pose6
from squeeze_jax.testing import mujoco_fk, ur5e_dh_flange

ROOT = Path(__file__).resolve().parents[2]
CELLS = shipped_cells()

# A 7-joint arm (Kinova Gen3-like alternating axes) with a joint off its body's origin,
# a non-zero qpos0 (``ref``) and every supported collision geom type.
SEVEN_DOF = """
<mujoco model="seven">
  <compiler angle="radian" autolimits="true"/>
  <default><geom contype="1" conaffinity="1"/></default>
  <asset><texture name="aruco" type="2d" builtin="flat" rgb1="1 1 1" width="64" height="64"/>
    <material name="aruco" texture="aruco"/></asset>
  <worldbody>
    <geom name="table" type="plane" size="2 2 0.01"/>
    <camera name="cam" pos="0.4 -1.2 0.4" xyaxes="1 0 0 0 0.2 1" resolution="640 480"
            focalpixel="600 600" principalpixel="0 0" sensorsize="0.0064 0.0048"/>
    <body name="base" pos="0.05 0.02 0.0" euler="0 0 0.1">
      <geom name="g0" type="cylinder" fromto="0 0 0.02 0 0 0.12" size="0.05"/>
      <body name="l1" pos="0 0 0.156">
        <joint name="a1" axis="0 0 1" range="-3 3"/>
        <geom name="g1" type="capsule" fromto="0 0 0.03 0 0 0.12" size="0.045"/>
        <body name="l2" pos="0 0.005 0.128" euler="1.5708 0 0">
          <joint name="a2" axis="0 0 1" range="-2.2 2.2"/>
          <geom name="g2" type="capsule" fromto="0 0.03 0 0 0.2 0" size="0.045"/>
          <body name="l3" pos="0 0.21 0" euler="-1.5708 0 0">
            <joint name="a3" axis="0 0 1" pos="0 0 0.05" range="-3 3"/>
            <geom name="g3" type="box" pos="0 0 0.1" size="0.03 0.035 0.06"/>
            <body name="l4" pos="0 0.006 0.21" euler="1.5708 0 0">
              <joint name="a4" axis="0 0 1" range="-2.5 2.5"/>
              <geom name="g4" type="capsule" fromto="0 0.03 0 0 0.18 0" size="0.04"/>
              <body name="l5" pos="0 0.21 0" euler="-1.5708 0 0">
                <joint name="a5" axis="0 0 1" ref="0.3" range="-2.7 3.3"/>
                <geom name="g5" type="sphere" pos="0 0 0.05" size="0.04"/>
                <body name="l6" pos="0 0 0.105" euler="1.5708 0 0">
                  <joint name="a6" axis="0 0 1" range="-2.1 2.1"/>
                  <geom name="g6" type="capsule" fromto="0 0.02 0 0 0.08 0" size="0.035"/>
                  <body name="l7" pos="0 0.105 0" euler="-1.5708 0 0">
                    <joint name="a7" axis="0 0 1" range="-3 3"/>
                    <geom name="grip" type="box" pos="0 0 0.04" size="0.03 0.04 0.04"
                          contype="0" conaffinity="0" group="1"/>
                    <site name="tool_frame" pos="0 0 0.1"/>
                    <body name="plate" pos="0 0 0.1">
                      <geom name="plate" type="box" pos="0 -0.05 0" size="0.08 0.08 0.001"
                            euler="-1.5708 0 0" material="aruco" contype="0" conaffinity="0"
                            group="4"/>
                      <site name="marker" pos="0 -0.05 0" euler="-1.5708 0 0"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def seven(tmp_path_factory):
    path = tmp_path_factory.mktemp("seven") / "seven.xml"
    path.write_text(SEVEN_DOF)
    return path, sj.load_scene(path, site="tool_frame", camera="cam")


@pytest.fixture(scope="module")
def cells():
    return {name: load_cell(p) for name, p in CELLS.items()}


def _mj_site(m, d, name):
    T = np.eye(4)
    T[:3, :3] = d.site(name).xmat.reshape(3, 3)
    T[:3, 3] = d.site(name).xpos
    return T


def _base_T(m, scene):
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    b = scene.chain_bodies[0]
    T = np.eye(4)
    if b:
        T[:3, :3] = d.xmat[b].reshape(3, 3)
        T[:3, 3] = d.xpos[b]
    return T


# --------------------------------------------------------------------------- shipped cells


def test_shipped_cells_are_listed():
    assert {"gen3_lite", "ur5e"} <= set(CELLS)


def test_gen3_cell_is_the_shipped_scene_bit_for_bit(cells, scene):
    c = cells["gen3_lite"]
    for f in (
        "T_parent",
        "joint_axis",
        "T_6_E",
        "T_6_M",
        "q_low",
        "q_high",
        "q_home",
        "capsule_a",
        "capsule_b",
        "capsule_radius",
        "capsule_frame",
        "capsule_pairs",
        "plane_capsules",
        "plane_normal_R",
        "plane_offset",
        "T_C_R",
        "K",
        "points_E",
        "normals_E",
        "keypoints_E",
    ):
        np.testing.assert_array_equal(np.asarray(getattr(c.scene, f)), getattr(scene, f), f)
    assert c.ranges == PAPER_RANGES
    assert c.scene.joint_names == sj.JOINT_NAMES and c.scene.marker_side == 0.2


@pytest.mark.parametrize("name", sorted(CELLS))
def test_cell_fk_equals_mujoco_c_and_mjx(cells, name):
    sc = cells[name].scene
    rng = np.random.default_rng(5)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (200, sc.n_joints))
    T_W_R = _base_T(sc.mj_model, sc)
    ref = np.linalg.inv(T_W_R) @ mujoco_fk(sc.mj_model, q)
    ours = np.asarray(jax.jit(lambda q: sj.fk(sc, q))(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    mjx_sc = kinematics.with_backend(sc, "mjx")
    via_mjx = np.asarray(jax.jit(lambda q: sj.fk(mjx_sc, q))(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(via_mjx, ours, atol=1e-5)
    J = np.asarray(jax.jit(lambda q: sj.jacobian(sc, q))(jnp.asarray(q[:20], jnp.float32)))
    J_mjx = np.asarray(jax.jit(lambda q: sj.jacobian(mjx_sc, q))(jnp.asarray(q[:20], jnp.float32)))
    np.testing.assert_allclose(J_mjx, J, atol=1e-5)


def test_ur5e_fk_equals_its_dh_formula(cells):
    """sj.fk of the UR5e cell against UR's published standard DH parameters."""
    sc = cells["ur5e"].scene
    m = sc.mj_model
    dd = mujoco.MjData(m)
    mujoco.mj_kinematics(m, dd)
    T_flange_E = np.linalg.inv(ur5e_dh_flange(np.zeros(6))) @ _mj_site(m, dd, "tool_frame")
    rng = np.random.default_rng(11)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (200, 6))
    ref = np.array([ur5e_dh_flange(qq) @ T_flange_E for qq in q])
    ours = np.asarray(jax.jit(lambda q: sj.fk(sc, q))(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    assert sc.joint_names[0] == "shoulder_pan_joint"
    np.testing.assert_allclose(np.asarray(sc.q_high), 2 * np.pi, rtol=1e-6)


@pytest.mark.parametrize("name", sorted(CELLS))
def test_ik_reaches_99_percent_of_each_cells_episode_box(cells, name):
    c = cells[name]
    sc = c.scene
    T = sj.se3.from_pose6(sample_pose6(jax.random.PRNGKey(21), (500,), c.ranges))
    res = jax.jit(lambda T: sj.ik(sc, sc.q_home, T, full_output=True))(T)
    chex.assert_shape(res.q, (500, sc.n_joints))
    assert float(jnp.mean(res.ok)) >= 0.99, float(jnp.mean(res.ok))
    reached = np.asarray(sj.fk(sc, res.q))[np.asarray(res.ok)]
    err = np.linalg.norm(reached[:, :3, 3] - np.asarray(T)[np.asarray(res.ok)][:, :3, 3], axis=-1)
    assert err.max() < 1e-4


@pytest.mark.parametrize("name", sorted(CELLS))
def test_collision_flags_equal_mujoco_contacts_on_1000_configurations(cells, name):
    sc = cells[name].scene
    assert sc.fitted_geoms == ()  # shipped cells use exact shapes only
    rng = np.random.default_rng(3)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (1000, sc.n_joints))
    v = jax.jit(lambda q: validity.validity(sc, q))(jnp.asarray(q, jnp.float32))
    m, d = sc.mj_model, mujoco.MjData(sc.mj_model)
    contact = np.zeros(len(q), bool)
    for b, qq in enumerate(q):
        d.qpos[:] = qq
        mujoco.mj_forward(m, d)
        contact[b] = d.ncon > 0
    clear = np.abs(np.asarray(v.clearance)) > 1e-5
    assert 0.05 < contact.mean() < 0.95  # both outcomes occur
    np.testing.assert_array_equal(~np.asarray(v.collision_free)[clear], contact[clear])


# --------------------------------------------------------------------------- any chain


def test_seven_joint_chain_with_offsets_and_ref_equals_mujoco_c(seven):
    path, sc = seven
    assert sc.n_joints == 7 and sc.joint_names == tuple(f"a{i}" for i in range(1, 8))
    m = sc.mj_model
    assert m.qpos0[4] == pytest.approx(0.3) and np.linalg.norm(m.jnt_pos[2]) > 0
    rng = np.random.default_rng(2)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (300, 7))
    T_R_W = np.linalg.inv(_base_T(m, sc))
    ref = T_R_W @ mujoco_fk(m, q)
    for jit in (False, True):
        f = jax.jit(lambda q: sj.fk(sc, q)) if jit else (lambda q: sj.fk(sc, q))
        ours = np.asarray(f(jnp.asarray(q, jnp.float32)))
        chex.assert_shape(ours, (300, 4, 4))
        np.testing.assert_allclose(ours, ref, atol=1e-5)
    # The Jacobian against mj_jacSite (rotated into R), and IK on 7 joints.
    d = mujoco.MjData(m)
    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    J = np.asarray(sj.jacobian(sc, jnp.asarray(q[:10], jnp.float32)))
    for i in range(10):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, m.site("tool_frame").id)
        np.testing.assert_allclose(
            J[i], np.vstack([T_R_W[:3, :3] @ jp, T_R_W[:3, :3] @ jr]), atol=1e-5
        )
    target = sj.fk(sc, jnp.asarray(q[:50] * 0.2, jnp.float32))
    res = sj.ik(sc, jnp.zeros(7), target, iters=60, full_output=True)
    assert float(jnp.mean(res.ok)) > 0.9


def test_fitted_geoms_contain_their_shapes(seven):
    """Cylinders and boxes become capsules that contain them: never a missed contact."""
    path, sc = seven
    assert set(sc.fitted_geoms) == {"g0", "g3"}
    m, d = sc.mj_model, mujoco.MjData(sc.mj_model)
    rng = np.random.default_rng(8)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (200, 7))
    d_cc, d_cp = (np.asarray(x) for x in validity.pair_distances(sc, jnp.asarray(q, jnp.float32)))
    gid = [m.geom(n).id for n in sc.capsule_names]
    fitted = {m.geom(n).id for n in sc.fitted_geoms}
    fromto = np.zeros(6)
    checked = 0
    for b in range(len(q)):
        d.qpos[:] = q[b]
        mujoco.mj_kinematics(m, d)
        for p, (i, j) in enumerate(np.asarray(sc.capsule_pairs)):
            ref = mujoco.mj_geomDistance(m, d, gid[i], gid[j], 10.0, fromto)
            if gid[i] in fitted or gid[j] in fitted:
                assert d_cc[b, p] <= ref + 1e-5
                checked += 1
            else:
                assert abs(d_cc[b, p] - ref) < 2e-5
    assert checked > 0


def _rail_variant() -> str:
    """SEVEN_DOF on a linear rail (a slide joint under the base), with a second hinge in
    the body of a6: 9 joints, two kinds, one body with two joints."""
    xml = SEVEN_DOF.replace(
        '<body name="base" pos="0.05 0.02 0.0" euler="0 0 0.1">',
        '<body name="carriage" pos="0.05 0.02 0.0"><joint name="rail" type="slide" '
        'axis="1 0.2 0" range="-0.3 0.4" ref="0.05"/>'
        '<body name="base" pos="0 0 0.0" euler="0 0 0.1">',
    )
    xml = xml.replace(
        '<joint name="a6" axis="0 0 1" range="-2.1 2.1"/>',
        '<joint name="a6" axis="0 0 1" range="-2.1 2.1"/>'
        '<joint name="a6b" axis="1 0 0" pos="0 0.03 0" range="-1 1"/>',
    )
    return xml.replace("</worldbody>", "</body></worldbody>")


def test_slide_joint_and_two_joints_in_one_body_equal_mujoco_c_on_both_backends(tmp_path):
    path = tmp_path / "rail.xml"
    path.write_text(_rail_variant())
    sc = sj.load_scene(path, camera="cam")
    assert sc.n_joints == 9 and sc.joint_types[0] == "slide" and sc.joint_names[-2] == "a6b"
    m = sc.mj_model
    rng = np.random.default_rng(4)
    q = rng.uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (200, 9))
    ref = mujoco_fk(m, q)  # the base of this chain is the world
    ours = np.asarray(jax.jit(lambda q: sj.fk(sc, q))(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    mjx_sc = kinematics.with_backend(sc, "mjx")
    np.testing.assert_allclose(
        np.asarray(sj.fk(mjx_sc, jnp.asarray(q[:50], jnp.float32))), ours[:50], atol=1e-5
    )
    d = mujoco.MjData(m)
    jp, jr = np.zeros((3, 9)), np.zeros((3, 9))
    J = np.asarray(sj.jacobian(sc, jnp.asarray(q[:10], jnp.float32)))
    for i in range(10):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, m.site("tool_frame").id)
        np.testing.assert_allclose(J[i], np.vstack([jp, jr]), atol=1e-5)
    # Collision distances against mj_geomDistance (exact shapes only).
    d_cc, _ = (np.asarray(x) for x in validity.pair_distances(sc, jnp.asarray(q[:50], jnp.float32)))
    gid = [m.geom(n).id for n in sc.capsule_names]
    fitted = {m.geom(n).id for n in sc.fitted_geoms}
    for b in range(50):
        d.qpos[:] = q[b]
        mujoco.mj_kinematics(m, d)
        for p, (i, j) in enumerate(np.asarray(sc.capsule_pairs)):
            if gid[i] not in fitted and gid[j] not in fitted:
                ref_d = mujoco.mj_geomDistance(m, d, gid[i], gid[j], 10.0, np.zeros(6))
                assert abs(d_cc[b, p] - ref_d) < 2e-5


@pytest.mark.full
def test_slide_joint_jacobian_on_mjx_equals_the_chain(tmp_path):
    """The slide-joint chain's Jacobian on MJX against the chain's (which CI checks against
    mj_jacSite above). Full suite only: MJX's Jacobian costs ~20 s of op-by-op compile."""
    path = tmp_path / "rail.xml"
    path.write_text(_rail_variant())
    sc = sj.load_scene(path, camera="cam")
    q = np.random.default_rng(4).uniform(np.asarray(sc.q_low), np.asarray(sc.q_high), (10, 9))
    J = np.asarray(sj.jacobian(sc, jnp.asarray(q, jnp.float32)))
    J_mjx = np.asarray(sj.jacobian(kinematics.with_backend(sc, "mjx"), jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(J_mjx, J, atol=1e-5)


def test_refused_chains_name_the_joint(tmp_path):
    ball = SEVEN_DOF.replace(
        '<joint name="a4" axis="0 0 1" range="-2.5 2.5"/>', '<joint name="a4" type="ball"/>'
    )
    free = SEVEN_DOF.replace(
        '<body name="base" pos="0.05 0.02 0.0" euler="0 0 0.1">',
        '<body name="base" pos="0.05 0.02 0.0"><freejoint name="float"/>',
    )
    coupled = SEVEN_DOF.replace(
        "</worldbody>",
        '</worldbody><equality><joint name="tie" joint1="a6" joint2="a7"/></equality>',
    )
    for xml, msg in ((ball, "'a4' .* ball"), (free, "'float' .* free"), (coupled, "'tie' couples")):
        p = tmp_path / "bad.xml"
        p.write_text(xml)
        with pytest.raises(ValueError, match=msg):
            sj.load_scene(p, camera="cam")


# --------------------------------------------------------------------------- cell files


def _gen3_spec():
    return yaml.safe_load(CELLS["gen3_lite"].read_text())


def test_cell_moves_the_camera_and_changes_intrinsics():
    spec = _gen3_spec()
    spec["camera"].update(
        pose=[0.45, -0.9, 0.35, -1.75, 0.0, 0.0],
        intrinsics=[700.0, 701.0, 400.5, 300.25],
        resolution=[800, 600],
    )
    spec["target"]["size"] = 0.15
    c = cell_from_dict(spec, base_dir=CELLS["gen3_lite"].parent, where="moved")
    sc = c.scene
    T_R_C = np.linalg.inv(np.asarray(sc.T_C_R, np.float64))
    np.testing.assert_allclose(T_R_C[:3, 3], [0.45, -0.9, 0.35], atol=1e-6)
    np.testing.assert_allclose(
        T_R_C[:3, :3], sj.se3.from_pose6(jnp.array([0, 0, 0, -1.75, 0, 0.0]))[:3, :3], atol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(sc.K)[[0, 1, 0, 1], [0, 1, 2, 2]], [700.0, 701.0, 400.5, 300.25], atol=1e-3
    )
    assert sc.image_size == (800, 600) and sc.marker_side == pytest.approx(0.15)
    # The arm is untouched: same chain as the shipped scene.
    np.testing.assert_array_equal(np.asarray(sc.T_parent), np.asarray(sj.load_scene().T_parent))


@pytest.mark.slow
def test_moved_camera_renders_where_the_scene_projects():
    """The rendered view follows the cell: ArUco corners detected by OpenCV in the moved
    camera's frames sit where scene.K and scene.T_C_R project the plate."""
    from squeeze_jax.perception import aruco
    from squeeze_jax.perception.render import Renderer, RenderError

    spec = _gen3_spec()
    spec["camera"].update(
        pose=[0.45, -0.9, 0.35, -1.75, 0.0, 0.0],
        intrinsics=[700.0, 701.0, 400.5, 300.25],
        resolution=[800, 600],
    )
    spec["target"]["size"] = 0.15
    c = cell_from_dict(spec, base_dir=CELLS["gen3_lite"].parent, where="moved", check=False)
    sc = c.scene
    init = sj.sample_initial(sc, jax.random.PRNGKey(3), 4, ranges=c.ranges)
    try:
        r = Renderer(sc)
    except RenderError as e:
        pytest.skip(f"no OpenGL: {e}")
    with r:
        for q in np.asarray(init.q):
            f = r.render(q, None)
            assert f.rgb.shape == (600, 800, 3)
            det = aruco.marker_from_image(
                f.rgb, np.asarray(sc.K, np.float64), side_m=sc.marker_side
            )
            uv, _ = aruco.true_marker_corners_px(sc, q[None])
            assert det.valid, det.reason
            assert np.abs(det.corners - uv[0]).max() < 1.0


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda s: s["camera"].update(pose=[0.3, -1.0, 0.2, 1.5708, 0, 0]), "camera.pose"),
        (
            lambda s: s["ranges"]["episode"].update(
                low=[1.2, -0.2, 0.2, -0.3, 2.8, -0.3], high=[1.3, 0.2, 0.3, 0.3, 3.4, 0.3]
            ),
            "ranges.episode",
        ),
        (lambda s: s.update(site="flange"), "site"),
        (lambda s: s["camera"].update(name="kinect"), "camera.name"),
        (lambda s: s["camera"].pop("intrinsics"), "camera.intrinsics"),
        (lambda s: s["camera"].update(pose=[300, -1000, 200, -90, 0, 0]), "camera.pose"),
        (lambda s: s["target"].update(size=200), "target.size"),
        (lambda s: s.update(home=[0.0] * 5), "home"),
        (lambda s: s.update(colour="red"), "colour"),
    ],
)
def test_bad_cells_raise_naming_the_field(edit, field):
    spec = _gen3_spec()
    edit(spec)
    with pytest.raises(CellError, match=f": {field}: "):
        cell_from_dict(spec, base_dir=CELLS["gen3_lite"].parent, where="bad.yaml")


def test_cell_with_a_ball_joint_is_refused_before_training(tmp_path):
    xml = SEVEN_DOF.replace(
        '<joint name="a4" axis="0 0 1" range="-2.5 2.5"/>', '<joint name="a4" type="ball"/>'
    )
    (tmp_path / "arm.xml").write_text(xml)
    spec = _gen3_spec()
    spec.update(mjcf="arm.xml", home=None)
    spec["camera"]["name"] = "cam"
    spec.pop("target")
    with pytest.raises(CellError, match="mjcf: .*'a4' .* ball"):
        cell_from_dict(spec, base_dir=tmp_path, where="ball.yaml")


def test_load_cell_by_name_and_missing_file():
    assert load_cell("gen3_lite").name == "gen3_lite"
    with pytest.raises(CellError, match="no such cell file"):
        load_cell("nowhere.yaml")


# --------------------------------------------------------------------------- MJX env


@pytest.mark.full
def test_mjx_env_equals_the_chain_on_random_states_and_actions():
    """EnvConfig(kinematics="mjx") gives the same step (same keys) as the chain on Gen3 Lite:
    the observations, rewards and ends of 1000 random states and actions, and ``reset`` on
    200 keys. Full suite only (SQUEEZE_JAX_FULL=1): MJX's compile of the step alone took
    100-160 s of CI's 2 cores. In CI, FK and Jacobians on both backends are checked to 1e-5
    (``test_cell_fk_equals_mujoco_c_and_mjx``, tests/robot/test_kinematics.py), and the env uses
    the backend only through them."""
    from squeeze_jax.rl.env import EnvConfig, make_env

    n = 1000
    e_chain = make_env(EnvConfig())
    e_mjx = make_env(EnvConfig(kinematics="mjx"))
    assert e_mjx.scene.kinematics == "mjx"
    keys = jax.random.split(jax.random.PRNGKey(7), n)
    s1, o1 = jax.jit(jax.vmap(e_chain.reset))(keys)
    s2, o2 = jax.jit(jax.vmap(e_mjx.reset))(keys[:200])
    np.testing.assert_allclose(np.asarray(o2), np.asarray(o1)[:200], atol=1e-5)
    acts = jax.random.randint(jax.random.PRNGKey(8), (n,), 0, 13)
    k = jax.random.split(jax.random.PRNGKey(9), n)
    a = jax.jit(jax.vmap(e_chain.step))(k, s1, acts)
    b = jax.jit(jax.vmap(e_mjx.step))(k, s1, acts)
    np.testing.assert_allclose(np.asarray(b[1]), np.asarray(a[1]), atol=1e-5)  # observations
    np.testing.assert_allclose(np.asarray(b[2]), np.asarray(a[2]), atol=1e-5)  # rewards
    np.testing.assert_array_equal(np.asarray(b[3]), np.asarray(a[3]))  # done
    moved = float(np.mean(np.asarray(a[0].n) > np.asarray(s1.n)))
    assert moved > 0.5  # most actions moved the arm (not only stops and refusals)


def test_env_with_a_cell_runs_in_that_cell(cells):
    from squeeze_jax.rl.env import EnvConfig, make_env

    c = cells["ur5e"]
    env = make_env(EnvConfig(estimator="marker", cell=str(CELLS["ur5e"]), ranges=c.ranges))
    assert env.scene.joint_names[0] == "shoulder_pan_joint"
    s, o = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 8))
    chex.assert_shape(o, (8, env.obs_dim))
    chex.assert_tree_all_finite(o)
    assert bool(jnp.all(s.reset_ok))


def test_backend_name_is_checked(scene):
    with pytest.raises(ValueError, match="kinematics"):
        kinematics.with_backend(scene, "pinocchio")
