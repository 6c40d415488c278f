"""The camera mount for a ROS 2 cell (``recorded.export``): ``camera_mount.launch.py`` and
``camera_mount.urdf`` rebuild the calibrated transform, in the direction ROS expects."""

from __future__ import annotations

import ast
import json
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from squeeze_jax.recorded.calibrate import Calibration
from squeeze_jax.recorded.export import (
    LAUNCH_FILE,
    URDF_FILE,
    calibration_document,
    launch_file,
    mount_frames,
    ros_line,
    urdf_joint,
    write_calibration,
)

FRAMES = {"base": "base_link", "tool": "tool0", "camera": "camera_color_optical_frame"}


def _random_T(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-1.5, 1.5, 3)
    return T


def _launch_arguments(text):
    """The ``arguments`` list literal and the ``Node`` keywords of a launch file."""
    tree = ast.parse(text)
    (node,) = [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "Node"
    ]
    kw = {k.arg: ast.literal_eval(k.value) for k in node.keywords}
    imports = {(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
               for a in n.names}  # fmt: skip
    assert imports == {("launch", "LaunchDescription"), ("launch_ros.actions", "Node")}
    assert any(
        isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
        for n in tree.body
    )
    args = kw["arguments"]
    assert all(isinstance(a, str) for a in args) and len(args) % 2 == 0
    return kw, dict(zip(args[::2], args[1::2]))


def _T_from_launch(a):
    T = np.eye(4)
    T[:3, 3] = [float(a[k]) for k in ("--x", "--y", "--z")]
    q = [float(a[k]) for k in ("--qx", "--qy", "--qz", "--qw")]  # scalar last, as ROS
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    return T


def _urdf(text):
    root = ET.fromstring(f"<robot name='cell'>{text}</robot>")
    (link,) = root.findall("link")
    (joint,) = root.findall("joint")
    return link, joint


def _T_from_urdf(joint):
    o = joint.find("origin")
    T = np.eye(4)
    T[:3, 3] = [float(v) for v in o.get("xyz").split()]
    T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in o.get("rpy").split()]).as_matrix()
    return T


@pytest.mark.parametrize("setup, parent", [("eye_to_hand", "base"), ("eye_in_hand", "tool")])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_launch_file_rebuilds_T_parent_child(setup, parent, seed):
    T = _random_T(seed)  # T_R_C (eye-to-hand) or T_E_C (eye-in-hand)
    frames = mount_frames(setup, **FRAMES)
    assert frames == (FRAMES[parent], FRAMES["camera"])
    text = launch_file(T, *frames)
    compile(text, LAUNCH_FILE, "exec")
    assert "T_parent_child" in text and f"ros2 launch ./{LAUNCH_FILE}" in text
    kw, a = _launch_arguments(text)
    assert kw["package"] == "tf2_ros" and kw["executable"] == "static_transform_publisher"
    assert a["--frame-id"] == FRAMES[parent] and a["--child-frame-id"] == FRAMES["camera"]
    T_pc = _T_from_launch(a)
    np.testing.assert_allclose(T_pc, T, atol=1e-6)
    # tf2 maps a point in the child (camera) frame into the parent: p_parent = T p_child.
    p_cam = np.array([0.1, -0.2, 0.8, 1.0])
    np.testing.assert_allclose(T_pc @ p_cam, T @ p_cam, atol=1e-6)
    # The same numbers as the line calibrate.py prints.
    line = ros_line(T, *frames).split()
    assert dict(zip(line[4::2], line[5::2])) == {
        **{k: f"{float(v):.6f}" for k, v in a.items() if k.startswith("--") and "frame" not in k},
        "--frame-id": a["--frame-id"],
        "--child-frame-id": a["--child-frame-id"],
    }


def test_launch_file_runs_with_stub_launch_modules(monkeypatch):
    """Executed with stand-ins for ``launch`` / ``launch_ros``, it builds one Node."""
    import sys
    import types

    made = []
    launch, launch_ros, actions = (types.ModuleType(n) for n in
                                   ("launch", "launch_ros", "launch_ros.actions"))  # fmt: skip
    launch.LaunchDescription = lambda entities: list(entities)
    actions.Node = lambda **kw: made.append(kw) or kw
    launch_ros.actions = actions
    for name, mod in (("launch", launch), ("launch_ros", launch_ros),
                      ("launch_ros.actions", actions)):  # fmt: skip
        monkeypatch.setitem(sys.modules, name, mod)
    T = _random_T(7)
    ns = {}
    exec(compile(launch_file(T, "base_link", "camera_link"), LAUNCH_FILE, "exec"), ns)
    assert ns["generate_launch_description"]() == made and len(made) == 1
    args = made[0]["arguments"]
    a = dict(zip(args[::2], args[1::2]))
    assert (a["--frame-id"], a["--child-frame-id"]) == ("base_link", "camera_link")
    np.testing.assert_allclose(_T_from_launch(a), T, atol=1e-6)


