"""Our hand-eye solvers against OpenCV's on the real ChArUco recording in ``tests/data``.

    python examples/recorded_vs_opencv.py            # about 30 s on 2 cores

The recording (ros-industrial's eye-to-hand ChArUco test set, stored as crops) is rebuilt
as full images, the board is detected in each (15 of 16 images), and every AX=XB solver of
``sj.hand_eye`` runs on the same detections as ``cv2.calibrateHandEye`` with the same
method. Printed: how far our camera pose is from OpenCV's (translation, rotation), in
float32 (JAX's default) and float64. Tsai twice: on every pose pair (our default) and on
the pairs OpenCV's Tsai keeps (``pair_angles=sj.OPENCV_TSAI_PAIR_ANGLES``, both motions
turning by 17.25-116.42 deg; OpenCV >= 4.10). ``tests/recorded/test_recorded.py`` asserts the same.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import jax
import numpy as np

import squeeze_jax as sj
from squeeze_jax.recorded import detect, from_folder
from squeeze_jax.testing import OPENCV_HAND_EYE, distance_to_opencv, rebuild_recording


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        m = from_folder(rebuild_recording(Path(tmp)))
        dets = [detect(s.image, m.target, m.K, m.dist) for s in m.samples]
    T_R_E = np.array([s.T_R_E for s, d in zip(m.samples, dets) if d.ok])
    T_C_M = np.array([d.T_C_M for d in dets if d.ok])
    print(f"board found in {len(T_R_E)} of {len(m.samples)} images")
    print(f"{'dtype':8s} {'method':11s} {'pairs':13s} {'dt (mm)':>10s} {'dr (deg)':>10s}")
    for x64 in (False, True):
        with jax.enable_x64(x64):
            for method in OPENCV_HAND_EYE:
                selections = [None]
                if method == "tsai":
                    selections.append(sj.OPENCV_TSAI_PAIR_ANGLES)
                for pa in selections:
                    dt, dr = distance_to_opencv(T_R_E, T_C_M, method, pair_angles=pa)
                    print(
                        f"{'float64' if x64 else 'float32':8s} {method:11s} "
                        f"{'OpenCV pairs' if pa else 'every pair':13s} "
                        f"{1e3 * dt:10.3g} {dr:10.3g}"
                    )


if __name__ == "__main__":
    main()
