"""Tests for squeeze_jax.perception.render and .aruco: MuJoCo's offscreen renderer and the
cv2.aruco pipeline, and the rendered-versus-surrogate study (evaluation.surrogate_study).

Oracles: the scene's forward kinematics and intrinsics (``scene.K``) for where the marker
must appear, OpenCV for detection and PnP, numpy for the noise statistics. One renderer is
shared by the module (building a GL context costs ~0.1 s; a frame ~30 ms).
"""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.evaluation import rendered, surrogate_study
from squeeze_jax.perception import aruco, render


@pytest.fixture(scope="module")
def scene():
    return sj.load_scene()


@pytest.fixture(scope="module")
def renderer(scene):
    r = render.Renderer(scene)
    yield r
    r.close()


@pytest.fixture(scope="module")
def poses(scene):
    s = sj.sample_initial(scene, jax.random.PRNGKey(11), 4)
    assert bool(np.all(s.ok))
    return np.asarray(s.q), np.asarray(scene.T_C_R @ s.T_R_E)


def _errors(T, T_true):
    et = np.linalg.norm(T[..., :3, 3] - T_true[..., :3, 3], axis=-1)
    R = np.swapaxes(T[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    return et, np.degrees(Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude())


def test_render_detect_and_recover_pose(scene, renderer, poses):
    """A rendered, noisy frame at a nominal pose: the marker is detected, its corners sit
    where scene.K projects the true plate, and the pose is within 1 cm and 2 degrees."""
    q, T_C_E = poses
    frame = renderer.render(q[0], jax.random.PRNGKey(0))
    chex.assert_shape(frame.rgb, (480, 640, 3))
    chex.assert_type(frame.rgb, np.uint8)
    det = aruco.marker_from_image(frame.rgb, scene.K)
    assert det.valid, det.reason
    uv, _ = aruco.true_marker_corners_px(scene, q[0])
    assert np.max(np.abs(det.corners - uv)) < 0.75  # px: intrinsics and texture orientation
    T_C_E_hat = det.T_C_A @ aruco.T_A_E(scene)
    et, er = _errors(T_C_E_hat, T_C_E[0])
    assert et < 0.01 and er[0] < 2.0, (et, er)


def test_depth_is_metric(scene, renderer, poses):
    """Noise-free depth at the marker centre's pixel equals the plate's camera-frame z."""
    q, _ = poses
    frame = renderer.render(q[1], depth=True)
    chex.assert_shape(frame.depth, (480, 640))
    uv, _ = aruco.true_marker_corners_px(scene, q[1])
    u, v = np.rint(uv.mean(0)).astype(int)
    from squeeze_jax.robot import kinematics

    T_C_M = np.asarray(scene.T_C_R @ kinematics.fk_marker_unchecked(scene, q[1]))
    # The printed face is 1 mm in front of the plate's centre plane.
    z_face = (T_C_M @ np.array([0.0, 0.0, -0.001, 1.0]))[2]
    assert abs(float(frame.depth[v, u]) - z_face) < 2e-3
    assert np.all(np.isfinite(frame.depth)) and float(frame.depth.min()) > 0


def test_image_noise_is_the_papers(renderer, poses):
    """Colour noise: σ 0.007 of full scale (away from clipping); same key, same image."""
    q, _ = poses
    clean = renderer.render(q[2]).rgb.astype(float)
    a = renderer.render(q[2], jax.random.PRNGKey(3), depth=False).rgb
    b = renderer.render(q[2], jax.random.PRNGKey(3), depth=False).rgb
    c = renderer.render(q[2], jax.random.PRNGKey(4), depth=False).rgb
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    mid = (clean > 20) & (clean < 235)
    sd = np.std((a.astype(float) - clean)[mid]) / 255.0
    assert sd == pytest.approx(render.COLOR_SIGMA, rel=0.1)
    d0 = renderer.render(q[2], depth=True).depth
    d1 = renderer.render(q[2], jax.random.PRNGKey(3), depth_sigma_m=0.05).depth
    assert np.std(d1 - d0) == pytest.approx(0.05, rel=0.05)


def test_rendered_marker_has_the_estimator_signature(scene, poses):
    """``RenderedMarker(key, scene, q)`` -> (T (..., 4, 4), valid (...)) like the jitted
    estimators, and matches the truth within 1 cm / 2 degrees on every pose."""
    q, T_C_E = poses
    est = aruco.RenderedMarker(scene)
    T, valid = est(jax.random.PRNGKey(1), scene, q.reshape(2, 2, 6))
    chex.assert_shape(T, (2, 2, 4, 4))
    chex.assert_shape(valid, (2, 2))
    assert valid.all()
    et, er = _errors(T.reshape(4, 4, 4), T_C_E)
    assert np.all(et < 0.01) and np.all(er < 2.0), (et, er)
    est.close()


def test_aruco_texture_decodes():
    tex = render.aruco_texture(120)
    chex.assert_shape(tex, (120, 120, 3))
    import cv2

    g = cv2.copyMakeBorder(tex[..., 0], 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    _, ids, _ = det.detectMarkers(g)
    assert ids is not None and ids.ravel().tolist() == [1]
    with pytest.raises(ValueError, match="size"):
        render.aruco_texture(3)


def test_corrupt_texture_warns_and_gives_invalid(scene, poses):
    q, _ = poses
    noise = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    with pytest.warns(UserWarning, match="does not decode as ArUco id 1"):
        est = aruco.RenderedMarker(scene, renderer_kwargs={"texture": noise})
        est.renderer  # noqa: B018 - builds the renderer (and checks the texture)
    T, valid = est(jax.random.PRNGKey(0), scene, q[:1])
    assert not valid[0]
    np.testing.assert_array_equal(T[0], np.eye(4))
    _, dets, _, _ = est.details(jax.random.PRNGKey(0), q[:1])
    assert "not detected" in dets[0].reason
    est.close()
    with pytest.raises(ValueError, match="texture"):
        render.Renderer(scene, texture=np.zeros((10, 12, 3), np.uint8))
    with pytest.raises(ValueError, match="texture"):
        render.Renderer(scene, texture=np.zeros((10, 10, 3), np.float32))


def test_marker_not_detected_and_bad_images(scene):
    blank = np.full((480, 640, 3), 128, np.uint8)
    det = aruco.marker_from_image(blank, scene.K)
    assert not det.valid and "not detected" in det.reason
    np.testing.assert_array_equal(det.T_C_A, np.eye(4))
    assert np.all(np.isnan(det.corners))
    with pytest.raises(ValueError, match="image"):
        aruco.marker_from_image(blank.astype(np.float32), scene.K)
    with pytest.raises(ValueError, match="image"):
        aruco.marker_from_image(blank[..., :2], scene.K)
    with pytest.raises(ValueError, match="K"):
        aruco.marker_from_image(blank, np.full((3, 3), np.nan))


def test_missing_gl_backend_is_a_clear_message(scene, poses, monkeypatch):
    q, _ = poses
    from squeeze_jax.perception import render as perception_render

    monkeypatch.setattr(perception_render, "_loadable", lambda name: False)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(render.RenderError, match="apt install libegl1"):
        render.gl_backend()
    with pytest.raises(render.RenderError, match="apt install"):
        render.Renderer(scene)
    est = aruco.RenderedMarker(scene)
    with pytest.warns(UserWarning, match="no headless OpenGL backend"):
        T, valid = est(jax.random.PRNGKey(0), scene, q[:2])
    assert not valid.any() and np.all(np.isfinite(T))
    strict = aruco.RenderedMarker(scene, strict=True)
    with pytest.raises(render.RenderError):
        strict(jax.random.PRNGKey(0), scene, q[:1])
    with pytest.raises(ValueError, match="backend"):
        render.gl_backend("vulkan")


def test_render_input_errors(scene, renderer):
    with pytest.raises(ValueError, match="q"):
        renderer.render(np.zeros(5))
    with pytest.raises(ValueError, match="q"):
        renderer.render(np.full(6, np.nan))
    with pytest.raises(ValueError, match="color_sigma"):
        renderer.render(np.zeros(6), 0, color_sigma=-1.0)
    with pytest.raises(ValueError, match="scene"):
        render.Renderer("scene")
    with pytest.raises(ValueError, match="width"):
        render.Renderer(scene, width=8)


def test_spearman_matches_scipy():
    rng = np.random.default_rng(2)
    x = rng.normal(size=200)
    y = x + rng.normal(size=200)
    assert sj.stats.spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)


def test_compare_surrogate_on_a_few_poses(scene, tmp_path):
    """The study's numbers are what its per-pose errors say, and its figure is written."""
    c = surrogate_study.compare_surrogate(scene, 12, draws=2, progress=False)
    b = c["both"]
    assert c["n"] == len(b) and b.sum() >= 3
    r, s = c["et_render"][b], c["et_surrogate"][b]
    assert c["et_median_render"] == pytest.approx(np.median(r))
    assert c["et_spearman"] == pytest.approx(sj.stats.spearman(r, s))
    assert c["et_median_render"] < 0.02 and c["corner_rms_render_px"] < 1.0
    surrogate_study.plot_comparison(c, tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_eval_render_cli_writes_report_and_video(tmp_path, scene):
    """``eval.py --render --video`` on the shipped marker agent: the rendered rollout starts
    from the jitted rollout's initial poses, and report.md / report.json / an MP4 appear."""
    import importlib.util
    import json
    from pathlib import Path

    import cv2

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("eval_cli", root / "eval.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    out = tmp_path / "ev"
    rc = cli.main(
        [
            "--model",
            str(root / "models" / "marker"),
            "--render",
            "--episodes",
            "2",
            "--table4-calibrations",
            "0",
            "--video",
            "1",
            "--methods",
            "agent,random,model_based",  # the rendered oracle is run on its own below
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    rep = json.loads((out / "rendered" / "report.json").read_text())
    assert set(rep["methods"]) == {"initial", "agent", "random", "model_based"}
    assert rep["meta"]["valid_initial"] == 1.0
    md = (out / "rendered" / "report.md").read_text()
    assert "rendered images" in md and "IPPE_SQUARE" in md
    cap = cv2.VideoCapture(str(out / "rendered" / "videos" / "episode_000.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n >= 1
    # Same initial poses as the jitted evaluation with that key.
    env = sj.make_env(sj.load_policy(root / "models" / "marker").config.env, scene)
    key = jax.random.PRNGKey(sj.evaluation.EVAL_SEED_OFFSET)
    k_reset, _ = jax.random.split(key)
    s0, _ = jax.jit(jax.vmap(env.reset))(jax.random.split(k_reset, 2))  # the rollout's program
    est = aruco.RenderedMarker(scene)
    r = rendered.rollout(env, lambda o, k: jax.numpy.int32(12), key, 2, est, progress=False)
    np.testing.assert_allclose(np.asarray(r.initial.q), np.asarray(s0.q))
    assert np.all(np.asarray(r.length) == 1) and np.all(np.asarray(r.stopped))
    np.testing.assert_array_equal(np.asarray(r.final.q), np.asarray(r.initial.q))
    # The rendered hand-eye oracle keeps the images it scored, so it never ends worse.
    r = rendered.rollout(env, None, key, 2, est, progress=False, oracle="hand_eye")
    np.testing.assert_allclose(np.asarray(r.initial.q), np.asarray(s0.q))
    et0, _ = sj.evaluation.hand_eye_errors(env, r.initial)
    et1, _ = sj.evaluation.hand_eye_errors(env, r.final)
    assert np.all(np.asarray(et1) <= np.asarray(et0) + 1e-7)
    with pytest.raises(ValueError, match="oracle"):
        rendered.rollout(env, None, key, 2, est, progress=False, oracle="nope")
    est.close()
    # A model with no default image estimator (zero_shot) is refused with a clear message.
    rc = cli.main(
        [
            "--model",
            str(root / "models" / "zero_shot"),
            "--render",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "d"),
        ]
    )
    assert rc == 2