@pytest.mark.parametrize("setup, parent", [("eye_to_hand", "base"), ("eye_in_hand", "tool")])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_urdf_joint_rebuilds_T_parent_child(setup, parent, seed):
    T = _random_T(seed)
    frames = mount_frames(setup, **FRAMES)
    link, joint = _urdf(urdf_joint(T, *frames))
    assert joint.get("type") == "fixed" and joint.get("name") == "camera_mount_joint"
    assert joint.find("parent").get("link") == FRAMES[parent]
    assert joint.find("child").get("link") == FRAMES["camera"]
    assert link.get("name") == FRAMES["camera"]
    T_pc = _T_from_urdf(joint)
    np.testing.assert_allclose(T_pc, T, atol=1e-8)
    # URDF's rpy, written out: R = Rz(yaw) Ry(pitch) Rx(roll) about the fixed axes.
    r, p, y = (float(v) for v in joint.find("origin").get("rpy").split())
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(r), -s(r)], [0, s(r), c(r)]])
    Ry = np.array([[c(p), 0, s(p)], [0, 1, 0], [-s(p), 0, c(p)]])
    Rz = np.array([[c(y), -s(y), 0], [s(y), c(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(Rz @ Ry @ Rx, T[:3, :3], atol=1e-8)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_urdf_joint_at_gimbal_lock(pitch):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, pitch, -0.7]).as_matrix()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, joint = _urdf(urdf_joint(T, "tool0", "camera_link"))
    np.testing.assert_allclose(_T_from_urdf(joint), T, atol=1e-8)


def _calibration(setup, T):
    return Calibration(
        setup=setup,
        method="park",
        T_fixed=T,
        T_moving=_random_T(11),
        methods={},
        residual_t_m=np.array([1e-3, 2e-3, 1.5e-3]),
        residual_r_rad=np.array([1e-3, 2e-3, 1e-3]),
        used=["0", "1", "2"],
        dropped=[],
        intervals={"t_m": [[0, 1e-3]] * 3, "r_rad": [[0, 1e-3]] * 3, "level": 0.95, "n": 10},
    )


@pytest.mark.parametrize("setup, parent", [("eye_to_hand", "base"), ("eye_in_hand", "tool")])
def test_write_calibration_writes_the_ros_files(tmp_path, setup, parent):
    """A calibration (built directly, no solver run) through ``write_calibration``."""
    T = _random_T(5)
    cal = _calibration(setup, T)
    frames = mount_frames(setup, **FRAMES)
    line = ros_line(cal.T_fixed, *frames)
    doc = calibration_document(cal, tsai_pairs="all", failed=[], ros=line, manifest="m.yaml")
    out = tmp_path / "calib"
    write_calibration(out, doc, cal, frames=frames)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["calibration.json", "calibration.yaml", "residuals.png", LAUNCH_FILE, URDF_FILE]
    )
    _, a = _launch_arguments((out / LAUNCH_FILE).read_text())
    assert (a["--frame-id"], a["--child-frame-id"]) == (FRAMES[parent], FRAMES["camera"])
    np.testing.assert_allclose(_T_from_launch(a), T, atol=1e-6)
    _, joint = _urdf((out / URDF_FILE).read_text())
    assert joint.find("parent").get("link") == FRAMES[parent]
    np.testing.assert_allclose(_T_from_urdf(joint), T, atol=1e-8)
    # The same transform as calibration.json's, under the name of the setup's fixed one.
    res = json.loads((out / "calibration.json").read_text())
    np.testing.assert_allclose(res[cal.names[0]]["matrix"], T, atol=1e-9)
    assert res["ros"].endswith(f"--frame-id {FRAMES[parent]} --child-frame-id {FRAMES['camera']}")
    assert not list(out.glob("*.tmp*")) and not list(out.glob(".*"))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda f: f(np.eye(3), "base_link", "camera_link"), r"4x4 .*shape \(3, 3\)"),
        (lambda f: f(np.diag([1.0, 1, -1, 1]), "base_link", "camera_link"), "not a rotation"),
        (lambda f: f(np.diag([2.0, 1, 1, 1]), "base_link", "camera_link"), "not a rotation"),
        (lambda f: f(np.full((4, 4), np.nan), "base_link", "camera_link"), "not finite"),
        (lambda f: f(np.eye(4) + np.eye(4, k=-3), "base_link", "camera_link"), "last row"),
        (lambda f: f(np.eye(4), "", "camera_link"), "parent frame: empty"),
        (lambda f: f(np.eye(4), "base_link", "camera link"), "child frame .*whitespace"),
        (lambda f: f(np.eye(4), "base_link\t", "camera_link"), "parent frame .*whitespace"),
        (lambda f: f(np.eye(4), "/base_link", "camera_link"), "starts with '/'"),
        (lambda f: f(np.eye(4), None, "camera_link"), "parent frame: a string"),
        (lambda f: f(np.eye(4), "camera_link", "camera_link"), "both 'camera_link'"),
    ],
)
@pytest.mark.parametrize("fn", [launch_file, urdf_joint])
def test_bad_inputs_are_named(fn, call, match):
    with pytest.raises(ValueError, match=match):
        call(fn)


