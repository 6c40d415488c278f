"""sj.deploy refuses or flags a user's mistakes (issue 29, items 15-19): a resume with
another policy or estimator, records that are not this session's, reached poses in
millimetres, frames of another resolution, a move that never returns, frames saved as
something other than what the estimator saw, an arm that forgets its joints on restart.

Most tests run on a stand-in cell that reaches every commanded pose exactly, returns
black frames and estimates the true pose (no IK, no rendering), so they are fast; the
rendered simulated cell is in tests/deployment/test_deploy.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import threading
import time
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax import deployment as D
from squeeze_jax.testing import start_poses

MODEL = Path(__file__).resolve().parents[2] / "models" / "marker"


@pytest.fixture(scope="module")
def policy():
    return sj.load_policy(MODEL)


@pytest.fixture(scope="module")
def scene(policy):
    return sj.make_env(policy.config.env).scene


@pytest.fixture(scope="module")
def starts(policy):
    return start_poses(policy)


class Cell:
    """Reaches every commanded pose exactly; its camera gives black frames of the scene's
    size (or ``frame_shape`` / ``frame_dtype``); ``estimate`` is the true pose of the last
    move (``invert``: its inverse, a classic mistake). ``report`` maps the pose it
    reports (e.g. to millimetres). Counts calls, and how many ``move_to`` run at once."""

    def __init__(self, scene, *, report=None, frame_shape=None, frame_dtype=np.uint8):
        W, H = scene.image_size
        self.T_C_R = np.asarray(scene.T_C_R, np.float64)
        self.report = report
        self.frame_shape = frame_shape or (H, W, 3)
        self.frame_dtype = frame_dtype
        self.T = None
        self.commanded: list[np.ndarray] = []
        self.moves = self.captures = 0
        self.hang: dict[int, float] = {}  # move_to call -> seconds it blocks
        self.active = self.max_active = 0
        self._lock = threading.Lock()
        self.rng = np.random.default_rng(0)

    def move_to(self, T):
        with self._lock:
            i = self.moves
            self.moves += 1
            self.active += 1
            self.max_active = max(self.max_active, self.active)
        try:
            time.sleep(self.hang.get(i, 0.0))
            self.T = np.array(T, np.float64)
            self.commanded.append(self.T)
            out = self.T.copy()
            return self.report(out) if self.report else out
        finally:
            with self._lock:
                self.active -= 1

    def capture(self):
        self.captures += 1
        if self.frame_dtype == np.uint8:
            return self.rng.integers(0, 256, self.frame_shape, dtype=np.uint8)
        return self.rng.random(self.frame_shape).astype(self.frame_dtype)

    def estimate(self, frame, scene):
        return self.T_C_R @ self.T, True

    def inverted(self, frame, scene):
        """The inverse of the true estimate (T_E_C for T_C_E)."""
        return np.linalg.inv(self.T_C_R @ self.T), True

    def quaternion_swapped(self, frame, scene):
        """The true estimate with its rotation's quaternion read in the wrong order (an
        [x, y, z, w] quaternion taken as [w, x, y, z])."""
        from scipy.spatial.transform import Rotation

        T = self.T_C_R @ self.T
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
        T[:3, :3] = Rotation.from_quat(np.roll(q, 1)).as_matrix()
        return T, True


def _run(policy, starts, path, cell, **kw):
    kw = {"estimator": cell.estimate, "capture_timeout_s": None, **kw}
    return D.deploy(
        policy,
        move_to=cell.move_to,
        capture=cell.capture,
        starts=starts,
        session=path,
        progress=False,
        **kw,
    )


class _Kill(BaseException):
    """Stands in for SIGKILL: nothing in the loop catches it."""


def _killed(policy, starts, path, scene, at: int):
    """A session killed in its ``at``-th move_to call (1-based)."""
    cell = Cell(scene)
    move = cell.move_to

    def killing(T):
        if cell.moves + 1 == at:
            raise _Kill()
        return move(T)

    cell.move_to = killing
    with pytest.raises(_Kill):
        _run(policy, starts, path, cell)
    return cell


@pytest.fixture(scope="module")
def finished(policy, starts, scene, tmp_path_factory):
    """A finished three-episode session on the stand-in cell."""
    path = tmp_path_factory.mktemp("finished")
    cell = Cell(scene)
    res = _run(policy, starts, path, cell)
    return path, res, cell


@pytest.fixture(scope="module")
def killed(policy, starts, scene, tmp_path_factory):
    """The same session killed in its 4th move (episode 0 has moved)."""
    path = tmp_path_factory.mktemp("killed")
    _killed(policy, starts, path, scene, at=4)
    recs = D.read_session(path)
    assert [r["event"] for r in recs].count("move") >= 2, recs
    return path


def _copy(src, tmp_path) -> Path:
    dst = tmp_path / "session"
    shutil.copytree(src, dst)
    return dst


# --------------------------------------------------------------------------- item 15


def test_15_session_json_records_the_identity_and_every_record_its_id(finished, policy):
    from flax import serialization

    path, res, _ = finished
    doc = json.loads((path / "session.json").read_text())
    weights = hashlib.sha256(serialization.to_bytes(policy.params)).hexdigest()
    assert doc["policy_weights_sha256"] == weights
    assert doc["estimator"] == "estimate" and len(doc["estimator_sha256"]) == 64
    assert len(doc["session_id"]) == 16 and res.session_id == doc["session_id"]
    recs = D.read_session(path)
    assert recs and all(r["session"] == doc["session_id"] for r in recs)
    assert json.loads((path / "result.json").read_text())["session_id"] == doc["session_id"]


def test_15_resume_with_other_weights_is_refused(finished, policy, starts, scene, tmp_path):
    path = _copy(finished[0], tmp_path)
    other = dataclasses.replace(
        policy, params=jax.tree_util.tree_map(lambda x: x * 1.001, policy.params)
    )
    cell = Cell(scene)
    with pytest.raises(D.SessionError, match="policy_weights_sha256"):
        _run(other, starts, path, cell)
    assert cell.moves == 0


def test_15_resume_with_another_estimator_is_refused(finished, policy, starts, scene, tmp_path):
    path = _copy(finished[0], tmp_path)
    cell = Cell(scene)
    with pytest.raises(D.SessionError, match="estimator"):
        _run(policy, starts, path, cell, estimator=cell.inverted)
    with pytest.raises(D.SessionError, match="estimator"):
        _run(policy, starts, path, cell, estimator="marker", scene=scene)
    assert cell.moves == 0


def test_15_a_session_of_an_older_version_is_refused(finished, policy, starts, scene, tmp_path):
    path = _copy(finished[0], tmp_path)
    doc = json.loads((path / "session.json").read_text())
    old = {k: doc[k] for k in ("max_steps", "seed", "deterministic", "capture_retries", "starts")}
    (path / "session.json").write_text(json.dumps({"version": 1, **old}))
    with pytest.raises(D.SessionError, match="older version"):
        _run(policy, starts, path, Cell(scene))


# --------------------------------------------------------------------------- item 16


def test_16_a_move_line_from_another_session_is_refused(killed, policy, starts, scene, tmp_path):
    path = _copy(killed, tmp_path)
    other = tmp_path / "other"
    _run(policy, starts[::-1].copy(), other, Cell(scene))
    foreign = next(r for r in D.read_session(other) if r["event"] == "move" and r["episode"] == 0)
    mine = [r for r in D.read_session(path) if r["event"] == "move"]
    foreign["n"] = mine[-1]["n"] + 1  # it even follows the last step
    with open(path / "steps.jsonl", "a") as f:
        f.write(json.dumps(foreign) + "\n")
    n_lines = len((path / "steps.jsonl").read_text().splitlines())
    with pytest.raises(D.SessionError, match=rf"steps.jsonl: line {n_lines}: session"):
        _run(policy, starts, path, Cell(scene))


@pytest.mark.parametrize(
    "mistake",
    ["not an object", "missing fields", "step out of order", "episode out of order", "torn json"],
)
def test_16_malformed_session_files_raise_session_error(
    killed, policy, starts, scene, tmp_path, mistake
):
    path = _copy(killed, tmp_path)
    steps = path / "steps.jsonl"
    lines = steps.read_text().splitlines()
    last_move = json.loads(next(x for x in reversed(lines) if '"move"' in x))
    if mistake == "not an object":
        lines.append("[1, 2, 3]")
    elif mistake == "missing fields":
        stamp = {k: last_move[k] for k in ("session", "time", "n") if k in last_move}
        lines.append(json.dumps({**stamp, "episode": 0, "event": "move"}))
    elif mistake == "step out of order":
        lines.append(json.dumps(last_move))  # the same step twice
    elif mistake == "episode out of order":
        lines.append(json.dumps({**last_move, "episode": 2}))
    if mistake == "torn json":
        text = (path / "session.json").read_text()
        (path / "session.json").write_text(text[: len(text) // 2])
        where = "session.json"
    else:
        steps.write_text("\n".join(lines) + "\n")
        where = f"steps.jsonl: line {len(lines)}"
    cell = Cell(scene)
    with pytest.raises(D.SessionError, match=where):
        _run(policy, starts, path, cell)
    assert cell.moves == 0


def test_16_a_killed_session_resumes_to_the_uninterrupted_steps(
    killed, finished, policy, starts, scene, tmp_path
):
    """The checks accept what the loop writes: a kill, a torn line, a resume."""
    path = _copy(killed, tmp_path)
    before = (path / "steps.jsonl").read_bytes()
    with open(path / "steps.jsonl", "ab") as f:
        f.write(b'{"session": "x", "episode": 1, "ev')
    res = _run(policy, starts, path, Cell(scene))
    assert (path / "steps.jsonl").read_bytes().startswith(before)
    assert (path / "steps.jsonl.torn").read_bytes().startswith(b'{"session": "x"')
    key = [(r["episode"], r["event"], r.get("action")) for r in D.read_session(finished[0])]
    assert [(r["episode"], r["event"], r.get("action")) for r in D.read_session(path)] == key
    np.testing.assert_allclose(res.T_C_R, finished[1].T_C_R, atol=1e-9)


# --------------------------------------------------------------------------- item 17


def test_17_reached_poses_in_millimetres_are_faults_and_the_result_is_invalid(
    policy, starts, scene, tmp_path
):
    def mm(T):
        T[:3, 3] *= 1000
        return T

    res = _run(policy, starts, tmp_path, Cell(scene, report=mm))
    recs = D.read_session(tmp_path)
    poses = [r["T_R_E"] for r in recs if "T_R_E" in r]
    assert all(np.linalg.norm(np.array(T)[:3, 3]) < 5 for T in poses), "a mm pose was adopted"
    assert any("millimetres" in r.get("error", "") for r in recs), recs
    doc = json.loads((tmp_path / "result.json").read_text())
    assert not res.valid and doc["valid"] is False and doc["problems"]


def test_17_inverted_estimates_are_invalid_and_so_is_the_result(policy, starts, scene, tmp_path):
    """T_E_C for T_C_E: AX=XB finds a consistent (wrong) answer for inverted poses, so
    each estimate is checked (the tool in front of the camera, in its image)."""
    cell = Cell(scene)
    res = _run(policy, starts, tmp_path, cell, estimator=cell.inverted)
    errors = [r["error"] for r in D.read_session(tmp_path) if r["event"] == "fault"]
    assert errors and all("inverted pose" in x for x in errors), errors
    assert not res.valid and len(res.T_R_E) == 0


def test_17_an_implausible_calibration_is_not_valid(policy, starts, scene, tmp_path):
    """Quaternions read in the wrong order: every estimate is in front of the camera and
    accepted, but AX=XB puts the estimated frame a metre from the tool, so the result
    says it is not valid, and why."""
    cell = Cell(scene)
    res = _run(policy, starts, tmp_path, cell, estimator=cell.quaternion_swapped)
    doc = json.loads((tmp_path / "result.json").read_text())
    assert len(res.T_R_E) == 3 and res.method == "park"
    assert not res.valid and doc["valid"] is False
    assert "quaternion" in " ".join(doc["problems"])


# --------------------------------------------------------------------------- item 18


def _marker_image(scale: int) -> np.ndarray:
    """A 640x480 image (times ``scale``) with the scene's ArUco marker in it."""
    from squeeze_jax.perception.render import ARUCO_DICT, ARUCO_ID

    dic = cv2.aruco.getPredefinedDictionary(ARUCO_DICT)
    tag = cv2.aruco.generateImageMarker(dic, ARUCO_ID, 120 * scale)
    img = np.full((480 * scale, 640 * scale), 255, np.uint8)
    y, x = 150 * scale, 250 * scale
    img[y : y + tag.shape[0], x : x + tag.shape[1]] = tag
    return np.repeat(img[..., None], 3, -1)


