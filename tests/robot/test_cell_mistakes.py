"""A careless user's cell files (issue 29, items 12-14): each mistake is refused naming the
field, or the cell is the one meant.

- item 12: lengths in millimetres (``camera.pose``, ``target.pose``) are refused with a unit
  hint, and ``check_cell`` no longer counts a gripper or a marker 1 km away (a dot inside
  the image) as seen;
- item 13: intrinsics in another order and a resolution written ``[height, width]`` are
  refused, with the likely cause;
- item 14: ``load_cell`` caches by content, so an edited MJCF (or a file it includes)
  gives the new scene in the same process;
- the schema: every key typed and known at every level;
- a Hypothesis property test mutates the shipped cells' fields one at a time (type, unit,
  sign, order, missing, extra, another name, and equivalent rewrites) and checks that each
  mutation is refused naming the field, or compiles to the same scene, boxes and steps.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import string
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml
from hypothesis import event, given, settings
from hypothesis import strategies as st

import squeeze_jax as sj
from squeeze_jax.robot.cell import CellError, cell_from_dict, check_cell, load_cell, shipped_cells
from squeeze_jax.testing import fuzz_examples

ROOT = Path(__file__).resolve().parents[2]
CELLS = shipped_cells()
GEN3 = CELLS["gen3_lite"]


def _spec(name="gen3_lite"):
    return yaml.safe_load(CELLS[name].read_text())


def _build(spec, name="gen3_lite", check=False, where="bad.yaml"):
    return cell_from_dict(spec, base_dir=CELLS[name].parent, where=where, check=check)


def _refused(spec, field, name="gen3_lite", check=False, match=""):
    """The CellError of ``spec``, asserting it names ``field`` first."""
    with pytest.raises(CellError, match=f"^bad.yaml: {re.escape(field)}: {match}") as e:
        _build(spec, name, check=check)
    return str(e.value)


@pytest.fixture(scope="module")
def gen3():
    """The shipped Gen3 Lite cell, unchecked (check_cell is what some tests exercise)."""
    return _build(_spec(), check=False, where=str(GEN3))


# --------------------------------------------------------------------------- item 12


def test_camera_pose_in_millimetres_is_refused_with_a_unit_hint():
    s = _spec()
    s["camera"]["pose"] = [300.0, -1000.0, 200.0, -math.pi / 2, 0.0, 0.0]
    msg = _refused(s, "camera.pose")
    assert "millimetres" in msg and "1063 m" in msg


def test_target_pose_in_millimetres_is_refused_with_a_unit_hint():
    s = _spec()
    s["target"]["pose"] = [0.0, -50.0, 0.0, -math.pi / 2, 0.0, 0.0]
    msg = _refused(s, "target.pose")
    assert "millimetres" in msg and "50 m from the tool frame" in msg


def _moved(T, scale):
    T = np.array(T, np.float64)
    T[:3, 3] *= scale
    return T


def test_check_cell_does_not_see_a_gripper_1_km_away(gen3):
    """The root of item 12: the gripper 1 km away projects inside the image (as a dot), so
    the view check said 1.0. ``check_cell`` now needs it 20 px across and <= 20 m away.
    The unit guard of the parser is bypassed: the scene's camera is moved directly."""
    T_R_C = np.linalg.inv(np.asarray(gen3.scene.T_C_R, np.float64))
    far = np.linalg.inv(_moved(T_R_C, 1000.0))  # the camera pose read in millimetres
    sc = gen3.scene.replace(T_C_R=far.astype(np.float32))
    # The env's own test says "in view" at every pose of the box (the projection is right:
    # a dot inside the image) ...
    p6 = sj.sample_pose6(jax.random.PRNGKey(0), (64,), gen3.ranges)
    assert bool(np.all(np.asarray(sj.validity.in_view(sc, sj.se3.from_pose6(p6)))))
    with pytest.raises(CellError, match=r"^mm.yaml: camera.pose: .* median distance is 10\d\d m"):
        check_cell(dataclasses.replace(gen3, scene=sc), where="mm.yaml")
    # ... and the shipped cell passes, seeing both at about 1 m and 100+ px.
    out = check_cell(gen3, where=str(GEN3))
    assert out["gripper_seen"] == 1.0 and out["marker_seen"] == 1.0
    assert 0.8 < out["gripper_m"] < 1.2 and out["gripper_px"] > 100


