"""The plausibility gate: what residuals a correct hand-eye model leaves on real data,
the check of a calibration against them, and the usual recording mistakes, each undone
and solved again, to name the likely cause of a refusal.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core.checks import check_real
from squeeze_jax.recorded.solve import residuals, solve

__all__ = ["Gate", "mistake_hints", "plausibility", "refusal", "reprojection"]


@dataclasses.dataclass(frozen=True)
class Gate:
    """What residuals a correct hand-eye model leaves on real data (docs/handeye.md).

    The residual of a sample is the robot's positioning error plus the target pose
    error of its image. Robot arms are accurate to 1-10 mm and 0.1-0.5 deg (an
    uncalibrated arm at the top of that range); a target's PnP pose to about 1 % of its
    distance and 0.1-1 deg. A model that is right therefore leaves rms pose residuals of
    at most about 10-15 mm and 1.5 deg; the limits below are about twice that:
    ``t_m`` (or ``t_rel`` of the median camera-target distance, if larger) and ``r_rad``.
    The target corners reprojected through the calibrated chain (``T_C_R T_R_E T_E_M``
    for eye-to-hand) must land within ``reproj_frac`` of the image diagonal (rms), and
    the consensus step may drop at most ``max_dropped`` of the samples. On the shared
    ChArUco recording the kept samples leave 5.0 mm, 0.78 deg and 4.7 px (0.23 % of the
    diagonal), and 2 of 15 samples are dropped; each mistake of issue 29 leaves 107 mm or
    more and 22 deg or more.
    """

    t_m: float = 0.02
    t_rel: float = 0.03
    r_rad: float = float(np.deg2rad(3.0))
    reproj_frac: float = 0.01
    max_dropped: float = 1 / 3

    def __post_init__(self):
        for k in ("t_m", "r_rad", "reproj_frac"):
            check_real(f"gate.{k}", getattr(self, k), positive=True)
        check_real("gate.t_rel", self.t_rel, nonnegative=True)  # 0: the absolute limit only
        if not 0 <= check_real("gate.max_dropped", self.max_dropped) < 1:
            raise ValueError(f"gate.max_dropped: a share in [0, 1), got {self.max_dropped!r}")


def reprojection(T_pred_C_M, observations, K, dist) -> np.ndarray:
    """Per sample, the rms (px) of its detected target corners against the corners
    projected (``cv2.projectPoints``) with the predicted target pose ``T_pred_C_M[k]``;
    NaN for a sample without observations."""
    import cv2

    out = np.full(len(T_pred_C_M), np.nan)
    for k, (T, ob) in enumerate(zip(T_pred_C_M, observations)):
        if ob is None:
            continue
        obj, img = ob
        rvec = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0]
        proj, _ = cv2.projectPoints(obj, rvec, T[:3, 3].copy(), K, dist)
        out[k] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, -1))))
    return out


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def plausibility(
    gate,
    T_C_M,
    dt,
    dr,
    n_consensus,
    n_given,
    pred=None,
    observations=None,
    K=None,
    dist=None,
    image_size=None,
) -> tuple[dict, list[str]]:
    """The gate's numbers and the problems it finds: ``(numbers, problems)``, no problem
    for a plausible calibration.

    ``T_C_M`` (K, 4, 4) the kept samples' target poses, ``dt`` and ``dr`` their refined
    residuals (m, rad), ``n_consensus`` of ``n_given`` samples dropped by the consensus
    step; with ``pred`` (the kept samples' target poses predicted through the calibrated
    chain), their ``observations``, the intrinsics ``K``, ``dist`` and ``image_size``
    the reprojection check too.
    """
    dist_m = float(np.median(np.linalg.norm(T_C_M[:, :3, 3], axis=1)))
    limit_t = max(gate.t_m, gate.t_rel * dist_m)
    p = {
        "rms_t_m": _rms(dt),
        "rms_r_rad": _rms(dr),
        "limit_t_m": limit_t,
        "limit_r_rad": gate.r_rad,
        "median_target_distance_m": dist_m,
        "dropped_by_consensus": n_consensus,
        "max_dropped": int(math.floor(gate.max_dropped * n_given)),
    }
    problems = []
    if n_consensus > p["max_dropped"]:
        problems.append(
            f"the consensus step dropped {n_consensus} of {n_given} samples (at most "
            f"{p['max_dropped']}): the samples disagree with each other"
        )
    if p["rms_t_m"] > limit_t or p["rms_r_rad"] > gate.r_rad:
        problems.append(
            f"the kept samples' pose residuals are {1e3 * p['rms_t_m']:.1f} mm / "
            f"{np.degrees(p['rms_r_rad']):.2f} deg rms (a correct model leaves at most "
            f"{1e3 * limit_t:.0f} mm / {np.degrees(gate.r_rad):.1f} deg)"
        )
    if pred is not None:
        e = reprojection(pred, observations, K, dist)
        if np.isfinite(e).any():
            diag = p["image_diagonal_px"] = float(np.hypot(*image_size))
            p["reprojection_rms_px"] = _rms(e[np.isfinite(e)])
            p["limit_reprojection_px"] = gate.reproj_frac * diag
            if p["reprojection_rms_px"] > p["limit_reprojection_px"]:
                problems.append(
                    f"the target corners reprojected through the calibration miss their "
                    f"detections by {p['reprojection_rms_px']:.1f} px rms (at most "
                    f"{p['limit_reprojection_px']:.0f} px, {100 * gate.reproj_frac:g} % of "
                    "the image diagonal)"
                )
    p["plausible"] = not problems
    return p, problems


def _scalar_first(T):
    """The poses as they would be had their quaternions been written [qw, qx, qy, qz] and
    read as [qx, qy, qz, qw]: the rotation of the quaternion (q1, q2, q3, q0)."""
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # what was read, x y z w
    out = T.copy()
    out[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return out


def _quick_fit(T_R_E, meas):
    """rms residuals (m, rad) of park + refine on every sample."""
    *_, T_Xr, T_Yr, okr = (np.asarray(v) for v in solve(T_R_E, meas, "park"))
    if not okr:
        return math.inf, math.inf
    dt, dr = residuals(T_R_E, meas, T_Xr, T_Yr)
    return _rms(dt), _rms(dr)


def mistake_hints(T_R_E, T_C_M, setup, sources, limit_t, limit_r) -> list[dict]:
    """The usual mistakes, each undone and solved again (park + refine, all samples)."""
    inv = np.linalg.inv
    other = "eye_in_hand" if setup == "eye_to_hand" else "eye_to_hand"
    tries = []
    if sources.get("robot") == "q":
        tries.append(
            (
                "the robot quaternions were written scalar-first ([qw, qx, qy, qz])",
                "samples[*].robot.q",
                _scalar_first(T_R_E),
                T_C_M,
                setup,
            )
        )
    if sources.get("target") == "q":
        tries.append(
            (
                "the target quaternions were written scalar-first ([qw, qx, qy, qz])",
                "samples[*].camera_target.q",
                T_R_E,
                _scalar_first(T_C_M),
                setup,
            )
        )
    tries.append(
        (
            "the robot poses are the base in the tool (inverted), not the tool in the base",
            "samples[*].robot",
            inv(T_R_E),
            T_C_M,
            setup,
        )
    )
    if sources.get("target") != "image":
        tries.append(
            (
                "the target poses are the camera in the target (inverted)",
                "samples[*].camera_target",
                T_R_E,
                inv(T_C_M),
                setup,
            )
        )
    tries.append((f"the recording is {other}, not {setup}", "setup", T_R_E, T_C_M, other))
    out = []
    for cause, field, A, B, s in tries:
        t, r = _quick_fit(A, B if s == "eye_to_hand" else inv(B))
        out.append(
            {
                "cause": cause,
                "field": field,
                "setup": s,
                "rms_t_m": t,
                "rms_r_rad": r,
                "plausible": bool(t <= limit_t and r <= limit_r),
            }
        )
    return out


def refusal(problems, hints) -> str:
    """The message of a refused calibration: its ``problems``, then the likely cause
    among the ``hints`` (``mistake_hints``) that fit."""
    good = [h for h in hints if h["plausible"]]
    if good:
        cause = "; or ".join(
            f"{h['field']}: {h['cause']}? Undoing it leaves {1e3 * h['rms_t_m']:.1f} mm / "
            f"{np.degrees(h['rms_r_rad']):.2f} deg"
            for h in good
        )
        advice = f"Likely cause: {cause}."
    else:
        advice = (
            "None of the usual mistakes explains it (quaternions written scalar-first, "
            "robot or target poses inverted, the other setup); check the intrinsics, the "
            "target's sizes, and that each image was taken at its robot pose."
        )
    return "calibration refused: " + "; ".join(problems) + ". " + advice
