"""Issue 29, items 2-11: every mistake a user makes in a recording is refused with the
field named, listed as a sample not used, or refused by the plausibility gate with its
cause; never a confident wrong calibration. One test per item (each failed on the code
before the fix), then a property test that mutates valid manifests field by field."""

from __future__ import annotations

import json
import os
import re
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from squeeze_jax.recorded import (
    CalibrationError,
    ManifestError,
    calibrate_recording,
    detect,
    from_folder,
    load_manifest,
    manifest,
    measure,
)
from squeeze_jax.testing import (
    fuzz_examples,
    rebuild_recording,
    simulated_recording,
    tf_dict,
    written_scalar_first,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return rebuild_recording(tmp_path_factory.mktemp("charuco"))


@pytest.fixture(scope="module")
def measured(folder):
    """The shared ChArUco recording's 15 detections: (T_R_E, T_C_M)."""
    meas = measure(from_folder(folder))
    assert len(meas.names) == 15
    return meas.T_R_E, meas.T_C_M


# --------------------------------------------------------------------------- item 2


@pytest.mark.parametrize(
    "mistake, cause",
    [
        ("scalar_first", "samples[*].robot.q: the robot quaternions were written scalar-first"),
        ("inverted", "samples[*].robot: the robot poses are the base in the tool"),
        ("eye_in_hand", "setup: the recording is eye_to_hand, not eye_in_hand"),
    ],
)
def test_item_2_usual_mistakes_are_refused_with_their_cause(measured, mistake, cause):
    """Quaternions written scalar-first, robot poses inverted, the wrong setup: the camera
    would land 220 / 1859 / 1780 mm off with 107 / 132 / 225 mm rms residuals. Refused,
    and the cause found by undoing it."""
    T_R_E, T_C_M = measured
    setup = "eye_in_hand" if mistake == "eye_in_hand" else "eye_to_hand"
    T = {"scalar_first": written_scalar_first(T_R_E), "inverted": np.linalg.inv(T_R_E)}.get(
        mistake, T_R_E
    )
    with pytest.raises(CalibrationError, match="calibration refused") as e:
        calibrate_recording(T, T_C_M, setup=setup, bootstrap=20)
    assert cause in str(e.value), str(e.value)
    # Undone, the same data calibrate (the gate's own limits: 20 mm, 3 deg).
    cal = calibrate_recording(T_R_E, T_C_M, bootstrap=20)
    assert cal.plausibility["plausible"] and cal.plausibility["rms_t_m"] < 0.01


# --------------------------------------------------------------------------- item 3


def test_item_3_images_resized_after_the_intrinsics_were_measured(folder, tmp_path, capsys):
    """Images downscaled to 800x600 with the intrinsics still for 1600x1200: the camera
    landed 772 mm off (rms 166 mm). Refused before any solve, naming the cause."""
    import shutil

    from squeeze_jax.cli import calibrate

    small = tmp_path / "small"
    shutil.copytree(folder, small)
    for p in (small / "images").glob("*.png"):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(p), cv2.resize(img, (800, 600), interpolation=cv2.INTER_AREA))
    rc = calibrate.main(["--manifest", str(small), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "camera: the principal point (789.7, 627.3) is outside the 800x600 image" in err
    assert "were the images resized?" in err
    assert not (tmp_path / "out" / "calibration.json").exists()


# --------------------------------------------------------------------------- item 4


def test_item_4_duplicated_samples_do_not_shrink_the_intervals():
    """Every sample listed three times shrank the 95 % intervals by sqrt(3)."""
    T_R_E, T_C_M, _, _ = simulated_recording(np.random.default_rng(11), k=12)
    once = calibrate_recording(T_R_E, T_C_M, bootstrap=40, seed=3)
    thrice = calibrate_recording(
        np.concatenate([T_R_E] * 3), np.concatenate([T_C_M] * 3), bootstrap=40, seed=3
    )
    assert len(thrice.dropped) == 24
    assert all("duplicate of sample" in d["reason"] for d in thrice.dropped)
    np.testing.assert_allclose(thrice.intervals["t_m"], once.intervals["t_m"], atol=1e-9)
    np.testing.assert_allclose(thrice.T_fixed, once.T_fixed, atol=1e-9)


def test_item_4_repeated_poses_are_one_pose_and_one_image_under_two_poses_is_dropped():
    rng = np.random.default_rng(12)
    T_R_E, T_C_M, _, _ = simulated_recording(rng, k=12)
    # Two images at each of the first four poses (another noise draw of the target).
    T_C_M2 = T_C_M[:4] @ np.asarray(
        [np.eye(4) + np.pad(rng.normal(0, 2e-4, (3, 1)), ((0, 1), (3, 0))) for _ in range(4)]
    )
    cal = calibrate_recording(
        np.concatenate([T_R_E, T_R_E[:4]]), np.concatenate([T_C_M, T_C_M2]), bootstrap=40
    )
    assert cal.dropped == [] and len(cal.used) == 16 and cal.intervals["poses"] == 12
    # The same image (target pose) listed under two different robot poses: both dropped.
    T_bad = T_C_M.copy()
    T_bad[5] = T_bad[2]
    cal = calibrate_recording(T_R_E, T_bad, bootstrap=40)
    assert sorted(d["sample"] for d in cal.dropped[:2]) == ["2", "5"]
    assert "same target pose as sample" in cal.dropped[0]["reason"]


# --------------------------------------------------------------------------- item 5


def _camera_target_manifest(T_R_E, T_C_M, **over) -> dict:
    def tq(T):
        return {
            "t": T[:3, 3].tolist(),
            "q": Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
        }

    m = {
        "setup": "eye_to_hand",
        "samples": [
            {"robot": tq(a), "camera_target": tq(b), "name": f"s{i}"}
            for i, (a, b) in enumerate(zip(T_R_E, T_C_M))
        ],
    }
    m.update(over)
    return m


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--consensus-k", "nan", "a finite number > 0"),
        ("--consensus-k", "-3", "a finite number > 0"),
        ("--bootstrap", "0", "an integer >= 20"),
        ("--bootstrap", "-5", "an integer >= 20"),
    ],
)
def test_item_5_bad_arguments_are_refused(tmp_path, capsys, flag, value, message):
    """--consensus-k nan dropped 11 of 15 samples and exited 0, -3 dropped 9;
    --bootstrap 0 and -5 ended in tracebacks."""
    from squeeze_jax.cli import calibrate

    T_R_E, T_C_M, _, _ = simulated_recording(np.random.default_rng(13), k=12)
    path = tmp_path / "rec.yaml"
    path.write_text(yaml.safe_dump(_camera_target_manifest(T_R_E, T_C_M)))
    with pytest.raises(SystemExit) as e:
        calibrate.main(["--manifest", str(path), "--out", str(tmp_path / "o"), flag, value])
    assert e.value.code == 2
    assert f"argument {flag}: {message}" in capsys.readouterr().err
    name = flag[2:].replace("-", "_")
    kw = {name: float(value) if name == "consensus_k" else int(value)}
    with pytest.raises(ValueError, match=f"^{name}: "):
        calibrate_recording(T_R_E, T_C_M, **kw)