def test_18_the_marker_estimator_refuses_frames_of_another_resolution(scene):
    est = sj.perception.image_estimator("marker")
    assert est.detect(_marker_image(1), scene).valid  # the scene's size: detected
    with pytest.raises(ValueError, match=r"^frame: 1280x960 pixels.*640x480"):
        est.detect(_marker_image(2), scene)


def test_18_deploy_stops_at_the_first_frame_of_another_resolution(policy, starts, scene, tmp_path):
    cell = Cell(scene, frame_shape=(720, 1280, 3))
    with pytest.raises(ValueError, match=r"^capture: a 1280x720 frame.*640x480"):
        _run(policy, starts, tmp_path, cell)
    assert cell.captures == 1
    assert not [r for r in D.read_session(tmp_path) if r["event"] == "start"]


# --------------------------------------------------------------------------- item 19


def test_19_a_move_that_times_out_is_a_failed_move_and_no_second_move_overlaps(
    policy, starts, scene, tmp_path
):
    cell = Cell(scene)
    cell.hang = {2: 1.0}  # the 3rd move_to blocks 1 s; the timeout is 0.7 s
    res = _run(policy, starts[:1], tmp_path, cell, move_to_timeout_s=0.7, calibration="single")
    recs = D.read_session(tmp_path)
    faults = [r for r in recs if r["event"] == "fault"]
    assert any(r["what"].startswith("move") and "TimeoutError" in r["error"] for r in faults)
    assert cell.max_active == 1, "a move was sent while another was still running"
    # the timed-out move is undone (a refused step), not adopted
    assert [r["event"] for r in recs if r["event"] in ("move", "refused")][1] == "refused"
    assert res.valid


