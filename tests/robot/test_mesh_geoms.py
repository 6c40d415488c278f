"""Mesh collision geoms (squeeze_jax.robot.mesh_capsules): a Franka Panda written here in
MuJoCo Menagerie's style, every link colliding with a mesh, compiled by ``load_scene``.

Oracles: MuJoCo C (``mj_kinematics``, ``mj_forward`` contacts, ``mj_geomDistance``),
Franka's published modified-DH table, and capsules known in closed form (point clouds on a
capsule's surface, the box rule of ``scene._capsule_of_geom``).

The arm: Franka Emika Panda from Franka's modified DH parameters (Craig's convention,
frame_i = frame_{i-1} Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i); the FCI docs list
a_{i-1} and alpha_{i-1} in row i) and the joint limits of its datasheet, bodies and joints
as in Menagerie's ``franka_emika_panda/panda.xml`` (a body per link, its joint about its
local z). Each link collides with one convex OBJ mesh written by the test (the hull of a
few rounded cylinders around its joints), through ``<default class="collision">``; the same
meshes are drawn by ``class="visual"`` geoms (contype = conaffinity = 0, group 2). The hand
(fixed fingers) hangs on the flange, turned -45 deg about it; the tool frame is Franka's
TCP, 0.1034 m beyond the flange. The base link0 has no joint, so it is welded to the world,
whose children MuJoCo's parent filter does not spare: an ``<exclude>`` keeps link0-link1
out, as docs/cell.md advises for such a base. The cell file (camera, boxes) is written by
the test too and read by ``load_cell``.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import yaml

import squeeze_jax as sj
from squeeze_jax.robot import validity
from squeeze_jax.robot.mesh_capsules import (
    capsule_volume,
    enclosing_capsule,
    segment_point_distance,
)
from squeeze_jax.robot.scene import _capsule_of_geom
from squeeze_jax.testing import mujoco_fk

# Franka's modified DH table (a_{i-1}, d_i, alpha_{i-1}), joints 1-7 and the flange.
PANDA_DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
]
PANDA_FLANGE_D = 0.107
# Franka Emika Panda datasheet joint limits (rad).
PANDA_LIMITS = [
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
]
PANDA_HOME = [0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, -0.7854]  # Menagerie's "home" keyframe
TCP = 0.1034  # m, flange to Franka's TCP
HAND_QUAT = (math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8))  # -45 deg about z


def _mdh(a, d, alpha, q):
    """Craig's modified DH link transform Rx(alpha) Tx(a) Rz(q) Tz(d) (4, 4)."""
    ca, sa, cq, sq = math.cos(alpha), math.sin(alpha), math.cos(q), math.sin(q)
    return np.array(
        [
            [cq, -sq, 0.0, a],
            [sq * ca, cq * ca, -sa, -sa * d],
            [sq * sa, cq * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def panda_dh_flange(q) -> np.ndarray:
    """T_base_flange (4, 4) of the Panda from Franka's modified DH table."""
    T = np.eye(4)
    for (a, d, alpha), qi in zip(PANDA_DH, q):
        T = T @ _mdh(a, d, alpha, qi)
    return T @ _mdh(0.0, PANDA_FLANGE_D, 0.0, 0.0)


# --------------------------------------------------------------------------- meshes


def _rounded_cylinder(centre, axis, radius, half, n=20):
    """Points of a cylinder with chamfered rims: 4 rings of ``n`` points (4n, 3)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, t)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    c = 0.3 * radius
    pts = [
        np.asarray(centre) + z * axis + rr * ring
        for z, rr in (
            (-half, radius - c),
            (c - half, radius),
            (half - c, radius),
            (half, radius - c),
        )
    ]
    return np.vstack(pts)


def _convex_obj(points) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and outward-wound triangles of the convex hull of ``points``."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    keep = hull.vertices
    index = -np.ones(len(points), int)
    index[keep] = np.arange(len(keep))
    V = points[keep]
    F = index[hull.simplices]
    centre = V.mean(0)
    for f in F:
        n = np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])
        if n @ (V[f[0]] - centre) < 0:
            f[[1, 2]] = f[[2, 1]]
    return V, F


def _write_obj(path: Path, V, F) -> None:
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")


def _link_frames_q0() -> list[np.ndarray]:
    """World poses (4, 4) at q = 0 of link0 (the base) to link7 and of the hand."""
    T = [np.eye(4)]
    for a, d, alpha in PANDA_DH:
        T.append(T[-1] @ _mdh(a, d, alpha, 0.0))
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.array(HAND_QUAT))
    T_hand = _mdh(0.0, PANDA_FLANGE_D, 0.0, 0.0)
    T_hand[:3, :3] = R.reshape(3, 3)
    return T + [T[-1] @ T_hand]


# Each link's collision shape: rounded cylinders (centre, axis, radius, half-length) in the
# world at q = 0 (the arm upright: shoulder z = 0.333, elbow 0.649, wrist 1.033, flange
# pointing down at x = 0.088), hulled and moved into the link's frame.
Y, Z = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
LINK_SHAPES = {
    "link0": [((-0.04, 0.0, 0.07), Z, 0.1, 0.07), ((-0.12, 0.0, 0.05), Z, 0.07, 0.05)],
    "link1": [((0.0, 0.0, 0.22), Z, 0.06, 0.06), ((0.0, 0.0, 0.333), Y, 0.06, 0.055)],
    "link2": [((0.0, 0.0, 0.333), Y, 0.06, 0.055), ((0.0, 0.0, 0.43), Z, 0.055, 0.07)],
    "link3": [((0.0, 0.0, 0.56), Z, 0.055, 0.05), ((0.0825, 0.0, 0.649), Y, 0.055, 0.055)],
    "link4": [((0.0825, 0.0, 0.649), Y, 0.055, 0.055), ((0.0, 0.0, 0.70), Z, 0.05, 0.04)],
    "link5": [((0.0, 0.0, 0.86), Z, 0.05, 0.11), ((0.0, 0.0, 1.033), Y, 0.04, 0.04)],
    "link6": [((0.0, 0.0, 1.033), Y, 0.04, 0.04), ((0.088, 0.0, 1.033), Z, 0.04, 0.04)],
    "link7": [((0.088, 0.0, 0.98), Z, 0.04, 0.04)],
}
# The hand and its (fixed) fingers, in the hand's frame (z along the flange's z).
HAND_SHAPES = {
    "hand": [((0.0, -0.08, 0.035), Z, 0.03, 0.03), ((0.0, 0.08, 0.035), Z, 0.03, 0.03)],
    "fingers": [((0.0, -0.03, 0.09), Z, 0.012, 0.025), ((0.0, 0.03, 0.09), Z, 0.012, 0.025)],
}


def write_panda(folder: Path) -> Path:
    """Write the Panda's meshes and MJCF into ``folder``; returns the MJCF's path."""
    frames = _link_frames_q0()
    meshes = []
    for k, (name, shapes) in enumerate([*LINK_SHAPES.items(), *HAND_SHAPES.items()]):
        pts = np.vstack([_rounded_cylinder(*s) for s in shapes])
        if name in LINK_SHAPES:
            T = np.linalg.inv(frames[k])
            pts = pts @ T[:3, :3].T + T[:3, 3]
        _write_obj(folder / f"{name}.obj", *_convex_obj(pts))
        meshes.append(name)
    assets = "\n".join(f'    <mesh name="{n}_c" file="{n}.obj"/>' for n in meshes)

    def geoms(name):
        return f'<geom mesh="{name}_c" class="visual"/><geom mesh="{name}_c" class="collision"/>'

    xml = ""
    close = ""
    for i, ((a, d, alpha), (lo, hi)) in enumerate(zip(PANDA_DH, PANDA_LIMITS), start=1):
        pos = (a, -math.sin(alpha) * d, math.cos(alpha) * d)
        quat = (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)
        xml += (
            f'<body name="link{i}" pos="{pos[0]:.9g} {pos[1]:.9g} {pos[2]:.9g}" '
            f'quat="{quat[0]:.12g} {quat[1]:.12g} 0 0">'
            f'<joint name="joint{i}" range="{lo} {hi}"/>{geoms(f"link{i}")}\n'
        )
        close += "</body>"
    hq = " ".join(f"{v:.12g}" for v in HAND_QUAT)
    tool = f"""
      <geom name="grip_hand" class="gripper" pos="0 0 {PANDA_FLANGE_D + 0.035}" quat="{hq}"
            size="0.03 0.1 0.03"/>
      <geom name="grip_fingers" class="gripper" pos="0 0 {PANDA_FLANGE_D + 0.09}" quat="{hq}"
            size="0.012 0.042 0.025"/>
      <body name="hand" pos="0 0 {PANDA_FLANGE_D}" quat="{hq}">
        {geoms("hand")}{geoms("fingers")}
        <site name="tool_frame" pos="0 0 {TCP}"/>
        <body name="plate" pos="0 0.12 0.05">
          <geom name="plate" type="box" size="0.05 0.05 0.001" euler="1.5708 0 0"
                material="aruco" contype="0" conaffinity="0" group="4"/>
          <site name="marker" euler="1.5708 0 0"/>
        </body>
      </body>"""
    path = folder / "panda.xml"
    path.write_text(f"""<mujoco model="panda_meshes">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="panda">
      <joint axis="0 0 1" armature="0.1" damping="1"/>
      <default class="visual"><geom type="mesh" contype="0" conaffinity="0" group="2"/></default>
      <default class="collision"><geom type="mesh" group="3"/></default>
      <default class="gripper"><geom type="box" contype="0" conaffinity="0" group="1"/></default>
    </default>
  </default>
  <asset>
{assets}
    <texture name="aruco" type="2d" builtin="flat" rgb1="1 1 1" width="64" height="64"/>
    <material name="aruco" texture="aruco"/>
  </asset>
  <worldbody>
    <light name="key" pos="1.2 0.2 1.6" dir="-0.5 -0.1 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="table" type="plane" size="2 2 0.01"/>
    <camera name="cam" pos="1.4 0 0.7" xyaxes="0 1 0 -0.4 0 0.9"/>
    <body name="link0" childclass="panda">
      {geoms("link0")}
      {xml}{tool}
    {close}
    </body>
  </worldbody>
  <contact><exclude body1="link0" body2="link1"/></contact>
  <keyframe><key name="home" qpos="{" ".join(str(v) for v in PANDA_HOME)}"/></keyframe>
</mujoco>
""")
    return path


def _look_at_pose6(eye, target) -> list[float]:
    """pose6 of an OpenCV optical frame at ``eye`` looking at ``target`` (x right, y down,
    world z up)."""
    from scipy.spatial.transform import Rotation

    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], -1)
    return [*map(float, eye), *map(float, Rotation.from_matrix(R).as_euler("xyz"))]


def _box(centre, half_t, half_r):
    lo = [c - h for c, h in zip(centre, [*half_t, *half_r])]
    hi = [c + h for c, h in zip(centre, [*half_t, *half_r])]
    return {"low": lo, "high": hi}


# Centre of the cell's boxes: Franka's TCP at home is at (0.5545, 0, 0.5211), pointing down
# with pose6 angles (pi, 0, pi/2); the boxes sit a little nearer and lower.
BOX_CENTRE = (0.5, 0.0, 0.45, math.pi, 0.0, math.pi / 2)


def write_panda_cell(folder: Path) -> Path:
    """A cell file for the Panda: camera 1 m in front of the episode box, 640x480."""
    spec = {
        "name": "panda_meshes",
        "mjcf": str(write_panda(folder).name),
        "site": "tool_frame",
        "camera": {
            "name": "cam",
            "pose": _look_at_pose6(np.array([1.45, 0.0, 0.75]), [0.5, 0.0, 0.4]),
            "intrinsics": [600.0, 600.0, 319.5, 239.5],
            "resolution": [640, 480],
        },
        "target": {"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size": 0.09},
        "home": PANDA_HOME,
        "ranges": {
            "episode": _box(BOX_CENTRE, [0.1, 0.15, 0.1], [0.35, 0.35, 0.35]),
            "data": _box(BOX_CENTRE, [0.15, 0.2, 0.15], [0.6, 0.6, 0.6]),
        },
    }
    path = folder / "panda.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def panda(tmp_path_factory):
    """(cell, jitted fk, jitted validity) of the Panda cell."""
    cell = sj.load_cell(write_panda_cell(tmp_path_factory.mktemp("panda")), check=False)
    sc = cell.scene
    return cell, jax.jit(lambda q: sj.fk(sc, q)), jax.jit(lambda q: validity.validity(sc, q))


def _random_q(sc, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(np.asarray(sc.q_low, np.float64), np.asarray(sc.q_high, np.float64), (n, 7))


def _collision_meshes(m):
    """Ids of the mesh geoms that collide, in ``load_scene``'s order (geom order)."""
    return [
        g
        for g in range(m.ngeom)
        if (m.geom_contype[g] or m.geom_conaffinity[g])
        and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]


def _world_vertices(m, d, g):
    mid = m.geom_dataid[g]
    v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    return v.astype(np.float64) @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]


def _capsule_world(m, d, g):
    """The fitted capsule of geom ``g`` in the world (float64): a, b, radius."""
    mid = m.geom_dataid[g]
    a, b, r = enclosing_capsule(
        m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    )
    R, t = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
    return R @ a + t, R @ b + t, r


def _segment_distances64(p1, q1, p2, q2, iters=100):
    """Distances (P,) between segments [p1, q1] and [p2, q2] (P, 3), float64: the distance
    from p1 + s (q1 - p1) to the second segment is convex in s, so a ternary search finds
    its minimum (to (2/3)^100 of the segment)."""

    def f(s):  # (P,) distance of p1 + s (q1 - p1) from segment 2
        x = p1 + s[:, None] * (q1 - p1)
        d = q2 - p2
        t = np.clip(np.sum((x - p2) * d, -1) / np.maximum(np.sum(d * d, -1), 1e-300), 0, 1)
        return np.linalg.norm(x - p2 - t[:, None] * d, axis=-1)

    lo, hi = np.zeros(len(p1)), np.ones(len(p1))
    for _ in range(iters):
        s1, s2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = f(s1) <= f(s2)
        lo, hi = np.where(left, lo, s1), np.where(left, s2, hi)
    ends = [f(x) for x in (lo, hi, np.zeros_like(lo), np.ones_like(lo))]
    return np.min(ends, axis=0)


# --------------------------------------------------------------------------- the scene


def test_every_link_is_a_fitted_mesh(panda):
    cell, *_ = panda
    sc, m = cell.scene, cell.scene.mj_model
    meshes = [*(f"link{i}_c" for i in range(8)), "hand_c", "fingers_c"]
    assert sc.fitted_geoms == tuple(meshes)  # unnamed geoms go by their mesh's name
    assert [m.mesh(m.geom_dataid[g]).name for g in _collision_meshes(m)] == meshes
    assert sc.n_joints == 7 and sc.joint_names == tuple(f"joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(np.asarray(sc.q_low), [lo for lo, _ in PANDA_LIMITS], atol=1e-6)
    np.testing.assert_allclose(np.asarray(sc.q_high), [hi for _, hi in PANDA_LIMITS], atol=1e-6)
    # The base (link0, no joint) is welded to the world: never tested against the table, and
    # against link1 only through the MJCF's <exclude> (MuJoCo's parent filter spares the
    # world's children); the hand hangs on link7, so it is not tested against link6.
    names = [m.body(m.geom_bodyid[g]).name for g in _collision_meshes(m)]
    pairs = {tuple(sorted((names[i], names[j]))) for i, j in np.asarray(sc.capsule_pairs)}
    assert ("link0", "link1") not in pairs and ("hand", "link6") not in pairs
    assert ("link0", "link2") in pairs and ("hand", "link5") in pairs
    assert "link0" not in [names[k] for k in np.asarray(sc.plane_capsules)]


def test_mesh_vertices_live_in_the_geom_frame(panda):
    """MuJoCo folds each mesh's offset into geom_pos/quat: the compiled vertices moved by
    the geom's world pose are the OBJ file's vertices moved by the body's, and their lowest
    point is mj_geomDistance to the table."""
    cell, *_ = panda
    m = cell.scene.mj_model
    d = mujoco.MjData(m)
    folder = Path(cell.path).parent
    table = m.geom("table").id
    for q in _random_q(cell.scene, 5, seed=0):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for g in _collision_meshes(m):
            name = m.mesh(m.geom_dataid[g]).name.removesuffix("_c")
            obj = np.array(
                [
                    [float(x) for x in line.split()[1:]]
                    for line in (folder / f"{name}.obj").read_text().splitlines()
                    if line.startswith("v ")
                ]
            )
            b = m.geom_bodyid[g]
            ours = _world_vertices(m, d, g)
            ref = obj @ d.xmat[b].reshape(3, 3).T + d.xpos[b]
            gap = np.linalg.norm(ours[:, None] - ref[None], axis=-1)
            assert gap.min(1).max() < 1e-6 and gap.min(0).max() < 1e-6, name
            low = mujoco.mj_geomDistance(m, d, g, table, 10.0, None)
            assert low == pytest.approx(ours[:, 2].min(), abs=1e-6), name


def test_fk_equals_mujoco_c_and_frankas_dh_table(panda):
    cell, fk, _ = panda
    sc = cell.scene
    q = _random_q(sc, 200, seed=1)
    ours = np.asarray(fk(jnp.asarray(q, jnp.float32)))
    ref = mujoco_fk(sc.mj_model, q)  # the base link0 sits at the world origin
    err_mj = np.abs(ours - ref).max()
    T_flange_E = _mdh(0.0, TCP, 0.0, -math.pi / 4)  # the hand's -45 deg, then the TCP
    dh = np.array([panda_dh_flange(qq) @ T_flange_E for qq in q])
    np.testing.assert_allclose(ref, dh, atol=1e-9)  # the MJCF is Franka's table
    print(f"FK |sj.fk - mj_kinematics| max {err_mj:.2e}")
    assert err_mj < 1e-5


def test_collision_check_never_misses_a_mujoco_contact_on_1000_configurations(panda):
    cell, _, val = panda
    sc = cell.scene
    m, d = sc.mj_model, mujoco.MjData(sc.mj_model)
    q = _random_q(sc, 1000, seed=3)
    v = val(jnp.asarray(q, jnp.float32))
    free, clearance = np.asarray(v.collision_free), np.asarray(v.clearance)
    contact = np.zeros(len(q), bool)
    for b, qq in enumerate(q):
        d.qpos[:] = qq
        mujoco.mj_forward(m, d)
        contact[b] = d.ncon > 0
    missed = int(np.sum(contact & free))
    early = int(np.sum(~contact & ~free))
    print(
        f"MuJoCo contacts {contact.sum()}/1000, capsules flag {(~free).sum()}, "
        f"missed {missed}, flagged without contact {early}"
    )
    assert 0.05 < contact.mean() < 0.95  # both outcomes occur
    assert missed == 0, np.sort(clearance[contact & free])


def test_fitted_capsules_are_never_farther_apart_than_mj_geomDistance(panda):
    """Per pair of mesh geoms (and each against the table), at 40 configurations: the
    fitted capsules' distance (float64 here, the scene's float32 in validity) is never
    above MuJoCo's distance between the meshes' convex hulls."""
    cell, *_ = panda
    sc = cell.scene
    m, d = sc.mj_model, mujoco.MjData(sc.mj_model)
    gid = _collision_meshes(m)
    table = m.geom("table").id
    q = _random_q(sc, 40, seed=4)
    pairs = jax.jit(lambda q: validity.pair_distances(sc, q))
    d_cc, d_cp = (np.asarray(x) for x in pairs(jnp.asarray(q, jnp.float32)))
    slack, worst32 = [], -np.inf
    for b in range(len(q)):
        d.qpos[:] = q[b]
        mujoco.mj_kinematics(m, d)
        caps = [_capsule_world(m, d, g) for g in gid]
        A, B, R = (np.array([c[k] for c in caps]) for k in range(3))
        i_, j_ = np.asarray(sc.capsule_pairs).T
        dist = _segment_distances64(A[i_], B[i_], A[j_], B[j_]) - R[i_] - R[j_]
        for p, (i, j) in enumerate(np.asarray(sc.capsule_pairs)):
            ref = mujoco.mj_geomDistance(m, d, gid[i], gid[j], 10.0, None)
            ours = dist[p]
            if ref >= 0:
                assert ours <= ref + 1e-9, (b, i, j, ours, ref)
                slack.append(ref - ours)
            else:  # penetrating hulls: the capsules overlap too
                assert ours < 0, (b, i, j, ours, ref)
            worst32 = max(worst32, d_cc[b, p] - ref)
        for p, k in enumerate(np.asarray(sc.plane_capsules)):
            ref = mujoco.mj_geomDistance(m, d, gid[k], table, 10.0, None)
            a, bb, r = caps[k]
            ours = min(a[2], bb[2]) - r
            assert ours <= ref + 1e-9, (b, k, ours, ref)
            worst32 = max(worst32, d_cp[b, p] - ref)
    slack = np.array(slack)
    print(
        f"capsule distance below mj_geomDistance by median {np.median(slack) * 1e3:.1f} mm "
        f"(max {slack.max() * 1e3:.1f} mm); float32 validity - mj: max {worst32:.2e} m"
    )
    assert worst32 <= 1e-5


def test_ik_reaches_99_percent_of_the_episode_box(panda):
    """As tests/robot/test_cell.py measures the shipped cells (500 poses of the episode
    box, IK from home, 30 iterations, 0.1 mm and 0.05 deg), through check_cell, which also
    checks that the camera sees the gripper and the marker there."""
    import dataclasses

    from squeeze_jax.robot.cell import check_cell

    cell, *_ = panda
    out = check_cell(cell, n=500, seed=21)
    wide = check_cell(
        dataclasses.replace(cell, ranges=cell.data_ranges),
        n=500,
        seed=21,
        min_reach=0.0,
        min_view=0.0,
    )
    print(
        f"IK reaches {100 * out['reachable']:.1f} % of the episode box "
        f"({100 * wide['reachable']:.1f} % of the data box); valid {100 * out['valid']:.1f} %"
    )
    assert out["reachable"] >= 0.99, out


def test_a_mesh_on_the_arm_no_longer_refused_but_an_ellipsoid_is(tmp_path):
    xml = write_panda(tmp_path).read_text()
    bad = xml.replace(
        '<geom mesh="link3_c" class="collision"/>',
        '<geom name="egg" type="ellipsoid" size="0.05 0.04 0.03"/>',
    )
    assert bad != xml
    (tmp_path / "bad.xml").write_text(bad)
    with pytest.raises(ValueError, match="'egg' .* ellipsoid; .* boxes and meshes are supported"):
        sj.load_scene(tmp_path / "bad.xml", camera="cam")


# --------------------------------------------------------------------------- the fitting


def _capsule_cloud(rng, n, radius, half):
    """``n`` area-uniform random points on the surface of a capsule along z (n, 3)."""
    side, caps = 4 * np.pi * radius * half, 4 * np.pi * radius**2
    ns = int(n * side / (side + caps))
    th, z = rng.uniform(0, 2 * np.pi, ns), rng.uniform(-half, half, ns)
    u = rng.normal(size=(n - ns, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cap = radius * u
    cap[:, 2] += np.where(u[:, 2] > 0, half, -half)
    return np.vstack([np.stack([radius * np.cos(th), radius * np.sin(th), z], -1), cap])


@pytest.mark.parametrize("radius, half", [(0.05, 0.1), (0.06, 0.02), (0.04, 0.3)])
def test_a_capsule_point_cloud_gives_back_its_capsule(radius, half):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(int(radius * 1000 + half * 100))
    R = Rotation.random(random_state=int(half * 1000)).as_matrix()
    t = rng.uniform(-0.5, 0.5, 3)
    pts = _capsule_cloud(rng, 400, radius, half) @ R.T + t
    a, b, r = enclosing_capsule(pts)
    ends = np.stack([R @ [0, 0, -half] + t, R @ [0, 0, half] + t])
    if np.linalg.norm(a - ends[0]) > np.linalg.norm(a - ends[1]):
        ends = ends[::-1]
    assert r == pytest.approx(radius, abs=1e-6)
    np.testing.assert_allclose([a, b], ends, atol=1e-6)
    assert segment_point_distance(a, b, pts).max() <= r + 1e-9


@pytest.mark.parametrize("half", [(0.1, 0.03, 0.02), (0.05, 0.05, 0.05), (0.2, 0.05, 0.01)])
def test_a_box_cloud_is_never_looser_than_the_box_rule(half):
    """The corners and a grid on a box's faces: the capsule holds them and its volume is
    at most that of the box rule's capsule (longest axis, radius sqrt(h2^2 + h3^2))."""
    from scipy.spatial.transform import Rotation

    g = np.linspace(-1, 1, 7)
    grid = np.array(np.meshgrid(g, g, g)).reshape(3, -1).T
    pts = grid[np.abs(grid).max(1) == 1] * half  # the surface points of the grid
    R = Rotation.random(random_state=7).as_matrix()
    pts = pts @ R.T + [0.1, -0.2, 0.3]
    a, b, r = enclosing_capsule(pts)
    assert segment_point_distance(a, b, pts).max() <= r + 1e-9
    a_r, b_r, r_r, exact = _capsule_of_geom(mujoco.mjtGeom.mjGEOM_BOX, np.array(half))
    ratio = capsule_volume(a, b, r) / capsule_volume(a_r, b_r, r_r)
    print(f"box {half}: capsule volume / box rule's {ratio:.3f}")
    assert not exact and ratio <= 1.0 + 1e-9


def test_every_vertex_is_inside_and_the_link_capsules_are_tight(panda):
    """Random clouds and every Panda mesh: no vertex outside (1e-9 m); the Panda's capsules
    overestimate each link's convex hull by a stated factor."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(9)
    for cloud in (
        rng.normal(size=(300, 3)) * [0.1, 0.03, 0.02],
        rng.uniform(-1, 1, (200, 3)) * [0.02, 0.2, 0.05],
        rng.normal(size=(4, 3)),  # too few for a hull
        np.array([[0.1, 0.2, 0.3]]),  # one point: a sphere of radius 0
        np.c_[rng.normal(size=(50, 2)), np.zeros(50)],  # flat
    ):
        a, b, r = enclosing_capsule(cloud)
        assert segment_point_distance(a, b, cloud).max() <= r + 1e-9
    m = panda[0].scene.mj_model
    ratios = {}
    for g in _collision_meshes(m):
        mid = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        a, b, r = enclosing_capsule(v)
        assert segment_point_distance(a, b, v).max() <= r + 1e-9
        ratios[m.mesh(mid).name] = capsule_volume(a, b, r) / ConvexHull(v).volume
    print("capsule / hull volume:", {k: round(x, 3) for k, x in ratios.items()})
    assert max(ratios.values()) < 2.5 and np.median(list(ratios.values())) < 1.5


def test_the_seven_joint_arm_renders_at_its_resolution(panda):
    """perception's renderer takes the arm's 7 joints (it assumed 6): frames at the scene's
    resolution whose pixels change with the configuration, and a clear error for a q of
    another length. (Whether this test arm's plate reads as a marker is not checked.)"""
    from squeeze_jax.perception.aruco import RenderedMarker

    cell, _, _ = panda
    sc = cell.scene
    est = RenderedMarker(sc, strict=True)
    q = np.stack([np.asarray(sc.q_home), _random_q(sc, 1, 3)[0]])
    try:
        frames, _, T, valid = est.details(jax.random.PRNGKey(0), q)
        with pytest.raises(ValueError, match=r"shape \(\.\.\., 7\) for this scene's 7 joints"):
            est.details(jax.random.PRNGKey(0), np.zeros((1, 6)))
    finally:
        est.close()
    assert T.shape == (2, 4, 4) and valid.shape == (2,)
    W, H = (int(v) for v in sc.image_size)
    assert [f.rgb.shape for f in frames] == [(H, W, 3)] * 2
    assert np.abs(frames[0].rgb.astype(int) - frames[1].rgb.astype(int)).mean() > 1.0
