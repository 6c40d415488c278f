"""sj.deploy on the simulated cell (the scene's IK, MuJoCo's renderer, cv2.aruco): an agent
episode end to end, a kill and a resume, and injected faults."""

from __future__ import annotations

import json

import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax import deployment as D
from squeeze_jax.testing import start_poses

MODEL = "models/marker"
# Keys are matched without the wall-clock time and the fault messages' wording.
_SAME = ("episode", "event", "n", "action", "T_R_E_cmd", "T_R_E", "pose6_cmd", "T_C_E_hat")


@pytest.fixture(scope="module")
def policy():
    from pathlib import Path

    return sj.load_policy(Path(__file__).resolve().parents[2] / MODEL)


@pytest.fixture(scope="module")
def starts(policy):
    return start_poses(policy)


def _run(policy, starts, path, sim, **kw):
    return D.deploy(
        policy,
        move_to=sim.move_to,
        capture=sim.capture,
        starts=starts,
        session=path,
        scene=sim.scene,
        progress=False,
        **kw,
    )


def _sim(policy, **kw):
    return D.SimulatedCell(sj.make_env(policy.config.env).scene, **kw)


@pytest.fixture(scope="module")
def reference(policy, starts, tmp_path_factory):
    """An uninterrupted session of three episodes."""
    path = tmp_path_factory.mktemp("ref")
    with _sim(policy) as sim:
        res = _run(policy, starts, path, sim)
        T_C_R_true = sim.T_C_R
    return path, res, T_C_R_true


def _steps(path):
    return [
        {k: r[k] for k in _SAME if k in r} for r in D.read_session(path) if r["event"] != "fault"
    ]


def test_an_agent_episode_runs_end_to_end(reference):
    path, res, T_C_R_true = reference
    assert all(e["status"] in ("stop", "truncated") for e in res.episodes), res.episodes
    recs = D.read_session(path)
    moves = [r for r in recs if r["event"] == "move"]
    assert moves, "the policy never moved the arm"
    for r in recs:
        if "frame" in r:
            assert (path / r["frame"]).stat().st_size > 1000
    # Every tuned pose is one the robot reported, with a valid estimate there.
    for ep in res.episodes:
        last = [
            r for r in recs if r["episode"] == ep["episode"] and r["event"] in ("start", "move")
        ]
        np.testing.assert_array_equal(ep["T_R_E"], last[-1]["T_R_E"])
    assert res.valid and res.method == "park" and res.T_R_E.shape == (3, 4, 4)
    # The calibration is the marker's: within 3 cm of the truth (its εt is ~1 cm here).
    assert np.linalg.norm(res.T_C_R[:3, 3] - T_C_R_true[:3, 3]) < 0.03
    doc = json.loads((path / "result.json").read_text())
    np.testing.assert_allclose(doc["T_C_R"], res.T_C_R)


class _Kill(BaseException):
    """Stands in for SIGKILL: nothing in the loop catches it."""


@pytest.mark.parametrize("where", ["move", "capture"])
def test_a_killed_session_resumes_to_the_uninterrupted_result(
    policy, starts, reference, tmp_path, where
):
    ref_path, ref, _ = reference
    sim = _sim(policy)
    calls = {"n": 0}
    kill_at = 5  # the 6th move_to (episode 1) or the 6th capture

    def killing(fn):
        def f(*a):
            calls["n"] += 1
            if calls["n"] == kill_at + 1:
                if where == "capture":
                    fn(*a)  # the frame is taken, the process dies before it is saved
                raise _Kill()
            return fn(*a)

        return f

    killer = (
        dict(move_to=killing(sim.move_to))
        if where == "move"
        else dict(capture=killing(sim.capture))
    )
    with pytest.raises(_Kill):
        D.deploy(
            policy,
            **{"move_to": sim.move_to, "capture": sim.capture, **killer},
            starts=starts,
            session=tmp_path,
            scene=sim.scene,
            progress=False,
            capture_timeout_s=None,
        )
    before = (tmp_path / "steps.jsonl").read_bytes()
    n_before = len(D.read_session(tmp_path))
    assert n_before >= 3
    with open(tmp_path / "steps.jsonl", "ab") as f:  # a line torn by the kill
        f.write(b'{"episode": 1, "event": "mo')
    res = _run(policy, starts, tmp_path, sim, capture_timeout_s=None)
    sim.close()
    after = (tmp_path / "steps.jsonl").read_bytes()
    assert after.startswith(before), "a record written before the kill was lost or changed"
    a, b = _steps(tmp_path), _steps(ref_path)
    assert [(r["episode"], r["event"], r.get("action")) for r in a] == [
        (r["episode"], r["event"], r.get("action")) for r in b
    ]
    for ra, rb in zip(a, b):
        for k in ("T_R_E", "T_C_E_hat"):
            if k in rb:
                np.testing.assert_allclose(ra[k], rb[k], atol=1e-6)
    np.testing.assert_allclose(res.T_C_R, ref.T_C_R, atol=1e-6)
    # Resuming a finished session moves nothing and gives the same result.
    idle = _sim(policy)
    again = _run(policy, starts, tmp_path, idle)
    assert idle.moves == 0 and idle.captures == 0
    np.testing.assert_array_equal(again.T_C_R, res.T_C_R)


