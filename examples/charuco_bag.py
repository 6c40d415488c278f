"""The shared ChArUco recording as ROS bags, calibrated by ``calibrate.py --bag`` and
compared with the manifest path (docs/handeye.md, "From a ROS bag").

    python examples/charuco_bag.py [--out /tmp/charuco_bags]

Writes the recording (tests/data/charuco_eye_to_hand, rebuilt) as an MCAP bag, a sqlite3
bag and a ROS 1 bag with ``squeeze_jax.testing.bags.charuco_bag`` (``/tf`` at 100 Hz with
+-3 ms jitter through ``shoulder_link``, moves with images coming, two images per hold, a
1.4 s gap in ``/tf``), then runs ``calibrate.py --manifest`` on the folder and
``calibrate.py --bag`` on each bag (200 bootstrap resamples, as the defaults) and prints,
per bag: the images left out by reason, the read time, and the camera's distance from the
manifest path's (mm, deg).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import time
from collections import Counter
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.cli import calibrate
from squeeze_jax.recorded import from_bag
from squeeze_jax.testing import CHARUCO_TARGET, rebuild_recording
from squeeze_jax.testing.bags import KINDS, charuco_bag

TARGET = CHARUCO_TARGET


def _run(argv) -> dict:
    with contextlib.redirect_stdout(io.StringIO()):
        assert calibrate.main(argv) == 0, argv
    out = Path(argv[argv.index("--out") + 1])
    return json.loads((out / "calibration.json").read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("/tmp/charuco_bags"))
    args = ap.parse_args(argv)
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    (args.out / "recording").mkdir()
    folder = rebuild_recording(args.out / "recording")
    ref = _run(["--manifest", str(folder), "--out", str(args.out / "cal_manifest")])
    T_ref = np.array(ref["T_R_C"]["matrix"])
    print(f"manifest path: T_R_C t = {np.round(T_ref[:3, 3], 4)} m")
    for kind in KINDS:
        path = args.out / ("cal.bag" if kind == "ros1" else f"cal_{kind}")
        t0 = time.perf_counter()
        charuco_bag(path, kind, folder)
        t1 = time.perf_counter()
        m = from_bag(path, base_frame="base_link", tool_frame="tool0",
                     image_topic="/camera/image_raw", target=TARGET)  # fmt: skip
        t2 = time.perf_counter()
        why = Counter(x["reason"].split(":")[0].split(" as ")[0] for x in m.left_out)
        doc = _run(
            ["--bag", str(path), "--image-topic", "/camera/image_raw", "--target",
             json.dumps(TARGET), "--out", str(args.out / f"cal_{kind}")]
        )  # fmt: skip
        T = np.array(doc["T_R_C"]["matrix"])
        dt = 1e3 * np.linalg.norm(T[:3, 3] - T_ref[:3, 3])
        dr = np.degrees(Rotation.from_matrix(T[:3, :3].T @ T_ref[:3, :3]).magnitude())
        n = len(m.samples) + len(m.left_out)
        print(
            f"{kind:8s} written in {t1 - t0:4.1f} s, read in {t2 - t1:4.1f} s: {n} images, "
            f"{len(m.samples)} samples, left out {dict(why)}; camera {dt:.1e} mm / "
            f"{dr:.1e} deg from the manifest path's"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
