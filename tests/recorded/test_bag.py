"""ROS bags in, without ROS (squeeze_jax.recorded.bag).

The shared ChArUco recording (tests/data/charuco_eye_to_hand, rebuilt) is written by the
test with ``rosbags`` as a ROS 2 bag (MCAP and sqlite3) and a ROS 1 bag, the way a cell
records one (``testing.bags.charuco_bag``): ``/tf`` at 100 Hz with +-3 ms stamp jitter
through an intermediate frame (``base_link -> shoulder_link -> tool0``, the shoulder
turning), the arm moving between the recorded poses while images keep coming, two images
per hold, and a 1.4 s gap in ``/tf`` during one hold. Each bag must give the folder's
samples and calibrate to the manifest path's result within 0.1 mm and 0.01 deg; the
moving and stale images are refused with their reasons.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from squeeze_jax.recorded import BagError, calibrate_manifest, from_bag, from_folder, measure
from squeeze_jax.recorded.bag import TFError, TFTree
from squeeze_jax.recorded.bag.images import ImageEncodingError, decode
from squeeze_jax.testing import CHARUCO_TARGET, rebuild_recording
from squeeze_jax.testing.bags import KINDS, BagWriter, charuco_bag

TARGET = CHARUCO_TARGET
FRAMES = {"base_frame": "base_link", "tool_frame": "tool0", "image_topic": "/camera/image_raw"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return rebuild_recording(tmp_path_factory.mktemp("charuco"))


@pytest.fixture(scope="module")
def bags(folder, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {k: charuco_bag(root / ("cal.bag" if k == "ros1" else k), k, folder) for k in KINDS}


@pytest.fixture(scope="module")
def reference(folder):
    """The manifest path: the folder's measurements and calibration (20 resamples)."""
    ref = from_folder(folder)
    meas = measure(ref)
    return meas, calibrate_manifest(ref, measurements=meas, bootstrap=20)[0]


def _gap(T_a, T_b):
    dt = np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])
    return dt, np.degrees(Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).magnitude())


@pytest.fixture(scope="module")
def manifests(bags):
    return {k: from_bag(b.path, target=TARGET, **FRAMES) for k, b in bags.items()}


@pytest.mark.parametrize("kind", KINDS)
def test_a_bag_gives_the_recordings_samples_and_refuses_moving_and_stale_images(
    kind, folder, bags, manifests
):
    ref, m, b = from_folder(folder), manifests[kind], bags[kind]
    assert len(m.samples) == len(ref.samples) == 16
    for s, r in zip(m.samples, ref.samples, strict=True):
        # the interpolated TF chain gives the recorded pose (two slerped edges: ~1e-8)
        np.testing.assert_allclose(s.T_R_E, r.T_R_E, atol=1e-6)
        np.testing.assert_array_equal(s.pixels, cv2.imread(str(r.image), cv2.IMREAD_GRAYSCALE))
    np.testing.assert_array_equal(m.K, ref.K)
    assert m.resolution == (1600, 1200) and m.setup == "eye_to_hand"
    why = {x["image"]: x["reason"] for x in m.left_out}
    order = np.argsort(b.stamps, kind="stable")
    names = [f"{i:05d}" for i in order]  # images are written in stamp order
    kinds = [b.kind_of[i] for i in order]
    assert kinds.count("moving") == 15 and kinds.count("gap") == 1
    for name, k in zip(names, kinds, strict=True):
        if k == "moving":
            assert why[name].startswith("moving: the tool moves at"), why[name]
        elif k == "gap":
            assert why[name].startswith("stale TF: ") and "gap in /tf" in why[name]
    # the gap's hold: its second image is in the gap too; its first calibrates
    stale = [n for n in names if why.get(n, "").startswith("stale TF")]
    assert len(stale) == 2
    same = [n for n in names if why.get(n, "").startswith("same still period as sample")]
    assert len(same) == 15  # the other 15 holds' second images
    assert len(m.left_out) == 15 + 2 + 15


def test_each_bag_format_measures_the_same_and_calibrates_as_the_manifest_path(
    manifests, reference
):
    meas_ref, cal_ref = reference
    for m in manifests.values():
        meas = measure(m)
        np.testing.assert_allclose(meas.T_C_M, meas_ref.T_C_M, atol=1e-12)
        np.testing.assert_allclose(meas.T_R_E, meas_ref.T_R_E, atol=1e-6)
        assert [f["reason"] for f in meas.failed] == [f["reason"] for f in meas_ref.failed]
    cal, _ = calibrate_manifest(manifests["mcap"], bootstrap=20)
    assert cal.refinement == "pixels"
    dt, dr = _gap(cal.T_fixed, cal_ref.T_fixed)
    assert dt < 1e-4 and dr < 0.01, (dt, dr)  # measured: 1.2e-7 m, 3.6e-6 deg


