"""The keypoint dataset and network in a cell the project does not ship, from the command line.

The test writes a cell as ``tests/distill/test_cell_image_path.py`` does: the UR5e's arm
(``cells/ur5e.yaml``'s MJCF and boxes) with the camera moved to the side, an 800x600 camera
(fx = fy = 560, principal point at the centre) and a 12 cm marker. At tiny settings it runs

    make_dataset.py --cell FILE --train 8 --val 4 --test 4
    train_keypoints.py --cell FILE --steps 2

and checks the frames against oracles: the coarse frames are the cell's 800x600 downsampled
by the coarse factor, a nominal frame is the cell's own nominal render (MuJoCo on
``scene.mj_model``) byte for byte, the labels' pixels are OpenCV's ``projectPoints`` of the
cell's keypoints at the stored pose with the cell's K, and that pose is MuJoCo C's forward
kinematics of the stored joints seen from the cell's camera. The weights record the cell's
frame shape and the estimator refuses a 640x480 scene; ``--cell`` of another cell is
refused by train_keypoints.py; a coarse factor that does not divide 800x600 is refused.
"""

from __future__ import annotations

import json

import cv2
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax.perception import dataset as ds
from squeeze_jax.testing.cells import SIDE_CELL_NAME, SIDE_CELL_SIZE

