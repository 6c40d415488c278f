"""calibrate_recording / calibrate.py refined in pixels (squeeze_jax.recorded.pixels).

Simulated recordings are projected through ``cv2.projectPoints`` (a 7 x 5 chessboard,
``squeeze_jax.testing.simulated_pixel_recording``); the real one is the shared ChArUco
recording (tests/data/charuco_eye_to_hand). Every recording here has 15 samples, so the
pixel refinement compiles once for the file (the samples pad to one bucket).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from squeeze_jax.recorded import from_folder
from squeeze_jax.recorded.calibrate import CalibrationError, calibrate_manifest, calibrate_recording
from squeeze_jax.testing import rebuild_recording, simulated_pixel_recording


def _pnp(observations, K, dist):
    """Each sample's target pose from its corners, as ``recorded.detect`` measures it."""
    out = []
    for P, uv in observations:
        _, r, t = cv2.solvePnP(P, uv, K, dist, flags=cv2.SOLVEPNP_IPPE)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(r)[0], t.ravel()
        out.append(T)
    return np.array(out)


def _calibrate(rec, **kw):
    kw.setdefault("bootstrap", 40)
    return calibrate_recording(
        rec.T_R_E,
        rec.T_C_M,
        observations=rec.observations,
        K=kw.pop("K", rec.K),
        dist=rec.dist,
        image_size=(640, 480),
        sources={"target": "image"},
        **kw,
    )


@pytest.fixture(scope="module")
def rec():
    return simulated_pixel_recording(np.random.default_rng(5), 15, setup="eye_to_hand",
                                     noise_px=0.5)  # fmt: skip


@pytest.fixture(scope="module")
def clean(rec):
    return _calibrate(rec)


def test_pixels_refine_the_pose_space_result_and_report_their_error_bar(rec, clean):
    T = rec.T_fixed
    err_px = np.linalg.norm(clean.T_fixed[:3, 3] - T[:3, 3])
    err_pose = np.linalg.norm(clean.pose["T_fixed"][:3, 3] - T[:3, 3])
    assert clean.refinement == "pixels" and clean.dropped == [] and len(clean.used) == 15
    assert err_px < err_pose, (err_px, err_pose)  # the corners know more than the poses
    px = clean.pixels
    # 0.5 px per coordinate: rms of the corner residual norms ~ 0.5 * sqrt(2)
    assert 0.6 < px["rms_px"] < 0.8 and 0.45 < px["sigma_px"] < 0.55
    # the interval given is the covariance's, centred on the estimate, and holds the truth
    assert clean.intervals["source"] == "covariance"
    lo, hi = np.array(clean.intervals["t_m"]).T
    np.testing.assert_allclose((lo + hi) / 2, clean.T_fixed[:3, 3], atol=1e-12)
    sd = np.sqrt(np.diag(px["covariance"]))[:3]
    np.testing.assert_allclose(hi - lo, 2 * 1.959964 * sd, rtol=1e-6)
    assert np.all(np.abs(clean.T_fixed[:3, 3] - T[:3, 3]) < 4 * sd)
    # leave-one-out: one per sample kept, a little above the fit's own rms
    loo = px["leave_one_out"]
    assert loo["samples"] == clean.used and len(loo["rms_px"]) == 15
    assert px["rms_px"] < loo["rms_px_mean"] < 2 * px["rms_px"]
    assert 0 < loo["target_mm_mean"] < 5
    # the ellipsoid's semi-axes are sqrt(chi2 * eigenvalues) of the position block
    ev = np.linalg.eigvalsh(np.array(px["covariance"])[:3, :3])[::-1]
    np.testing.assert_allclose(px["ellipsoid"]["t_m"]["semi_axes"], np.sqrt(7.814728 * ev),
                               rtol=1e-5)  # fmt: skip
    assert not any("reprojection rms" in f for f in px["flags"])


