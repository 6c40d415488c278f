"""Reading a bag without ROS: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or MCAP folders)
through the ``rosbags`` library.

``Bag(path)`` opens one; ``topics`` lists its topics and types; ``read_tf`` fills a
``TFTree`` from ``/tf`` and ``/tf_static`` (the header stamps, not the bag's receive
times); ``image_stamps`` gives an image topic's header stamps without keeping a single
image; ``images(topic, ordinals)`` decodes just those messages; ``camera_info`` reads
the intrinsics. A bag that lacks what is asked for raises ``BagError`` naming it (a
missing topic lists the topics there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from squeeze_jax.recorded.bag.images import ImageEncodingError, decode
from squeeze_jax.recorded.bag.tf import TFTree
from squeeze_jax.recorded.manifest import ManifestError

__all__ = ["Bag", "BagError", "CameraInfo", "IMAGE_TYPES", "TF_TOPICS"]

TF_TOPICS = ("/tf", "/tf_static")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
_TF_TYPE = "tf2_msgs/msg/TFMessage"


class BagError(ManifestError):
    """A bag that cannot give a calibration recording; the message says what is missing."""


def _stamp(h) -> float:
    return float(h.stamp.sec) + 1e-9 * float(h.stamp.nanosec)


class CameraInfo:
    """``K`` (3, 3), OpenCV's ``dist``, ``size`` (width, height) and the model's name."""

    def __init__(self, K, dist, size, model):
        self.K, self.dist, self.size, self.model = K, dist, size, model


class Bag:
    """An open bag (a context manager). ``path``: a ``.bag`` file (ROS 1) or a ROS 2 bag
    folder (``metadata.yaml`` and its ``.db3`` / ``.mcap`` files)."""

    def __init__(self, path):
        try:
            from rosbags.highlevel import AnyReader, AnyReaderError
            from rosbags.typesys import Stores, get_typestore
        except ImportError as e:  # pragma: no cover - a declared dependency
            raise BagError(f"reading bags needs the rosbags package ({e})") from None
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (a .bag file or a ROS 2 bag folder)")
        self._errors = (AnyReaderError, KeyError, ValueError, AssertionError)
        if self.path.is_file() and self.path.suffix != ".bag":
            with open(self.path, "rb") as f:
                ros1 = f.read(13) == b"#ROSBAG V2.0\n"
            raise BagError(
                f"{self.path}: "
                + (
                    "a ROS 1 bag whose name does not end in .bag (rosbags needs the suffix)"
                    if ros1
                    else "a file, not a ROS 1 .bag or a ROS 2 bag folder (metadata.yaml and "
                    "its .db3 / .mcap files)"
                )
            )
        try:
            # ROS 2 bags written before Iron hold no message definitions: read them with
            # Humble's (the message types a calibration reads have not changed since).
            self._r = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._r.open()
        except self._errors as e:
            raise BagError(f"{self.path}: not a bag rosbags can read ({e})") from None
        self.ros1 = not self._r.is2

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        if getattr(self, "_r", None) is not None and self._r.stack:
            self._r.close()

    # ------------------------------------------------------------------ topics
    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (message type, count)}``."""
        return {k: (v.msgtype, v.msgcount) for k, v in self._r.topics.items()}

    def describe_topics(self) -> str:
        t = self.topics
        return ", ".join(f"{k} ({m}, {n})" for k, (m, n) in sorted(t.items())) or "none"

    def _connections(self, topic: str, types, what: str):
        conns = [c for c in self._r.connections if c.topic == topic]
        if not conns:
            raise BagError(
                f"{self.path}: no topic {topic!r} ({what}); the topics there: "
                f"{self.describe_topics()}"
            )
        bad = [c.msgtype for c in conns if c.msgtype not in types]
        if bad:
            raise BagError(
                f"{self.path}: topic {topic!r} carries {bad[0]}, not {' or '.join(types)} ({what})"
            )
        return conns

    def _messages(self, conns):
        try:
            for conn, t, raw in self._r.messages(connections=conns):
                yield conn, t, self._r.deserialize(raw, conn.msgtype)
        except self._errors as e:
            raise BagError(f"{self.path}: a message cannot be read ({e})") from None

    # ------------------------------------------------------------------ TF
    def read_tf(self, *, progress: bool = False) -> TFTree:
        """Every transform of ``/tf`` and ``/tf_static`` (``BagError`` if the bag has neither)."""
        from tqdm.auto import tqdm

        conns = [c for c in self._r.connections if c.topic in TF_TOPICS]
        if not conns:
            raise BagError(
                f"{self.path}: no /tf or /tf_static topic (the tool pose comes from TF); "
                f"the topics there: {self.describe_topics()}"
            )
        for c in conns:
            if c.msgtype != _TF_TYPE:
                raise BagError(f"{self.path}: {c.topic} carries {c.msgtype}, not {_TF_TYPE}")
        tree = TFTree()
        dyn: dict[tuple[str, str], list] = {}
        total = sum(c.msgcount for c in conns)
        bar = tqdm(total=total, desc="read TF", unit="msg", disable=not progress or None)
        for conn, _, msg in self._messages(conns):
            static = conn.topic == "/tf_static"
            for ts in msg.transforms:
                tr, q = ts.transform.translation, ts.transform.rotation
                key = (ts.header.frame_id, ts.child_frame_id)
                row = (_stamp(ts.header), tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w)
                if static:
                    tree.add(*key, row[0], row[1:4], row[4:], static=True)
                else:
                    dyn.setdefault(key, []).append(row)
            bar.update()
        bar.close()
        for (p, c), rows in dyn.items():
            a = np.asarray(rows, float)
            tree.add_edge(p, c, a[:, 0], a[:, 1:4], a[:, 4:8])
        return tree

    # ------------------------------------------------------------------ images
    def image_stamps(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        """``(header stamps (M,) s, bag receive times (M,) s)`` of ``topic``'s images, in
        the bag's order."""
        conns = self._connections(topic, IMAGE_TYPES, "the images")
        st, rx = [], []
        for _, t, msg in self._messages(conns):
            st.append(_stamp(msg.header))
            rx.append(1e-9 * t)
        return np.asarray(st, float), np.asarray(rx, float)

    def images(self, topic: str, ordinals):
        """Yield ``(ordinal, grey uint8 image)`` for the messages at ``ordinals`` (their
        index in the topic, as ``image_stamps`` gives them), decoding nothing else.
        ``ImageEncodingError`` for an encoding that cannot be read."""
        conns = self._connections(topic, IMAGE_TYPES, "the images")
        want = set(int(o) for o in ordinals)
        try:
            for k, (conn, _, raw) in enumerate(self._r.messages(connections=conns)):
                if k in want:
                    yield k, decode(self._r.deserialize(raw, conn.msgtype))
        except ImageEncodingError:
            raise
        except self._errors as e:
            raise BagError(f"{self.path}: an image message cannot be read ({e})") from None

    def camera_info(self, topic: str) -> CameraInfo:
        """The intrinsics of ``topic``'s first ``sensor_msgs/CameraInfo`` with a non-zero
        ``K`` (ROS's plumb_bob and rational_polynomial models are OpenCV's)."""
        conns = self._connections(topic, (_INFO_TYPE,), "the camera intrinsics")
        for _, _, msg in self._messages(conns):
            K = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), float).reshape(3, 3)
            if not np.any(K):
                continue
            d = np.asarray(getattr(msg, "d", getattr(msg, "D", [])), float)
            model = str(msg.distortion_model or "plumb_bob")
            if model not in ("plumb_bob", "rational_polynomial", "") and np.any(d):
                raise BagError(
                    f"{self.path}: {topic}: distortion model {model!r} is not OpenCV's "
                    "pinhole model (plumb_bob / rational_polynomial); give --camera"
                )
            if d.size not in (0, 4, 5, 8, 12, 14):
                raise BagError(f"{self.path}: {topic}: {d.size} distortion coefficients")
            dist = d if d.size else np.zeros(5)
            return CameraInfo(K, dist, (int(msg.width), int(msg.height)), model)
        raise BagError(f"{self.path}: {topic}: every CameraInfo has K = 0 (uncalibrated camera)")