@pytest.mark.slow
def test_calibrate_py_reads_a_ros1_bag_and_lists_what_it_left_out(
    bags, reference, tmp_path, capsys
):
    from squeeze_jax.cli import calibrate

    out = tmp_path / "out"
    argv = ["--bag", str(bags["ros1"].path), "--image-topic", "/camera/image_raw"]
    argv += ["--target", json.dumps(TARGET), "--out", str(out), "--bootstrap", "20"]
    assert calibrate.main(argv) == 0
    printed = capsys.readouterr().out
    assert "48 images on /camera/image_raw, 16 samples" in printed
    assert "left out, moving: 15 images" in printed and "left out, stale TF: 2" in printed
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["bag"]["frames"] == ["base_link", "tool0"]
    assert len(doc["bag"]["images_left_out"]) == 32 and len(doc["bag"]["sample_stamps"]) == 16
    for f in ("camera_mount.launch.py", "camera_mount.urdf", "residuals.png"):
        assert (out / f).stat().st_size > 0
    dt, dr = _gap(np.array(doc["T_R_C"]["matrix"]), reference[1].T_fixed)
    assert dt < 1e-4 and dr < 0.01, (dt, dr)


# --------------------------------------------------------------------------- bad bags


def _small_bag(
    path, kind="mcap", *, moving=False, encoding=None, info=True, tree="chain", blur_at=None
):
    """A 4 s bag: /tf at 50 Hz, 64 x 48 textured images at 4 Hz (the one at ``blur_at`` s
    blurred), camera_info."""
    img = np.random.default_rng(0).integers(0, 256, (48, 64)).astype(np.uint8)
    blurred = cv2.GaussianBlur(img, (0, 0), 3.0)
    with BagWriter(path, kind) as w:
        if tree == "split":
            w.transforms("/tf_static", 0.0, [("world", "camera_link", np.eye(4))])
        for s in np.arange(0, 4.0, 0.02):
            T = np.eye(4)
            T[0, 3] = 0.4 + (0.05 * s if moving else 0.0)
            w.transforms("/tf", s, [("base_link", "tool0", T)])
        for s in np.arange(0.5, 3.6, 0.25):
            if encoding == "32FC1":
                w.image("/cam/image", s, np.zeros((48, 64 * 4), np.uint8), encoding="32FC1")
            else:
                w.image("/cam/image", s, blurred if blur_at == s else img)
            if info:
                w.camera_info("/cam/camera_info", s, [[60, 0, 32], [0, 60, 24], [0, 0, 1]],
                              np.zeros(5), (64, 48))  # fmt: skip
    return path


def _aruco():
    return {"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size_m": 0.05}


def test_bad_bags_name_what_is_missing(tmp_path):
    kw = {"base_frame": "base_link", "tool_frame": "tool0", "target": _aruco()}
    good = _small_bag(tmp_path / "good")
    m = from_bag(good, image_topic="/cam/image", **kw)
    assert len(m.samples) == 1  # one still period
    with pytest.raises(
        BagError, match=r"no topic '/cam/wrong'.*/cam/image \(sensor_msgs/msg/Image"
    ):
        from_bag(good, image_topic="/cam/wrong", **kw)
    with pytest.raises(
        BagError, match=r"(?s)frame 'flange' is not in TF.*the tree:\nbase_link\n  tool0"
    ):
        from_bag(good, image_topic="/cam/image", **{**kw, "tool_frame": "flange"})
    split = _small_bag(tmp_path / "split", tree="split")
    with pytest.raises(BagError, match=r"(?s)'camera_link' are not connected in TF.*\nworld\n"):
        from_bag(split, image_topic="/cam/image", **{**kw, "tool_frame": "camera_link"})
    moving = _small_bag(tmp_path / "moving", moving=True)
    with pytest.raises(BagError, match=r"no still period: of 13 images, 13 were taken while"):
        from_bag(moving, image_topic="/cam/image", **kw)
    enc = _small_bag(tmp_path / "enc", encoding="32FC1")
    with pytest.raises(BagError, match=r"image encoding '32FC1' cannot be read \(read: mono8"):
        from_bag(enc, image_topic="/cam/image", **kw)
    noinfo = _small_bag(tmp_path / "noinfo.bag", kind="ros1", info=False)
    with pytest.raises(BagError, match=r"no topic '/cam/camera_info' \(the camera intrinsics\)"):
        from_bag(noinfo, image_topic="/cam/image", **kw)
    cam = {"fx": 60, "fy": 60, "cx": 32, "cy": 24, "resolution": [64, 48]}
    assert len(from_bag(noinfo, image_topic="/cam/image", camera=cam, **kw).samples) == 1
    # the still period's middle image (2.0 s) blurred: the next nearest is the sample
    blur = _small_bag(tmp_path / "blur", blur_at=2.0)
    m = from_bag(blur, image_topic="/cam/image", **kw)
    why = {x["image"]: x["reason"] for x in m.left_out}
    assert why["00006"].startswith("blurred: sharpness") and m.samples[0].name == "00005"
    assert m.stamps == (1.75,)
    with pytest.raises(BagError, match="no such bag"):
        from_bag(tmp_path / "absent", image_topic="/cam/image", **kw)


