"""Tests for the learned keypoint estimator (squeeze_jax.perception.network / keypoints /
keypoint_training / image_estimators).

Oracles: hand-made belief maps with known peaks for ``decode``; MuJoCo's renderer and the
true pose for the shipped network at a nominal pose; OpenCV's ArUco pipeline for the
``marker`` image estimator; the network's own un-jitted forward pass for the jitted one.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax.evaluation.surrogate_study import pose_errors
from squeeze_jax.perception import (
    aruco,
    image_estimators,
    keypoint_training,
    keypoints,
    network,
    render,
)
from squeeze_jax.robot import camera


def _gl_or_skip():
    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(f"no headless OpenGL backend: {e}")


def _pose_err(T, T_true):
    et, er = pose_errors(np.asarray(T), np.asarray(T_true))
    return float(et), float(np.degrees(er))


@pytest.fixture(scope="module")
def est():
    return keypoints.KeypointEstimator()


@pytest.fixture(scope="module")
def nominal(scene):
    """One rendered frame (the paper's noise) at a nominal pose, and its true T_C_E."""
    _gl_or_skip()
    s = sj.sample_initial(scene, jax.random.PRNGKey(5), 1)
    q = np.asarray(s.q[0], np.float64)
    with render.Renderer(scene, marker=False) as r:
        frame = r.render(q, 11, depth=True)
    T_true = np.asarray(scene.T_C_R @ s.T_R_E[0], np.float64)
    return q, frame, T_true


# --------------------------------------------------------------------------- network


def test_decode_recovers_sub_cell_peaks_hand_computed():
    # Gaussian log-beliefs at known sub-cell positions (x = column, y = row).
    uv = jnp.array([[10.3, 7.6], [40.0, 2.25], [0.4, 47.0]])
    t = network.gaussian_targets(uv, (48, 48), sigma=1.0)
    chex.assert_shape(t, (3, 48, 48))
    np.testing.assert_allclose(np.asarray(t.sum((-2, -1))), 1.0, rtol=1e-5)
    got, conf = network.decode(jnp.log(t + 1e-30))
    # Interior peaks: the 5x5 window holds most of the Gaussian; truncating it at +-2.5 sigma
    # pulls the mean toward the peak cell by < 0.04 cells (0.034 at 0.4 cells off centre).
    np.testing.assert_allclose(np.asarray(got[:2]), np.asarray(uv[:2]), atol=0.05)
    assert np.all(np.asarray(conf[:2]) > 0.95)
    # A split belief (two equal peaks far apart) has half its mass at the peak.
    two = jnp.log(0.5 * t[0] + 0.5 * network.gaussian_targets(jnp.array([30.0, 30.0]), (48, 48)))
    _, c2 = network.decode(two)
    assert 0.4 < float(c2) < 0.6
    # Under jit, the same numbers.
    got_j, conf_j = jax.jit(network.decode)(jnp.log(t + 1e-30))
    np.testing.assert_allclose(np.asarray(got_j), np.asarray(got), atol=1e-5)
    np.testing.assert_allclose(np.asarray(conf_j), np.asarray(conf), atol=1e-6)


def test_belief_loss_is_the_cross_entropy():
    logits = jnp.array([[[0.0, 1.0], [2.0, 3.0]]])
    target = jnp.array([[[0.0, 0.0], [0.0, 1.0]]])
    p = np.exp([0.0, 1.0, 2.0, 3.0]) / np.exp([0.0, 1.0, 2.0, 3.0]).sum()
    want = -np.log(p[3])
    got = network.belief_loss(logits, target, jnp.ones(1))
    np.testing.assert_allclose(float(got), want, rtol=1e-6)
    assert float(network.belief_loss(logits, target, jnp.zeros(1))) == 0.0


def test_forward_pass_batched_jit_and_not(scene, est, nominal):
    _, frame, _ = nominal
    rgb = np.stack([frame.rgb, frame.rgb[:, ::-1].copy()])
    w = est.weights
    out_j = est.forward(rgb)
    out_n = keypoints.predict(w, jnp.asarray(rgb))  # not jitted
    uv, conf, c_conf, center = out_j
    chex.assert_shape([uv, conf, c_conf, center], [(2, 9, 2), (2, 9), (2,), (2, 2)])
    chex.assert_tree_all_finite([uv, conf, c_conf, center])
    for a, b in zip(out_j, out_n):
        np.testing.assert_allclose(a, np.asarray(b), atol=1e-3)
    # Batched equals one at a time.
    one = est.forward(rgb[:1])
    np.testing.assert_allclose(one[0], uv[:1], atol=1e-3)


def _fine_at(w, rgb, origin):
    """The fine stage on the window at integer ``origin`` (x0, y0), cut and 2x block-meaned
    in numpy (zero outside the frame): keypoints in full-resolution pixels."""
    pad = network.FINE_WINDOW
    padded = np.pad(rgb, ((pad, pad), (pad, pad), (0, 0)))
    x0, y0 = (int(v) + pad for v in origin)
    win = padded[y0 : y0 + network.FINE_WINDOW, x0 : x0 + network.FINE_WINDOW].astype(np.float64)
    crop = np.clip(np.round(win.reshape(96, 2, 96, 2, 3).mean(axis=(1, 3))), 0, 255)
    logits = w.nets[1].apply(w.fine, jnp.asarray(crop, jnp.uint8)[None])[0]
    cells, conf = network.decode(logits)
    return np.asarray(origin, np.float64) + 4.0 * (np.asarray(cells) + 0.5) - 0.5, np.asarray(conf)


def test_shift_averaging_is_the_mean_over_shifted_windows(scene, est, nominal):
    _, frame, _ = nominal
    rgb = frame.rgb
    uv1, conf1, _, center = (x[0] for x in est.forward(rgb[None]))
    origin = np.round(center - (network.FINE_WINDOW - 1) / 2.0).astype(int)
    # The oracle reproduces the single-window pass ...
    uv, conf = _fine_at(est.weights, rgb, origin)
    np.testing.assert_allclose(uv, uv1, atol=1e-3)
    np.testing.assert_allclose(conf, conf1, atol=1e-4)
    # ... and shifts=2 is the mean over the four windows offset by (-0 or +1 px)^2.
    offsets = keypoints.shift_offsets(2)
    np.testing.assert_array_equal(offsets, [[0, 0], [1, 0], [0, 1], [1, 1]])
    ref = [_fine_at(est.weights, rgb, origin + d) for d in offsets]
    uv_ref = np.mean([r[0] for r in ref], 0)
    conf_ref = np.mean([r[1] for r in ref], 0)
    assert np.abs(uv_ref - uv1).max() > 1e-3  # the shifted windows do read differently
    est2 = keypoints.KeypointEstimator(est.weights, shifts=2)
    uv2, conf2, _, center2 = (x[0] for x in est2.forward(rgb[None]))  # jitted
    np.testing.assert_allclose(center2, center, atol=1e-4)
    np.testing.assert_allclose(uv2, uv_ref, atol=1e-3)
    np.testing.assert_allclose(conf2, conf_ref, atol=1e-4)
    for bad in (0, 17, 2.0, True):
        with pytest.raises(ValueError, match="shifts"):
            keypoints.KeypointEstimator(est.weights, shifts=bad)
    assert keypoints.KeypointEstimator(est.weights, shifts=np.int64(2)).shifts == 2


def test_training_lowers_the_loss_on_a_tiny_set():
    _gl_or_skip()
    from squeeze_jax.perception import dataset

    cfg_d = dataset.DatasetConfig(train=6, val=1, test=1, seed=3)
    ex = dataset.make_examples(cfg_d, "train", n=6)
    data = keypoint_training._device_data(ex)
    cfg = keypoint_training.KeypointTrainConfig(
        steps=40, batch=4, lr=2e-3, warmup=5, chunk=10, eval_every=10
    )
    state = keypoint_training.init_state(cfg)
    step = keypoint_training.make_train_step(cfg)
    losses = []
    for _ in range(cfg.steps):
        state, m = step(state, data)
        losses.append(float(m[0]))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5]), losses