def test_injected_faults_are_logged_and_handled(policy, starts, tmp_path):
    """Refused, failed and empty moves; a camera timeout, a camera that hangs past the
    timeout, and three black frames in a row (the estimate stays invalid, so the move is
    undone). None of them crashes the loop; each is a fault record, and the session still
    gives a calibration. (The first capture also builds the renderer, which can take longer
    than the timeout under load: a start that fails that way is handled the same way.)"""
    faults = {
        "refuse": {2},
        "fail": {4},
        "none": {6},
        "timeout": {1},
        "blank": {3, 4, 5},
        "hang": {8},
    }
    with _sim(policy, faults=faults, hang_s=2.5) as sim:
        res = _run(policy, starts, tmp_path, sim, capture_timeout_s=1.5)
        injected = [k for k, _ in sim.injected]
    logged = [r for r in D.read_session(tmp_path) if r["event"] == "fault"]
    kinds = {
        "move": ("refuse", "fail", "none"),
        "capture": ("timeout", "hang"),
        "estimate": ("blank",),
    }
    assert len(injected) >= 6, injected
    for what, ks in kinds.items():
        n_logged = sum(r["what"].startswith(what) for r in logged)
        assert n_logged >= sum(k in ks for k in injected), (what, logged)
    errors = " ".join(r["error"] for r in logged)
    for msg in ("MoveRefused", "RuntimeError", "returned None", "TimeoutError", "invalid estimate"):
        assert msg in errors, msg
    assert all(
        e["status"] in ("stop", "truncated", "aborted", "start_failed") for e in res.episodes
    )
    assert sum(e["status"] != "start_failed" for e in res.episodes) >= 2
    assert res.valid and np.all(np.isfinite(res.T_C_R))


def test_lost_arm_aborts_the_episode_and_keeps_its_pose(policy, starts, tmp_path):
    """A failed move whose return also fails ends the episode at its last recorded pose."""
    with _sim(policy, faults={"fail": set(range(1, 100))}) as sim:
        res = _run(policy, starts[:1], tmp_path, sim, calibration="single")
    ep = res.episodes[0]
    if ep["n"] == 1 and ep["status"] == "stop":
        pytest.skip("the policy stopped at once")
    assert ep["status"] == "aborted"
    np.testing.assert_array_equal(ep["T_R_E"], ep["start_T_R_E"])
    assert res.valid and res.method == "single"


def test_bad_arguments_and_a_mismatched_session_are_refused(policy, starts, reference):
    ref_path, _, _ = reference
    with pytest.raises(ValueError, match="metres"):
        mm = starts.copy()
        mm[:, :3, 3] *= 1000
        D.deploy(policy, move_to=print, capture=print, starts=mm, session=ref_path / "x")
    with pytest.raises(ValueError, match="starts"):
        D.deploy(policy, move_to=print, capture=print, starts=np.eye(3), session=ref_path / "x")
    with pytest.raises(ValueError, match="move_to"):
        D.deploy(policy, move_to=None, capture=print, starts=starts, session=ref_path / "x")
    with pytest.raises(D.SessionError, match="seed"):
        D.deploy(policy, move_to=print, capture=print, starts=starts, session=ref_path, seed=1)
