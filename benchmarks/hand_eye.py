"""Hand-eye calibrations per second: our batched solvers against a loop over OpenCV.

    python benchmarks/hand_eye.py                 # 1000 problems x 10 poses, every method
    python benchmarks/hand_eye.py --problems 200 --poses 20 --methods tsai,park

Each problem is OpenCV's eye-to-hand test setup: K random hand poses, a fixed camera and a
marker on the hand, noise σ 0.002 on the marker poses' rotation-vector components and
0.005 m on their translations. Ours: one jitted ``sj.hand_eye`` call over all problems
(float32 and float64, compile excluded; the best of several runs). OpenCV: a Python loop
over ``cv2.calibrateHandEye`` (tsai, park, horaud, andreff, daniilidis) or
``cv2.calibrateRobotWorldHandEye`` (shah, li), with the inputs converted beforehand, i.e.
what a user would otherwise write. The ratio is ours / OpenCV in calibrations per second.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation as Rot

import squeeze_jax as sj
from squeeze_jax.calibration.methods import HAND_EYE_METHODS, hand_eye_unchecked
from squeeze_jax.testing import OPENCV_HAND_EYE, OPENCV_ROBOT_WORLD, rotvec_transform


def make_problems(n: int, k: int, seed: int = 0):
    """n problems of k poses: T_R_E (n, k, 4, 4), T_C_M (n, k, 4, 4), the truth T_C_R."""
    rng = np.random.default_rng(seed)
    T_C_R = rotvec_transform([0.3, -2.5, 0.4], [0.1, -0.2, 1.2])
    T_R_E = np.empty((n, k, 4, 4))
    T_C_M = np.empty((n, k, 4, 4))
    for p in range(n):
        T_E_M = rotvec_transform(rng.normal(0, 0.3, 3), rng.normal(0, 0.05, 3))
        for i in range(k):
            T_R_E[p, i] = rotvec_transform(
                rng.normal(0, 0.6, 3), rng.uniform([0.2, -0.3, 0.1], [0.6, 0.3, 0.6])
            )
            T = T_C_R @ T_R_E[p, i] @ T_E_M
            rv = Rot.from_matrix(T[:3, :3]).as_rotvec() + rng.normal(0, 0.002, 3)
            T_C_M[p, i] = rotvec_transform(rv, T[:3, 3] + rng.normal(0, 0.005, 3))
    return T_R_E, T_C_M, T_C_R


def _best(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def cv2_inputs(T_R_E, T_C_M, method):
    """Per problem, the argument lists OpenCV wants (converted outside the timed loop)."""
    out = []
    for Te, Tm in zip(T_R_E, T_C_M):
        if method in OPENCV_HAND_EYE:  # eye-to-hand: pass base->gripper as "gripper2base"
            G = np.linalg.inv(Te)
            out.append((list(G[:, :3, :3]), list(G[:, :3, 3:]),
                        list(Tm[:, :3, :3]), list(Tm[:, :3, 3:])))  # fmt: skip
        else:
            out.append((list(Tm[:, :3, :3]), list(Tm[:, :3, 3:]),
                        list(Te[:, :3, :3]), list(Te[:, :3, 3:])))  # fmt: skip
    return out


def run_cv2(inputs, method):
    res = []
    if method in OPENCV_HAND_EYE:
        flag = OPENCV_HAND_EYE[method]
        for a, b, c, d in inputs:
            res.append(cv2.calibrateHandEye(a, b, c, d, method=flag))
    else:
        flag = OPENCV_ROBOT_WORLD[method]
        for a, b, c, d in inputs:
            res.append(cv2.calibrateRobotWorldHandEye(a, b, c, d, method=flag))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problems", type=int, default=1000)
    ap.add_argument("--poses", type=int, default=10)
    ap.add_argument("--methods", default=",".join(HAND_EYE_METHODS))
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    T_R_E, T_C_M, T_C_R = make_problems(args.problems, args.poses)
    print(
        f"{args.problems} eye-to-hand problems x {args.poses} poses "
        f"({args.poses * (args.poses - 1) // 2} motion pairs each); best of {args.reps} runs; "
        f"jax {jax.__version__}, opencv {cv2.__version__}, {jax.devices()[0].platform}"
    )
    print("| method | ours f32 calib/s | ours f64 calib/s | OpenCV loop calib/s | ratio f32 | "
          "ratio f64 | median εt ours / OpenCV mm |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for m in methods:
        rates = {}
        for dt in ("float32", "float64"):
            # float32 runs outside any x64 context (jax's default).
            with jax.enable_x64(True) if dt == "float64" else contextlib.nullcontext():
                a = jnp.asarray(T_R_E, dt)
                b = jnp.asarray(T_C_M, dt)
                f = jax.jit(lambda x, y, m=m: hand_eye_unchecked(x, y, method=m))
                out = jax.block_until_ready(f(a, b))  # compile
                t = _best(lambda f=f, a=a, b=b: jax.block_until_ready(f(a, b)), args.reps)
                rates[dt] = args.problems / t
                if dt == "float64":
                    T_ours = np.asarray(out[0])
        inputs = cv2_inputs(T_R_E, T_C_M, m)
        run_cv2(inputs[:5], m)  # warm up
        t_cv = _best(lambda inputs=inputs, m=m: run_cv2(inputs, m), max(1, args.reps // 2))
        res = run_cv2(inputs, m)
        if m in OPENCV_HAND_EYE:
            t_cv_est = np.array([np.linalg.inv(_Rt(R, t))[:3, 3] for R, t in res])
        else:
            t_cv_est = np.array([r[3].ravel() for r in res])
        et_cv = np.median(np.linalg.norm(t_cv_est - T_C_R[:3, 3], axis=-1)) * 1000
        et_ours = np.median(np.linalg.norm(T_ours[:, :3, 3] - T_C_R[:3, 3], axis=-1)) * 1000
        cv_rate = args.problems / t_cv
        print(
            f"| {m} | {rates['float32']:,.0f} | {rates['float64']:,.0f} | {cv_rate:,.0f} | "
            f"{rates['float32'] / cv_rate:.1f}x | {rates['float64'] / cv_rate:.1f}x | "
            f"{et_ours:.2f} / {et_cv:.2f} |",
            flush=True,
        )


def _Rt(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


if __name__ == "__main__":
    _ = sj  # the public API is sj.hand_eye; the benchmark calls its unchecked core
    main()