NAME, SIZE = SIDE_CELL_NAME, SIDE_CELL_SIZE

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def made(side_cell_file, tmp_path_factory):
    """(dataset folder, weights folder) made by the two commands in the test's cell."""
    from squeeze_jax.cli import make_dataset, train_keypoints

    base = tmp_path_factory.mktemp("keypoint_cell")
    data, weights = base / "data", base / "net"
    rc = make_dataset.main(
        [
            "--cell", str(side_cell_file), "--out", str(data), "--train", "8", "--val", "4",
            "--test", "4", "--workers", "2", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    rc = train_keypoints.main(
        [
            "--cell", str(side_cell_file), "--data", str(data), "--out", str(weights),
            "--steps", "2", "--chunk", "1", "--eval-every", "2", "--batch", "2",
            "--warmup", "1", "--coarse-width", "4", "--fine-width", "4", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    return data, weights


def _T(xpos, xmat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat).reshape(3, 3)
    T[:3, 3] = xpos
    return T


def test_the_frames_and_labels_are_the_cells(side_cell_file, made):
    data, _ = made
    cell = sj.load_cell(side_cell_file, check=False)
    scene = cell.scene
    meta = json.loads((data / "meta.json").read_text())
    assert meta["params"]["cell"] == str(side_cell_file)
    assert meta["cell"]["name"] == NAME and meta["cell"]["file"] == str(side_cell_file)
    assert meta["cell"]["image_size"] == list(SIZE) and meta["image_size"] == list(SIZE)
    assert meta["params"]["ranges"]["low"] == pytest.approx(list(cell.data_ranges.low))
    f = meta["params"]["coarse_factor"]
    assert meta["arrays"]["coarse"]["shape"] == [SIZE[1] // f, SIZE[0] // f, 3]
    K = np.asarray(scene.K, np.float64)
    np.testing.assert_allclose(K, [[560, 0, 399.5], [0, 560, 299.5], [0, 0, 1]], atol=1e-3)
    # MuJoCo C: the tool site seen from the cell's camera (OpenCV axes) at the stored q.
    m = scene.mj_model
    d = mujoco.MjData(m)
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, scene.names[1])
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, scene.names[0])
    with jax.enable_x64(True):
        s64 = sj.load_cell(side_cell_file, check=False, dtype=jnp.float64).scene
        P = np.asarray(s64.keypoints_E, np.float64)
    assert P.dtype == np.float64 and P.shape == (9, 3)
    for split, n in (("train", 8), ("val", 4), ("test", 4)):
        a = ds.load_split(data, split)
        assert a["coarse"].shape == (n, SIZE[1] // f, SIZE[0] // f, 3)
        assert a["q"].shape == (n, scene.n_joints) and a["uv"].shape == (n, 9, 2)
        for i in range(n):
            d.qpos[:] = a["q"][i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            T_W_C = _T(d.cam_xpos[cam], d.cam_xmat[cam]) @ np.diag([1.0, -1.0, -1.0, 1.0])
            T_C_E = np.linalg.inv(T_W_C) @ _T(d.site_xpos[site], d.site_xmat[site])
            np.testing.assert_allclose(a["T_C_E"][i], T_C_E, atol=1e-6)
            rvec, _ = cv2.Rodrigues(a["T_C_E"][i][:3, :3])
            uv, _ = cv2.projectPoints(P, rvec, a["T_C_E"][i][:3, 3], K, None)
            np.testing.assert_allclose(a["uv"][i], uv[:, 0], atol=1e-6)
            z = a["T_C_E"][i][2, :3] @ P.T + a["T_C_E"][i][2, 3]
            np.testing.assert_allclose(a["z"][i], z, atol=1e-9)
        inside = (a["uv"] >= 0) & (a["uv"] <= np.array(SIZE) - 1)
        np.testing.assert_array_equal(a["in_image"], inside.all(-1) & (a["z"] > 0))
        # The poses are in the cell's data box.
        T_R_E = np.linalg.inv(np.asarray(scene.T_C_R, np.float64)) @ a["T_C_E"]
        lo, hi = np.asarray(cell.data_ranges.low[:3]), np.asarray(cell.data_ranges.high[:3])
        assert np.all((T_R_E[:, :3, 3] >= lo - 1e-3) & (T_R_E[:, :3, 3] <= hi + 1e-3))
    assert a["in_image"].all(), "the side camera sees every keypoint of these poses"


def test_a_nominal_frame_is_the_cells_own_render(side_cell_file, made):
    from squeeze_jax.perception import render
    from squeeze_jax.perception.dataset.frames import ExampleRenderer

    data, _ = made
    cfg = ds.DatasetConfig.from_dict(json.loads((data / "meta.json").read_text())["params"])
    a = ds.load_split(data, "train")
    w = ExampleRenderer(cfg)
    try:
        # The stored frames are what this process renders (workers rebuilt the cell).
        i = 0
        args = (a["uv"][i], a["z"][i], a["in_image"][i], cfg)
        ex = ds.make_example(w.renderer, w.randomizer, a["q"][i], int(a["seed"][i]), *args)
        np.testing.assert_array_equal(ex["coarse"], a["coarse"][i])
        np.testing.assert_array_equal(ex["crop"], a["crop"][i])
        seed = int(a["seed"][i])
        nom = ds.make_example(
            w.renderer, w.randomizer, a["q"][i], seed, *args, nominal=True, keep_frame=True
        )
    finally:
        w.close()
    assert nom["rgb"].shape == (SIZE[1], SIZE[0], 3)
    scene = sj.load_cell(side_cell_file, check=False).scene
    with render.Renderer(scene, marker=False) as r0:
        ref = r0.render(a["q"][i], seed, depth=False).rgb
    np.testing.assert_array_equal(nom["rgb"], ref)
    np.testing.assert_array_equal(nom["coarse"], ds.downsample(ref, cfg.coarse_factor))
    diff = np.abs(ex["coarse"].astype(int) - nom["coarse"].astype(int))
    assert np.mean(diff > 20) > 0.1  # the DR look differs from the nominal one


def test_the_weights_record_the_cells_frame_and_refuse_another_camera(side_cell_file, made):
    from squeeze_jax.perception import keypoints

    _, weights = made
    w = keypoints.load_weights(weights / "keypoint_net.msgpack")
    assert w.meta["frame_shape"] == [SIZE[1], SIZE[0]] and w.frame_shape == (600, 800)
    assert w.meta["cell"]["name"] == NAME and w.meta["cell"]["image_size"] == list(SIZE)
    cfg = json.loads((weights / "config.json").read_text())
    assert cfg["frame_shape"] == [600, 800] and cfg["cell"]["file"] == str(side_cell_file)
    est = keypoints.KeypointEstimator(weights=w)
    with pytest.raises(ValueError, match=r"reads 800x600 frames.*640x480"):
        est(np.zeros((480, 640, 3), np.uint8), sj.load_scene())
    with pytest.raises(ValueError, match=r"frame.rgb: uint8 \(600, 800, 3\)"):
        est(np.zeros((480, 640, 3), np.uint8), sj.load_cell(side_cell_file, check=False).scene)
    with pytest.raises(ValueError, match=r"reads \(B, 600, 800, 3\)"):
        keypoints.predict(w, np.zeros((1, 480, 640, 3), np.uint8))
    # The cell's own frames run (an untrained network finds nothing: invalid, no error).
    scene = sj.load_cell(side_cell_file, check=False).scene
    det = est.detect(np.zeros((600, 800, 3), np.uint8), scene)
    assert det.uv.shape == (9, 2) and not det.valid
    # The shipped network (no frame_shape in its meta) reads 640x480 and refuses the cell.
    shipped = keypoints.KeypointWeights(w.coarse, w.fine, 4, 4, {})
    assert shipped.frame_shape == (480, 640)
    with pytest.raises(ValueError, match=r"reads 640x480 frames.*800x600"):
        keypoints.KeypointEstimator(weights=shipped).detect(
            np.zeros((600, 800, 3), np.uint8), sj.load_cell(side_cell_file, check=False).scene
        )


def test_another_cell_or_coarse_factor_is_refused(side_cell_file, made, tmp_path, capsys):
    from squeeze_jax.cli import train_keypoints

    data, _ = made
    rc = train_keypoints.main(
        ["--cell", "ur5e", "--data", str(data), "--out", str(tmp_path / "x"), "--steps", "2",
         "--chunk", "1", "--eval-every", "2", "--no-progress"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and f"rendered in the cell {NAME}" in err and "not in ur5e" in err
    assert not (tmp_path / "x" / "keypoint_net.msgpack").exists()
    with pytest.raises(ValueError, match=r"^coarse_factor: .*width 800 and height 600"):
        ds.DatasetConfig(cell=str(side_cell_file), coarse_factor=3)
    # The shipped scene's parameters are as they were (no "cell" key at all).
    assert "cell" not in ds.DatasetConfig().to_dict()
    assert ds.DatasetConfig().ranges == ds.DATA_RANGES
