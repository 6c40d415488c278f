"""Tests for squeeze_jax.perception.dataset: the rendered keypoint dataset.

Oracles: OpenCV's ``cv2.projectPoints`` for the keypoint pixels, MuJoCo's own kinematics
(the renderer's ``MjData``) for the pose, MuJoCo's ray caster (``mj_ray``) for occlusion,
numpy image moments for the crop / coarse pixel convention, and the nominal renderer
(``Renderer(scene, marker=False)``) for the nominal frames. One tiny dataset (6 frames,
shards of 3, one process) is rendered per module.
"""

from __future__ import annotations

import dataclasses
import json
import os

import chex
import cv2
import mujoco
import numpy as np
import pytest

from squeeze_jax.perception import dataset as ds
from squeeze_jax.perception import render

TINY = ds.DatasetConfig(train=4, val=1, test=1, shard_size=3, seed=7)


def _gl_or_skip():
    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(f"no headless OpenGL backend: {e}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    _gl_or_skip()
    out = tmp_path_factory.mktemp("kp") / "data"
    meta = ds.generate(out, TINY, workers=1, progress=False, command="test")
    return out, meta


@pytest.fixture(scope="module")
def parts(scene):
    _gl_or_skip()
    r = render.Renderer(scene, marker=False, mj_model=ds.build_dr_model())
    rz = ds.Randomizer(r.model, np.asarray(scene.K), scene.image_size)
    yield r, rz
    r.close()


def test_shapes_dtypes_and_meta(tiny):
    out, meta = tiny
    assert meta["complete"] and meta["splits"]["train"]["shards"] == [
        "train/shard_000.npz",
        "train/shard_001.npz",
    ]
    assert json.loads((out / "meta.json").read_text())["params"] == TINY.to_dict()
    for split, n in TINY.sizes().items():
        a = ds.load_split(out, split)
        assert set(a) == set(ds.ARRAYS)
        chex.assert_shape(a["coarse"], (n, 120, 160, 3))
        chex.assert_shape(a["crop"], (n, 112, 112, 3))
        chex.assert_shape([a["uv"], a["crop_xy0"]], [(n, 9, 2), (n, 2)])
        chex.assert_shape([a["z"], a["in_image"], a["occluded"]], [(n, 9)] * 3)
        chex.assert_shape([a["T_C_E"], a["q"], a["pose6"]], [(n, 4, 4), (n, 6), (n, 6)])
        chex.assert_shape([a["seed"], a["nominal"], a["color_sigma"]], [(n,)] * 3)
        for k, (_, dtype, _) in ds.ARRAYS.items():
            assert a[k].dtype == np.dtype(dtype), k
        assert np.all(a["in_image"])  # sample_initial keeps the gripper in view
        assert np.all((a["color_sigma"] >= 0) & (a["color_sigma"] <= TINY.color_sigma_max))
        # The crop is centred on the gripper's centroid up to the jitter.
        c = ds.full_to_crop(a["uv"][:, 8], a["crop_xy0"], 224, 112)
        assert np.all(np.abs(c - 55.5) < 0.5 * 5 * TINY.crop_jitter_px + 0.5)
    assert ds.load_split(out, "train", keys=["uv"]).keys() == {"uv"}


def test_labels_match_opencv_and_mujoco(tiny, scene, parts):
    """uv = cv2.projectPoints of keypoints_E under the stored T_C_E (1e-6 px), and T_C_E is
    the pose MuJoCo's kinematics gives the tool frame in the camera (1e-9)."""
    out, _ = tiny
    a = ds.load_split(out, "train")
    K = np.asarray(scene.K, np.float64)
    kp = np.asarray(scene.keypoints_E, np.float64)
    r, _ = parts
    m, d = r.model, mujoco.MjData(r.model)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_frame")
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "realsense")
    for i in range(len(a["seed"])):
        T = a["T_C_E"][i]
        uv, _ = cv2.projectPoints(kp, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, None)
        np.testing.assert_allclose(a["uv"][i], uv.reshape(9, 2), atol=1e-6)
        np.testing.assert_allclose(a["z"][i], kp @ T[:3, :3].T[:, 2] + T[2, 3], atol=1e-12)
        d.qpos[:6] = a["q"][i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        T_W_E, T_W_C = np.eye(4), np.eye(4)
        T_W_E[:3, :3], T_W_E[:3, 3] = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
        T_W_C[:3, :3] = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T_W_C[:3, 3] = d.cam_xpos[cam]
        np.testing.assert_allclose(np.linalg.inv(T_W_C) @ T_W_E, T, atol=1e-9)


def _ray_agreement(scene, r, rz, T_C_E, occluded, config):
    """(agree, total, occluded): how many of the 9 keypoints' ``occluded`` flags mj_ray from
    the camera agrees with, against the geoms drawn now (groups 0-2: arm, gripper, and the
    plate and held occluders when shown)."""
    kp = np.asarray(scene.keypoints_E, np.float64)
    p_C = kp @ T_C_E[:3, :3].T + T_C_E[:3, 3]
    p_W = p_C @ rz.T_W_C[:3, :3].T + rz.T_W_C[:3, 3]
    agree = 0
    for k in range(9):
        vec = p_W[k] - rz.T_W_C[:3, 3]
        dist = np.linalg.norm(vec)
        gid = np.array([-1], np.int32)
        groups = np.array([1, 1, 1, 0, 0, 0], np.uint8)
        hit = mujoco.mj_ray(r.model, r.data, rz.T_W_C[:3, 3], vec / dist, groups, 1, -1, gid)
        # depth test: the surface along the ray is > tol in front of the keypoint
        occ_ray = hit >= 0 and hit * p_C[k, 2] / dist < p_C[k, 2] - config.occlusion_tol_m
        agree += bool(occ_ray) == bool(occluded[k])
    return agree, 9, int(np.sum(occluded))


def test_occlusion_agrees_with_ray_casting(scene, parts):
    """occluded vs mj_ray from the camera to each keypoint against the drawn geoms (those
    of this frame's DR look); the two differ only at silhouette edges."""
    r, rz = parts
    q, _ = ds.sample_poses(3, 3, ds.DATA_RANGES)
    lab = ds.keypoint_labels(q)
    agree, total, n_occ = 0, 0, 0
    for i, seed in enumerate([11, 12, 13, 14, 15, 16]):
        j = i % len(q)
        ex = ds.make_example(r, rz, q[j], seed, lab["uv"][j], lab["z"][j], lab["in_image"][j], TINY)
        a, t, o = _ray_agreement(scene, r, rz, lab["T_C_E"][j], ex["occluded"], TINY)
        agree, total, n_occ = agree + a, total + t, n_occ + o
    print(f"occlusion: depth test agrees with mj_ray on {agree}/{total}, {n_occ} occluded")
    assert agree >= 0.9 * total, (agree, total)
    assert 0 < n_occ < total  # the far corners hide behind the gripper, others do not


def test_nominal_frames_equal_the_nominal_renderer(scene, parts):
    """A nominal example is the nominal scene's noisy frame with the same seed (bytes)."""
    r, rz = parts
    q = ds.sample_poses(5, 1, ds.DATA_RANGES)[0][0]
    lab = ds.keypoint_labels(q[None])
    seed = next(k for k in range(100) if ds.is_nominal(k, TINY.nominal_fraction))
    args = (lab["uv"][0], lab["z"][0], lab["in_image"][0], TINY)
    ex_dr = ds.make_example(r, rz, q, seed, *args, nominal=False)  # leaves a DR look behind
    ex = ds.make_example(r, rz, q, seed, *args, keep_frame=True)
    assert ex["nominal"] and ex["color_sigma"] == np.float32(0.007)
    with render.Renderer(scene, marker=False) as r0:
        ref = r0.render(q, seed, depth=False).rgb
    np.testing.assert_array_equal(ex["rgb"], ref)
    np.testing.assert_array_equal(ex["coarse"], ds.downsample(ref, 4))
    np.testing.assert_array_equal(ex["crop"], ds.crop_window(ref, ex["crop_xy0"], 224, 112))
    # DR changes the pixels: two DR seeds at the same pose, and DR vs nominal.
    dr_seeds = [k for k in range(100) if not ds.is_nominal(k, TINY.nominal_fraction)][:2]
    e1, e2 = (ds.make_example(r, rz, q, k, *args) for k in dr_seeds)
    assert not e1["nominal"] and not e2["nominal"]
    for a, b in ((e1, e2), (e1, ex), (ex_dr, ex)):
        diff = np.abs(a["coarse"].astype(int) - b["coarse"].astype(int))
        assert np.mean(diff > 20) > 0.2  # a fifth of the pixels change by > 20 levels


def _blob(cx, cy, sigma=3.0, shape=(480, 640)):
    ii, jj = np.mgrid[: shape[0], : shape[1]]
    g = np.exp(-((jj - cx) ** 2 + (ii - cy) ** 2) / (2 * sigma**2)).astype(np.float32)
    return np.repeat(g[..., None], 3, axis=2)


def _centroid(img):
    w = img[..., 0].astype(np.float64)
    ii, jj = np.mgrid[: w.shape[0], : w.shape[1]]
    return np.array([(w * jj).sum(), (w * ii).sum()]) / w.sum()


@pytest.mark.parametrize("cx,cy", [(300.3, 200.7), (53.9, 13.2), (401.5, 111.25)])
def test_crop_and_coarse_pixel_convention(cx, cy):
    """A bright blob's intensity centroid maps through crop_to_full / coarse_to_full onto
    its full-res centroid (1e-3 px; a half-pixel convention error would be 0.5 px), and the
    helpers invert each other."""
    img = _blob(cx, cy)
    c_full = _centroid(img)
    xy0 = np.array([int(cx) - 101, int(cy) - 87], np.int32)  # partly outside at the top
    crop = ds.crop_window(img, xy0, 224, 112)
    chex.assert_shape(crop, (112, 112, 3))
    c = ds.crop_to_full(_centroid(crop), xy0, 224, 112)
    np.testing.assert_allclose(c, c_full, atol=1e-3)
    coarse = ds.downsample(img, 4)
    chex.assert_shape(coarse, (120, 160, 3))
    np.testing.assert_allclose(ds.coarse_to_full(_centroid(coarse), 4), c_full, atol=1e-3)
    uv = np.random.default_rng(0).uniform(-50, 700, (5, 2))
    back = ds.crop_to_full(ds.full_to_crop(uv, xy0, 224, 112), xy0, 224, 112)
    np.testing.assert_allclose(back, uv, atol=1e-9)
    np.testing.assert_allclose(ds.coarse_to_full(ds.full_to_coarse(uv)), uv, atol=1e-9)
    np.testing.assert_allclose(ds.coarse_to_full([0.0, 0.0]), [1.5, 1.5])


def test_crop_window_pads_with_zeros():
    img = np.full((480, 640, 3), 200, np.uint8)
    c = ds.crop_window(img, (-112, 400), 224, 224)  # left half and bottom part outside
    assert np.all(c[:80, 112:] == 200) and np.all(c[:, :112] == 0) and np.all(c[80:] == 0)
    assert ds.crop_window(img, (1000, 1000), 224, 112).max() == 0
    with pytest.raises(ValueError, match="^xy0"):
        ds.crop_window(img, (1.5, 2), 224, 112)
    with pytest.raises(ValueError, match="^factor"):
        ds.downsample(img, 7)


def test_reproducible_and_splits_disjoint(tiny, tmp_path):
    """The same arguments give identical arrays; poses and seeds differ between splits."""
    out, _ = tiny
    ds.generate(tmp_path / "again", TINY, workers=1, progress=False, command="test")
    for split in ds.SPLITS:
        a, b = ds.load_split(out, split), ds.load_split(tmp_path / "again", split)
        for k in ds.ARRAYS:
            assert a[k].tobytes() == b[k].tobytes(), (split, k)
    all_ = [ds.load_split(out, s) for s in ds.SPLITS]
    q = np.concatenate([a["q"] for a in all_])
    seeds = np.concatenate([a["seed"] for a in all_])
    assert len(np.unique(q, axis=0)) == len(q) == 6
    assert len(np.unique(seeds)) == 6
    # The first frames of a split do not depend on its size.
    q2, _ = ds.sample_poses(ds.split_key_seed(TINY.seed, 0), 2, ds.DATA_RANGES)
    np.testing.assert_array_equal(q2, all_[0]["q"][:2])


def test_missing_corrupt_and_resume(tiny, tmp_path):
    out, _ = tiny
    with pytest.raises(ds.DatasetError, match="python make_dataset.py --out .*nope"):
        ds.load_split(tmp_path / "nope", "train")
    with pytest.raises(ValueError, match="^split"):
        ds.load_split(out, "training")
    # Copy the dataset, corrupt a shard: a clear error, then --resume rewrites that shard.
    work = tmp_path / "copy"
    for f in out.rglob("*"):
        if f.is_file():
            (work / f.relative_to(out)).parent.mkdir(parents=True, exist_ok=True)
            (work / f.relative_to(out)).write_bytes(f.read_bytes())
    bad = work / "train" / "shard_001.npz"
    bad.write_bytes(bad.read_bytes()[:100])
    with pytest.raises(ds.DatasetError, match=r"shard_001.npz.*python make_dataset.py --out"):
        ds.load_split(work, "train")
    keep = work / "train" / "shard_000.npz"
    t_keep = os.stat(keep).st_mtime_ns
    meta = ds.generate(work, TINY, workers=1, resume=True, progress=False, command="test")
    assert meta["run"]["shards_written"] == 1 and meta["run"]["shards_kept"] == 3
    assert os.stat(keep).st_mtime_ns == t_keep
    a, b = ds.load_split(work, "train"), ds.load_split(out, "train")
    assert all(np.array_equal(a[k], b[k]) for k in ds.ARRAYS)
    with pytest.raises(ValueError, match="^resume"):
        ds.generate(
            work,
            ds.DatasetConfig(train=4, val=1, test=1, shard_size=3, seed=8),
            workers=1,
            resume=True,
            progress=False,
        )


OCC = ds.DatasetConfig(train=4, val=1, test=1, seed=7, plate_fraction=1.0, held_fraction=1.0)


@pytest.fixture(scope="module")
def held_parts(scene):
    _gl_or_skip()
    r = render.Renderer(scene, marker=False, mj_model=ds.build_dr_model(held=True))
    rz = ds.Randomizer(r.model, np.asarray(scene.K), scene.image_size)
    yield r, rz
    r.close()


def test_the_drawn_plate_is_the_marker_renderers_and_occluders_hide_keypoints(scene, held_parts):
    """Occluders (deliverable: the target plate on the gripper, a plate, cylinder or box
    held across it). A nominal frame with only the plate drawn is, byte for byte, what
    ``Renderer(scene, marker=True)`` renders; with a held occluder its occlusion flags
    agree with mj_ray against every drawn geom (the occluder included), and over frames
    each of the three occluders is drawn and hides keypoints."""
    r, rz = held_parts
    q, _ = ds.sample_poses(3, 4, ds.DATA_RANGES)
    lab = ds.keypoint_labels(q)
    only_plate = dataclasses.replace(OCC, held_fraction=0.0)
    seed = next(k for k in range(100) if ds.is_nominal(k, OCC.nominal_fraction))
    args = (lab["uv"][0], lab["z"][0], lab["in_image"][0])
    ex = ds.make_example(r, rz, q[0], seed, *args, only_plate, keep_frame=True)
    with render.Renderer(scene, marker=True) as r1:
        ref = r1.render(q[0], seed, depth=False).rgb
    np.testing.assert_array_equal(ex["rgb"], ref)
    held = {g: 0 for g in rz.held}
    agree = total = n_occ = 0
    for seed in range(20, 44):
        j = seed % len(q)
        ex = ds.make_example(r, rz, q[j], seed, lab["uv"][j], lab["z"][j], lab["in_image"][j], OCC)
        shown = [g for g in rz.held if r.model.geom_group[g] == 2]
        assert len(shown) == 1 and all(r.model.geom_group[g] == 2 for g in rz.plate)
        held[shown[0]] += 1
        a, t, o = _ray_agreement(scene, r, rz, lab["T_C_E"][j], ex["occluded"], OCC)
        agree, total, n_occ = agree + a, total + t, n_occ + o
    print(f"occluders: drawn {list(held.values())}; mj_ray agrees on {agree}/{total}, {n_occ} hid")
    assert min(held.values()) > 0  # plate, cylinder and box each drawn
    assert agree >= 0.9 * total, (agree, total)
    assert n_occ > 0.2 * total  # the plate and the occluders hide a good share


def test_without_occluders_frames_and_params_are_as_before(parts):
    """plate_fraction = held_fraction = 0 (the default) draws nothing more from a frame's
    stream and stores the parameters as before occluders existed."""
    d = ds.DatasetConfig().to_dict()
    assert "plate_fraction" not in d and "held_fraction" not in d
    assert ds.DatasetConfig.from_dict(OCC.to_dict()) == OCC
    _, rz = parts  # a DR model built without held occluders
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    assert rz.occlude(rng, 0.0, 0.0) == (False, -1)
    assert rng.bit_generator.state == before
    with pytest.raises(ValueError, match="no held occluders"):
        rz.occlude(rng, 0.0, 1.0)
    with pytest.raises(ValueError, match="^held_fraction"):
        ds.DatasetConfig(held_fraction=2.0)


def test_config_checks():
    with pytest.raises(ValueError, match="^shard_size"):
        ds.DatasetConfig(shard_size=0)
    with pytest.raises(ValueError, match="^nominal_fraction"):
        ds.DatasetConfig(nominal_fraction=1.5)
    with pytest.raises(ValueError, match="^train"):
        ds.DatasetConfig(train=0, val=0, test=0)
    with pytest.raises(ValueError, match="^coarse_factor"):
        ds.DatasetConfig(coarse_factor=7)
    assert ds.DatasetConfig.from_dict(TINY.to_dict()) == TINY


@pytest.mark.slow
def test_spawned_workers_give_the_same_shards(tiny, tmp_path):
    out, _ = tiny
    ds.generate(tmp_path / "mp", TINY, workers=2, progress=False, command="test")
    for split in ds.SPLITS:
        a, b = ds.load_split(out, split), ds.load_split(tmp_path / "mp", split)
        assert all(a[k].tobytes() == b[k].tobytes() for k in ds.ARRAYS), split
