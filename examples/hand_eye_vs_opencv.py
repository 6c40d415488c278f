"""Our AX=XB solvers and OpenCV's, side by side, on noisy recordings with wide motions.

    python examples/hand_eye_vs_opencv.py          # 100 recordings, about 1 min on 2 cores

The recordings are those of ``tests/test_hand_eye.py``'s pair-sign test
(``_wide_recordings``): 12 random orientations each (so many pose pairs turn by more than
120 degrees, a few by nearly 180), translations in [-0.3, 0.5] m, 0.5 mm / 0.05 deg
noise on the marker poses. For each method the script prints how far the camera position
of each answer is from the truth, ours (valid answers) against ``cv2.calibrateHandEye``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_hand_eye import _wide_recordings  # noqa: E402

CV = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def main() -> None:
    import squeeze_jax as sj

    T_R_E, T_C_M, T_C_R = _wide_recordings()
    t_true = np.linalg.inv(T_C_R)[:3, 3]
    print(
        f"{'method':10s} {'ours mean':>10s} {'max':>7s} {'valid':>6s} "
        f"{'OpenCV mean':>12s} {'max':>7s}"
    )
    for m, flag in CV.items():
        T, _, ok = sj.hand_eye(T_R_E, T_C_M, method=m)
        ours = np.linalg.norm(np.linalg.inv(np.asarray(T, np.float64))[:, :3, 3] - t_true, axis=-1)
        ok = np.asarray(ok)
        cv = []
        for G, M in zip(np.linalg.inv(T_R_E), T_C_M):
            _, t = cv2.calibrateHandEye(
                G[:, :3, :3], G[:, :3, 3], M[:, :3, :3], M[:, :3, 3], method=flag
            )
            cv.append(np.linalg.norm(t.ravel() - t_true))
        cv = np.array(cv)
        print(
            f"{m:10s} {1e3 * ours[ok].mean():8.3f}mm {1e3 * ours[ok].max():5.2f}mm "
            f"{int(ok.sum()):6d} {1e3 * cv.mean():10.3f}mm {1e3 * cv.max():5.2f}mm"
        )


if __name__ == "__main__":
    main()
