"""Reading a ROS bag into a calibration recording: ``recorded.from_bag`` against the loop a
user would otherwise write.

    python benchmarks/bag_import.py                      # 1000 images, 100 k TF messages
    python benchmarks/bag_import.py --images 200 --tf 20000 --kind ros1

Writes (once, in ``--dir``) a bag like a cell's: 100 still periods of 6 s and moves of
4 s, ``/tf`` at 100 Hz (two edges per message, ``base_link -> shoulder_link -> tool0``),
640 x 480 ``rgb8`` images at 1 Hz and their ``camera_info``. Then times, in one process,
target detection excluded on both sides:

* ``from_bag``: TF read into arrays, every image's pose and motion check vectorised,
  only the chosen images (and up to two spares per still period) decoded;
* the loop: deserialise every message in order, keep TF per edge in Python lists, and
  for each image decode it, look up both edges with ``bisect`` and interpolate with
  scipy's ``Slerp`` (the tool pose at the stamp, with no staleness or motion check), as
  a user's script reads a bag.

Both give the pose at every image; the script checks they agree at the samples
``from_bag`` keeps, and prints seconds and the ratio loop / ours.
"""

from __future__ import annotations

import argparse
import bisect
import shutil
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from squeeze_jax.recorded.bag import from_bag
from squeeze_jax.testing.bags import BagWriter

TARGET = {"type": "aruco", "dictionary": "DICT_4X4_50", "id": 1, "size_m": 0.1}
FRAMES = {"base_frame": "base_link", "tool_frame": "tool0"}


def _pose(rng, n):
    """n tool poses in a 0.3 m box, tilted up to 0.4 rad."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = [0.4, 0.0, 0.3] + rng.uniform(-0.15, 0.15, (n, 3))
    T[:, :3, :3] = Rotation.from_rotvec(rng.uniform(-0.4, 0.4, (n, 3))).as_matrix()
    return T


def write(path: Path, kind: str, n_images: int, n_tf: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    duration = n_tf / 100.0
    periods = max(1, int(round(duration / 10.0)))
    P = duration / periods
    poses = _pose(rng, periods + 1)

    def at(t):
        i = min(int(t // P), periods - 1)
        u = min(max((t - i * P) / (0.4 * P), 0.0), 1.0)  # move for 40 %, then hold
        a, b = poses[i], poses[i + 1]
        T = np.eye(4)
        T[:3, 3] = (1 - u) * a[:3, 3] + u * b[:3, 3]
        T[:3, :3] = Slerp([0, 1], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(u).as_matrix()
        return T

    img = rng.integers(0, 256, (480, 640, 3), np.uint8)
    K = [[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]]
    t_img = (np.arange(n_images) + 0.5) * duration / n_images
    k = 0
    with BagWriter(path, kind) as w:
        for j in range(n_tf):
            s = j / 100.0 + rng.uniform(-0.002, 0.002)
            while k < n_images and t_img[k] <= s:
                w.image("/camera/image_raw", t_img[k], img)
                w.camera_info("/camera/camera_info", t_img[k], K, np.zeros(5), (640, 480))
                k += 1
            T = at(s)
            Tz = np.eye(4)
            Tz[:3, :3] = Rotation.from_euler("z", 0.2 * np.sin(s)).as_matrix()
            w.transforms(
                "/tf",
                s,
                [
                    ("base_link", "shoulder_link", Tz),
                    ("shoulder_link", "tool0", np.linalg.inv(Tz) @ T),
                ],
            )


def user_loop(path: Path):
    """Every message in order; per image: decode, bisect both edges, slerp."""
    edges: dict[tuple[str, str], list] = {}
    poses, stamps = [], []
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        conns = [c for c in r.connections if c.topic in ("/tf", "/camera/image_raw")]
        images = []
        for conn, _, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf":
                for ts in msg.transforms:
                    h = ts.header.stamp
                    tr, q = ts.transform.translation, ts.transform.rotation
                    edges.setdefault((ts.header.frame_id, ts.child_frame_id), []).append(
                        (h.sec + 1e-9 * h.nanosec, (tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w))
                    )
            else:
                images.append(msg)
        from squeeze_jax.recorded.bag.images import decode

        for msg in images:
            decode(msg)
            t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            T = np.eye(4)
            for key in (("base_link", "shoulder_link"), ("shoulder_link", "tool0")):
                rows = edges[key]
                st = [x[0] for x in rows]
                i = min(max(bisect.bisect_left(st, t), 1), len(rows) - 1)
                (s0, p0, q0), (s1, p1, q1) = rows[i - 1], rows[i]
                u = (t - s0) / (s1 - s0)
                E = np.eye(4)
                E[:3, :3] = Slerp([0, 1], Rotation.from_quat([q0, q1]))(u).as_matrix()
                E[:3, 3] = (1 - u) * np.array(p0) + u * np.array(p1)
                T = T @ E
            poses.append(T)
            stamps.append(t)
    return np.array(stamps), np.array(poses)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--tf", type=int, default=100_000, help="TF messages (100 Hz)")
    ap.add_argument("--kind", choices=("mcap", "sqlite3", "ros1"), default="mcap")
    ap.add_argument("--dir", type=Path, default=Path("/tmp/squeeze_bag_bench"))
    args = ap.parse_args(argv)
    name = f"bench_{args.images}_{args.tf}" + (".bag" if args.kind == "ros1" else f"_{args.kind}")
    path = args.dir / name
    if not path.exists():
        args.dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        tmp = args.dir / ("tmp_" + name)
        shutil.rmtree(tmp, ignore_errors=True)
        if tmp.is_file():
            tmp.unlink()
        write(tmp, args.kind, args.images, args.tf)
        tmp.rename(path)
        print(f"wrote {path} in {time.perf_counter() - t0:.1f} s")
    size = sum(f.stat().st_size for f in ([path] if path.is_file() else path.rglob("*")))
    print(
        f"bag: {args.kind}, {args.images} images (640x480 rgb8), {args.tf} TF messages, "
        f"{size / 1e9:.2f} GB"
    )

    t0 = time.perf_counter()
    m = from_bag(path, image_topic="/camera/image_raw", target=TARGET, **FRAMES)
    ours = time.perf_counter() - t0
    print(
        f"from_bag:  {ours:6.2f} s  ({len(m.samples)} samples, {len(m.left_out)} images left out)"
    )
    t0 = time.perf_counter()
    stamps, poses = user_loop(path)
    loop = time.perf_counter() - t0
    print(f"user loop: {loop:6.2f} s  (a pose at each of {len(stamps)} images, no checks)")
    idx = np.searchsorted(stamps, np.array(m.stamps))
    err = max(np.abs(poses[i] - s.T_R_E).max() for i, s in zip(idx, m.samples, strict=True))
    print(f"largest difference of the two at the samples: {err:.2e}")
    print(f"ratio loop / from_bag: {loop / ours:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
