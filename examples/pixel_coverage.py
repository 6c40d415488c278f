"""How often the pixel refinement's 95 % error bars hold the truth, and how accurate it is.

    python examples/pixel_coverage.py      # 200 recordings per setting, 12 min on 2 cores
    python examples/pixel_coverage.py --recordings 50 --out /tmp/cov.json

Settings (``SETTINGS``): eye-to-hand at 8, 15 and 30 poses x 0.2, 0.5 and 1.0 px of
Gaussian corner noise per pixel coordinate; 15 poses / 0.5 px with robot-pose noise of
0.5 mm and 0.05 deg (sd per axis: translation in the base, rotation a right increment)
added to the reported robot poses; eye-in-hand at 15 poses / 0.5 px. Recording r of setting
i is ``simulated_pixel_recording(np.random.default_rng(SEED0 + SEED_STRIDE * i + r), ...)``
(a 7 x 5 chessboard, 3 cm squares, projected through ``cv2.projectPoints`` with a mildly
distorted D435 camera, each sample's target pose by ``cv2.solvePnP``); the seeds were fixed
before the first run and nothing was tuned on them.

On each recording:

* OpenCV's closed forms, ``cv2.calibrateHandEye`` with TSAI, PARK, HORAUD, ANDREFF and
  DANIILIDIS on the PnP poses (eye-to-hand: base -> gripper in, camera -> base out;
  eye-in-hand: gripper -> base in, camera -> gripper out);
* the pose-space refinement as ``calibrate.py`` runs it, ``squeeze_jax.recorded.solve.solve``
  (the project's Park solver, then ``refine_unchecked`` from its answer), method "park",
  in float64, batched over the recordings of a setting;
* the pixel refinement (``refine_pixels_unchecked``, its defaults: Huber IRLS, 4 rounds of
  8 LM iterations, poses only, the intrinsics known) started from that pose-space result,
  every recording of a setting padded to one shape and fitted in one jitted call;
* on the two 15-pose / 0.5 px eye-to-hand settings (with and without robot-pose noise), the
  second opinion ``bootstrap_pixels`` (``--bootstrap`` resamples of the *samples*, default
  100, seed r on recording r, each refit from the pixel fit): its percentile intervals'
  coverage, their width over the covariance's, and how often ``widths_disagree`` (> 1.5x)
  flags an axis.

Reported per setting: the mean and median camera position error (mm) and orientation
error (deg, geodesic) of every method (and how many recordings it missed by > 100 mm),
and for the pixel refinement the fraction of recordings whose per-axis 95 % interval
(+-1.96 sd of the covariance) holds the true camera position x y z and orientation x y z
(rotation vector of R_hat^T R_true, in the estimated camera frame), and whose 95 %
ellipsoids (chi^2_3, position and orientation separately) hold it, with a binomial 95 %
band (+-1.96 sqrt(p (1 - p) / n) at p = 0.95: +-3.0 points at n = 200). The "camera" is
T_R_C eye-to-hand (position in the base) and T_E_C eye-in-hand (in the flange).
Written as JSON (``--out``) and printed as Markdown tables.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from squeeze_jax.calibration.pixels import (
    Z_95,
    PixelFit,
    bootstrap_pixels,
    camera_coverage,
    camera_error,
    interval_width_ratio,
    pad_observations,
    refine_pixels_unchecked,
    widths_disagree,
)
from squeeze_jax.core.io import write_json
from squeeze_jax.geometry.camera_model import pad_dist
from squeeze_jax.recorded.solve import solve
from squeeze_jax.testing.opencv import OPENCV_HAND_EYE
from squeeze_jax.testing.pixel_recordings import simulated_pixel_recording

SEED0 = 3_100_000
SEED_STRIDE = 10_000  # recording r < SEED_STRIDE of setting i: seed SEED0 + SEED_STRIDE i + r
ROBOT_NOISE = (0.5e-3, float(np.deg2rad(0.05)))  # m, rad: sd per axis

# (name, setup, poses, corner noise px, robot noise (m, rad), the noise model holds)
SETTINGS = [
    *(
        (f"e2h {k} poses {s} px", "eye_to_hand", k, s, (0.0, 0.0), True)
        for k in (8, 15, 30)
        for s in (0.2, 0.5, 1.0)
    ),
    ("e2h 15 poses 0.5 px + robot noise", "eye_to_hand", 15, 0.5, ROBOT_NOISE, False),
    ("eih 15 poses 0.5 px", "eye_in_hand", 15, 0.5, (0.0, 0.0), True),
]
BOOTSTRAP_SETTINGS = ("e2h 15 poses 0.5 px", "e2h 15 poses 0.5 px + robot noise")
GROSS_MM = 100.0  # a camera this far off is a failed solve, not an inaccurate one
METHODS = tuple(f"opencv_{m}" for m in OPENCV_HAND_EYE) + ("pose_park", "pixels")


def opencv_fixed(rec, method: str) -> np.ndarray:
    """cv2.calibrateHandEye's camera: T_R_C (eye-to-hand) or T_E_C (eye-in-hand) (4, 4)."""
    G = np.linalg.inv(rec.T_R_E) if rec.setup == "eye_to_hand" else rec.T_R_E
    R, t = cv2.calibrateHandEye(
        G[:, :3, :3],
        G[:, :3, 3],
        rec.T_C_M[:, :3, :3],
        rec.T_C_M[:, :3, 3],
        method=OPENCV_HAND_EYE[method],
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t.ravel()
    return T


def pose_space(recs):
    """``solve(..., "park")`` batched over the recordings: (T_fixed, T_moving, ok), the
    refined (camera, target) of each recording as ``calibrate.py`` maps them."""
    T_R_E = np.stack([r.T_R_E for r in recs])
    meas = np.stack([r.T_C_M for r in recs])
    eye_in_hand = recs[0].setup == "eye_in_hand"
    if eye_in_hand:  # calibrate.py solves inv(T_C_M) = T_M_R T_R_E T_E_C
        meas = np.linalg.inv(meas)
    with jax.enable_x64(True):
        *_, T_X, T_Y, ok = (
            np.asarray(v) for v in solve(jnp.asarray(T_R_E), jnp.asarray(meas), "park")
        )
    if eye_in_hand:
        return T_Y, np.linalg.inv(T_X), ok
    return np.linalg.inv(T_X), T_Y, ok


def pixel_fits(recs, T_fixed, T_moving):
    """The pixel refinement of every recording, one jitted call: a numpy ``PixelFit``."""
    data = [pad_observations(r.observations, r.T_R_E) for r in recs]
    stack = lambda i: np.stack([d[i] for d in data])  # noqa: E731
    K = np.stack([r.K for r in recs])
    with jax.enable_x64(True):
        dist12 = pad_dist(jnp.asarray(np.stack([r.dist for r in recs])))
        fit = refine_pixels_unchecked(
            *(jnp.asarray(stack(i)) for i in range(4)),
            jnp.asarray(stack(4), jnp.float64),  # sample weights: the sample mask
            jnp.asarray(T_fixed),
            jnp.asarray(T_moving),
            jnp.asarray(K),
            dist12,
            setup=recs[0].setup,
        )
        return type(fit)(*(np.asarray(x) for x in fit))


def bootstrap_coverage(recs, fit, T_true, n_boot, bar):
    """The second opinion on every recording: ``bootstrap_pixels`` (``n_boot`` resamples of
    the samples, seed r for recording r, refit from the pixel fit) -> its per-axis percentile
    coverage of the truth, the width ratio over the covariance's and how often
    ``widths_disagree`` flags an axis."""
    inside, ratios = [], []
    for r, rec in enumerate(recs):
        f = PixelFit(*(x[r] for x in fit))
        if not f.valid:
            continue
        data = pad_observations(rec.observations, rec.T_R_E)
        b = bootstrap_pixels(data, f, setup=rec.setup, n=n_boot, seed=r)
        truth = np.concatenate([T_true[r, :3, 3], camera_error(f.T_fixed, T_true[r])[3:]])
        inside.append((b.low <= truth) & (truth <= b.high))
        ratios.append(interval_width_ratio(f, b))
        bar.set_postfix_str(f"bootstrap {r + 1}/{len(recs)}")
    inside, ratios = np.array(inside), np.array(ratios)
    axes = ("t_x", "t_y", "t_z", "r_x", "r_y", "r_z")
    return {
        "resamples": n_boot,
        "recordings": len(inside),
        "per_axis": dict(zip(axes, inside.mean(0).tolist())),
        "median_width_ratio": dict(zip(axes, np.median(ratios, 0).tolist())),
        "flagged": float(widths_disagree(ratios).any(axis=1).mean()),
    }


def errors(T_est, T_true):
    """(position error mm, orientation error deg) (...,) of camera poses (..., 4, 4)."""
    e = camera_error(T_est, T_true)
    return 1e3 * np.linalg.norm(e[..., :3], axis=-1), np.degrees(
        np.linalg.norm(e[..., 3:], axis=-1)
    )


def summarise(et, er):
    """Mean and median errors (mm, deg) over the recordings where a method gave an answer,
    and how many of those are gross failures (> ``GROSS_MM``)."""
    return {
        "t_mm": float(et.mean()),
        "r_deg": float(er.mean()),
        "t_mm_median": float(np.median(et)),
        "r_deg_median": float(np.median(er)),
        "n": len(et),
        "gross": int(np.sum(et > GROSS_MM)),
    }


def run_setting(i, setting, n, n_boot, bar):
    name, setup, k, noise_px, robot_noise, holds = setting
    recs, cv_err, t_gen = [], {m: [] for m in OPENCV_HAND_EYE}, time.time()
    for r in range(n):
        rng = np.random.default_rng(SEED0 + SEED_STRIDE * i + r)
        rec = simulated_pixel_recording(
            rng, k, setup=setup, noise_px=noise_px, robot_noise=robot_noise
        )
        recs.append(rec)
        for m in OPENCV_HAND_EYE:
            cv_err[m].append(errors(opencv_fixed(rec, m), rec.T_fixed))
        bar.update(1)
    t_gen = time.time() - t_gen
    T_true = np.stack([r.T_fixed for r in recs])

    t0 = time.time()
    bar.set_postfix_str(f"{name}: pose-space fits")
    T_f, T_m, ok = pose_space(recs)
    t_pose = time.time() - t0
    t0 = time.time()
    bar.set_postfix_str(f"{name}: pixel fits")
    fit = pixel_fits(recs, T_f, T_m)
    t_pix = time.time() - t0

    valid = np.asarray(fit.valid, bool)
    inside, d2, inside_ell = camera_coverage(fit, T_true)
    inside, d2, inside_ell = inside[valid], d2[valid], inside_ell[valid]
    e = camera_error(fit.T_fixed, T_true)[valid]
    sd = fit.sd_camera[valid]

    boot = None
    if n_boot and name in BOOTSTRAP_SETTINGS:
        t0 = time.time()
        boot = bootstrap_coverage(recs, fit, T_true, n_boot, bar)
        boot["seconds"] = time.time() - t0

    acc = {f"opencv_{m}": summarise(*np.array(cv_err[m]).T) for m in OPENCV_HAND_EYE}
    acc["pose_park"] = summarise(*errors(T_f[ok], T_true[ok]))
    acc["pixels"] = summarise(*errors(fit.T_fixed[valid], T_true[valid]))
    return {
        "name": name,
        "setup": setup,
        "poses": k,
        "corner_noise_px": noise_px,
        "robot_noise_t_m": robot_noise[0],
        "robot_noise_r_rad": robot_noise[1],
        "noise_model_holds": holds,
        "seeds": [SEED0 + SEED_STRIDE * i, SEED0 + SEED_STRIDE * i + n - 1],
        "recordings": n,
        "pose_space_valid": int(ok.sum()),
        "pixel_valid": int(valid.sum()),
        "accuracy": acc,
        "coverage": {
            "per_axis": dict(
                zip(("t_x", "t_y", "t_z", "r_x", "r_y", "r_z"), inside.mean(0).tolist())
            ),
            "ellipsoid_t": float(inside_ell[:, 0].mean()),
            "ellipsoid_r": float(inside_ell[:, 1].mean()),
            "mean_mahalanobis2_t": float(d2[:, 0].mean()),  # 3 if the covariance is right
            "mean_mahalanobis2_r": float(d2[:, 1].mean()),
            # the empirical rms error over the rms predicted sd, per axis (1 if right)
            "rms_error_over_sd": (np.sqrt((e**2).mean(0)) / np.sqrt((sd**2).mean(0))).tolist(),
        },
        "bootstrap": boot,
        "mean_sd": {
            "t_mm": (1e3 * sd[:, :3].mean(0)).tolist(),
            "r_deg": np.degrees(sd[:, 3:].mean(0)).tolist(),
        },
        "mean_sigma_px": float(fit.sigma_px[valid].mean()),
        "mean_rms_px": float(fit.rms_px[valid].mean()),
        "seconds": {"recordings_and_opencv": t_gen, "pose_space": t_pose, "pixels": t_pix},
    }


def band(p, n, level=0.95):
    """The binomial 95 % band of an observed coverage at the nominal ``level``."""
    h = Z_95 * np.sqrt(level * (1 - level) / n)
    return level - h, level + h


def coverage_table(rows) -> str:
    head = (
        "| setting | valid | t_x | t_y | t_z | r_x | r_y | r_z | ellipsoid t | ellipsoid r "
        "| mean d² t | mean d² r |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for s in rows:
        c = s["coverage"]
        pa = " | ".join(f"{100 * v:.1f}" for v in c["per_axis"].values())
        lines.append(
            f"| {s['name']} | {s['pixel_valid']}/{s['recordings']} | {pa} "
            f"| {100 * c['ellipsoid_t']:.1f} | {100 * c['ellipsoid_r']:.1f} "
            f"| {c['mean_mahalanobis2_t']:.2f} | {c['mean_mahalanobis2_r']:.2f} |"
        )
    return head + "\n".join(lines)


def accuracy_table(rows, stat: str = "") -> str:
    names = {
        "opencv_tsai": "Tsai",
        "opencv_park": "Park",
        "opencv_horaud": "Horaud",
        "opencv_andreff": "Andreff",
        "opencv_daniilidis": "Daniilidis",
        "pose_park": "pose-space",
        "pixels": "pixels",
    }
    head = (
        "| setting | "
        + " | ".join(names[m] for m in METHODS)
        + " |\n|---|"
        + "---|" * len(METHODS)
        + "\n"
    )
    lines = []
    for s in rows:
        a = s["accuracy"]
        cells = " | ".join(
            f"{a[m]['t_mm' + stat]:.2f} / {a[m]['r_deg' + stat]:.3f}"
            + (f" ({a[m]['gross']} > {GROSS_MM:.0f} mm)" if a[m]["gross"] and not stat else "")
            for m in METHODS
        )
        lines.append(f"| {s['name']} | {cells} |")
    return head + "\n".join(lines)


def bootstrap_table(rows) -> str:
    head = (
        "| setting | resamples | t_x | t_y | t_z | r_x | r_y | r_z | median width ratio t "
        "| median width ratio r | flagged |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for s in rows:
        b = s["bootstrap"]
        if not b:
            continue
        pa = " | ".join(f"{100 * v:.1f}" for v in b["per_axis"].values())
        w = list(b["median_width_ratio"].values())
        lines.append(
            f"| {s['name']} | {b['resamples']} | {pa} "
            f"| {' '.join(f'{v:.2f}' for v in w[:3])} | {' '.join(f'{v:.2f}' for v in w[3:])} "
            f"| {100 * b['flagged']:.0f} % |"
        )
    return head + "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=int, default=200, help="per setting (default 200)")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/pixel_coverage.json"))
    ap.add_argument(
        "--bootstrap",
        type=int,
        default=100,
        help=f"resamples per recording of the bootstrap check on {BOOTSTRAP_SETTINGS} (0: skip)",
    )
    args = ap.parse_args(argv)
    n = args.recordings
    if not 2 <= n <= SEED_STRIDE:
        ap.error(f"--recordings: 2 to {SEED_STRIDE}")
    if args.bootstrap != 0 and args.bootstrap < 20:
        ap.error("--bootstrap: 0 (skip) or at least 20 resamples")
    t_start = time.time()
    rows = []
    with tqdm(total=n * len(SETTINGS), unit="rec", desc="recordings") as bar:
        for i, setting in enumerate(SETTINGS):
            rows.append(run_setting(i, setting, n, args.bootstrap, bar))
    total = time.time() - t_start
    lo, hi = band(0.95, n)
    n_boot = args.bootstrap
    out = {
        "command": f"python examples/pixel_coverage.py --recordings {n} --bootstrap {n_boot}",
        "seed_rule": f"setting i, recording r: default_rng({SEED0} + {SEED_STRIDE} i + r)",
        "level": 0.95,
        "binomial_band_95": [lo, hi],
        "total_seconds": total,
        "jax": jax.__version__,
        "opencv": cv2.__version__,
        "settings": rows,
    }
    write_json(args.out, out)
    print(f"\n{len(SETTINGS)} settings x {n} recordings in {total:.0f} s; JSON: {args.out}")
    print(
        f"\nCoverage of the pixel refinement's 95 % intervals (% of valid fits; binomial "
        f"band at n = {n}: {100 * lo:.1f}-{100 * hi:.1f} %; mean d²: 3 if right)\n"
    )
    print(coverage_table(rows))
    if any(s["bootstrap"] for s in rows):
        print("\nThe bootstrap over samples (percentile intervals) on the same recordings\n")
        print(bootstrap_table(rows))
    print("\nMean camera error, position mm / orientation deg\n")
    print(accuracy_table(rows))
    print("\nMedian camera error, position mm / orientation deg\n")
    print(accuracy_table(rows, "_median"))


if __name__ == "__main__":
    main()