# --------------------------------------------------------------------------- TF


def _random_T(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_tf_lookup_interpolates_each_edge_and_chains_them_against_scipy():
    rng = np.random.default_rng(0)
    tree = TFTree()
    st = np.sort(rng.uniform(0, 1, 20))
    st[0], st[-1] = 0.0, 1.0
    rots = Rotation.random(20, random_state=rng)
    tr = rng.normal(size=(20, 3))
    tree.add_edge("base", "mid", st, tr, rots.as_quat())
    T_mid_tool = _random_T(rng)
    tree.add("/mid", "/tool", 0.0, T_mid_tool[:3, 3], Rotation.from_matrix(T_mid_tool[:3, :3])
             .as_quat(), static=True)  # fmt: skip
    times = rng.uniform(0, 1, 50)
    lk = tree.lookup("base", "tool", times, max_age=1.0)
    assert lk.ok.all()
    ref_R = Slerp(st, rots)(times).as_matrix()
    ref_t = np.stack([np.interp(times, st, tr[:, k]) for k in range(3)], axis=1)
    T_base_mid = np.tile(np.eye(4), (50, 1, 1))
    T_base_mid[:, :3, :3], T_base_mid[:, :3, 3] = ref_R, ref_t
    np.testing.assert_allclose(lk.T, T_base_mid @ T_mid_tool, atol=1e-9)
    inv = tree.lookup("tool", "base", times, max_age=1.0)  # the other way round
    np.testing.assert_allclose(inv.T @ lk.T, np.broadcast_to(np.eye(4), (50, 4, 4)), atol=1e-9)
    # at a message's own stamp, that message exactly
    at = tree.lookup("base", "mid", st[5:6], max_age=1e-9)
    np.testing.assert_allclose(at.T[0, :3, :3], rots[5].as_matrix(), atol=1e-12)


def test_tf_refuses_extrapolation_and_transforms_older_than_the_max_age():
    tree = TFTree()
    st = np.array([0.0, 0.01, 0.02, 0.5, 0.51])
    tree.add_edge("base", "tool", st, np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)))
    lk = tree.lookup("base", "tool", [0.015, 0.25, -0.1, 0.6], max_age=0.05)
    assert lk.ok.tolist() == [True, False, False, False]
    assert "0.250 s from the image (max age 0.05 s" in lk.why[1]
    assert "before the first base->tool" in lk.why[2] and "after the last" in lk.why[3]
    np.testing.assert_allclose(lk.age[:2], [0.005, 0.25])
    assert tree.lookup("base", "tool", [0.25], max_age=0.3).ok.all()  # within a larger age
    with pytest.raises(TFError, match="two parents"):
        tree.add("other", "tool", 0.0, [0, 0, 0], [0, 0, 0, 1], static=True)
        tree.add("x", "tool", 0.0, [0, 0, 0], [0, 0, 0, 1], static=True)
        tree.frames  # noqa: B018 - builds the tree


# --------------------------------------------------------------------------- images


class _Msg:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_image_messages_decode_as_opencv_reads_them():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 5, 3), np.uint8)
    padded = np.zeros((6, 5 * 3 + 7), np.uint8)
    padded[:, :15] = rgb.reshape(6, 15)
    m = _Msg(encoding="rgb8", height=6, width=5, step=22, is_bigendian=0, data=padded.ravel())
    np.testing.assert_array_equal(decode(m), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    m.encoding = "bgr8"
    np.testing.assert_array_equal(decode(m), cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY))
    u16 = rng.integers(0, 4096, (6, 5)).astype(">u2")
    m = _Msg(encoding="mono16", height=6, width=5, step=10, is_bigendian=1,
             data=np.frombuffer(u16.tobytes(), np.uint8))  # fmt: skip
    lo, hi = u16.min(), u16.max()
    np.testing.assert_array_equal(
        decode(m), np.round(255.0 * (u16.astype(float) - lo) / (hi - lo)).astype(np.uint8)
    )
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    np.testing.assert_array_equal(
        decode(_Msg(format="png", data=png.ravel())), cv2.imdecode(png, cv2.IMREAD_GRAYSCALE)
    )
    with pytest.raises(ImageEncodingError, match="holds 30 bytes"):
        decode(_Msg(encoding="mono8", height=6, width=6, step=6, is_bigendian=0,
                    data=np.zeros(30, np.uint8)))  # fmt: skip
    with pytest.raises(ImageEncodingError, match="not one OpenCV decodes"):
        decode(_Msg(format="jpeg", data=np.zeros(10, np.uint8)))


def test_a_ros1_bag_without_its_suffix_is_named_as_one(tmp_path):
    p = _small_bag(tmp_path / "cal.bag", kind="ros1")
    p.rename(tmp_path / "cal")
    with pytest.raises(BagError, match="a ROS 1 bag whose name does not end in .bag"):
        from_bag(tmp_path / "cal", image_topic="/cam/image", base_frame="base_link",
                 tool_frame="tool0", target=_aruco())  # fmt: skip