def test_check_cell_does_not_see_a_marker_50_m_from_the_tool(gen3):
    sc = gen3.scene
    T_6_E = np.asarray(sc.T_6_E, np.float64)
    T_E_M = np.linalg.inv(T_6_E) @ np.asarray(sc.T_6_M, np.float64)
    T_6_M = T_6_E @ _moved(T_E_M, 1000.0)  # target.pose read in millimetres
    bad = dataclasses.replace(gen3, scene=sc.replace(T_6_M=T_6_M.astype(np.float32)))
    with pytest.raises(CellError, match=r"^mm.yaml: target.pose: the camera sees the marker"):
        check_cell(bad, where="mm.yaml")


# --------------------------------------------------------------------------- item 13


@pytest.mark.parametrize(
    "name, camera, field, cause",
    [
        # [cx, cy, fx, fy] (the gen3 version, cy = 614 > 480, was refused already)
        ("ur5e", {"intrinsics": [638.5, 366.5, 605.0, 605.0]}, "camera.intrinsics", "[cx, cy"),
        # K's entries row by row: [fx, cx, fy, cy]
        (
            "gen3_lite",
            {"intrinsics": [614.0474, 320.4499, 614.0447, 244.8173]},
            "camera.intrinsics",
            "[fx, cx, fy, cy]",
        ),
        ("gen3_lite", {"resolution": [480, 640]}, "camera.resolution", "[height, width]"),
        ("ur5e", {"resolution": [720, 1280]}, "camera.resolution", "[height, width]"),
        # Intrinsics of the 1280x720 stream with the 640x360 resolution.
        ("ur5e", {"resolution": [640, 360]}, "camera.intrinsics", "resized"),
    ],
)
def test_intrinsics_in_another_order_or_resolution_are_refused(name, camera, field, cause):
    s = _spec(name)
    s["camera"].update(camera)
    msg = _refused(s, field, name)
    assert cause in msg, msg
    # Both fields are quoted, since either can be the wrong one.
    assert "camera.intrinsics [fx, fy, cx, cy] =" in msg and "camera.resolution" in msg


def test_the_shipped_and_the_papers_intrinsics_are_plausible():
    from squeeze_jax.core.schema import intrinsics_problem

    assert intrinsics_problem(614.0, 614.0, 320.4, 244.8, 640, 480) is None  # paper's D435
    for name in CELLS:
        fx, fy, cx, cy = _spec(name)["camera"]["intrinsics"]
        W, H = _spec(name)["camera"]["resolution"]
        assert intrinsics_problem(fx, fy, cx, cy, W, H) is None, name


# --------------------------------------------------------------------------- item 14


def _cell_dir(tmp_path, include: bool):
    """A copy of the Gen3 Lite MJCF (optionally behind an ``<include>``) and a cell file."""
    xml = (ROOT / "assets" / "gen3_lite_scene.xml").read_text()
    (tmp_path / "arm.xml").write_text(xml)
    mjcf = "arm.xml"
    if include:
        (tmp_path / "main.xml").write_text(
            '<mujoco model="main"><include file="arm.xml"/></mujoco>'
        )
        mjcf = "main.xml"
    s = _spec()
    s["mjcf"] = mjcf
    (tmp_path / "cell.yaml").write_text(yaml.safe_dump(s))
    return tmp_path / "cell.yaml", tmp_path / "arm.xml"


