"""Recorded data (squeeze_jax.recorded, calibrate.py) against OpenCV on a real recording.

The recording is ros-industrial's eye-to-hand ChArUco test set, stored as crops that
detect exactly as the original images (tests/data/charuco_eye_to_hand/README.md).
"""

from __future__ import annotations

import json

import cv2
import jax
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.recorded import (
    ManifestError,
    detect,
    from_easy_handeye,
    from_folder,
    load_manifest,
    manifest,
)
from squeeze_jax.recorded.calibrate import CalibrationError, calibrate_recording
from squeeze_jax.testing import (
    OPENCV_HAND_EYE,
    OPENCV_ROBOT_WORLD,
    distance_to_opencv,
    rebuild_recording,
    simulated_recording,
    tf_dict,
)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return rebuild_recording(tmp_path_factory.mktemp("charuco"))


@pytest.fixture(scope="module")
def detections(folder):
    m = from_folder(folder)
    return m, [detect(s.image, m.target, m.K, m.dist) for s in m.samples]


def test_import_reads_the_board_camera_and_poses(folder):
    m = from_folder(folder)
    assert m.setup == "eye_to_hand" and len(m.samples) == 16
    assert m.target == {
        "type": "charuco",
        "dictionary": "DICT_6X6_250",
        "squares": [5, 7],
        "square_m": 0.036195,
        "marker_m": 0.018256,
    }
    np.testing.assert_allclose(m.K[0, 0], 1352.02747)
    # poses/0.yaml: x y z and the quaternion, scalar last.
    np.testing.assert_allclose(
        m.samples[0].T_R_E[:3, 3], [0.113074204220918, 0.5892802789268905, 0.652673790716681]
    )
    q = Rotation.from_matrix(m.samples[0].T_R_E[:3, :3]).as_quat()
    q_ref = np.array(
        [-0.518597252130659, 0.815637690808429, 0.09319502827772819, 0.2389701531981282]
    )
    assert min(np.abs(q - q_ref).max(), np.abs(q + q_ref).max()) < 1e-9


def test_board_is_found_where_opencv_finds_it(detections):
    m, dets = detections
    board = cv2.aruco.CharucoBoard(
        (5, 7), 0.036195, 0.018256, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    )
    found = []
    for s, d in zip(m.samples, dets):
        img = cv2.imread(str(s.image), cv2.IMREAD_GRAYSCALE)
        cc, ci, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
        n = 0 if ci is None else len(ci)
        assert d.ok == (n >= 6), (s.name, n, d.reason)
        if d.ok:
            obj, pts = board.matchImagePoints(cc, ci)
            np.testing.assert_array_equal(d.image_points, pts.reshape(-1, 2))
            ok, rvec, tvec = cv2.solvePnP(obj, pts, m.K, m.dist, flags=cv2.SOLVEPNP_IPPE)
            rvec, tvec = cv2.solvePnPRefineLM(obj, pts, m.K, m.dist, rvec, tvec)
            np.testing.assert_allclose(d.T_C_M[:3, 3], tvec.ravel(), atol=1e-7)
            assert d.rms_px < 1.1
            found.append(s.name)
    assert len(found) == 15 and "2" not in found  # the dataset README: 15 of 16


@pytest.mark.parametrize("method", sorted(OPENCV_HAND_EYE))
def test_hand_eye_equals_opencv_on_the_same_detections(detections, method):
    """Within 2 mm and 0.1 deg of cv2.calibrateHandEye, same method, same detections.
    Tsai with OpenCV's pair selection (OpenCV >= 4.10 keeps only the pose pairs that
    turn by 17.25-116.42 deg, hand and camera motion both); the others on every pair, as
    OpenCV solves them."""
    m, dets = detections
    T_R_E = np.array([s.T_R_E for s, d in zip(m.samples, dets) if d.ok])
    T_C_M = np.array([d.T_C_M for d in dets if d.ok])
    pa = sj.OPENCV_TSAI_PAIR_ANGLES if method == "tsai" else None
    dt, dr = distance_to_opencv(T_R_E, T_C_M, method, pair_angles=pa)
    assert dt < 0.002 and dr < 0.1, (dt, dr)
    if method == "tsai":  # the same equations on the same pairs: equal to rounding
        with jax.enable_x64(True):
            dt, dr = distance_to_opencv(T_R_E, T_C_M, method, pair_angles=pa)
        assert dt < 1e-9 and dr < 1e-9, (dt, dr)


