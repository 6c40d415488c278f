"""The files of a calibration: ``calibration.json`` / ``calibration.yaml``, ``residuals.png``,
``refused.json`` for a refused one, and the ROS ``static_transform_publisher`` line.

Every file is written atomically (``core.io``); the figure through ``core.plotting``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from squeeze_jax.core.io import write_text
from squeeze_jax.core.plotting import pyplot, save_figure

__all__ = [
    "calibration_document",
    "plot_residuals",
    "refused_document",
    "ros_line",
    "transform_dict",
    "write_calibration",
    "write_refused",
]


def transform_dict(T) -> dict:
    """``T`` (4, 4) as ``{"matrix", "t", "q"}`` (q scalar-last, as ROS), rounded to 1e-9."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, np.float64)
    return {
        "matrix": T.round(9).tolist(),
        "t": T[:3, 3].round(9).tolist(),
        "q": Rotation.from_matrix(T[:3, :3]).as_quat().round(9).tolist(),
    }


def ros_line(T, parent: str, child: str) -> str:
    """ROS 2 ``static_transform_publisher`` arguments for ``T`` (child in parent)."""
    d = transform_dict(T)
    (x, y, z), (qx, qy, qz, qw) = d["t"], d["q"]
    return (
        f"ros2 run tf2_ros static_transform_publisher --x {x:.6f} --y {y:.6f} --z {z:.6f} "
        f"--qx {qx:.6f} --qy {qy:.6f} --qz {qz:.6f} --qw {qw:.6f} "
        f"--frame-id {parent} --child-frame-id {child}"
    )


def calibration_document(cal, *, tsai_pairs: str, failed, ros: str, manifest) -> dict:
    """What ``calibration.json`` holds for the ``recorded.Calibration`` ``cal``: both
    transforms, the intervals, residuals, samples used / dropped / without target
    (``failed``), the gate's numbers, every solver's result, the ROS line and the
    ``manifest`` it came from."""
    fixed, moving = cal.names
    return {
        "setup": cal.setup,
        "method": cal.method,
        "tsai_pairs": tsai_pairs,
        fixed: transform_dict(cal.T_fixed),
        moving: transform_dict(cal.T_moving),
        "intervals": cal.intervals,
        "residuals": {
            "samples": cal.used,
            "t_m": cal.residual_t_m.round(9).tolist(),
            "r_rad": cal.residual_r_rad.round(9).tolist(),
        },
        "samples_used": cal.used,
        "samples_dropped": cal.dropped,
        "samples_without_target": failed,
        "plausibility": cal.plausibility,
        "methods": {
            k: {
                "T_fixed": transform_dict(v["T_fixed"]),
                "T_fixed_refined": transform_dict(v["T_fixed_refined"]),
                "valid": v["valid"],
                "rms_t_m": v["rms_t_m"],
                "rms_r_rad": v["rms_r_rad"],
                "rms_t_m_refined": v["rms_t_m_refined"],
                "rms_r_rad_refined": v["rms_r_rad_refined"],
            }
            for k, v in cal.methods.items()
        },
        "ros": ros,
        "manifest": str(manifest),
        **_refinement(cal),
    }


def _refinement(cal) -> dict:
    """The refinement's own block: ``pixels`` (covariance, bootstrap over samples,
    leave-one-out errors, reprojection rms) and the pose-space result it started from."""
    out = {"refinement": cal.refinement}
    if cal.refinement == "pixels":
        fixed, moving = cal.names
        out["pixels"] = cal.pixels
        p = cal.pose
        out["pose_refinement"] = {
            fixed: transform_dict(p["T_fixed"]),
            moving: transform_dict(p["T_moving"]),
            "intervals": p["intervals"],
            "samples_used": p["used"],
            "samples_dropped": p["dropped"],
        }
    return out


def refused_document(error, *, failed, manifest) -> dict:
    """What ``refused.json`` holds for an ``ImplausibleCalibration`` ``error``: the reason,
    the gate's numbers and the refused result, for a diagnosis."""
    c = error.calibration
    return {
        "refused": str(error),
        "setup": c.setup,
        "method": c.method,
        "plausibility": c.plausibility,
        "T_fixed_refused": transform_dict(c.T_fixed),
        "samples_used": c.used,
        "samples_dropped": c.dropped,
        "samples_without_target": failed,
        "manifest": str(manifest),
    }


def plot_residuals(cal, path: Path) -> None:
    """The kept samples' residuals (translation and rotation against their own target
    pose) and, refined in pixels, each sample's reprojection rms and leave-one-out
    prediction error (px), as a PNG."""
    plt = pyplot()
    pixels = cal.refinement == "pixels"
    fig, axes = plt.subplots(3 if pixels else 2, 1, figsize=(7, 6.5 if pixels else 4.5),
                             sharex=True)  # fmt: skip
    x = np.arange(len(cal.used))
    axes[0].bar(x, 1e3 * cal.residual_t_m, color="tab:blue")
    axes[0].set_ylabel("translation [mm]")
    axes[1].bar(x, np.degrees(cal.residual_r_rad), color="tab:orange")
    axes[1].set_ylabel("rotation [°]")
    if pixels:
        px = cal.pixels
        fit = [px["per_sample_rms_px"][n] for n in cal.used]
        loo = px["leave_one_out"]["rms_px"]
        axes[2].bar(x - 0.2, fit, 0.4, color="tab:green", label="fit (all samples)")
        axes[2].bar(x + 0.2, loo, 0.4, color="tab:red", label="left out, predicted")
        axes[2].set_ylabel("reprojection rms [px]")
        axes[2].legend(fontsize=8)
    axes[-1].set_xticks(x, cal.used)
    axes[-1].set_xlabel("sample (kept)")
    dropped = ", ".join(d["sample"] for d in cal.dropped) or "none"
    how = "refined in pixels" if pixels else "+ refine"
    axes[0].set_title(f"residuals of {cal.method} {how}; dropped: {dropped}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110, close=True)


def write_calibration(out: Path, doc: dict, cal) -> None:
    """``calibration.json``, ``calibration.yaml`` (both ``doc``) and ``residuals.png`` in
    the folder ``out`` (made if missing)."""
    import yaml

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "calibration.json", json.dumps(doc, indent=2))
    write_text(out / "calibration.yaml", yaml.safe_dump(doc, sort_keys=False))
    plot_residuals(cal, out / "residuals.png")


def write_refused(out: Path, doc: dict) -> Path:
    """``refused.json`` (``doc``) in the folder ``out`` (made if missing); its path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return write_text(out / "refused.json", json.dumps(doc, indent=2))
