"""The live loop's pose checks: rigid transforms, a reached pose against the commanded
one, an estimate the camera can have seen, and the start poses a session is given."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = [
    "MAX_RANGE_M",
    "REACH_TOL_M",
    "REACH_TOL_RAD",
    "angle",
    "check_starts",
    "estimate_problem",
    "mat",
    "pose_gap",
    "reach_problem",
    "rigid",
]

# A reached pose further than this from the commanded one is a failed move (defaults of
# ``deploy``): a real arm reaches within a millimetre, the simulated cell within 0.1 mm;
# a pose in millimetres, inverted, or of the flange instead of the tool is far beyond.
REACH_TOL_M = 0.02
REACH_TOL_RAD = math.radians(2.0)
# A camera or a tool further than this from the base (or the camera from the tool) is a
# unit or frame mistake, not a cell.
MAX_RANGE_M = 10.0


def mat(T) -> list:
    """``T`` as nested lists of float64 (a record's pose)."""
    return np.asarray(T, np.float64).tolist()


def rigid(T) -> np.ndarray | None:
    """``T`` as a float64 4x4 rigid transform, or None."""
    try:
        T = np.asarray(T, np.float64)
    except (TypeError, ValueError):
        return None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return None
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) <= 0:
        return None
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        return None
    return T


def angle(R) -> float:
    """The rotation angle of ``R`` (3, 3), radians."""
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def pose_gap(T_a, T_b) -> tuple[float, float]:
    """Distance (m) and rotation angle (rad) between two poses (4, 4)."""
    return (
        float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])),
        angle(T_a[:3, :3].T @ T_b[:3, :3]),
    )


def reach_problem(T_cmd, T, tol_m: float, tol_rad: float) -> str | None:
    """Why the reached pose ``T`` is not the commanded ``T_cmd`` (both T_R_E, 4x4, metres),
    with the likely mistake; None when they agree within ``tol_m`` and ``tol_rad``."""
    dt, dr = pose_gap(T_cmd, T)
    if dt <= tol_m and dr <= tol_rad:
        return None
    msg = (
        f"the reached pose is {100 * dt:.1f} cm / {math.degrees(dr):.1f} deg from the "
        f"commanded one (tolerance {100 * tol_m:g} cm / {math.degrees(tol_rad):g} deg)"
    )
    ratio = np.linalg.norm(T[:3, 3]) / max(np.linalg.norm(T_cmd[:3, 3]), 1e-9)
    if 300 < ratio < 3000:
        return msg + ": millimetres? move_to must return the pose in metres"
    if reach_problem(T_cmd, np.linalg.inv(T), tol_m, tol_rad) is None:
        return msg + ": inverted (T_E_R)? move_to must return T_R_E, the tool in the base"
    return msg + ": the flange's pose for the tool's, another base frame, or a lost arm?"


def estimate_problem(T_C_E, K, W: int, H: int) -> str | None:
    """Why an estimate T_C_E (4, 4) cannot be of a tool the camera sees (intrinsics ``K``,
    a ``W`` x ``H`` image), or None: the tool within ``MAX_RANGE_M``, in front of the
    camera, its origin projecting within half an image of the frame (the tool frame's
    origin may lie off the target, but not far off the image that shows the target)."""
    t = T_C_E[:3, 3]
    dist = float(np.linalg.norm(t))
    if dist > MAX_RANGE_M:
        return f"the tool {dist:.1f} m from the camera: millimetres?"
    if t[2] <= 0.01:
        return (
            f"the tool {100 * t[2]:.1f} cm along the optical axis, not in front of the camera:"
            " an inverted pose (T_E_C for T_C_E)?"
        )
    u, v = (K @ t)[:2] / t[2]
    if not (-W / 2 <= u <= 1.5 * W and -H / 2 <= v <= 1.5 * H):
        return (
            f"the tool projects to ({u:.0f}, {v:.0f}) px, far outside the {W}x{H} image: "
            "an inverted pose, or intrinsics K for another resolution?"
        )
    return None


def check_starts(starts) -> np.ndarray:
    """``starts`` as (K, 4, 4) float64 rigid tool poses T_R_E (one 4x4 pose is K = 1), or
    a ``ValueError`` naming the first that is not one or looks like millimetres.

    A calibration plan is taken as its poses in visiting order: a ``Plan``
    (``sj.plan_poses``), or a folder, ``plan.json`` or ``plan.yaml`` that
    ``calibrate.py plan`` wrote."""
    if isinstance(starts, (str, Path)):
        from squeeze_jax.calibration.planning.files import read_plan

        try:
            starts = read_plan(starts)["T_R_E"]
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"starts: {starts}: not a calibration plan ({e})") from None
    elif hasattr(starts, "T_R_E") and not isinstance(starts, np.ndarray):
        starts = starts.T_R_E
    try:
        S = np.asarray(starts, np.float64)
    except (TypeError, ValueError):
        raise ValueError("starts: a sequence of 4x4 tool poses T_R_E") from None
    if S.ndim == 2:
        S = S[None]
    if S.ndim != 3 or S.shape[1:] != (4, 4) or len(S) == 0:
        raise ValueError(f"starts: shape (K, 4, 4) of tool poses T_R_E, got {S.shape}")
    for i, T in enumerate(S):
        if rigid(T) is None:
            raise ValueError(f"starts[{i}]: not a finite rigid transform")
        if np.linalg.norm(T[:3, 3]) > 5.0:
            raise ValueError(f"starts[{i}]: {np.linalg.norm(T[:3, 3]):.1f} from the base: metres?")
    return S
