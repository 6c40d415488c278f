"""A plan on disk: ``plan.json`` and ``plan.yaml`` for a robot program or MoveIt to replay,
``preview.png`` to look at it, and ``read_plan`` to load one back.

``plan.yaml`` holds the same poses as ``plan.json`` in visiting order (tool pose in the
base: position in metres, quaternion x y z w; the joint configuration in radians with
the joint names) and the predicted error bar (SI units; the preview's text says mm and
degrees). ``preview.png`` shows the planned target outlines in the camera's image,
numbered in visiting order, beside a 3D view of the cell: the base, the camera and its
viewing direction, the tool positions joined in visiting order. Every file is written
atomically (``core.io``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from squeeze_jax.core.io import write_json, write_text
from squeeze_jax.core.plotting import pyplot, save_figure

__all__ = ["read_plan", "write_plan", "write_preview"]


def write_plan(plan, out, *, scene=None, target=None) -> dict[str, Path]:
    """Write ``plan.json``, ``plan.yaml`` and (with ``scene``) ``preview.png`` to ``out``;
    returns the paths by name. ``target``: as ``plan_poses``'s, for the preview."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = plan.to_dict()
    paths = {
        "json": write_json(out / "plan.json", d),
        "yaml": write_text(out / "plan.yaml", _yaml_text(d)),
    }
    if scene is not None:
        paths["preview"] = write_preview(plan, scene, out / "preview.png", target=target)
    return paths


def _yaml_text(d: dict) -> str:
    poses = [
        {
            "index": p["index"],
            "position_m": p["position_m"],
            "quaternion_xyzw": p["quaternion_xyzw"],
            "joints_rad": p["joints_rad"],
        }
        for p in d["poses"]
    ]
    pred = d["predicted"]
    body = {
        "cell": d["cell"],
        "n_poses": d["n_poses"],
        "joint_names": d["joint_names"],
        "poses": poses,
        "predicted": {
            "model": pred["model"],
            "half_width_95": dict(zip(pred["parameters"], pred["half_width_95"], strict=True)),
            "position_rms_m": pred["position_rms_m"],
            "position_mean_m": pred["position_mean_m"],
            "rotation_rms_rad": pred["rotation_rms_rad"],
        },
        "path_length_rad": d["path_length_rad"],
    }
    head = (
        "# A calibration plan: visit the poses in this order, capture an image at each.\n"
        "# Tool frame in the robot base (metres, quaternion x y z w); joints in radians.\n"
    )
    return head + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=100)


def read_plan(path) -> dict:
    """A written plan (its folder, ``plan.json`` or ``plan.yaml``) as ``plan.json``'s dict,
    with ``T_R_E`` (n, 4, 4) and ``q`` (n, n_joints) as numpy arrays."""
    p = Path(path)
    if p.is_dir():
        p = p / "plan.json"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no plan here (write one with calibrate.py plan)")
    if p.suffix in (".yaml", ".yml"):
        from scipy.spatial.transform import Rotation

        d = yaml.safe_load(p.read_text())
        T = np.tile(np.eye(4), (len(d["poses"]), 1, 1))
        for i, pose in enumerate(d["poses"]):
            T[i, :3, :3] = Rotation.from_quat(pose["quaternion_xyzw"]).as_matrix()
            T[i, :3, 3] = pose["position_m"]
    else:
        d = json.loads(p.read_text())
        T = np.asarray([pose["T_R_E"] for pose in d["poses"]], float)
    d["T_R_E"] = T
    d["q"] = np.asarray([pose["joints_rad"] for pose in d["poses"]], float)
    return d


def write_preview(plan, scene, path, *, target=None) -> Path:
    """The preview picture (see the module docstring), written atomically to ``path``."""
    from squeeze_jax.calibration.planning.prediction import default_target

    plt = pyplot()
    T_E_A, points_A = default_target(scene) if target is None else target
    T_C_R = np.asarray(scene.T_C_R, float)
    K = np.asarray(scene.K, float)
    W, H = scene.image_size
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.add_patch(plt.Rectangle((0, 0), W, H, fill=False, lw=1.0, color="0.3"))
    cmap = plt.get_cmap("viridis")
    for i, T_R_E in enumerate(plan.T_R_E):
        T_C_A = T_C_R @ T_R_E @ T_E_A
        p = points_A @ T_C_A[:3, :3].T + T_C_A[:3, 3]
        uv = (p[:, :2] / p[:, 2:3]) @ K[:2, :2].T + K[:2, 2]
        c = cmap(i / max(plan.n - 1, 1))
        ring = np.vstack([uv, uv[:1]]) if len(uv) <= 8 else uv
        ax.plot(ring[:, 0], ring[:, 1], "-" if len(uv) <= 8 else ".", color=c, lw=1.2, ms=2)
        ax.text(*uv.mean(0), str(i + 1), color=c, ha="center", va="center", fontsize=8)
    ax.set_xlim(-0.05 * W, 1.05 * W)
    ax.set_ylim(1.05 * H, -0.05 * H)
    ax.set_aspect("equal")
    ax.set_title(f"the target in the camera's image ({W}x{H} px), in visiting order")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    t = plan.T_R_E[:, :3, 3]
    ax3.plot(t[:, 0], t[:, 1], t[:, 2], "-", color="0.6", lw=0.8)
    ax3.scatter(t[:, 0], t[:, 1], t[:, 2], c=np.arange(plan.n), cmap="viridis", s=25)
    z = plan.T_R_E[:, :3, 2] * 0.05
    ax3.quiver(t[:, 0], t[:, 1], t[:, 2], z[:, 0], z[:, 1], z[:, 2], color="C3", lw=0.8)
    T_R_C = np.linalg.inv(T_C_R)
    c0, look = T_R_C[:3, 3], T_R_C[:3, 2] * 0.25
    ax3.scatter(*c0, marker="s", color="k", s=40, label="camera")
    ax3.quiver(*c0, *look, color="k", lw=1.0)
    ax3.scatter(0, 0, 0, marker="^", color="C0", s=40, label="robot base")
    pts = np.vstack([t, c0[None], np.zeros((1, 3))])
    mid, span = pts.mean(0), (pts.max(0) - pts.min(0)).max() / 2 + 0.05
    ax3.set_xlim(mid[0] - span, mid[0] + span)
    ax3.set_ylim(mid[1] - span, mid[1] + span)
    ax3.set_zlim(max(mid[2] - span, -0.05), mid[2] + span)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.legend(loc="upper left", fontsize=8)
    hw = plan.half_width_95
    ax3.set_title(
        f"{plan.n} poses, tool z axes in red; predicted 95 %: ±{hw[0] * 1e3:.2f} / "
        f"{hw[1] * 1e3:.2f} / {hw[2] * 1e3:.2f} mm, ±{np.rad2deg(hw[3:]).max():.3f}°",
        fontsize=9,
    )
    fig.tight_layout()
    return save_figure(fig, path, close=True)