def test_19_a_move_that_never_returns_stops_the_session_and_it_resumes(
    policy, starts, scene, tmp_path
):
    cell = Cell(scene)
    cell.hang = {2: 5.0}  # still running after the timeout and the wait for it
    t0 = time.monotonic()
    with pytest.raises(D.ArmBusy, match="move_to is still busy"):
        _run(policy, starts[:1], tmp_path, cell, move_to_timeout_s=0.5, calibration="single")
    assert time.monotonic() - t0 < 4.0 and cell.max_active == 1
    n = len(D.read_session(tmp_path))
    res = _run(policy, starts[:1], tmp_path, Cell(scene), calibration="single")
    assert len(D.read_session(tmp_path)) > n and res.episodes[0]["status"] in ("stop", "truncated")


@pytest.mark.parametrize("dtype", [np.uint8, np.float64])
def test_19_frames_are_saved_as_the_estimator_saw_them(policy, starts, scene, tmp_path, dtype):
    cell = Cell(scene, frame_dtype=dtype)
    seen = []

    def estimate(frame, scene):
        seen.append(np.array(frame))
        return cell.estimate(frame, scene)

    _run(policy, starts[:1], tmp_path, cell, estimator=estimate, calibration="single")
    recs = [r for r in D.read_session(tmp_path) if "frame" in r]
    assert len(recs) == len(seen) >= 1
    for r, frame in zip(recs, seen):
        p = tmp_path / r["frame"]
        if p.suffix == ".png":
            saved = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[..., ::-1]
        else:
            saved = np.load(p, allow_pickle=False)
        assert saved.dtype == frame.dtype and np.array_equal(saved, frame), r["frame"]


def test_19_the_simulated_arm_keeps_its_joints_across_a_restart(policy, starts, scene, tmp_path):
    """A resumed session on a real arm starts where the arm is; the simulated arm does the
    same with ``joints_file``, so its IK warm-starts as in the uninterrupted session and
    reaches bit for bit the same poses (tests/deployment/test_deploy.py: the resumed calibration
    within 1e-6 of the uninterrupted one)."""
    f = tmp_path / "joints.npy"
    a = D.SimulatedCell(scene, joints_file=f)
    a.move_to(starts[0])
    b = D.SimulatedCell(scene, joints_file=f)  # the process restarted
    np.testing.assert_array_equal(b.q, a.q)
    T = starts[0].copy()
    T[:3, 3] += [0.002, 0.0, -0.002]
    np.testing.assert_array_equal(b.move_to(T), a.move_to(T))
