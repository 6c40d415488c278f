"""squeeze_jax.core.schema: the typed fields and the safe YAML reader every user file goes
through (manifests, cell files, industrial_calibration folders)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from squeeze_jax.core.schema import Fields, SchemaError, inside, load_yaml

F = Fields("rec.yaml")


def _refused(match, fn, *a, **kw):
    with pytest.raises(SchemaError, match=match):
        fn(*a, **kw)


def test_numbers_refuse_bools_strings_and_out_of_range():
    assert F.number("camera.fx", 600, lo=0, lo_open=True) == 600.0
    _refused(r"^rec.yaml: camera.fx: a number > 0 \(pixels\), got True$",
             F.number, "camera.fx", True, lo=0, lo_open=True, unit="pixels")  # fmt: skip
    _refused("got '600'", F.number, "camera.fx", "600")
    _refused("got nan", F.number, "camera.fx", float("nan"))
    _refused(r"in \(0, 2\), got 48.0; mm\?", F.number, "size_m", 48, lo=0, hi=2,
             lo_open=True, hi_open=True, hint="mm?")  # fmt: skip
    assert F.integer("target.id", np.int64(10), lo=0) == 10
    for bad in ("ten", 10.0, True, None):
        _refused("target.id: an integer", F.integer, "target.id", bad, lo=0)
    _refused(r"target.id: an integer in \[0, 49\], got 50", F.integer, "target.id", 50, lo=0, hi=49)


def test_arrays_have_their_shape_and_type():
    np.testing.assert_array_equal(F.numbers("q", [0, 0, 0, 1], 4), [0, 0, 0, 1.0])
    np.testing.assert_array_equal(F.numbers("squares", [5, 7], 2, integers=True), [5, 7])
    for bad in ([5], "5x7", [5, 7.5], [5, True], {"a": 1}, [[5, 7]]):
        _refused("squares: 2 integers", F.numbers, "squares", bad, 2, integers=True)
    _refused("m: a 4x4 array", F.numbers, "m", [[1, 2], [3, 4]], (4, 4))
    assert F.numbers("m", np.eye(4).tolist(), (4, 4)).shape == (4, 4)
    _refused(r"in \[0, 1\]", F.numbers, "x", [0.5, 2], 2, lo=0, hi=1)


def test_mappings_name_unknown_and_missing_keys():
    c = {"fx": 1.0, "dist": [0, 0, 0, 0]}
    assert F.mapping("camera", c, required=("fx",), optional=("dist",)) is c
    _refused(r"^rec.yaml: camera.k1: unknown key \(known here: fx, dist\)$", F.mapping,
             "camera", {"fx": 1, "k1": 0}, required=("fx",), optional=("dist",))  # fmt: skip
    _refused("camera.fx: missing", F.mapping, "camera", {}, required=("fx",))
    _refused("camera: a mapping", F.mapping, "camera", [1, 2], required=("fx",))
    _refused("^rec.yaml: setup: one of", F.string, "setup", "hand_in_eye",
             choices=("eye_to_hand", "eye_in_hand"))  # fmt: skip


def test_paths_stay_inside_their_folder(tmp_path):
    assert inside(tmp_path, "poses/0.yaml", "cal", "data[0].pose") == tmp_path / "poses/0.yaml"
    for bad in ("../../etc/passwd", "/etc/passwd", "poses/../../x", 3, ""):
        _refused(r"cal: data\[0\].pose: ", inside, tmp_path, bad, "cal", "data[0].pose")


def test_yaml_bombs_tags_cycles_and_special_files_are_refused(tmp_path):
    # A 467-byte billion-laughs document: nine aliases per level, seven levels (4.8e6 nodes).
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcdef", "bcdefg"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    assert bomb.stat().st_size < 500
    _refused("alias bomb", load_yaml, bomb)
    # A few aliases of a small block are what people write; they load.
    ok = tmp_path / "ok.yaml"
    ok.write_text("cam: &c {fx: 600, fy: 600}\nother: *c\n")
    assert load_yaml(ok) == {"cam": {"fx": 600, "fy": 600}, "other": {"fx": 600, "fy": 600}}
    cyc = tmp_path / "cyc.yaml"
    cyc.write_text("a: &x [1, *x]\n")
    _refused("contains it", load_yaml, cyc)
    tag = tmp_path / "tag.yaml"
    tag.write_text('a: !!python/object/apply:os.system ["echo pwned"]\n')
    _refused("tag this reader does not build", load_yaml, tag)
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    _refused("not valid YAML", load_yaml, bad)
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    _refused("not a regular file", load_yaml, fifo)  # and does not block on it
    _refused("not a regular file", load_yaml, tmp_path)
    _refused("cannot read", load_yaml, tmp_path / "missing.yaml")
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    _refused("not UTF-8", load_yaml, binary)
    # ok.yaml expands to 13 nodes: the root, 2 keys, and the 5-node block twice.
    assert load_yaml(ok, max_nodes=13)["other"]["fy"] == 600
    _refused("more than 12 YAML nodes", load_yaml, ok, max_nodes=12)


def test_intrinsics_plausible_for_real_cameras_and_refused_with_their_cause():
    from squeeze_jax.core.schema import intrinsics_problem as problem

    # The paper's D435 at 640x480, the UR5e cell's Azure Kinect, the shared recording.
    assert problem(614.0474, 614.0447, 320.4499, 244.8173, 640, 480) is None
    assert problem(605.0, 605.0, 638.5, 366.5, 1280, 720) is None
    assert problem(1352.02747, 1356.14287, 789.67065, 627.2995, 1600, 1200) is None
    # The recording's intrinsics on its images downscaled to 800x600, and to 1280x960.
    msg = problem(1352.02747, 1356.14287, 789.67065, 627.2995, 800, 600)
    assert msg.startswith("the principal point (789.7, 627.3) is outside the 800x600 image")
    assert "were the images resized? Then scale fx, fy, cx, cy by 0.49" in msg
    msg = problem(1352.02747, 1356.14287, 789.67065, 627.2995, 1280, 960)
    assert "12 % / 15 % of the 1280x960 image from its centre" in msg and "by 0.789" in msg
    # Written [cx, cy, fx, fy]; a resolution written [height, width].
    assert "given as [cx, cy, fx, fy]?" in problem(320.45, 244.82, 614.05, 614.04, 640, 480)
    assert "resolution written [height, width]?" in problem(614.0, 614.0, 320.4, 244.8, 480, 640)
    # Aspect and field of view.
    assert problem(614.0, 1400.0, 320.0, 240.0, 640, 480).startswith("fy / fx = 2.28")
    assert "field of view" in problem(0.5, 0.5, 320.0, 240.0, 640, 480)
    assert problem(float("nan"), 614.0, 320.0, 240.0, 640, 480).startswith("need finite")