@pytest.mark.parametrize(
    "method, flag",
    list(OPENCV_ROBOT_WORLD.items()),
)
def test_robot_world_equals_opencv_on_the_same_detections(detections, method, flag):
    """The two robot-world solvers (A_k Y = Z B_k) against cv2.calibrateRobotWorldHandEye:
    within 2 mm and 0.1 deg on the same detections."""
    m, dets = detections
    T_R_E = np.array([s.T_R_E for s, d in zip(m.samples, dets) if d.ok])
    T_C_M = np.array([d.T_C_M for d in dets if d.ok])
    R1, t1, R2, t2 = cv2.calibrateRobotWorldHandEye(
        list(T_C_M[:, :3, :3]), list(T_C_M[:, :3, 3:]), list(T_R_E[:, :3, :3]),
        list(T_R_E[:, :3, 3:]), method=flag,
    )  # fmt: skip
    T_C_R_cv = np.eye(4)
    T_C_R_cv[:3, :3], T_C_R_cv[:3, 3] = R2, t2.ravel()
    T_C_R, _, ok = sj.hand_eye(T_R_E, T_C_M, method=method)
    assert bool(ok)
    A, B = np.linalg.inv(np.asarray(T_C_R, np.float64)), np.linalg.inv(T_C_R_cv)
    dr = np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude())
    dt = np.linalg.norm(A[:3, 3] - B[:3, 3])
    assert dt < 0.002 and dr < 0.1, (dt, dr)


def test_default_tsai_reads_every_pair_and_differs_from_opencv_by_its_selection(detections):
    """Our default Tsai solves on all 105 pose pairs; OpenCV's drops those turning by less
    than 17.25 or more than 116.42 deg (9 here: 6 below, 3 at 118.7-124.9 deg), which
    moves its camera 2.45 mm. Every pair is our default because the selection costs accuracy on
    wide motion sets (docs/handeye.md: 0.749 against 0.542 mm from the truth on average)."""
    m, dets = detections
    T_R_E = np.array([s.T_R_E for s, d in zip(m.samples, dets) if d.ok])
    T_C_M = np.array([d.T_C_M for d in dets if d.ok])
    with jax.enable_x64(True):
        dt, dr = distance_to_opencv(T_R_E, T_C_M, "tsai")
    assert 0.002 < dt < 0.003 and 0.1 < dr < 0.3, (dt, dr)  # measured 2.449 mm, 0.178 deg
    lo, hi = sj.OPENCV_TSAI_PAIR_ANGLES
    i, j = np.triu_indices(len(T_R_E), 1)
    a = Rotation.from_matrix(T_R_E[j, :3, :3] @ np.swapaxes(T_R_E[i, :3, :3], -1, -2))
    b = Rotation.from_matrix(T_C_M[j, :3, :3] @ np.swapaxes(T_C_M[i, :3, :3], -1, -2))
    out = (np.minimum(a.magnitude(), b.magnitude()) < lo) | (
        np.maximum(a.magnitude(), b.magnitude()) > hi
    )
    assert len(i) == 105 and int(out.sum()) == 9, int(out.sum())


@pytest.mark.parametrize("bad", ["t", "r"])
def test_consensus_drops_an_injected_bad_sample(bad):
    rng = np.random.default_rng(1 if bad == "t" else 2)
    T_R_E, T_C_M, T_R_C, _ = simulated_recording(rng)
    err = np.eye(4)
    if bad == "t":
        err[:3, 3] = [0.05, 0, 0]  # 5 cm
    else:
        err[:3, :3] = Rotation.from_rotvec([0, np.deg2rad(10), 0]).as_matrix()
    T_R_E[7] = T_R_E[7] @ err
    cal = calibrate_recording(T_R_E, T_C_M, bootstrap=50)
    assert [d["sample"] for d in cal.dropped] == ["7"]
    assert np.linalg.norm(cal.T_fixed[:3, 3] - T_R_C[:3, 3]) < 0.002
    lo, hi = np.array(cal.intervals["t_m"]).T
    assert np.all(hi > lo) and cal.intervals["n"] > 40