@pytest.mark.parametrize("include", [False, True], ids=["mjcf", "included"])
def test_an_edited_mjcf_gives_the_new_scene_in_the_same_process(tmp_path, include):
    cell_file, arm = _cell_dir(tmp_path, include)
    a = load_cell(cell_file, check=False)
    assert load_cell(cell_file, check=False) is a  # unchanged files: the cached cell
    xml = arm.read_text()
    old = '<joint name="joint_1" range="-2.68 2.68"/>'
    assert xml.count(old) == 1
    arm.write_text(xml.replace(old, old.replace("2.68 2.68", "2.5 2.5")))
    b = load_cell(cell_file, check=False)
    assert float(b.scene.q_high[0]) == pytest.approx(2.5)
    assert float(a.scene.q_high[0]) == pytest.approx(2.68)


# --------------------------------------------------------------------------- the schema


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda s: s["target"].update(size=True), "target.size"),
        (lambda s: s.update(home=[False, -0.28, 1.309, 0.0, -1.047, 0.0]), "home"),
        (lambda s: s.update(home=[0.0, -16.0, 75.0, 0.0, -60.0, 0.0]), "home"),  # degrees
        (lambda s: s["camera"].update(resolution=[640.5, 480]), "camera.resolution"),
        (lambda s: s["ranges"]["episode"].update(colour="red"), "ranges.episode.colour"),
        (lambda s: s["ranges"].update(test={"low": [0] * 6, "high": [0] * 6}), "ranges.test"),
        (lambda s: s.update(steps={"t": 0.01, "rot": 0.03}), "steps.rot"),
        (lambda s: s.update(steps={"t": 10}), "steps.t"),  # millimetres
        (lambda s: s["target"].update(id=True), "target.id"),
        (lambda s: s.update(name=7), "name"),
        (lambda s: s.update(mjcf=["a.xml"]), "mjcf"),
        (lambda s: s["camera"].update(pose=[0.3, -1.0, 0.2, -90.0, 0.0, 0.0]), "camera.pose"),
        (lambda s: s["ranges"]["data"].update(low=[200, -200, 100, 0, 0, 0]), "ranges.data.low"),
    ],
)
def test_every_field_is_typed_and_known(edit, field):
    s = _spec()
    edit(s)
    _refused(s, field)


# --------------------------------------------------------------------------- property test

BASES = {name: _spec(name) for name in sorted(CELLS)}
# The documented schema (docs/cell.md), as this test reads it: which keys are required,
# which values are lengths (m), angles (rad), positive numbers or names.
REQUIRED = {"mjcf", "camera", "ranges", "camera.pose", "camera.intrinsics", "camera.resolution"}
REQUIRED |= {f"ranges.{b}{e}" for b in ("episode", "data") for e in ("", ".low", ".high")}
POSES = ("camera.pose", "target.pose")  # [x, y, z] m + [rx, ry, rz] rad
BOX_ENDS = tuple(f"ranges.{b}.{e}" for b in ("episode", "data") for e in ("low", "high"))
POSITIVE = ("camera.intrinsics", "camera.resolution", "target.size")
OTHER_NAMES = {  # misspelt names (a real other name, e.g. the UR5e's "flange", is a cell)
    "site": "tool_frme",
    "camera.name": "realsens",
    "target.site": "markr",
    "target.type": "apriltag",
    "target.dictionary": "DICT_5X5_100",
    "target.id": 7,
    "mjcf": "no_such_arm.xml",
}
_KNOWN = {"name", "description", "mjcf", "site", "camera", "target", "home", "ranges", "steps"}
_KNOWN |= {"pose", "intrinsics", "resolution", "type", "dictionary", "id", "size"}
_KNOWN |= {"episode", "data", "low", "high", "t", "r"}
_TEXT = st.text(string.ascii_letters + " ", max_size=6)
_NOT_FINITE = st.sampled_from([float("nan"), float("inf"), -float("inf")])
_NUMBER = st.one_of(st.integers(-1000, 1000), st.floats(-1e3, 1e3, allow_nan=False))
_MAP = st.dictionaries(st.sampled_from(["a", "low"]), st.integers(0, 2), min_size=1, max_size=2)