# --------------------------------------------------------------------------- estimator


def test_shipped_network_recovers_a_nominal_pose(scene, est, nominal):
    _, frame, T_true = nominal
    d = est.detect(frame, scene)
    assert d.valid, d.reason
    et, er = _pose_err(d.T_C_E, T_true)
    assert et < 0.03 and er < 10.0, (et, er)
    uv_true = np.asarray(
        camera.project_unchecked(scene.K, jnp.asarray(T_true), scene.keypoints_E)[0]
    )
    assert np.median(np.linalg.norm(d.uv - uv_true, axis=-1)) < 6.0
    T, valid = est(frame, scene)
    np.testing.assert_array_equal(T, d.T_C_E)
    assert valid


def test_rgbd_variant_recovers_a_nominal_pose(scene, nominal):
    _, frame, T_true = nominal
    rgbd = image_estimators.image_estimator("keypoint_cnn_rgbd")
    T, valid = rgbd(frame, scene)
    assert valid
    et, er = _pose_err(T, T_true)
    assert et < 0.03 and er < 10.0, (et, er)
    with pytest.raises(ValueError, match="depth"):
        rgbd.detect(render.Frame(frame.rgb, None), scene)


def test_the_estimate_reads_only_the_image(scene, est, nominal):
    """Same image, any true pose: the same estimate (the scene's T_C_R and the robot's
    pose are not inputs; a scene whose camera is elsewhere gives the same answer)."""
    _, frame, _ = nominal
    T0, v0 = est(frame, scene)
    rng = np.random.default_rng(0)
    for _ in range(2):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
        other = scene.replace(T_C_R=jnp.asarray(T, scene.T_C_R.dtype))
        T1, v1 = est(frame, other)
        np.testing.assert_array_equal(T1, T0)
        assert v1 == v0


