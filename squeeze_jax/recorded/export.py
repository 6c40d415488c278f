"""The files of a calibration: ``calibration.json`` / ``calibration.yaml``, ``residuals.png``,
``refused.json`` for a refused one, the ROS ``static_transform_publisher`` line, and the
camera mount for a ROS 2 cell: ``camera_mount.launch.py`` (a launch file publishing it) and
``camera_mount.urdf`` (a fixed joint to paste into the robot's URDF).

Every transform is named ROS's way, child in parent: ``T`` is ``T_parent_child``, the pose
of ``child`` in ``parent``, mapping a point in ``child`` into ``parent``. For the camera
mount (``mount_frames``) eye-to-hand is parent = the robot base, child = the camera,
``T = T_R_C``; eye-in-hand is parent = the tool, child = the camera, ``T = T_E_C``.

Every file is written atomically (``core.io``); the figure through ``core.plotting``.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from squeeze_jax.core.io import write_text
from squeeze_jax.core.plotting import pyplot, save_figure

__all__ = [
    "LAUNCH_FILE",
    "URDF_FILE",
    "calibration_document",
    "launch_file",
    "mount_frames",
    "plot_residuals",
    "refused_document",
    "ros_line",
    "transform_dict",
    "urdf_joint",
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


LAUNCH_FILE = "camera_mount.launch.py"
URDF_FILE = "camera_mount.urdf"


def _check_frame(name, what: str) -> str:
    if not isinstance(name, str):
        raise ValueError(f"{what} frame: a string, got {type(name).__name__} {name!r}")
    if not name:
        raise ValueError(f"{what} frame: empty; give a tf2 frame name such as 'base_link'")
    if any(c.isspace() for c in name):
        raise ValueError(f"{what} frame {name!r}: contains whitespace; tf2 frame names have none")
    if name.startswith("/"):
        raise ValueError(f"{what} frame {name!r}: starts with '/'; tf2 frame names do not")
    return name


def _check_frames(parent, child, what=("parent", "child")) -> tuple[str, str]:
    parent, child = _check_frame(parent, what[0]), _check_frame(child, what[1])
    if parent == child:
        raise ValueError(
            f"{what[0]} and {what[1]} frame are both {parent!r}; a transform joins two frames"
        )
    return parent, child


def _check_rigid(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T: a 4x4 rigid transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T: not finite (NaN or inf entries)")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"T: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(
            "T: rotation block is not a rotation (R^T R != I within 1e-6, or det R < 0)"
        )
    return T


def mount_frames(setup: str, *, base: str, tool: str, camera: str) -> tuple[str, str]:
    """``(parent, child)`` of the camera mount in the direction ROS expects: eye-to-hand
    ``(base, camera)`` for ``T_R_C``, eye-in-hand ``(tool, camera)`` for ``T_E_C``;
    ``ValueError`` for a bad setup or frame name."""
    if setup == "eye_to_hand":
        return _check_frames(base, camera, ("base", "camera"))
    if setup == "eye_in_hand":
        return _check_frames(tool, camera, ("tool", "camera"))
    raise ValueError(f"setup: eye_to_hand or eye_in_hand, got {setup!r}")


def _fixed(v: float, digits: int) -> str:
    s = f"{float(v):.{digits}f}"
    return s[1:] if s.startswith("-") and not s.strip("-0.") else s  # no "-0.000"


def launch_file(T, parent: str, child: str, *, name: str = "camera_mount_tf") -> str:
    """A ROS 2 Python launch file running ``tf2_ros static_transform_publisher`` for ``T``
    = ``T_parent_child`` (``child``'s pose in ``parent``; translation and quaternion to
    1e-9), node ``name``; run with ``ros2 launch ./camera_mount.launch.py``."""
    T = _check_rigid(T)
    parent, child = _check_frames(parent, child)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(name)):
        raise ValueError(f"node name {name!r}: letters, digits and '_', not starting with a digit")
    d = transform_dict(T)
    keys = ("--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw")
    vals = [_fixed(v, 9) for v in d["t"] + d["q"]]
    args = [f'"{k}", "{v}",' for k, v in zip(keys, vals)]
    args += [f'"--frame-id", {json.dumps(parent)},']
    args += [f'"--child-frame-id", {json.dumps(child)},']
    arguments = "\n".join(" " * 20 + a for a in args)
    return f'''# The calibrated camera mount, written by squeeze_jax calibrate.py.
# Publishes the static transform T_parent_child, the child frame's pose in the parent frame:
#   parent (--frame-id):       {parent}
#   child (--child-frame-id):  {child}
# It maps a point in the child frame into the parent frame: p_parent = T p_child.
# The child must have no other parent in tf (a camera driver may already publish one).
# Run: ros2 launch ./{LAUNCH_FILE}
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    return LaunchDescription(
        [
            Node(
                package="tf2_ros",
                executable="static_transform_publisher",
                name="{name}",
                arguments=[
{arguments}
                ],
            )
        ]
    )
'''


def urdf_joint(T, parent: str, child: str, *, name: str = "camera_mount_joint") -> str:
    """A URDF fixed ``<joint>`` ``name`` from link ``parent`` to link ``child`` at ``T`` =
    ``T_parent_child``; ``rpy`` is URDF's fixed-axis roll about x, pitch about y, yaw
    about z (R = Rz(yaw) Ry(pitch) Rx(roll), scipy's ``as_euler("xyz")``), ``xyz`` and
    ``rpy`` to 1e-12. Preceded by a ``<link>`` for ``child``, needed if the URDF has none."""
    from scipy.spatial.transform import Rotation

    T = _check_rigid(T)
    parent, child = _check_frames(parent, child)
    if not str(name) or any(c.isspace() for c in str(name)):
        raise ValueError(f"joint name {name!r}: non-empty, without whitespace")
    xyz = " ".join(_fixed(v, 12) for v in T[:3, 3])
    with warnings.catch_warnings():  # at pitch +-90 deg any split of roll / yaw is exact
        warnings.filterwarnings("ignore", "Gimbal lock", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    rpy = " ".join(_fixed(v, 12) for v in rpy)

    def comment(text):  # "--" may not appear in an XML comment
        return "<!-- " + text.replace("--", "- -") + " -->"

    return (
        comment("The calibrated camera mount, written by squeeze_jax calibrate.py:")
        + "\n"
        + comment(f"T_parent_child, the pose of {child} in {parent} (maps {child} into {parent}).")
        + "\n"
        + comment(f"Needed if the link {child} is not yet in your URDF; delete it if it is:")
        + f"\n<link name={quoteattr(child)}/>\n"
        f'<joint name={quoteattr(str(name))} type="fixed">\n'
        f"  <parent link={quoteattr(parent)}/>\n"
        f"  <child link={quoteattr(child)}/>\n"
        f'  <origin xyz="{xyz}" rpy="{rpy}"/>\n'
        "</joint>\n"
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


def write_calibration(out: Path, doc: dict, cal, *, frames: tuple[str, str]) -> None:
    """``calibration.json``, ``calibration.yaml`` (both ``doc``), ``residuals.png``,
    ``camera_mount.launch.py`` (``launch_file``) and ``camera_mount.urdf`` (``urdf_joint``)
    of ``cal.T_fixed`` with ``frames`` = ``(parent, child)`` (``mount_frames``) in the
    folder ``out`` (made if missing)."""
    import yaml

    launch = launch_file(cal.T_fixed, *frames)  # checked before anything is written
    urdf = urdf_joint(cal.T_fixed, *frames)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / LAUNCH_FILE, launch)
    write_text(out / URDF_FILE, urdf)
    write_text(out / "calibration.json", json.dumps(doc, indent=2))
    write_text(out / "calibration.yaml", yaml.safe_dump(doc, sort_keys=False))
    plot_residuals(cal, out / "residuals.png")


def write_refused(out: Path, doc: dict) -> Path:
    """``refused.json`` (``doc``) in the folder ``out`` (made if missing); its path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return write_text(out / "refused.json", json.dumps(doc, indent=2))