def test_refine_pose_keeps_the_pose_space_path(rec, clean):
    pose = _calibrate(rec, refine="pose")
    assert pose.refinement == "pose" and pose.pixels == {}
    np.testing.assert_allclose(pose.T_fixed, clean.pose["T_fixed"], atol=1e-12)
    assert pose.intervals == clean.pose["intervals"]


@pytest.mark.parametrize("mistake", ["mis_ordered", "another_board"])
def test_a_sample_whose_corners_do_not_fit_is_dropped_with_its_reason(rec, clean, mistake):
    obs = list(rec.observations)
    P, uv = obs[4]
    # the corners read in reverse order (a board seen upside down), or another board's
    # corners 15 px to the side
    obs[4] = (P, uv[::-1].copy()) if mistake == "mis_ordered" else (P, uv + [15.0, 0.0])
    cal = _calibrate(rec._replace(observations=obs, T_C_M=_pnp(obs, rec.K, rec.dist)))
    assert [d["sample"] for d in cal.dropped] == ["4"], cal.dropped
    assert "reprojection rms" in cal.dropped[0]["reason"]
    assert "mis-ordered or a mis-detected board" in cal.dropped[0]["reason"]
    # the others still give the clean recording's answer
    assert np.linalg.norm(cal.T_fixed[:3, 3] - clean.T_fixed[:3, 3]) < 2e-3


def test_wrong_intrinsics_give_a_large_rms_that_is_flagged(rec):
    K = rec.K.copy()
    K[0, 0] *= 1.02  # fx 2 % off (4 % and the gate refuses the result)
    cal = _calibrate(rec._replace(T_C_M=_pnp(rec.observations, K, rec.dist)), K=K)
    assert cal.pixels["rms_px"] > 1.0  # against 0.7 px with the right fx
    assert any("reprojection rms" in f and "intrinsics" in f for f in cal.pixels["flags"])


def test_fewer_corner_coordinates_than_unknowns_is_a_clear_error(rec):
    one = [(P[:1], uv[:1]) for P, uv in rec.observations[:5]]
    with pytest.raises(CalibrationError, match="10 corner coordinates for 12 unknowns"):
        calibrate_recording(
            rec.T_R_E[:5], rec.T_C_M[:5], observations=one, K=rec.K, dist=rec.dist,
            image_size=(640, 480), bootstrap=20, gate=None,
        )  # fmt: skip


def test_the_shared_charuco_recording_in_pixels(tmp_path_factory):
    """calibrate.py's default path on the real recording: refined in pixels, with its
    numbers in calibration.json and the pose-space result beside them."""
    from squeeze_jax.cli import calibrate

    folder = rebuild_recording(tmp_path_factory.mktemp("charuco"))
    out = tmp_path_factory.mktemp("out")
    argv = ["--manifest", str(folder), "--out", str(out), "--bootstrap", "40"]
    assert calibrate.main(argv) == 0
    res = json.loads((out / "calibration.json").read_text())
    assert res["refinement"] == "pixels"
    px = res["pixels"]
    assert 0 < px["rms_px"] < 5 and len(px["leave_one_out"]["rms_px"]) == len(px["used"])
    assert px["intervals"]["source"] in ("covariance", "bootstrap")
    # refined in pixels, the camera stays within 2 cm of the pose-space result
    t_px, t_pose = np.array(res["T_R_C"]["t"]), np.array(res["pose_refinement"]["T_R_C"]["t"])
    assert np.linalg.norm(t_px - t_pose) < 0.02
    assert (out / "residuals.png").stat().st_size > 0
    m = from_folder(folder)
    cal, _ = calibrate_manifest(m, bootstrap=40, refine="pose")
    assert cal.refinement == "pose" and np.allclose(t_pose, cal.T_fixed[:3, 3], atol=1e-9)