# --------------------------------------------------------------------------- item 6


def test_item_6_unreadable_images_are_samples_not_used(folder, tmp_path, capsys):
    """A truncated, empty or random-bytes image, a folder or a text file given as an
    image aborted the whole run with a message naming no sample; each is now one sample
    not used, with its reason, and the others calibrate."""
    import shutil

    from squeeze_jax.cli import calibrate

    rec = tmp_path / "rec"
    shutil.copytree(folder, rec)
    img = rec / "images"
    data = (img / "0.png").read_bytes()
    (img / "0.png").write_bytes(data[: len(data) // 2])  # truncated
    (img / "1.png").write_bytes(b"")  # empty
    (img / "3.png").write_bytes(np.random.default_rng(0).bytes(4096))  # random bytes
    (img / "4.png").unlink()
    (img / "4.png").mkdir()  # a folder
    (img / "5.png").write_text("not an image\n")  # a text file
    rc = calibrate.main(["--manifest", str(rec), "--out", str(tmp_path / "o"), "--bootstrap", "20"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    res = json.loads((tmp_path / "o" / "calibration.json").read_text())
    why = {f["sample"]: f["reason"] for f in res["samples_without_target"]}
    assert "not an image OpenCV can decode" in why["0"], why
    assert "is empty" in why["1"] and "not an image OpenCV can decode" in why["3"]
    assert "is a folder" in why["4"] and "not an image OpenCV can decode" in why["5"]
    assert "not used: sample 4:" in out.out


def test_item_6_an_image_that_is_a_fifo_does_not_hang(tmp_path):
    """An image path that is a FIFO blocked the reader forever."""
    fifo = tmp_path / "0.png"
    os.mkfifo(fifo)
    box = {}
    target = {"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size_m": 0.1}
    t = threading.Thread(target=lambda: box.update(d=detect(fifo, target, np.eye(3))), daemon=True)
    t.start()
    t.join(10)
    assert not t.is_alive(), "detect blocked on a FIFO"
    assert not box["d"].ok and "not a regular file" in box["d"].reason


# --------------------------------------------------------------------------- items 7-9


def _image_manifest(**over):
    m = {
        "setup": "eye_to_hand",
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0},
        "target": {"type": "aruco", "dictionary": "DICT_APRILTAG_36h11", "id": 10, "size_m": 0.048},
        "samples": [{"robot": {"t": [0.3, 0.1, 0.4], "q": [0, 0, 0, 1]}, "image": "0.png"}],
    }
    m.update(over)
    return m


CHARUCO = {"type": "charuco", "dictionary": "DICT_6X6_250", "squares": [5, 7],
           "square_m": 0.036, "marker_m": 0.018}  # fmt: skip
CHESS = {"type": "chessboard", "inner_corners": [9, 6], "square_m": 0.025}


@pytest.mark.parametrize(
    "edit, field",
    [
        # item 7: wrong types, refused at load time with the field named
        (lambda m: m["camera"].update(dist="0 0 0 0 0"), "camera.dist"),
        (lambda m: m["camera"].update(dist={"k1": 0.1}), "camera.dist"),
        (lambda m: m.update(target=dict(CHARUCO, squares=[5])), "target.squares"),
        (lambda m: m.update(target=dict(CHARUCO, squares="5x7")), "target.squares"),
        (lambda m: m.update(target=dict(CHESS, inner_corners=[9])), "target.inner_corners"),
        (lambda m: m["target"].update(id="ten"), "target.id"),
        (lambda m: m.update(target=dict(CHARUCO, marker_m=0.05)), "target.marker_m"),
        (lambda m: m["target"].update(dictionary="ArucoDetector"), "target.dictionary"),
        (lambda m: m["target"].update(dictionary="CORNER_REFINE_SUBPIX"), "target.dictionary"),
        (lambda m: m["camera"].update(fx=True), "camera.fx"),
        (lambda m: m["target"].update(size_m=True), "target.size_m"),
        (lambda m: m["target"].update(id=587), "target.id"),  # not in DICT_APRILTAG_36h11
        # item 8: keys nobody reads, and a sample that says two things
        (lambda m: m["camera"].update(distortion=[0.1, 0, 0, 0]), "camera.distortion"),
        (lambda m: m["camera"].update(k1=0.1), "camera.k1"),
        (
            lambda m: m["samples"][0].update(camera_target={"t": [0, 0, 1], "q": [0, 0, 0, 1]}),
            r"samples\[0\]",
        ),
        (lambda m: m["samples"][0]["robot"].update(frame="base"), r"samples\[0\].robot.frame"),
        (lambda m: m.update(cameras={}), "cameras"),
    ],
)
def test_items_7_8_manifest_fields_are_typed_and_unknown_keys_refused(tmp_path, edit, field):
    (tmp_path / "0.png").write_bytes(b"x")
    m = _image_manifest()
    edit(m)
    with pytest.raises(ManifestError, match=f"^rec.yaml: {field}: "):
        manifest.parse(m, base_dir=tmp_path, where="rec.yaml")


def test_item_9_target_poses_in_millimetres_are_refused(tmp_path):
    """camera_target (and easy_handeye's tracking) in millimetres was accepted; the run
    later failed with "no solver gave a valid answer", which says nothing about units."""
    T_R_E, T_C_M, _, _ = simulated_recording(np.random.default_rng(14), k=10)
    mm = T_C_M.copy()
    mm[:, :3, 3] *= 1000
    with pytest.raises(ManifestError, match=r"samples\[\*\].camera_target.t: .* millimetres"):
        manifest.parse(_camera_target_manifest(T_R_E, mm), where="rec.yaml")
    doc = {
        "parameters": {"calibration_type": "eye_on_base"},
        "samples": [
            {
                "robot": tf_dict(np.linalg.inv(a)),
                "tracking": tf_dict(b),
            }
            for a, b in zip(T_R_E, mm)
        ],
    }
    p = tmp_path / "rec.samples"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ManifestError, match="camera_target.t: .* millimetres"):
        load_manifest(p)


# --------------------------------------------------------------------------- item 10


def _ic_folder(tmp_path):
    """A copy of the recording's industrial_calibration files (images as empty stand-ins:
    these checks come before any image is read)."""
    import shutil

    data = ROOT / "tests" / "data" / "charuco_eye_to_hand"
    f = tmp_path / "ic"
    shutil.copytree(data / "poses", f / "poses")
    shutil.copy(data / "cal_data.yaml", f / "cal_data.yaml")
    (f / "images").mkdir()
    for i in range(16):
        (f / "images" / f"{i}.png").write_bytes(b"")
    return f


def _edit_cal(f, fn):
    text = (f / "cal_data.yaml").read_text()
    (f / "cal_data.yaml").write_text(fn(text))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: _edit_cal(f, lambda t: t + "\nevil: !!python/object/apply:os.system [ls]\n"),
         "cal_data.yaml: a tag this reader does not build"),
        (lambda f: _edit_cal(f, lambda t: t.replace("  fx: 1352.02747\n", "")),
         "cal_data.yaml: intrinsics.fx: missing"),
        (lambda f: _edit_cal(f, lambda t: t.replace("  rows: 7\n", "")),
         "cal_data.yaml: target_finder.rows: missing"),
        (lambda f: _edit_cal(f, lambda t: ""),
         "cal_data.yaml: empty"),
        (lambda f: (f / "poses" / "3.yaml").unlink(),
         r"cal_data.yaml: data\[3\].pose \(poses/3.yaml\): cannot read"),
        (lambda f: _edit_cal(f, lambda t: t.replace("poses/3.yaml", "../../etc/passwd")),
         r"cal_data.yaml: data\[3\].pose: '../../etc/passwd' points outside"),
        (lambda f: _edit_cal(f, lambda t: t.replace("  fx: 1352.02747", "  fx: true")),
         "cal_data.yaml: intrinsics.fx: a number > 0"),
        (lambda f: (f / "poses" / "5.yaml").write_text("x: 1\ny: 2\n"),
         r"data\[5\].pose \(poses/5.yaml\): z: missing"),
    ],
)  # fmt: skip
def test_item_10_industrial_calibration_folders_name_the_file_and_field(tmp_path, edit, message):
    """A python tag, a missing fx or rows, an empty cal_data.yaml, a missing pose file and
    a pose path out of the folder gave raw ConstructorError / KeyError / AttributeError /
    FileNotFoundError / TypeError tracebacks."""
    f = _ic_folder(tmp_path)
    edit(f)
    with pytest.raises(ManifestError, match=message):
        from_folder(f)


