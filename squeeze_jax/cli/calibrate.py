"""Calibrate a real cell from recorded data: detections, every solver, consensus, intervals.

    python calibrate.py --manifest recording.yaml --out calib/
    python calibrate.py --manifest path/to/industrial_calibration_folder --out calib/
    python calibrate.py --manifest ~/.ros2/easy_handeye2/calibrations/NAME.samples --out calib/
    python calibrate.py --session sessions/2026-12-16 --out calib/   # sj.deploy's folder
    python calibrate.py --bag cal_2026-12-21/ --image-topic /camera/color/image_raw \
        --base-frame base_link --tool-frame tool0 --target board.yaml --out calib/
    python calibrate.py plan --cell cells/gen3_lite.yaml --poses 12 --out plan/

``--manifest`` is a manifest file (YAML or JSON, schema in
``squeeze_jax.recorded.manifest``), a folder in ros-industrial's ``industrial_calibration``
layout, or easy_handeye2's saved ``.samples`` (``--setup`` if its calibration_type is
empty). ``--session`` instead (exactly one of the two) is a live tuning session's folder
(``sj.deploy(..., session=DIR)``, read by ``squeeze_jax.recorded.from_session``): one
sample per finished episode at its tuned pose, the intrinsics and the ArUco marker of the
cell it ran on (``--cell FILE``; default the shipped Gen3 Lite scene), checked against
the session's ``scene_sha256``. ``--bag`` instead is a ROS 1 ``.bag`` or a ROS 2 bag
folder (sqlite3 or MCAP), read without ROS (``squeeze_jax.recorded.from_bag``): the tool
pose at each image's stamp from TF (``--base-frame`` -> ``--tool-frame``, chained,
interpolated, refused beyond ``--max-age``), one sample per period where the arm holds
still, every other image listed with its reason (moving, stale TF, blurred, same still
period), the intrinsics from ``camera_info`` unless ``--camera`` gives them, and the
target from ``--target`` (a YAML file or inline YAML, a manifest's ``target`` mapping).
The target is found in each image with OpenCV (ArUco /
AprilTag markers, ChArUco boards, chessboards), every AX=XB solver runs and is refined,
samples inconsistent with the rest are dropped (with the reason), a bootstrap gives 95 %
intervals, and the recommended solver's result is written to ``--out``:
``calibration.json``, ``calibration.yaml``, ``residuals.png``, with the same numbers
printed as a table and the ``static_transform_publisher`` line a ROS user pastes, and for a
ROS 2 cell ``camera_mount.launch.py`` and ``camera_mount.urdf`` (``--base-frame`` or
``--tool-frame`` to ``--camera-frame``).

It never exits 0 with a calibration no correct model would give: a result whose residuals
are beyond the plausibility gate (``squeeze_jax.recorded.gate.Gate``, docs/handeye.md)
is refused (exit 3) with the likely cause (quaternions written scalar-first, poses
inverted, the wrong setup), and nothing but ``refused.json`` (the numbers, for a
diagnosis) is written. Bad files and arguments exit 2 with the file and field named.

A thin CLI over ``squeeze_jax.recorded`` (``calibrate_manifest``, the files of
``recorded.export``); installed as ``squeeze-calibrate``, and ``python calibrate.py`` runs
the same ``main``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from squeeze_jax.cli.args import int_at_least, positive
from squeeze_jax.cli.sources import deploy_closed_form, read_recording

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    from squeeze_jax.calibration import HAND_EYE_METHODS
    from squeeze_jax.recorded import Gate
    from squeeze_jax.recorded.bag import MAX_AGE_S, MAX_ANGULAR_SPEED, MAX_SPEED, WINDOW_S

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--manifest", type=Path, help="manifest file or folder")
    ap.add_argument(
        "--session",
        type=Path,
        default=None,
        help="instead of --manifest: a session folder of sj.deploy (session.json, "
        "steps.jsonl, frames/)",
    )
    b = ap.add_argument_group("ROS bag", "instead of --manifest: a bag read without ROS")
    b.add_argument("--bag", type=Path, default=None, help="a ROS 1 .bag or a ROS 2 bag folder")
    b.add_argument("--image-topic", default=None, help="sensor_msgs/Image or CompressedImage")
    b.add_argument(
        "--camera-info-topic",
        default=None,
        help="sensor_msgs/CameraInfo (default: the image topic's sibling .../camera_info)",
    )
    b.add_argument(
        "--target",
        default=None,
        help="the target: a YAML file or inline YAML, as a manifest's target, e.g. "
        "'{type: aruco, dictionary: DICT_4X4_50, id: 1, size_m: 0.1}'",
    )
    b.add_argument(
        "--camera",
        default=None,
        help="intrinsics instead of camera_info: a YAML file or inline YAML, as a manifest's "
        "camera ({fx, fy, cx, cy, dist, resolution})",
    )
    b.add_argument(
        "--max-age",
        type=positive,
        default=MAX_AGE_S,
        help="refuse a tool pose whose TF messages are farther than this from the image (s)",
    )
    b.add_argument(
        "--still-window",
        type=positive,
        default=WINDOW_S,
        help="the window around each image over which the tool must be still (s)",
    )
    b.add_argument(
        "--max-speed",
        type=positive,
        default=1e3 * MAX_SPEED,
        help="still: tool speed below this (mm/s)",
    )
    b.add_argument(
        "--max-angular-speed",
        type=positive,
        default=float(np.degrees(MAX_ANGULAR_SPEED)),
        help="still: tool angular speed below this (deg/s)",
    )
    ap.add_argument(
        "--session-estimates",
        action="store_true",
        help="with --session: calibrate on the live loop's own pose estimates (steps.jsonl) "
        "instead of detecting the marker in the frames; the closed form of sj.deploy's "
        "method on them is DeployResult.T_C_R (printed as such)",
    )
    ap.add_argument(
        "--cell",
        default=None,
        help="with --session: the cell file the session ran on (default: the shipped "
        "Gen3 Lite scene, that of a policy trained without a cell file)",
    )
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument(
        "--setup",
        choices=("eye_to_hand", "eye_in_hand"),
        default=None,
        help="for an easy_handeye2 .samples file whose calibration_type is empty, and for "
        "--bag (default eye_to_hand)",
    )
    ap.add_argument(
        "--method",
        choices=HAND_EYE_METHODS,
        default=None,
        help="use this solver (default: the one with the smallest residual)",
    )
    ap.add_argument(
        "--tsai-pairs",
        choices=("all", "opencv"),
        default="all",
        help="pose pairs tsai solves on: all (default), or opencv: those OpenCV's Tsai "
        "keeps (both motions turning by 17.25-116.42 deg), which reproduces "
        "cv2.calibrateHandEye's tsai, as easy_handeye uses it",
    )
    ap.add_argument(
        "--bootstrap", type=int_at_least(20), default=200, help="bootstrap resamples (200; >= 20)"
    )
    ap.add_argument(
        "--consensus-k",
        type=positive,
        default=4.0,
        help="drop a sample beyond median + k * 1.4826 MAD of the others (4; > 0)",
    )
    ap.add_argument("--seed", type=int_at_least(0), default=0, help="bootstrap seed")
    ap.add_argument(
        "--refine",
        choices=("pixels", "pose"),
        default="pixels",
        help="pixels (default): refine on every detected corner's reprojection error, with "
        "the covariance's intervals, a bootstrap over samples and leave-one-out errors; "
        "pose: refine on the target poses (the pose-space path, its bootstrap intervals)",
    )
    ap.add_argument(
        "--refine-intrinsics",
        action="store_true",
        help="with --refine pixels, also refine fx fy cx cy k1 k2 p1 p2 k3",
    )
    g = ap.add_argument_group(
        "plausibility gate", "refuse a result whose kept samples' residuals exceed these"
    )
    gate = Gate()
    g.add_argument(
        "--max-residual-mm",
        type=positive,
        default=None,
        help=f"rms translation residual (default: {1e3 * gate.t_m:.0f} mm, or "
        f"{100 * gate.t_rel:.0f} %% of the median camera-target distance if larger)",
    )
    g.add_argument(
        "--max-residual-deg",
        type=positive,
        default=None,
        help=f"rms rotation residual (default {np.degrees(gate.r_rad):.0f} deg)",
    )
    g.add_argument(
        "--max-reprojection",
        type=positive,
        default=None,
        metavar="FRACTION",
        help=f"rms reprojection of the target corners through the calibration, as a share of "
        f"the image diagonal (default {gate.reproj_frac})",
    )
    ap.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled programs in ~/.cache/squeeze_jax/xla (or "
        "$JAX_COMPILATION_CACHE_DIR): every run then compiles them again (~30 s on 2 cores)",
    )
    ap.add_argument("--base-frame", default="base_link", help="ROS frame of the robot base")
    ap.add_argument("--tool-frame", default="tool0", help="ROS frame of the tool")
    ap.add_argument(
        "--camera-frame",
        default="camera_color_optical_frame",
        help="ROS frame of the camera's optical frame",
    )
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["plan"]:  # calibrate.py plan --cell FILE --poses N --out DIR
        from squeeze_jax.cli.plan import main as plan_main

        return plan_main(argv[1:])
    ap = parser()
    args = ap.parse_args(argv)
    given = [x for x in (args.manifest, args.session, args.bag) if x is not None]
    if len(given) != 1:
        ap.error(
            "give one of --manifest (a recording), --session (a sj.deploy folder) and "
            "--bag (a ROS bag)"
        )
    if args.cell is not None and args.session is None:
        ap.error("--cell is only for --session")
    if args.session_estimates and args.session is None:
        ap.error("--session-estimates is only for --session")
    manifest_not_samples = args.manifest is not None and args.manifest.suffix != ".samples"
    if args.setup is not None and (args.session is not None or manifest_not_samples):
        ap.error("--setup is only for an easy_handeye2 .samples file or --bag")
    bag_only = ("image_topic", "camera_info_topic", "target", "camera")
    if args.bag is None:
        for k in bag_only:
            if getattr(args, k) is not None:
                ap.error(f"--{k.replace('_', '-')} is only for --bag")
    else:
        for k in ("image_topic", "target"):
            if getattr(args, k) is None:
                ap.error(f"--bag needs --{k.replace('_', '-')}")
    source = given[0]
    if not args.no_compile_cache:
        from squeeze_jax.core.compile_cache import enable_compile_cache

        enable_compile_cache()
    from squeeze_jax.recorded import (
        CalibrationError,
        Gate,
        ImplausibleCalibration,
        ManifestError,
        calibrate_manifest,
        measure,
    )
    from squeeze_jax.recorded.export import (
        calibration_document,
        mount_frames,
        refused_document,
        ros_line,
        write_calibration,
        write_refused,
    )

    try:
        m = read_recording(args)
    except ManifestError as e:
        print(f"calibrate.py: error: {e}", file=sys.stderr)
        return 2
    left_out = list(getattr(m, "left_out", ()))
    try:  # (parent, child): (--base-frame or --tool-frame, --camera-frame)
        frames = mount_frames(
            m.setup, base=args.base_frame, tool=args.tool_frame, camera=args.camera_frame
        )
    except ValueError as e:
        ap.error(str(e))
    d = Gate()
    gate = Gate(
        t_m=d.t_m if args.max_residual_mm is None else 1e-3 * args.max_residual_mm,
        t_rel=d.t_rel if args.max_residual_mm is None else 0.0,
        r_rad=d.r_rad
        if args.max_residual_deg is None
        else float(np.deg2rad(args.max_residual_deg)),
        reproj_frac=d.reproj_frac if args.max_reprojection is None else args.max_reprojection,
    )
    try:
        meas = measure(m, progress=True)
        names, failed = meas.names, meas.failed
        print(f"target found in {len(names)} of {len(m.samples)} samples")
        for f in failed:
            print(f"  not used: sample {f['sample']}: {f['reason']}")
        cal, _ = calibrate_manifest(
            m,
            measurements=meas,
            method=args.method,
            tsai_pairs=args.tsai_pairs,
            consensus_k=args.consensus_k,
            bootstrap=args.bootstrap,
            seed=args.seed,
            gate=gate,
            refine=args.refine,
            refine_intrinsics=args.refine_intrinsics,
        )
    except ManifestError as e:
        print(f"calibrate.py: error: {e}", file=sys.stderr)
        return 2
    except ImplausibleCalibration as e:
        print(f"calibrate.py: error: {e}", file=sys.stderr)
        write_refused(args.out, refused_document(e, failed=failed, manifest=source))
        print(f"wrote {args.out}/refused.json (no calibration)", file=sys.stderr)
        return 3
    except CalibrationError as e:
        print(f"calibrate.py: error: {e}", file=sys.stderr)
        return 2

    fixed = cal.names[0]
    print(
        f"\n{'method':12s} {'closed form t (m)':>30s} {'rms mm/deg':>14s} "
        f"{'refined t (m)':>30s} {'rms mm/deg':>14s}"
    )
    for name, v in cal.methods.items():
        t0, t1 = v["T_fixed"][:3, 3], v["T_fixed_refined"][:3, 3]
        print(
            f"{name:12s} {np.array2string(t0, precision=4):>30s} "
            f"{1e3 * v['rms_t_m']:6.2f}/{np.degrees(v['rms_r_rad']):5.2f}  "
            f"{np.array2string(t1, precision=4):>30s} "
            f"{1e3 * v['rms_t_m_refined']:6.2f}/{np.degrees(v['rms_r_rad_refined']):5.2f}"
        )
    for d in cal.dropped:
        print(f"dropped sample {d['sample']}: {d['reason']}")
    lo_hi = np.array(cal.intervals["t_m"])
    how = "refined in pixels" if cal.refinement == "pixels" else "refined in pose space"
    print(
        f"\nrecommended: {cal.method}, {how}, on {len(cal.used)} samples; {fixed} t = "
        f"{np.array2string(cal.T_fixed[:3, 3], precision=4)} m, 95 % interval per axis "
        f"{np.array2string(1e3 * (lo_hi[:, 1] - lo_hi[:, 0]), precision=1)} mm wide"
    )
    if cal.refinement == "pixels":
        _print_pixels(cal)
    line = ros_line(cal.T_fixed, *frames)
    print(line)

    doc = calibration_document(
        cal, tsai_pairs=args.tsai_pairs, failed=failed, ros=line, manifest=source
    )
    if args.session is not None:
        doc["session"] = str(args.session)
        doc["episodes_left_out"] = left_out
        doc["session_estimates"] = "loop" if args.session_estimates else "images"
        if args.session_estimates:
            doc["deploy_closed_form"] = deploy_closed_form(args.session, cal, fixed)
    if args.bag is not None:
        doc["bag"] = {
            "path": str(args.bag),
            "image_topic": args.image_topic,
            "frames": [args.base_frame, args.tool_frame],
            "sample_stamps": list(m.stamps),
            "images_left_out": left_out,
            "notes": list(m.notes),
        }
    write_calibration(args.out, doc, cal, frames=frames)
    print(
        f"wrote {args.out}/calibration.json, calibration.yaml, residuals.png, "
        "camera_mount.launch.py and camera_mount.urdf"
    )
    return 0


def _print_pixels(cal) -> None:
    px = cal.pixels

    def widths(iv):
        t, r = np.array(iv["t_m"]), np.degrees(np.array(iv["r_rad"]))
        return (
            f"{np.array2string(1e3 * (t[:, 1] - t[:, 0]), precision=1)} mm, "
            f"{np.array2string(r[:, 1] - r[:, 0], precision=3)} deg"
        )

    loo = px["leave_one_out"]
    ratio = np.array2string(np.array(px["bootstrap"]["width_ratio"]), precision=2)
    print(
        f"  reprojection rms {px['rms_px']:.3f} px (noise {px['sigma_px']:.3f} px per "
        f"coordinate) on {px['n_coords'] // 2} corners\n"
        f"  95 % intervals from the {cal.intervals['source']}: {widths(cal.intervals)} wide\n"
        f"    covariance: {widths(px['covariance_intervals'])}; bootstrap over samples: "
        f"{widths(px['bootstrap'])} (bootstrap / covariance: {ratio})\n"
        f"    pose-space refinement's bootstrap: {widths(cal.pose['intervals'])}\n"
        f"  leave-one-out: each sample predicted by the others to "
        f"{loo['rms_px_mean']:.2f} px rms, {loo['target_mm_mean']:.2f} +- "
        f"{loo['target_mm_sd']:.2f} mm at the target"
    )
    for f in px["flags"]:
        print(f"  note: {f}")


if __name__ == "__main__":
    sys.exit(main())