def test_bad_names_and_setups_are_named():
    with pytest.raises(ValueError, match="node name '1node'"):
        launch_file(np.eye(4), "base_link", "camera_link", name="1node")
    with pytest.raises(ValueError, match="joint name 'a b'"):
        urdf_joint(np.eye(4), "base_link", "camera_link", name="a b")
    with pytest.raises(ValueError, match="setup: eye_to_hand or eye_in_hand, got 'hand_in_eye'"):
        mount_frames("hand_in_eye", **FRAMES)
    with pytest.raises(ValueError, match="tool and camera frame are both 'cam'"):
        mount_frames("eye_in_hand", base="base_link", tool="cam", camera="cam")
    # Eye-to-hand does not use the tool frame, so it is not checked there.
    assert mount_frames("eye_to_hand", base="b", tool="", camera="c") == ("b", "c")
    with pytest.raises(ValueError, match="camera frame 'c d'"):
        mount_frames("eye_to_hand", base="b", tool="t", camera="c d")


def test_names_are_quoted_in_both_files():
    """Names with quotes or XML characters stay intact (Python literals, XML attributes)."""
    parent, child = 'ro"bot&<base>', "cam--'era"
    _, a = _launch_arguments(launch_file(np.eye(4), parent, child))
    assert (a["--frame-id"], a["--child-frame-id"]) == (parent, child)
    link, joint = _urdf(urdf_joint(np.eye(4), parent, child))
    assert (joint.find("parent").get("link"), link.get("name")) == (parent, child)


def _manifest_file(tmp_path, setup):
    m = {
        "setup": setup,
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0},
        "target": {"type": "aruco", "dictionary": "DICT_APRILTAG_36h11", "id": 10, "size_m": 0.048},
        "samples": [
            {
                "robot": {"t": [0.3, 0.1, 0.4], "q": [0, 0, 0, 1]},
                "camera_target": {"t": [0, 0, 1.0], "q": [0, 0, 0, 1]},
            }
        ],
    }
    (tmp_path / "rec.yaml").write_text(yaml.safe_dump(m))
    return ["--manifest", str(tmp_path / "rec.yaml"), "--out", str(tmp_path / "o")]


def test_calibrate_py_writes_the_ros_files_with_its_frame_options(tmp_path, monkeypatch):
    """calibrate.py's frame options reach both files; the solver is stubbed with a fixed
    eye-in-hand result (``test_recorded.py``'s end-to-end test runs the real one)."""
    import types

    import squeeze_jax.recorded as rec
    from squeeze_jax.cli import calibrate

    T = _random_T(3)
    meas = types.SimpleNamespace(names=["0", "1", "2"], failed=[])
    monkeypatch.setattr(rec, "measure", lambda m, progress=False: meas)
    monkeypatch.setattr(
        rec, "calibrate_manifest", lambda m, **kw: (_calibration("eye_in_hand", T), None)
    )
    argv = _manifest_file(tmp_path, "eye_in_hand")
    assert calibrate.main(argv + ["--no-compile-cache", "--tool-frame", "flange"]) == 0
    out = tmp_path / "o"
    _, a = _launch_arguments((out / LAUNCH_FILE).read_text())
    assert (a["--frame-id"], a["--child-frame-id"]) == ("flange", "camera_color_optical_frame")
    np.testing.assert_allclose(_T_from_launch(a), T, atol=1e-6)
    link, joint = _urdf((out / URDF_FILE).read_text())
    assert (joint.find("parent").get("link"), link.get("name")) == (
        "flange",
        "camera_color_optical_frame",
    )
    np.testing.assert_allclose(_T_from_urdf(joint), T, atol=1e-8)
    ros = json.loads((out / "calibration.json").read_text())["ros"]
    assert ros.endswith("--frame-id flange --child-frame-id camera_color_optical_frame")


def test_calibrate_py_refuses_a_bad_frame_before_calibrating(tmp_path, capsys):
    from squeeze_jax.cli import calibrate

    argv = _manifest_file(tmp_path, "eye_in_hand")
    with pytest.raises(SystemExit) as e:
        calibrate.main(argv + ["--no-compile-cache", "--tool-frame", "camera_color_optical_frame"])
    assert e.value.code == 2
    assert "tool and camera frame are both 'camera_color_optical_frame'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