def test_bad_frames_are_invalid_or_refused(scene, est, nominal, jitted):
    _, frame, _ = nominal
    black = np.zeros((480, 640, 3), np.uint8)
    d = est.detect(black, scene)
    assert not d.valid and d.reason
    np.testing.assert_array_equal(d.T_C_E, np.eye(4))
    # The gripper out of view: a configuration whose 9 keypoints all project off the image.
    rng = np.random.default_rng(7)
    qs = rng.uniform(np.asarray(scene.q_low), np.asarray(scene.q_high), (400, 6))
    T_C_E = np.asarray(scene.T_C_R) @ np.asarray(jitted["fk"](qs))
    uv, z = jax.vmap(lambda T: camera.project_unchecked(scene.K, T, scene.keypoints_E))(T_C_E)
    inside = np.asarray(camera.in_image(uv, z, scene.image_size)).any(-1)
    q_out = qs[np.flatnonzero(~inside)[0]]
    with render.Renderer(scene, marker=False) as r:
        away = r.render(q_out, 3, depth=False)
    d = est.detect(away, scene)
    assert not d.valid, "estimated a pose with the gripper out of view"
    with pytest.raises(ValueError, match="uint8"):
        est(frame.rgb.astype(np.float32), scene)
    with pytest.raises(ValueError, match="shape"):
        est(frame.rgb[:-1], scene)
    with pytest.raises(ValueError, match="scene"):
        est(frame, "scene")
    with pytest.raises(ValueError, match="rgb"):
        est.forward(frame.rgb)


