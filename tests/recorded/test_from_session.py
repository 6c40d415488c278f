"""Calibrating straight from a live session's folder: ``recorded.from_session`` and
``calibrate.py --session`` on a session ``sj.deploy`` ran on the simulated cell (MuJoCo's
renderer, cv2.aruco), five short episodes shared by every test of the file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax import deployment as D
from squeeze_jax.cli import calibrate
from squeeze_jax.deployment.poses import pose_gap
from squeeze_jax.recorded import ManifestError, from_session
from squeeze_jax.recorded import session as S

MODEL = Path(__file__).resolve().parents[2] / "models" / "marker"
EPISODES = 5  # AX=XB with room for the consensus step and the leave-one-out errors


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """(session folder, DeployResult, the cell's true T_C_R, the scene)."""
    policy = sj.load_policy(MODEL)
    scene = sj.make_env(policy.config.env).scene
    starts = D.sample_starts(policy, 1000, EPISODES, scene)
    path = tmp_path_factory.mktemp("session")
    with D.SimulatedCell(scene) as sim:
        res = D.deploy(
            policy,
            move_to=sim.move_to,
            capture=sim.capture,
            starts=starts,
            session=path,
            scene=scene,
            progress=False,
        )
        T_C_R_true = sim.T_C_R
    return path, res, T_C_R_true, scene


@pytest.fixture(scope="module")
def calibrated(live, tmp_path_factory):
    """``calibrate.py --session DIR --out OUT`` (pixel refinement, the default): its exit
    status and calibration.json."""
    path = live[0]
    out = tmp_path_factory.mktemp("calib")
    rc = calibrate.main(["--session", str(path), "--out", str(out), "--bootstrap", "20"])
    doc = json.loads((out / "calibration.json").read_text()) if rc == 0 else None
    return rc, doc


def test_one_sample_per_finished_episode_at_its_tuned_pose(live):
    path, res, _, scene = live
    m = from_session(path)
    ended = [e for e in res.episodes if e["status"] in ("stop", "truncated")]
    assert len(ended) == EPISODES, res.episodes
    assert len(m.samples) == len(ended) and m.left_out == () and m.notes == ()
    # The reached poses DeployResult calibrated with, bit for bit, and their frames.
    np.testing.assert_array_equal(np.array([s.T_R_E for s in m.samples]), res.T_R_E)
    assert [s.image for s in m.samples] == [path / e["frame"] for e in ended]
    assert m.setup == "eye_to_hand" and m.resolution == tuple(scene.image_size)
    np.testing.assert_array_equal(m.K, np.asarray(scene.K, np.float64))
    assert m.target == {"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size_m": 0.2}
    # What the reader restates of the session format is deployment's.
    doc = json.loads((path / "session.json").read_text())
    assert S.SESSION_VERSION == D.session.SESSION_VERSION == doc["version"]
    assert S.scene_sha256(scene) == doc["scene_sha256"]


def test_calibrate_session_finds_the_true_camera(live, calibrated):
    _, res, T_C_R_true, _ = live
    rc, doc = calibrated
    assert rc == 0
    assert doc["refinement"] == "pixels" and len(doc["samples_used"]) == EPISODES
    assert doc["episodes_left_out"] == []
    T_R_C = np.array(doc["T_R_C"]["matrix"])
    dt, dr = pose_gap(T_R_C, np.linalg.inv(T_C_R_true))
    # Measured: 1.5 mm / 0.16 deg from the truth (5 rendered tuned poses, the marker's 4
    # corners in each); deploy's own park on the loop's estimates there: 5.2 mm / 0.15 deg.
    assert dt < 0.004 and np.degrees(dr) < 0.3, (dt, np.degrees(dr))
    # DeployResult's calibration (another solver, on the loop's estimates) agrees to its
    # own error: measured 5.3 mm / 0.24 deg apart.
    dt_d, dr_d = pose_gap(T_R_C, np.linalg.inv(res.T_C_R))
    assert dt_d < 0.015 and np.degrees(dr_d) < 1.0, (dt_d, np.degrees(dr_d))


def test_calibrate_session_on_the_loops_estimates_equals_deploys_calibration(live, tmp_path):
    """``--session-estimates``: the samples are the loop's own estimates at the tuned poses,
    so the closed form of deploy's method on them is DeployResult's calibration."""
    path, res, _, _ = live
    m = from_session(path, estimates="loop")
    np.testing.assert_array_equal(np.array([s.T_R_E for s in m.samples]), res.T_R_E)
    np.testing.assert_array_equal(np.array([s.T_C_M for s in m.samples]), res.T_C_E)
    assert all(s.image is None for s in m.samples) and m.K is None
    out = tmp_path / "o"
    argv = ["--session", str(path), "--session-estimates", "--out", str(out)]
    assert calibrate.main([*argv, "--bootstrap", "20"]) == 0
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["session_estimates"] == "loop" and doc["refinement"] == "pose"
    assert doc["deploy_closed_form"]["method"] == res.method == "park"
    T_R_C = np.array(doc["deploy_closed_form"]["T_fixed"]["matrix"])
    dt, dr = pose_gap(T_R_C, np.linalg.inv(res.T_C_R))
    # the same solver on the same numbers (float64 here, deploy's float32 there)
    assert dt < 1e-5 and np.degrees(dr) < 1e-4, (dt, np.degrees(dr))


def _edit(src: Path, dst: Path, edit) -> Path:
    """A copy of the session ``src`` whose records ``edit(records)`` changed."""
    shutil.copytree(src, dst)
    recs = [json.loads(x) for x in (dst / "steps.jsonl").read_text().splitlines()]
    recs = edit(recs)
    (dst / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return dst


def test_episodes_that_did_not_finish_are_left_out_with_the_reason(live, tmp_path):
    path, res, _, _ = live

    def edit(recs):
        out = []
        for r in recs:
            if r["episode"] == 1 and r["event"] == "stop":  # the arm was lost
                r = {**r, "event": "aborted", "reason": "the arm could not be sent back"}
            if r["episode"] == 4 and r["event"] == "stop":  # the session was killed
                continue
            out.append(r)
        return out

    copy = _edit(path, tmp_path / "s", edit)
    last = res.episodes[2]["frame"]  # episode 2's tuned pose loses its frame
    (copy / last).unlink()
    m = from_session(copy)
    why = {x["episode"]: x["reason"] for x in m.left_out}
    assert set(why) == {1, 4}, why
    assert why[1].startswith("aborted (the arm could not be sent back)")
    assert why[4].startswith("not finished") and "resume it with sj.deploy" in why[4]
    # Episode 2 gives its latest earlier step instead, and says so.
    assert len(m.samples) == 3 and len(m.notes) == 1 and last in m.notes[0], m.notes
    recs = D.read_session(copy)
    before = [r for r in recs if r["episode"] == 2 and r["event"] in ("start", "move")][-2]
    s2 = next(s for s in m.samples if s.name.startswith("e002"))
    assert s2.name == Path(before["frame"]).stem
    np.testing.assert_array_equal(s2.T_R_E, before["T_R_E"])


def test_a_folder_that_is_not_a_session_is_refused_by_name(live, tmp_path, capsys):
    path = live[0]
    (tmp_path / "images").mkdir()
    rc = calibrate.main(["--session", str(tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"{tmp_path}: no session.json, so not a session folder of sj.deploy" in err, err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ManifestError, match="no such folder"):
        from_session(tmp_path / "nowhere")
    # session.json without its records, or with keys missing
    half = tmp_path / "half"
    half.mkdir()
    shutil.copy(path / "session.json", half / "session.json")
    with pytest.raises(ManifestError, match=r"half: no steps.jsonl \(the session's records\)"):
        from_session(half)
    (half / "session.json").write_text(json.dumps({"version": 2, "starts": []}))
    with pytest.raises(ManifestError, match="session.json: session_id, scene_sha256: missing"):
        from_session(half)
    # a record copied from another session
    other = _edit(path, tmp_path / "other", lambda rs: [{**rs[0], "session": "f" * 16}, *rs[1:]])
    with pytest.raises(ManifestError, match=r"steps.jsonl: line 1: session: 'ffff.*another"):
        from_session(other)
    # another cell's intrinsics are refused, not used
    with pytest.raises(ManifestError, match="scene_sha256: the session ran on another cell"):
        from_session(path, cell="ur5e")
    # exactly one of --manifest and --session
    for argv in ([], ["--manifest", "m.yaml", "--session", str(path)]):
        with pytest.raises(SystemExit) as e:
            calibrate.main([*argv, "--out", str(tmp_path / "o")])
        assert e.value.code == 2
        assert "give one of --manifest" in capsys.readouterr().err
