"""Our AX=XB solvers and OpenCV's, side by side, on noisy simulated recordings.

    python examples/hand_eye_vs_opencv.py          # 100 + 200 recordings, about 40 s on 2 cores

Two sets. "wide": the recordings of ``tests/calibration/test_hand_eye.py``'s pair-sign test
(``squeeze_jax.testing.wide_recordings``): 12 random orientations each (so many pose pairs
turn by more than 120 degrees, a few by nearly 180), translations in [-0.3, 0.5] m, 0.5 mm /
0.05 deg noise on the marker poses. For each method the script prints how far the camera
position of each answer is from the truth, ours (valid answers) against
``cv2.calibrateHandEye``. The last row is our Tsai on the pairs OpenCV's Tsai keeps
(``pair_angles=sj.OPENCV_TSAI_PAIR_ANGLES``: both motions turning by 17.25-116.42 deg,
OpenCV >= 4.10), which is OpenCV's answer; the difference from the first row is what that
selection costs. "robot": 200 recordings of ``tests/recorded/test_recorded.py``'s consensus test
(``squeeze_jax.testing.simulated_recording``: 20 poses in a 0.3 x 0.6 x 0.3 m box, rx, ry
within 0.5 rad and rz within 1 rad, the same noise), motions a robot cell records.
"""

from __future__ import annotations

import numpy as np

from squeeze_jax.testing import (
    OPENCV_HAND_EYE,
    opencv_hand_eye,
    simulated_recording,
    wide_recordings,
)


def _robot_recordings(n: int = 200, seed: int = 123):
    rng = np.random.default_rng(seed)
    recs = [simulated_recording(rng) for _ in range(n)]
    T_R_E = np.stack([r[0] for r in recs])
    T_C_M = np.stack([r[1] for r in recs])
    return T_R_E, T_C_M, np.linalg.inv(recs[0][2])  # the same T_C_R in every recording


def main() -> None:
    for name, make in (("wide", wide_recordings), ("robot", _robot_recordings)):
        T_R_E, T_C_M, T_C_R = make()
        print(f"\n{name}: {len(T_R_E)} recordings of {T_R_E.shape[1]} poses")
        table(T_R_E, T_C_M, np.linalg.inv(T_C_R)[:3, 3])


def table(T_R_E, T_C_M, t_true) -> None:
    import squeeze_jax as sj

    print(
        f"{'method':22s} {'ours mean':>10s} {'max':>7s} {'valid':>6s} "
        f"{'OpenCV mean':>12s} {'max':>7s}"
    )
    rows = [(m, m, None) for m in OPENCV_HAND_EYE]
    rows.append(("tsai (OpenCV's pairs)", "tsai", sj.OPENCV_TSAI_PAIR_ANGLES))
    for name, m, pa in rows:
        T, _, ok = sj.hand_eye(T_R_E, T_C_M, method=m, pair_angles=pa)
        ours = np.linalg.norm(np.linalg.inv(np.asarray(T, np.float64))[:, :3, 3] - t_true, axis=-1)
        ok = np.asarray(ok)
        cv = np.array(
            [np.linalg.norm(opencv_hand_eye(E, M, m)[:3, 3] - t_true) for E, M in zip(T_R_E, T_C_M)]
        )
        print(
            f"{name:22s} {1e3 * ours[ok].mean():8.3f}mm {1e3 * ours[ok].max():5.2f}mm "
            f"{int(ok.sum()):6d} {1e3 * cv.mean():10.3f}mm {1e3 * cv.max():5.2f}mm"
        )


if __name__ == "__main__":
    main()