def test_missing_or_corrupt_weights_name_the_file_and_command(tmp_path):
    missing = tmp_path / "nope.msgpack"
    with pytest.raises(FileNotFoundError, match="nope.msgpack.*train_keypoints.py"):
        keypoints.load_weights(missing)
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"not a network")
    with pytest.raises(ValueError, match="bad.msgpack.*corrupt.*train_keypoints.py"):
        keypoints.KeypointEstimator(bad)
    w = keypoints.load_weights()
    half = tmp_path / "half.msgpack"
    keypoints.save_weights(half, w)
    half.write_bytes(half.read_bytes()[: half.stat().st_size // 2])
    with pytest.raises(ValueError, match="half.msgpack"):
        keypoints.load_weights(half)


def test_weights_round_trip_and_size(tmp_path):
    w = keypoints.load_weights()
    assert keypoints.DEFAULT_WEIGHTS.stat().st_size < 10 * 2**20
    p = tmp_path / "w.msgpack"
    keypoints.save_weights(p, w)
    w2 = keypoints.load_weights(p)
    chex.assert_trees_all_equal(w.coarse, w2.coarse)
    chex.assert_trees_all_equal(w.fine, w2.fine)
    assert w2.n_params() == w.n_params()


# --------------------------------------------------------------------------- registry


def test_image_estimators_by_name(scene):
    assert set(sj.perception.IMAGE_ESTIMATORS) == {
        "marker",
        "keypoint_cnn",
        "keypoint_cnn_tta",
        "keypoint_cnn_rgbd",
    }
    for name in sj.perception.IMAGE_ESTIMATORS:
        f = sj.perception.image_estimator(name)
        assert callable(f) and f.name == name
    tta = sj.perception.image_estimator("keypoint_cnn_tta")
    assert tta.shifts == 4 and not tta.needs_depth
    assert sj.perception.image_estimator("keypoint_cnn").shifts == 1
    with pytest.raises(ValueError, match="name"):
        sj.perception.image_estimator("dope")
    with pytest.raises(ValueError, match="unknown"):
        sj.perception.image_estimator("keypoint_cnn", fallback=True)


def test_marker_image_estimator_is_the_aruco_pipeline(scene):
    _gl_or_skip()
    s = sj.sample_initial(scene, jax.random.PRNGKey(2), 1)
    rm = aruco.RenderedMarker(scene)
    frames, dets, T_ref, ok_ref = rm.details(jax.random.PRNGKey(4), s.q)
    T, ok = sj.perception.image_estimator("marker")(frames[0], scene)
    rm.close()
    assert ok == bool(ok_ref[0])
    np.testing.assert_allclose(T, T_ref[0], atol=1e-12)
    # And the generic wrapper renders the same frame for the same key.
    re = image_estimators.RenderedEstimator(scene, "marker")
    T2, ok2 = re(jax.random.PRNGKey(4), scene, s.q)
    re.close()
    np.testing.assert_allclose(T2, T_ref, atol=1e-12)
    np.testing.assert_array_equal(ok2, ok_ref)


def test_eval_render_cli_with_the_keypoint_network(tmp_path):
    _gl_or_skip()
    import importlib.util
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("eval_cli", root / "eval.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    out = tmp_path / "ev"
    args = ["--model", str(root / "models" / "keypoint"), "--render", "--episodes", "2"]
    rc = cli.main([*args, "--methods", "agent", "--out", str(out)])
    assert rc == 0
    rep = json.loads((out / "rendered_keypoint_cnn" / "report.json").read_text())
    assert set(rep["methods"]) == {"initial", "agent"}
    assert rep["meta"]["image_estimator"] == "keypoint_cnn"
    assert 0.0 <= rep["methods"]["initial"]["valid"] <= 1.0
    # A zero-shot model has no default image estimator; a missing weights file is named.
    assert cli.main(["--model", str(root / "models" / "zero_shot"), "--render"]) == 2
    bad = ["--keypoint-weights", str(tmp_path / "none.msgpack"), "--out", str(out)]
    assert cli.main([*args, *bad]) == 2