def _junk_for(old):
    """Values of another type than ``old`` (an int and a float are one type here), a
    number that is not finite, null, or a list of another length."""
    if isinstance(old, dict):
        return st.one_of(_NUMBER, _TEXT, st.booleans(), st.lists(_NUMBER, max_size=3), st.none())
    if isinstance(old, list):
        other_len = st.integers(0, 8).filter(lambda n: n != len(old))
        wrong = other_len.flatmap(lambda n: st.lists(_NUMBER, min_size=n, max_size=n))
        return st.one_of(_NUMBER, _TEXT, st.booleans(), _MAP, st.none(), wrong)
    if isinstance(old, str):
        return st.one_of(
            _NUMBER, st.booleans(), st.lists(_TEXT, max_size=2), _MAP, st.none(), st.just("")
        )
    return st.one_of(
        _TEXT, st.booleans(), _NOT_FINITE, st.lists(_NUMBER, max_size=3), _MAP, st.none()
    )


_NOT_A_NUMBER = st.one_of(
    _TEXT, st.booleans(), _NOT_FINITE, st.none(), _MAP, st.lists(_NUMBER, min_size=1, max_size=2)
)


def _get(spec, field):
    v = spec
    for k in field.split("."):
        v = v[k]
    return v


def _parent(spec, field):
    *up, last = field.split(".")
    d = spec
    for k in up:
        d = d[k]
    return d, last


def _fields(spec, prefix=""):
    """Every key's dotted path, mappings included."""
    out = []
    for k, v in spec.items():
        out.append(prefix + k)
        if isinstance(v, dict):
            out += _fields(v, prefix + k + ".")
    return out


def _levels(spec):
    return [""] + [f for f in _fields(spec) if isinstance(_get(spec, f), dict)]


