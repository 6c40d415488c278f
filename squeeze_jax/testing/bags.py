"""Writing ROS bags for tests and benchmarks, with ``rosbags`` (no ROS install).

``BagWriter(path, kind)`` writes a ROS 2 bag (``kind`` "mcap" or "sqlite3": a folder) or a
ROS 1 bag ("ros1": a ``.bag`` file): ``tf`` / ``tf_static`` transforms, ``image`` messages
(``sensor_msgs/Image`` or ``CompressedImage``) and ``camera_info``, each at its header
stamp. ``charuco_bag`` writes the shared ChArUco recording as a bag the way a ROS cell
records one (``tests/recorded/test_bag.py`` says what it holds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = ["KINDS", "BagWriter", "charuco_bag", "CharucoBag"]

KINDS = ("mcap", "sqlite3", "ros1")


def _time(types, s: float):
    sec = int(np.floor(s))
    return types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((s - sec) * 1e9)))


class BagWriter:
    """A context manager writing one bag; topics are added as they are first written."""

    def __init__(self, path, kind: str):
        from rosbags.typesys import Stores, get_typestore

        if kind not in KINDS:
            raise ValueError(f"kind {kind!r}: one of {KINDS}")
        self.kind, self.path = kind, Path(path)
        if kind == "ros1":
            from rosbags.rosbag1 import Writer
            from rosbags.typesys import get_types_from_msg

            self.store = get_typestore(Stores.ROS1_NOETIC)
            # Noetic's store lacks tf2_msgs; its one message, as ROS 1 defines it:
            self.store.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
            self._w = Writer(self.path)
            self._ser = self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.store = get_typestore(Stores.ROS2_HUMBLE)
            self._w = Writer(self.path, version=9, storage_plugin=plugin)
            self._ser = self.store.serialize_cdr
        self.T = self.store.types
        self._conns: dict[str, object] = {}

    def __enter__(self):
        self._w.open()
        return self

    def __exit__(self, *exc):
        self._w.close()
        return False

    def _header(self, stamp: float, frame: str):
        kw = {"seq": 0} if self.kind == "ros1" else {}
        return self.T["std_msgs/msg/Header"](stamp=_time(self.T, stamp), frame_id=frame, **kw)

    def write(self, topic: str, msgtype: str, msg, receive: float):
        if topic not in self._conns:
            kw = {"latching": 1} if self.kind == "ros1" and topic == "/tf_static" else {}
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.store, **kw)
        self._w.write(self._conns[topic], int(round(receive * 1e9)), self._ser(msg, msgtype))

    def transforms(self, topic: str, stamp: float, items, receive: float | None = None):
        """One ``tf2_msgs/TFMessage`` of ``items`` ``[(parent, child, T (4, 4))]``."""
        T = self.T
        out = []
        for parent, child, M in items:
            q = Rotation.from_matrix(M[:3, :3]).as_quat()
            out.append(
                T["geometry_msgs/msg/TransformStamped"](
                    header=self._header(stamp, parent),
                    child_frame_id=child,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](*map(float, M[:3, 3])),
                        rotation=T["geometry_msgs/msg/Quaternion"](*map(float, q)),
                    ),
                )
            )
        msgtype = "tf2_msgs/msg/TFMessage"
        self.write(
            topic, msgtype, T[msgtype](transforms=out), stamp if receive is None else receive
        )

    def image(self, topic, stamp, img, *, encoding=None, frame="camera", compressed=None):
        """``img`` (H, W) grey or (H, W, 3) RGB uint8 as ``sensor_msgs/Image`` (encoding
        mono8 / rgb8 unless given), or, with ``compressed="png"``, ``CompressedImage``."""
        import cv2

        if compressed:
            ok, buf = cv2.imencode("." + compressed, img)
            assert ok
            msgtype = "sensor_msgs/msg/CompressedImage"
            msg = self.T[msgtype](
                header=self._header(stamp, frame), format=compressed, data=buf.ravel()
            )
        else:
            img = np.ascontiguousarray(img)
            enc = encoding or ("mono8" if img.ndim == 2 else "rgb8")
            h, w = img.shape[:2]
            step = img.strides[0]
            msgtype = "sensor_msgs/msg/Image"
            msg = self.T[msgtype](
                header=self._header(stamp, frame),
                height=h,
                width=w,
                encoding=enc,
                is_bigendian=0,
                step=step,
                data=img.view(np.uint8).ravel(),
            )
        self.write(topic, msgtype, msg, stamp)

    def camera_info(self, topic, stamp, K, dist, size, frame="camera"):
        T = self.T
        K9, D = np.asarray(K, float).ravel(), np.asarray(dist, float)
        P = np.zeros(12)
        P[[0, 1, 2, 4, 5, 6, 10]] = [K9[0], K9[1], K9[2], K9[3], K9[4], K9[5], 1.0]
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        names = ("D", "K", "R", "P") if self.kind == "ros1" else ("d", "k", "r", "p")
        fields = dict(zip(names, (D, K9, np.eye(3).ravel(), P), strict=True))
        msgtype = "sensor_msgs/msg/CameraInfo"
        msg = T[msgtype](
            header=self._header(stamp, frame),
            height=int(size[1]),
            width=int(size[0]),
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **fields,
        )
        self.write(topic, msgtype, msg, stamp)


class CharucoBag:
    """What ``charuco_bag`` wrote: per image its header stamp, whether it was taken during
    a hold (and which sample's), in the /tf gap, or while moving."""

    def __init__(self, path, stamps, hold_of, kind_of):
        self.path, self.stamps, self.hold_of, self.kind_of = path, stamps, hold_of, kind_of


def _rz(a):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", a).as_matrix()
    return T


def charuco_bag(
    out: Path,
    kind: str,
    folder: Path,
    *,
    hz: float = 100.0,
    jitter_s: float = 0.003,
    move_s: float = 2.0,
    hold_s: float = 3.0,
    gap: tuple[int, float, float] = (5, 1.4, 2.8),
    seed: int = 0,
) -> CharucoBag:
    """The industrial_calibration recording in ``folder`` (``from_folder``'s layout, its
    images grey) written as a bag at ``out``, as a cell records one:

    * the arm moves from one recorded pose to the next in ``move_s`` (linear in position,
      slerp in rotation) and holds each for ``hold_s``;
    * ``/tf`` at ``hz`` with stamps jittered by up to ``jitter_s``, the pose evaluated at
      the jittered stamp; the chain ``base_link -> shoulder_link -> tool0`` (the shoulder
      turning about z with the motion, so the tool pose needs both edges) and
      ``/tf_static`` ``tool0 -> board``;
    * images on ``/camera/image_raw`` (mono8; rgb8 in a ROS 1 bag): two per hold (at 1/3
      and 2/3 of it) showing that pose's recorded image, and one mid-motion, showing the
      image of the pose it leaves (which a wrong pairing would use); ``camera_info``
      beside them;
    * a gap in ``/tf`` during the hold of sample ``gap[0]``, from ``gap[1]`` to ``gap[2]``
      s into it, with a third image in it (stale TF) — the hold's first image is outside
      the gap and its window, and calibrates.
    """
    import cv2

    from squeeze_jax.recorded import from_folder

    m = from_folder(folder)
    poses = [s.T_R_E for s in m.samples]
    imgs = [cv2.imread(str(s.image), cv2.IMREAD_GRAYSCALE) for s in m.samples]
    rng = np.random.default_rng(seed)
    n = len(poses)
    period = move_s + hold_s
    t_end = n * period
    g_sample, g0, g1 = gap
    gap_t = (g_sample * period + move_s + g0, g_sample * period + move_s + g1)

    def pose_at(t):
        """(M, 4, 4) tool pose at times t: hold i over [i P + move, (i+1) P)."""
        t = np.asarray(t, float)
        i = np.clip((t // period).astype(int), 0, n - 1)
        u = np.clip((t - i * period) / move_s, 0.0, 1.0)
        T = np.zeros((t.size, 4, 4))
        for k in np.unique(i):
            sel = i == k
            a, b = poses[max(k - 1, 0)], poses[k]
            T[sel, :3, 3] = (1 - u[sel, None]) * a[:3, 3] + u[sel, None] * b[:3, 3]
            sl = Slerp([0, 1], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))
            T[sel, :3, :3] = sl(u[sel]).as_matrix()
        T[:, 3, 3] = 1
        return T

    stamps_tf = (
        np.arange(0.0, t_end + 0.5, 1.0 / hz)
        + rng.uniform(-jitter_s, jitter_s, int(np.ceil((t_end + 0.5) * hz)))[
            : np.arange(0.0, t_end + 0.5, 1.0 / hz).size
        ]
    )
    stamps_tf = np.sort(stamps_tf[stamps_tf >= 0])
    stamps_tf = stamps_tf[(stamps_tf < gap_t[0]) | (stamps_tf > gap_t[1])]
    T_tf = pose_at(stamps_tf)
    shoulder = 0.3 * np.sin(stamps_tf / 7.0)  # the shoulder's angle, changing with time
    img_rows = []  # (stamp, image index, what)
    for i in range(n):
        t0 = i * period + move_s
        img_rows += [(t0 + hold_s / 3, i, ("hold", i)), (t0 + 2 * hold_s / 3, i, ("hold", i))]
        if i == g_sample:
            img_rows.append((0.5 * (gap_t[0] + gap_t[1]), i, ("gap", i)))
        if i > 0:
            img_rows.append((i * period + move_s / 2, i - 1, ("moving", i)))
    img_rows.sort()
    rgb = kind == "ros1"
    with BagWriter(out, kind) as w:
        w.transforms("/tf_static", 0.0, [("tool0", "board", np.eye(4))])
        K, size = m.K, (imgs[0].shape[1], imgs[0].shape[0])
        k_img = 0
        for j, s in enumerate(stamps_tf):
            while k_img < len(img_rows) and img_rows[k_img][0] <= s:
                st, idx, _ = img_rows[k_img]
                img = imgs[idx]
                w.image("/camera/image_raw", st, np.dstack([img] * 3) if rgb else img)
                w.camera_info("/camera/camera_info", st, K, m.dist, size)
                k_img += 1
            T_b_s = _rz(shoulder[j])
            T_s_t = np.linalg.inv(T_b_s) @ T_tf[j]
            w.transforms(
                "/tf", s, [("base_link", "shoulder_link", T_b_s), ("shoulder_link", "tool0", T_s_t)]
            )
        for st, idx, _ in img_rows[k_img:]:
            img = imgs[idx]
            w.image("/camera/image_raw", st, np.dstack([img] * 3) if rgb else img)
    return CharucoBag(
        out,
        np.array([r[0] for r in img_rows]),
        [r[2][1] if r[2][0] == "hold" else None for r in img_rows],
        [r[2][0] for r in img_rows],
    )