def test_eye_in_hand_with_a_single_marker_s_four_corners():
    """The other setup, and a target of four corners (one ArUco / AprilTag marker): the
    pixel refinement beats the pose space's answer and its interval holds the truth."""
    rec = simulated_pixel_recording(np.random.default_rng(8), 15, setup="eye_in_hand",
                                    noise_px=0.3, board=(2, 2), square=0.1)  # fmt: skip
    cal = _calibrate(rec, setup="eye_in_hand")
    assert cal.refinement == "pixels" and cal.names == ("T_E_C", "T_R_M")
    T = rec.T_fixed  # T_E_C
    err_px = np.linalg.norm(cal.T_fixed[:3, 3] - T[:3, 3])
    err_pose = np.linalg.norm(cal.pose["T_fixed"][:3, 3] - T[:3, 3])
    assert err_px < err_pose, (err_px, err_pose)
    sd = np.sqrt(np.diag(cal.pixels["covariance"]))[:3]
    assert np.all(np.abs(cal.T_fixed[:3, 3] - T[:3, 3]) < 4 * sd)
    np.testing.assert_allclose(cal.T_moving[:3, 3], rec.T_moving[:3, 3], atol=5e-3)


# --------------------------------------------------------------------------- speed


def test_solve_all_is_every_solver_as_the_library_compiles_it(rec):
    """``recorded.solve.solve_all`` (the seven closed forms in one program, compiled
    without LLVM's passes) gives each solver's closed form and refinement as
    ``hand_eye_unchecked`` / ``refine_unchecked`` under plain ``jax.jit`` (float32, as
    calibrate_recording runs them)."""
    import jax.numpy as jnp

    from squeeze_jax.calibration.methods import HAND_EYE_METHODS, hand_eye_unchecked
    from squeeze_jax.calibration.refinement import refine_unchecked
    from squeeze_jax.recorded.solve import ROT_SCALE_M, solve_all

    A, B = jnp.asarray(rec.T_R_E, jnp.float32), jnp.asarray(rec.T_C_M, jnp.float32)
    every = [np.asarray(v) for v in solve_all(A, B)]
    assert every[0].shape == (len(HAND_EYE_METHODS), 4, 4) and every[2].all() and every[5].all()
    for i, m in enumerate(HAND_EYE_METHODS):
        X, Y, ok = hand_eye_unchecked(A, B, method=m)
        Xr, Yr, okr = refine_unchecked(A, B, X, Y, iters=20, scale=ROT_SCALE_M)
        for got, want in zip((every[0][i], every[1][i], every[3][i], every[4][i]), (X, Y, Xr, Yr)):
            np.testing.assert_allclose(got, np.asarray(want), atol=2e-5, err_msg=m)


def test_the_recommendation_is_the_first_solver_at_the_smallest_cost():
    from squeeze_jax.recorded.calibrate import SAME_MINIMUM_REL, _recommend

    c = 0.0108946
    same = {"tsai": {"cost": c * (1 + 0.5 * SAME_MINIMUM_REL)}, "park": {"cost": c}}
    assert _recommend(same) == "tsai"  # one minimum, where the LM stopped differs
    apart = {"tsai": {"cost": c * (1 + 2 * SAME_MINIMUM_REL)}, "park": {"cost": c}}
    assert _recommend(apart) == "park"
    assert _recommend({"tsai": {"cost": np.inf}, "park": {"cost": c}}) == "park"


def test_the_pixel_fits_compile_ahead_while_pose_space_runs(rec, clean, caplog):
    """calibrate_recording compiles its pixel fits in a background thread
    (``compile_recording_pixels``) while the pose-space solvers run: the calling thread
    then compiles no pixel fit, only the pose-space programs of the new shapes (a
    bootstrap count not used before in this file: new batched programs in both)."""
    import logging

    import jax

    with caplog.at_level(logging.WARNING), jax.log_compiles(True):
        cal = _calibrate(rec, bootstrap=31)
    compiled = [
        r.getMessage() for r in caplog.records if "Finished XLA compilation" in r.getMessage()
    ]
    assert any("refine_unchecked" in m or "hand_eye_unchecked" in m for m in compiled), compiled
    assert not any("refine_pixels_unchecked" in m for m in compiled), compiled
    assert cal.refinement == "pixels" and cal.pixels["bootstrap"]["of"] == 31