@st.composite
def mutations(draw):
    """(cell name, kind, field, mutated spec, expected outcome): "refused" (naming the
    field), "same" (the unmutated cell; for a dropped ``home``, the MJCF's default home),
    "either" of the two, or "intrinsics order" (refused unless the swapped values are
    plausible themselves; see the test)."""
    name = draw(st.sampled_from(sorted(BASES)))
    s = copy.deepcopy(BASES[name])
    fields = _fields(s)
    kind = draw(
        st.sampled_from(
            ["type", "element", "unit", "sign", "order", "missing", "extra", "name", "same"]
        )
    )
    if kind == "type":  # a value of another type (null on an optional key: its default)
        f = draw(st.sampled_from(fields))
        d, k = _parent(s, f)
        old = d[k]
        new = draw(_junk_for(old))
        d[k] = new
        expect = "same" if new is None and f not in REQUIRED else "refused"
        return name, kind, f, s, expect
    if kind == "element":  # one entry of a list of numbers replaced by junk
        f = draw(st.sampled_from([f for f in fields if isinstance(_get(s, f), list)]))
        lst = _get(s, f)
        lst[draw(st.integers(0, len(lst) - 1))] = draw(_NOT_A_NUMBER)
        return name, kind, f, s, "refused"
    if kind == "unit":  # every length in mm or cm, or every angle in degrees
        f = draw(st.sampled_from([*POSES, *BOX_ENDS, "target.size", "home"]))
        v = _get(s, f)
        d, k = _parent(s, f)
        if f == "target.size":
            d[k] = v * draw(st.sampled_from([100, 1000]))
        elif f == "home":
            d[k] = [math.degrees(x) for x in v]
        elif draw(st.booleans()):  # lengths
            scale = draw(st.sampled_from([100, 1000]))
            d[k] = [x * scale for x in v[:3]] + v[3:]
        else:  # angles
            d[k] = v[:3] + [math.degrees(x) for x in v[3:]]
        return name, kind, f, s, "refused"
    if kind == "sign":  # a positive quantity negated or zeroed
        f = draw(st.sampled_from(POSITIVE))
        d, k = _parent(s, f)
        by = draw(st.sampled_from([-1, 0]))
        if isinstance(d[k], list):
            i = draw(st.integers(0, len(d[k]) - 1))
            d[k][i] = d[k][i] * by
        else:
            d[k] = d[k] * by
        return name, kind, f, s, "refused"
    if kind == "order":
        what = draw(st.sampled_from(["intrinsics", "resolution", "box"]))
        if what == "box":
            b = draw(st.sampled_from(["episode", "data"]))
            box = s["ranges"][b]
            box["low"], box["high"] = box["high"], box["low"]
            return name, kind, f"ranges.{b}", s, "refused"
        f = f"camera.{what}"
        v = s["camera"][what]
        i, j = draw(st.sampled_from([(i, j) for i in range(len(v)) for j in range(i + 1, len(v))]))
        v[i], v[j] = v[j], v[i]
        return name, kind, f, s, "intrinsics order"
    if kind == "missing":
        f = draw(st.sampled_from(fields))
        d, k = _parent(s, f)
        del d[k]
        return name, kind, f, s, "refused" if f in REQUIRED else "same"
    if kind == "extra":  # a key nobody reads, at any level
        level = draw(st.sampled_from(_levels(s)))
        d = s if not level else _get(s, level)
        key = draw(st.text(string.ascii_lowercase + "_", min_size=1, max_size=10))
        key = key if key not in d and key not in _KNOWN else key + "_x"
        d[key] = draw(st.one_of(st.integers(), st.text(max_size=4), st.lists(st.integers())))
        return name, kind, (f"{level}." if level else "") + key, s, "refused"
    if kind == "name":  # another name, file, type or id
        f = draw(st.sampled_from(sorted(OTHER_NAMES)))
        d, k = _parent(s, f)
        d[k] = OTHER_NAMES[f]
        return name, kind, f, s, "refused"
    # Equivalent rewrites: an int where an integral float was, reversed key order, an angle
    # of a pose +-2 pi, 1e-12 added to a number.
    how = draw(st.sampled_from(["int", "order", "2pi", "tiny"]))
    if how == "int":
        num = [
            (f, i)
            for f in fields
            for i, x in _entries(_get(s, f))
            if isinstance(x, float) and x.is_integer()
        ]
        f, i = draw(st.sampled_from(num))
        _set(s, f, i, int(_item(s, f, i)))
    elif how == "order":
        f = draw(st.sampled_from(_levels(s)))
        d = s if not f else _get(s, f)
        items = list(d.items())[::-1]
        d.clear()
        d.update(items)
    elif how == "2pi":
        f = draw(st.sampled_from(POSES))
        _get(s, f)[draw(st.integers(3, 5))] += draw(st.sampled_from([-1, 1])) * 2 * math.pi
        return name, f"same:{how}", f, s, "either"  # refused (degrees?) or the same pose
    else:
        num = [(f, i) for f in fields for i, x in _entries(_get(s, f)) if isinstance(x, float)]
        f, i = draw(st.sampled_from(num))
        _set(s, f, i, _item(s, f, i) + 1e-12)
    return name, f"same:{how}", f or "(top)", s, "same"


def _entries(v):
    """(index, number) of a number (index None) or of a list of numbers."""
    if isinstance(v, bool):
        return []
    if isinstance(v, int | float):
        return [(None, v)]
    if isinstance(v, list):
        return [(i, x) for i, x in enumerate(v) if isinstance(x, int | float)]
    return []


def _item(s, f, i):
    v = _get(s, f)
    return v if i is None else v[i]


def _set(s, f, i, x):
    d, k = _parent(s, f)
    if i is None:
        d[k] = x
    else:
        d[k][i] = x