def test_bad_recordings_are_refused_with_a_reason():
    rng = np.random.default_rng(3)
    T_R_E, T_C_M, _, _ = simulated_recording(rng)
    with pytest.raises(CalibrationError, match="at least 4"):
        calibrate_recording(T_R_E[:3], T_C_M[:3])
    # Poses that turn about one axis only.
    p = np.zeros((10, 6))
    p[:, :3] = rng.uniform(0.2, 0.4, (10, 3))
    p[:, 5] = np.linspace(-1, 1, 10)
    T_one = np.asarray(sj.se3.from_pose6(p), np.float64)
    with pytest.raises(CalibrationError, match="one axis"):
        calibrate_recording(T_one, T_C_M[:10])
    with pytest.raises(ValueError, match="tsai_pairs"):
        calibrate_recording(T_R_E, T_C_M, tsai_pairs="some")


def _manifest(**over):
    m = {
        "setup": "eye_to_hand",
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0},
        "target": {"type": "aruco", "dictionary": "DICT_APRILTAG_36h11", "id": 10, "size_m": 0.048},
        "samples": [
            {
                "robot": {"t": [0.3, 0.1, 0.4], "q": [0, 0, 0, 1]},
                "camera_target": {"t": [0, 0, 1.0], "q": [0, 0, 0, 1]},
            }
        ],
    }
    m.update(over)
    return m


@pytest.mark.parametrize(
    "edit, field",
    [
        (
            lambda m: (
                m.pop("camera"),
                m["samples"][0].pop("camera_target"),
                m["samples"][0].update(image="0.png"),
            ),
            "camera",
        ),
        (lambda m: m["camera"].pop("fy"), "camera.fy"),
        (lambda m: m.update(setup="hand_in_eye"), "setup"),
        (lambda m: m["target"].update(size_m=48), r"target.size_m"),
        (lambda m: m["target"].update(dictionary="DICT_7X7_9000"), "target.dictionary"),
        (lambda m: m["samples"][0]["robot"].update(q=[0, 0, 0, 2]), r"samples\[0\].robot.q"),
        (
            lambda m: m["samples"][0].update(robot={"matrix": (2 * np.eye(4)).tolist()}),
            r"samples\[0\].robot.matrix",
        ),
        (
            lambda m: m["samples"][0]["robot"].update(t=[300.0, 100.0, 400.0]),
            r"samples\[\*\].robot.t",
        ),
        (lambda m: m["samples"][0].pop("camera_target"), r"samples\[0\]"),
    ],
)
def test_bad_manifests_name_the_field(edit, field):
    m = _manifest()
    edit(m)
    with pytest.raises(ManifestError, match=f": {field}: "):
        manifest.parse(m, where="rec.yaml")


@pytest.mark.parametrize("setup", ["eye_to_hand", "eye_in_hand"])
def test_easy_handeye_samples_import_in_its_frame_conventions(setup, tmp_path):
    """An easy_handeye2 ``.samples`` file written the way its sampler looks tf up (robot:
    base -> tool for eye-in-hand, tool -> base for eye-on-base; tracking: camera -> marker).
    The import recovers T_R_E and T_C_M (so every solver sees the recording as simulated),
    and easy_handeye's own computation on the file as it stands (cv2.calibrateHandEye)
    gives the truth, which pins down its convention."""
    rng = np.random.default_rng(5)
    T_R_E, T_C_M, T_fixed, T_moving = simulated_recording(rng, k=12)
    if setup == "eye_in_hand":  # camera on the tool (T_E_C = T_fixed), target in the base
        T_E_C, T_R_M = T_fixed, T_moving
        T_C_M = np.linalg.inv(T_E_C) @ np.linalg.inv(T_R_E) @ T_R_M
    robot = T_R_E if setup == "eye_in_hand" else np.linalg.inv(T_R_E)
    kind = {"eye_to_hand": "eye_on_base", "eye_in_hand": "eye_in_hand"}[setup]
    doc = {
        "parameters": {"name": "demo", "calibration_type": kind},
        "samples": [{"robot": tf_dict(a), "tracking": tf_dict(b)} for a, b in zip(robot, T_C_M)],
    }
    path = tmp_path / "demo.samples"
    path.write_text(yaml.safe_dump(doc))
    m = load_manifest(path)
    assert m.setup == setup and m.K is None and len(m.samples) == 12
    np.testing.assert_allclose(np.array([s.T_R_E for s in m.samples]), T_R_E, atol=1e-6)
    np.testing.assert_allclose(np.array([s.T_C_M for s in m.samples]), T_C_M, atol=1e-6)
    # easy_handeye's own computation: the file's transforms straight into OpenCV.
    R, t = cv2.calibrateHandEye(
        robot[:, :3, :3],
        robot[:, :3, 3],
        T_C_M[:, :3, :3],
        T_C_M[:, :3, 3],
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    assert np.linalg.norm(t.ravel() - T_fixed[:3, 3]) < 0.002
    assert np.degrees(Rotation.from_matrix(R.T @ T_fixed[:3, :3]).magnitude()) < 0.1
    # An empty calibration_type needs the setup from the caller.
    doc["parameters"]["calibration_type"] = ""
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ManifestError, match="calibration_type: empty"):
        from_easy_handeye(path)
    assert from_easy_handeye(path, setup=setup).setup == setup
    with pytest.raises(ManifestError, match=r"samples\[3\].robot.rotation: missing"):
        doc["samples"][3]["robot"].pop("rotation")
        path.write_text(yaml.safe_dump(doc))
        from_easy_handeye(path, setup=setup)


