"""A session's result: the calibration from the tuned poses (Eq. 4 or AX=XB), the
plausibility gate that may refuse it, and ``result.json``."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np

from squeeze_jax.core import io as sio
from squeeze_jax.deployment.poses import MAX_RANGE_M, mat, pose_gap

__all__ = [
    "RESIDUAL_TOL_M",
    "RESIDUAL_TOL_RAD",
    "DeployResult",
    "calibrate",
    "plausibility",
    "pose_residuals",
    "write_result",
]

log = logging.getLogger("squeeze_jax.deployment")

# The plausibility gate on the result: every tuned pose's own calibration (Eq. 4 with the
# solved tool-to-target offset) must agree with the result within these; an estimator's
# error is a few centimetres at most, a mistake (inverted poses, another camera's
# intrinsics, the wrong cell) tens of centimetres to metres.
RESIDUAL_TOL_M = 0.25
RESIDUAL_TOL_RAD = math.radians(15.0)
_CAUSES = (
    "the usual causes: poses given inverted (T_E_R for T_R_E, T_E_C for T_C_E), a quaternion "
    "read in the wrong order (xyzw vs wxyz), intrinsics K for another resolution, or a scene "
    "(cell) that is not this cell's camera and tool"
)


@dataclasses.dataclass(frozen=True)
class DeployResult:
    """What a session produced (also written to ``<session>/result.json``).

    ``episodes``: per episode, ``status`` ("stop", "truncated", "aborted", "start_failed"),
    ``n`` actions taken, ``faults`` handled, the start and tuned poses. ``T_R_E`` / ``T_C_E``
    (K, 4, 4): the tuned poses and their estimates, of the K episodes that have one.
    ``T_C_R``: the calibration by ``method`` ("single": chordal mean of the single-pose
    calibrations, Eq. 4; or an AX=XB solver). ``valid`` False if it could not be computed
    or is not plausible; ``problems`` says why (the camera further than ``MAX_RANGE_M``
    from the base, a tuned pose whose own calibration disagrees with the result by more
    than ``RESIDUAL_TOL_M`` / ``RESIDUAL_TOL_RAD``, ...). ``T_C_R_initial``: the same
    calibration from the start poses' estimates, for comparison. ``session_id``: the id
    stamped on every record.
    """

    session: Path
    episodes: list
    T_R_E: np.ndarray
    T_C_E: np.ndarray
    T_C_R: np.ndarray
    T_C_R_initial: np.ndarray
    method: str
    valid: bool
    problems: tuple = ()
    session_id: str = ""


def calibrate(T_R_E, T_C_E, calibration, method):
    """``(T_C_R, T_E_X, method used, ok)``: ``T_E_X`` the solved offset from the tool to the
    estimated tool frame (AX=XB's second unknown; the identity for Eq. 4)."""
    from squeeze_jax.calibration import calibrate_multi, hand_eye

    K = len(T_R_E)
    if K == 0:
        return np.eye(4), np.eye(4), "none", False
    if calibration == "axxb" or (calibration == "auto" and K >= 3):
        if K < 3:
            return np.eye(4), np.eye(4), method, False
        T_C_R, T_E_X, ok = hand_eye(T_R_E, T_C_E, method=method)
        return np.asarray(T_C_R, np.float64), np.asarray(T_E_X, np.float64), method, bool(ok)
    T_C_R, ok = calibrate_multi(T_C_E, T_R_E, method="chordal")
    return np.asarray(T_C_R, np.float64), np.eye(4), "single", bool(ok)


def pose_residuals(T_R_E, T_C_E, T_C_R, T_E_X) -> np.ndarray:
    """(K, 2): how far each pose's own calibration ``T_C_E_k inv(T_R_E_k T_E_X)`` puts the
    camera from the result's (metres, in the base frame) and its rotation angle (rad)."""
    T_R_C = np.linalg.inv(T_C_R)
    out = []
    for A, B in zip(T_R_E, T_C_E):
        T_R_C_k = A @ T_E_X @ np.linalg.inv(B)
        out.append(pose_gap(T_R_C, T_R_C_k))
    return np.asarray(out, np.float64).reshape(-1, 2)


def plausibility(T_C_R, T_E_X, residuals, ok: bool, K: int) -> list[str]:
    """Why the calibration ``T_C_R`` (with AX=XB's tool offset ``T_E_X``; the identity for
    Eq. 4) cannot be trusted, given each pose's ``residuals`` (K, 2); empty: it can."""
    if K == 0:
        return ["no episode gave a tuned pose (every start failed)"]
    if not ok:
        return ["the solver flagged the calibration invalid (too few or degenerate poses)"]
    problems = []
    dist = float(np.linalg.norm(np.linalg.inv(T_C_R)[:3, 3]))
    if not np.isfinite(dist) or dist > MAX_RANGE_M:
        problems.append(
            f"the camera is {dist:.1f} m from the base (more than {MAX_RANGE_M:g} m): "
            f"millimetres somewhere? {_CAUSES}"
        )
    dt, dr = pose_gap(np.eye(4), T_E_X)
    if dt > RESIDUAL_TOL_M or dr > RESIDUAL_TOL_RAD:
        problems.append(
            f"AX=XB puts what the estimator estimates {100 * dt:.1f} cm / "
            f"{math.degrees(dr):.1f} deg from the tool frame (accepted: {100 * RESIDUAL_TOL_M:g}"
            f" cm / {math.degrees(RESIDUAL_TOL_RAD):g} deg): the estimates are not of the tool "
            f"frame (is the cell's target mounting right?); {_CAUSES}"
        )
    if len(residuals):
        k = int(np.argmax(residuals[:, 0] / RESIDUAL_TOL_M + residuals[:, 1] / RESIDUAL_TOL_RAD))
        dt, dr = residuals[k]
        if dt > RESIDUAL_TOL_M or dr > RESIDUAL_TOL_RAD:
            problems.append(
                f"tuned pose {k}'s own calibration is {100 * dt:.1f} cm / "
                f"{math.degrees(dr):.1f} deg from the result (accepted: "
                f"{100 * RESIDUAL_TOL_M:g} cm / {math.degrees(RESIDUAL_TOL_RAD):g} deg); {_CAUSES}"
            )
    return problems


def write_result(session: Path, eps, calibration, method, sid: str = "") -> DeployResult:
    """The result of the episodes ``eps`` (``session.Episode``), written to
    ``<session>/result.json`` atomically."""
    done = [e for e, ep in enumerate(eps) if ep.status != "start_failed" and ep.T_R_E is not None]
    T_R_E = np.array([eps[e].T_R_E for e in done]).reshape(-1, 4, 4)
    T_C_E = np.array([eps[e].T_C_E for e in done]).reshape(-1, 4, 4)
    T0_R_E = np.array([eps[e].start_T_R_E for e in done]).reshape(-1, 4, 4)
    T0_C_E = np.array([eps[e].start_T_C_E for e in done]).reshape(-1, 4, 4)
    T_C_R, T_E_X, used, ok = calibrate(T_R_E, T_C_E, calibration, method)
    T_C_R0, _, _, _ = calibrate(T0_R_E, T0_C_E, calibration, method)
    res_k = pose_residuals(T_R_E, T_C_E, T_C_R, T_E_X) if ok else np.zeros((0, 2))
    problems = plausibility(T_C_R, T_E_X, res_k, ok, len(done))
    valid = ok and not problems
    if problems:
        log.warning("%s: the calibration is not valid: %s", session, "; ".join(problems))
    episodes = [
        {
            "episode": e,
            "status": ep.status,
            "n": ep.n,
            "faults": ep.faults,
            "start_T_R_E": None if ep.start_T_R_E is None else mat(ep.start_T_R_E),
            "T_R_E": None if ep.T_R_E is None else mat(ep.T_R_E),
            "T_C_E_hat": None if ep.T_C_E is None else mat(ep.T_C_E),
            "frame": ep.frame,
        }
        for e, ep in enumerate(eps)
    ]
    res = DeployResult(
        session, episodes, T_R_E, T_C_E, T_C_R, T_C_R0, used, valid, tuple(problems), sid
    )
    doc = {
        "session_id": sid,
        "method": used,
        "valid": valid,
        "problems": problems,
        "T_C_R": mat(T_C_R),
        "T_R_C": mat(np.linalg.inv(T_C_R)),
        "T_C_R_initial": mat(T_C_R0),
        # per tuned pose (the episodes in ``episodes`` that have one, in order): its own
        # calibration's distance (m) and angle (rad) from the result
        "residuals": res_k.tolist(),
        "episodes": episodes,
    }
    sio.write_text(session / "result.json", json.dumps(doc, indent=1))
    return res