@pytest.fixture(scope="module")
def references():
    return {name: _build(copy.deepcopy(spec), name) for name, spec in BASES.items()}


def _assert_same_cell(a, b, why):
    """Scene (every array, the static fields), boxes and steps equal within tolerance."""
    import jax

    la, ta = jax.tree_util.tree_flatten(a.scene)
    lb, tb = jax.tree_util.tree_flatten(b.scene.replace(mj_model=a.scene.mj_model))
    assert ta == tb, f"{why}: static fields differ"
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-5, rtol=1e-6, err_msg=why)
    for r in ("ranges", "data_ranges"):
        np.testing.assert_allclose(getattr(a, r), getattr(b, r), atol=1e-9, err_msg=why)
    assert (a.step_t, a.step_r) == (b.step_t, b.step_r), why


def _named(msg, field) -> bool:
    """The message's field (after the file) is ``field`` or a key inside it; for the two
    camera fields checked against each other, the other one quoting ``field`` too."""
    m = re.match(r"^bad\.yaml: ([^:]+): ", msg)
    if not m:
        return False
    got = m.group(1)
    if got == field or got.startswith(field + "."):
        return True
    pair = {"camera.intrinsics", "camera.resolution"}
    return {got, field} == pair and f"{field} [" in msg


@pytest.mark.fuzz
@settings(max_examples=fuzz_examples(150))
@given(mutation=mutations())
def test_fuzz_cell_mutations_are_refused_naming_the_field_or_change_nothing(mutation, references):
    """One field of a shipped cell mutated: refused naming it, or the same cell.

    The check (``check_cell``) is not run: it is a function of the scene and the box, so a
    cell equal to a shipped one passes it as that one does (tests/robot/test_cell.py). Intrinsics
    swapped within themselves are refused whenever the swapped values are implausible for
    the resolution (``schema.intrinsics_problem``); when they are plausible (the UR5e's
    Kinect: fx 605 and cx 638.5, HFOV 93 deg) no rule on the values can tell, and the test
    asserts that the cell then holds exactly the values written (docs/cell.md says so).
    """
    name, kind, field, spec, expect = mutation
    event(f"{kind} -> {expect}")
    try:
        cell = _build(spec, name)
    except CellError as e:
        event(f"{kind}: refused")
        assert expect in ("refused", "either", "intrinsics order"), f"{kind} {field}: {e}"
        assert _named(str(e), field), f"{kind} {field}: the message names another field: {e}"
        return
    why = f"{kind} {field} of {name}: accepted"
    if expect == "intrinsics order":
        from squeeze_jax.core.schema import intrinsics_problem

        fx, fy, cx, cy = spec["camera"]["intrinsics"]
        W, H = spec["camera"]["resolution"]
        assert intrinsics_problem(fx, fy, cx, cy, W, H) is None, why
        K = np.asarray(cell.scene.K, np.float64)
        np.testing.assert_allclose(K[[0, 1, 0, 1], [0, 1, 2, 2]], [fx, fy, cx, cy], atol=1e-3)
        event(f"intrinsics order accepted: {spec['camera']['intrinsics']}")
        return
    assert expect in ("same", "either"), why + f" (expected {expect})"
    ref = references[name]
    if field == "home" and spec.get("home") is None:
        # A dropped home is the MJCF's default (docs/cell.md): its "home" keyframe, else
        # qpos0; the UR5e's MJCF has none, so there it is not the cell's own home.
        sc = ref.scene
        default = sj.load_scene(
            CELLS[name].parent / spec["mjcf"],
            site=sc.names[0],
            camera=sc.names[1],
            target=sc.names[2],
            n_points=8,
        ).q_home
        ref = dataclasses.replace(ref, scene=sc.replace(q_home=default))
        event(f"home dropped: {name}")
    _assert_same_cell(ref, cell, why)