@pytest.mark.slow
def test_calibrate_py_end_to_end(folder, detections, tmp_path):
    """calibrate.py on the recording; with ``--tsai-pairs opencv`` each solver's closed
    form in calibration.json is OpenCV's with the same method, on the same detections,
    within 2 mm and 0.1 deg."""
    from squeeze_jax.cli import calibrate

    out = tmp_path / "calib"
    argv = ["--manifest", str(folder), "--out", str(out), "--bootstrap", "40"]
    assert calibrate.main(argv + ["--tsai-pairs", "opencv"]) == 0
    res = json.loads((out / "calibration.json").read_text())
    assert res["tsai_pairs"] == "opencv"
    m, dets = detections
    T_R_E = np.array([s.T_R_E for s, d in zip(m.samples, dets) if d.ok])
    T_C_M = np.array([d.T_C_M for d in dets if d.ok])
    G = np.linalg.inv(T_R_E)
    for method, flag in OPENCV_HAND_EYE.items():
        R, t = cv2.calibrateHandEye(
            G[:, :3, :3], G[:, :3, 3], T_C_M[:, :3, :3], T_C_M[:, :3, 3], method=flag
        )
        T = np.array(res["methods"][method]["T_fixed"]["matrix"])
        dr = np.degrees(Rotation.from_matrix(R.T @ T[:3, :3]).magnitude())
        assert np.linalg.norm(T[:3, 3] - t.ravel()) < 0.002 and dr < 0.1, method
    assert res["setup"] == "eye_to_hand" and res["method"] in sj.calibration.HAND_EYE_METHODS
    assert [f["sample"] for f in res["samples_without_target"]] == ["2"]
    t = np.array(res["T_R_C"]["t"])
    # OpenCV's methods on all 15 detections spread over 6-7 mm around (-0.031, 1.269, 0.279).
    assert np.linalg.norm(t - [-0.0309, 1.2693, 0.2786]) < 0.02
    assert res["ros"].startswith("ros2 run tf2_ros static_transform_publisher --x ")
    assert (out / "calibration.yaml").exists() and (out / "residuals.png").stat().st_size > 0


def test_a_target_never_found_is_a_clear_error(tmp_path, capsys):
    from squeeze_jax.cli import calibrate

    (tmp_path / "images").mkdir()
    for i in range(5):
        cv2.imwrite(str(tmp_path / "images" / f"{i}.png"), np.full((480, 640), 128, np.uint8))
    m = _manifest()
    m["samples"] = [
        {"robot": {"t": [0.3, 0.1 * i, 0.4], "q": [0, 0, 0, 1]}, "image": f"images/{i}.png"}
        for i in range(5)
    ]
    (tmp_path / "rec.yaml").write_text(yaml.safe_dump(m))
    rc = calibrate.main(["--manifest", str(tmp_path / "rec.yaml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "target was found in none of the 5 images" in err, err
    assert not (tmp_path / "o" / "calibration.json").exists()