# --------------------------------------------------------------------------- item 11


def test_item_11_a_yaml_alias_bomb_is_refused(tmp_path):
    """A 467-byte alias bomb exhausted the memory (2 GB, tenfold per extra line)."""
    lines = ["setup: eye_to_hand", 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcde", "bcdef"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    lines.append("samples: [{robot: {t: *f, q: [0, 0, 0, 1]}, camera_target: {t: *f, q: *f}}]")
    p = tmp_path / "bomb.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 600
    with pytest.raises(ManifestError, match="alias bomb"):
        load_manifest(p)


# --------------------------------------------------------------------------- the property test

# A valid recording (camera_target samples: no images, so each calibration takes a second)
# whose manifest also carries a camera and a target block, so that their fields mutate too.
_REC = simulated_recording(np.random.default_rng(21), k=12)
_BASE = _camera_target_manifest(
    _REC[0],
    _REC[1],
    camera={"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "dist": [0.0] * 5,
            "resolution": [640, 480]},
    target={"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size_m": 0.2},
)  # fmt: skip


def _paths(d, prefix=""):
    """Every (path, value) in the manifest: a path is a tuple of keys / indices."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        p = (*prefix, k)
        out.append((p, v))
        if isinstance(v, dict | list) and not (
            isinstance(v, list) and v and not isinstance(v[0], dict | list)
        ):
            out.extend(_paths(v, p))
    return out


def _name(path) -> str:
    s = ""
    for k in path:
        s += f"[{k}]" if isinstance(k, int) else (f".{k}" if s else k)
    return s


_EXTRA = ["k1", "distortion", "frame", "units", "scale"]


def _mutate(data, kind, path, pick):
    """One mutation of kind ``kind`` at ``path`` (``pick`` in [0, 1) picks among options):
    ``(mutated copy, the field name a refusal must give)``, or None if the kind does not
    apply there."""
    m = json.loads(json.dumps(data))
    if path == ():
        if kind != "extra":
            return None
        key = _EXTRA[int(pick * 5)]
        m[key] = 0.1
        return m, key
    *head, last = path
    parent = m
    for k in head:
        parent = parent[k]
    v = parent[last]
    nums = isinstance(v, int | float) and not isinstance(v, bool)
    numlist = isinstance(v, list) and v and all(isinstance(x, int | float) for x in v)
    field = _name(path)
    if kind == "type":
        parent[last] = [True, "0.5", None, {"x": 1}, [v]][int(pick * 5)]
    elif kind == "unit" and (nums or numlist):
        parent[last] = [x * 1000 for x in v] if numlist else v * 1000
    elif kind == "sign" and (nums or numlist):
        parent[last] = [-x for x in v] if numlist else -v
    elif kind == "order" and isinstance(v, list) and len(v) > 1:
        parent[last] = v[::-1]
    elif kind == "missing":
        del parent[last]
    elif kind == "extra" and isinstance(v, dict):
        key = _EXTRA[int(pick * 5)]
        v[key] = 0.1
        field = f"{field}.{key}"
    else:
        return None
    return m, field


_ALL_PATHS = [(), *(p for p, _ in _paths(_BASE))]


@pytest.fixture(scope="module")
def base_calibration():
    return calibrate_recording(_REC[0], _REC[1], bootstrap=20)


@pytest.mark.fuzz
@pytest.mark.slow
@settings(max_examples=fuzz_examples(40))
@given(
    path=st.sampled_from(_ALL_PATHS),
    kind=st.sampled_from(["type", "unit", "sign", "order", "missing", "extra"]),
    pick=st.floats(0, 0.999),
)
def test_every_mutation_is_refused_naming_its_field_or_calibrates_the_same(
    base_calibration, path, kind, pick
):
    """A manifest mutated in one field (its type, unit, sign, order; missing; an extra
    key) is refused with that field (or the block holding it) named, or calibrates within
    3 mm and 0.3 deg of the unmutated one (a sample the consensus step drops, a
    quaternion's sign, the samples' order)."""
    from squeeze_jax.recorded import calibrate_manifest

    out = _mutate(_BASE, kind, path, pick)
    assume(out is not None)
    m, field = out
    try:
        cal, _ = calibrate_manifest(manifest.parse(m, where="rec.yaml"), bootstrap=20)
    except (ManifestError, CalibrationError) as e:
        msg = str(e)
        # The field itself, its "[*]" form for a per-sample field, or a block above it.
        names = [field, re.sub(r"^samples\[\d+\]", "samples[*]", field)]
        names += [_name(path[:i]) for i in range(1, len(path))]
        assert any(f"rec.yaml: {n}" in msg for n in names), (kind, field, msg)
        return
    ref = base_calibration
    dt = np.linalg.norm(cal.T_fixed[:3, 3] - ref.T_fixed[:3, 3])
    dR = Rotation.from_matrix(cal.T_fixed[:3, :3].T @ ref.T_fixed[:3, :3]).magnitude()
    assert dt < 0.003 and np.degrees(dR) < 0.3, (kind, field, dt, np.degrees(dR), cal.dropped)
