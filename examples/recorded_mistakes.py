"""The plausibility gate on the real ChArUco recording: the right data, and the usual
mistakes made with it.

    python examples/recorded_mistakes.py            # 120 s on 2 cores

The recording in ``tests/data`` (ros-industrial's eye-to-hand ChArUco test set, rebuilt as
full 1600x1200 images) is calibrated as it is, then with each mistake a user makes
(issue 29): the robot quaternions written scalar-first, the robot poses inverted (base in
tool), the wrong setup, and the images downscaled by 0.8 and 0.5 with the intrinsics left
for 1600x1200 (which ``measure`` refuses before any solve; solved here anyway, with
``check_intrinsics=False``, to show what the gate sees). Printed per case: the kept
samples' rms pose residuals (mm, deg), the rms reprojection of the board corners through
the calibrated chain (px and share of the image diagonal), how far the camera lands from
the recording's own answer, and the gate's verdict with the cause it names
(``squeeze_jax.recorded.calibrate.Gate``; docs/handeye.md).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from squeeze_jax.recorded import ManifestError, from_folder
from squeeze_jax.recorded.calibrate import (
    ImplausibleCalibration,
    calibrate_manifest,
    calibrate_recording,
    measure,
)
from squeeze_jax.testing import rebuild_recording, written_scalar_first


def _row(name, cal, ref, verdict):
    p = cal.plausibility
    off = 0.0 if ref is None else np.linalg.norm(cal.T_fixed[:3, 3] - ref[:3, 3])
    px = p.get("reprojection_rms_px", np.nan)
    share = px / p.get("image_diagonal_px", np.nan)
    print(
        f"{name:26s} {1e3 * p['rms_t_m']:7.1f} {np.degrees(p['rms_r_rad']):7.2f} "
        f"{px:9.1f} {100 * share:7.2f} % {1e3 * off:8.0f}   {verdict}"
    )


def _gate(fn, name, ref):
    try:
        cal = fn()
        _row(name, cal, ref, "accepted")
        return cal
    except ImplausibleCalibration as e:
        causes = [h["field"] for h in e.hints if h["plausible"]] or ["none of the usual"]
        _row(name, e.calibration, ref, f"refused; undoing this fits: {', '.join(causes)}")
        return e.calibration


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "pristine").mkdir()
        pristine = rebuild_recording(Path(tmp) / "pristine")
        m = from_folder(pristine)
        meas = measure(m)
        print(
            f"{'case':26s} {'rms mm':>7s} {'rms deg':>7s} {'reproj px':>9s} {'of diag':>9s} "
            f"{'off mm':>8s}   verdict"
        )
        ref = _gate(
            lambda: calibrate_manifest(m, measurements=meas, bootstrap=50)[0], "as recorded", None
        ).T_fixed
        kw = dict(
            names=meas.names,
            bootstrap=50,
            observations=meas.observations,
            K=m.K,
            image_size=meas.image_size,
            sources={"robot": "q", "target": "image"},
        )
        for name, T, setup in [
            ("quaternions scalar-first", written_scalar_first(meas.T_R_E), "eye_to_hand"),
            ("robot poses inverted", np.linalg.inv(meas.T_R_E), "eye_to_hand"),
            ("setup eye_in_hand", meas.T_R_E, "eye_in_hand"),
        ]:
            _gate(lambda T=T, s=setup: calibrate_recording(T, meas.T_C_M, setup=s, **kw), name, ref)
        for scale in (0.8, 0.5):
            folder = Path(tmp) / f"x{scale}"
            shutil.copytree(pristine, folder)
            size = (round(1600 * scale), round(1200 * scale))
            for p in (folder / "images").glob("*.png"):
                img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
                cv2.imwrite(str(p), cv2.resize(img, size, interpolation=cv2.INTER_AREA))
            ms = from_folder(folder)
            try:
                measure(ms)
                print(f"images x{scale}, same K: not refused by the intrinsics check")
            except ManifestError as e:
                print(
                    f"images x{scale}, same K: refused before solving: "
                    f"{str(e).split('camera: ')[-1]}"
                )
            small = measure(ms, check_intrinsics=False)
            _gate(
                lambda ms=ms, small=small: calibrate_manifest(ms, measurements=small, bootstrap=50)[
                    0
                ],
                f"  solved anyway (x{scale})",
                ref,
            )


if __name__ == "__main__":
    main()
