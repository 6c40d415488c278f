"""Calibrate a real cell from a recording: every solver, consensus, bootstrap intervals.

Eye-to-hand: the camera C is fixed, the target M rides on the tool E, and
``T_C_M_k = T_C_R @ T_R_E_k @ T_E_M`` (``sj.hand_eye``); the result is ``T_R_C`` (camera
in base) and ``T_E_M``. Eye-in-hand: the camera rides on the tool and the target is fixed
in the base; inverting the measurements gives the same form,
``T_M_C_k = T_M_R @ T_R_E_k @ T_E_C``, so the same solvers return ``T_E_C`` and ``T_R_M``.

``calibrate_recording`` runs every ``sj.handeye.HAND_EYE_METHODS`` solver and
``sj.handeye.refine`` from each, then a consensus step: it drops, one at a time, the
sample whose refined residual is largest while that residual is beyond
``max(k * 1.4826 * MAD, floor)`` of the rest, and records the reason. A bootstrap over the
kept samples gives percentile intervals of the translation (m) and of the rotation (the
rotation vector of ``R_hat^T R_b``, rad). The recommendation is the solver whose refined
result has the smallest residual on the kept samples.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax import handeye

__all__ = ["Calibration", "CalibrationError", "calibrate_recording", "residuals", "rotation_spread"]

ROT_SCALE_M = 0.1  # refine: 1 rad of rotation error weighs like 10 cm


class CalibrationError(ValueError):
    """Data that cannot be calibrated; the message says why and what to record."""


@dataclasses.dataclass
class Calibration:
    setup: str
    method: str  # the recommended solver (its refined result is T_fixed / T_moving)
    T_fixed: np.ndarray  # T_R_C (eye-to-hand) or T_E_C (eye-in-hand)
    T_moving: np.ndarray  # T_E_M (eye-to-hand) or T_R_M (eye-in-hand)
    methods: dict  # per solver, on all the samples given: closed-form and refined T_fixed,
    # rms residuals, valid
    residual_t_m: np.ndarray  # (K,) per kept sample, refined recommended solution
    residual_r_rad: np.ndarray
    used: list  # sample names kept
    dropped: list  # [{"sample": name, "reason": str}]
    intervals: dict  # {"t_m": [[lo, hi] x3], "r_rad": [[lo, hi] x3], "level": 0.95, "n": B}

    @property
    def names(self) -> tuple[str, str]:
        return ("T_R_C", "T_E_M") if self.setup == "eye_to_hand" else ("T_E_C", "T_R_M")


TSAI_PAIRS = {"all": None, "opencv": handeye.OPENCV_TSAI_PAIR_ANGLES}


def _solve(T_R_E, T_C_M, method, tsai_pairs="all"):
    """The solver, then ``refine`` from its answer. Two compiled programs, not one: the
    refinement (its shape depends on K only) is then compiled once for every solver.
    ``tsai_pairs``: the pose pairs Tsai solves on (``TSAI_PAIRS``)."""
    T_R_E, T_C_M = jnp.asarray(T_R_E), jnp.asarray(T_C_M)
    pa = TSAI_PAIRS[tsai_pairs] if method == "tsai" else None
    T_C_R, T_E_M, ok = handeye._hand_eye(T_R_E, T_C_M, method=method, pair_angles=pa)
    T_C_R2, T_E_M2, ok2 = handeye._refine(
        T_R_E, T_C_M, T_C_R, T_E_M, iters=20, scale=ROT_SCALE_M
    )
    return T_C_R, T_E_M, ok, T_C_R2, T_E_M2, ok & ok2


def residuals(T_R_E, T_C_M, T_C_R, T_E_M):
    """Per sample: translation (m) and rotation (rad) of ``T_C_M`` against its prediction
    ``T_C_R @ T_R_E @ T_E_M``."""
    P = T_C_R @ T_R_E @ T_E_M
    dt = np.linalg.norm(P[:, :3, 3] - T_C_M[:, :3, 3], axis=-1)
    dR = np.einsum("kji,kjl->kil", P[:, :3, :3], T_C_M[:, :3, :3])
    return dt, Rotation.from_matrix(dR).magnitude()


def rotation_spread(T_R_E) -> float:
    """Second-largest singular value (rad) of the rotation vectors of all pose pairs'
    relative motions: near 0 when the tool only turns about one axis (AX = XB then has no
    unique rotation)."""
    R = T_R_E[:, :3, :3]
    i, j = np.triu_indices(len(R), 1)
    rv = Rotation.from_matrix(np.einsum("kji,kjl->kil", R[i], R[j])).as_rotvec()
    if len(rv) < 2:
        return 0.0
    return float(np.linalg.svd(rv, compute_uv=False)[1] / np.sqrt(len(rv)))


def _robust_limit(x, k):
    """median + k * 1.4826 * MAD: a residual beyond it is inconsistent with the others."""
    med = np.median(x)
    return float(med + k * 1.4826 * np.median(np.abs(x - med)))


def _cost(dt, dr):
    return np.sqrt(np.mean(dt**2 + (ROT_SCALE_M * dr) ** 2))


def calibrate_recording(
    T_R_E,
    T_C_M,
    *,
    setup: str = "eye_to_hand",
    names=None,
    method: str | None = None,
    consensus_k: float = 4.0,
    floor_t_m: float = 0.005,
    floor_r_rad: float = float(np.deg2rad(0.5)),
    bootstrap: int = 200,
    seed: int = 0,
    min_samples: int = 4,
    tsai_pairs: str = "all",
) -> Calibration:
    """Calibrate from ``K`` robot poses ``T_R_E`` (K, 4, 4) and target poses ``T_C_M``.

    ``method``: use this solver instead of the recommended one. ``tsai_pairs``: ``"all"``
    (every pose pair) or ``"opencv"`` (the pairs OpenCV's Tsai keeps, so that the tsai row
    is ``cv2.calibrateHandEye``'s answer; ``handeye.OPENCV_TSAI_PAIR_ANGLES``). Raises a
    ``CalibrationError`` for fewer than ``min_samples`` samples, poses that do not rotate
    about two axes, or when no solver gives a valid answer.
    """
    T_R_E = np.asarray(T_R_E, np.float64)
    T_C_M = np.asarray(T_C_M, np.float64)
    if setup not in ("eye_to_hand", "eye_in_hand"):
        raise ValueError(f"setup: eye_to_hand or eye_in_hand, got {setup!r}")
    if method is not None and method not in handeye.HAND_EYE_METHODS:
        raise ValueError(f"method: one of {handeye.HAND_EYE_METHODS}, got {method!r}")
    if tsai_pairs not in TSAI_PAIRS:
        raise ValueError(f"tsai_pairs: one of {tuple(TSAI_PAIRS)}, got {tsai_pairs!r}")
    K = len(T_R_E)
    names = [str(i) for i in range(K)] if names is None else [str(n) for n in names]
    if K < min_samples:
        raise CalibrationError(
            f"{K} usable samples; hand-eye calibration needs at least "
            f"{min_samples} (better 10-20) with the target found"
        )
    spread = rotation_spread(T_R_E)
    if spread < np.deg2rad(2.0):
        raise CalibrationError(
            f"the robot poses rotate about one axis only (second rotation spread "
            f"{np.degrees(spread):.2f} deg < 2 deg); record poses turned about two "
            "different axes, by 15-30 deg"
        )
    meas = T_C_M if setup == "eye_to_hand" else np.linalg.inv(T_C_M)

    def fixed_moving(T_X, T_Y):
        """The solver's (X, Y) of T_meas = X T_R_E Y as (T_R_C, T_E_M) for eye-to-hand,
        (T_E_C, T_R_M) for eye-in-hand (the measurements were inverted)."""
        if setup == "eye_to_hand":
            return np.linalg.inv(T_X), T_Y
        return T_Y, np.linalg.inv(T_X)

    def run_all(keep):
        out = {}
        for m in handeye.HAND_EYE_METHODS:
            T_X, T_Y, ok, T_Xr, T_Yr, okr = (
                np.asarray(v) for v in _solve(T_R_E[keep], meas[keep], m, tsai_pairs)
            )
            dt, dr = residuals(T_R_E[keep], meas[keep], T_Xr, T_Yr)
            dt0, dr0 = residuals(T_R_E[keep], meas[keep], T_X, T_Y)
            out[m] = {
                "T_X": T_X,
                "T_Y": T_Y,
                "valid": bool(ok),
                "T_Xr": T_Xr,
                "T_Yr": T_Yr,
                "valid_refined": bool(okr),
                "cost": _cost(dt, dr) if okr else np.inf,
                "rms_t_m": float(np.sqrt(np.mean(dt0**2))) if ok else float("nan"),
                "rms_r_rad": float(np.sqrt(np.mean(dr0**2))) if ok else float("nan"),
                "rms_t_m_refined": float(np.sqrt(np.mean(dt**2))),
                "rms_r_rad_refined": float(np.sqrt(np.mean(dr**2))),
            }
        return out

    # All solvers on every sample; the consensus rounds re-solve the chosen one only (each
    # new sample count compiles the solvers again).
    keep = np.ones(K, bool)
    dropped = []
    res_all = run_all(keep)
    best = method or min(res_all, key=lambda m: res_all[m]["cost"])
    if not np.isfinite(res_all[best]["cost"]):
        raise CalibrationError("no solver gave a valid answer on these samples")
    while True:
        *_, T_Xr, T_Yr, okr = (
            np.asarray(v) for v in _solve(T_R_E[keep], meas[keep], best, tsai_pairs)
        )
        if not okr:
            raise CalibrationError(f"{best} gave no valid answer on the kept samples")
        dt, dr = residuals(T_R_E[keep], meas[keep], T_Xr, T_Yr)
        if keep.sum() <= min_samples:
            break
        score = np.maximum(dt / floor_t_m, dr / floor_r_rad)
        worst = int(np.argmax(score))
        others = np.delete(np.arange(len(dt)), worst)
        lim_t = max(_robust_limit(dt[others], consensus_k), floor_t_m)
        lim_r = max(_robust_limit(dr[others], consensus_k), floor_r_rad)
        if dt[worst] <= lim_t and dr[worst] <= lim_r:
            break
        idx = np.flatnonzero(keep)[worst]
        dropped.append(
            {
                "sample": names[idx],
                "reason": f"residual {1e3 * dt[worst]:.1f} mm / {np.degrees(dr[worst]):.2f} deg "
                f"beyond the rest's limit {1e3 * lim_t:.1f} mm / {np.degrees(lim_r):.2f} deg",
            }
        )
        keep[idx] = False
    # Bootstrap over the kept samples, one batched solve of all resamples.
    kept = np.flatnonzero(keep)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(kept), (bootstrap, len(kept)))
    A, B = jnp.asarray(T_R_E[kept][idx]), jnp.asarray(meas[kept][idx])
    # Batched: the solvers broadcast over the resamples.
    *_, T_Xb, T_Yb, okb = (np.asarray(v) for v in _solve(A, B, best, tsai_pairs))
    T_fix, T_mov = fixed_moving(T_Xr, T_Yr)
    Fb = fixed_moving(T_Xb[okb], T_Yb[okb])[0]
    dR = np.einsum("ji,kjl->kil", T_fix[:3, :3], Fb[:, :3, :3])
    rv = Rotation.from_matrix(dR).as_rotvec()
    q = lambda x: np.percentile(x, [2.5, 97.5], axis=0).T.tolist()  # noqa: E731
    intervals = {
        "t_m": q(Fb[:, :3, 3]),
        "r_rad": q(rv),
        "level": 0.95,
        "n": int(okb.sum()),
        "of": bootstrap,
    }
    methods = {}  # every solver on all the samples given (before the consensus step)
    for m, v in res_all.items():
        fix_c = fixed_moving(v["T_X"], v["T_Y"])[0]
        fix_r = fixed_moving(v["T_Xr"], v["T_Yr"])[0]
        methods[m] = {
            "T_fixed": fix_c,
            "T_fixed_refined": fix_r,
            "valid": v["valid"],
            "rms_t_m": v["rms_t_m"],
            "rms_r_rad": v["rms_r_rad"],
            "rms_t_m_refined": v["rms_t_m_refined"],
            "rms_r_rad_refined": v["rms_r_rad_refined"],
        }
    return Calibration(
        setup, best, T_fix, T_mov, methods, dt, dr, [names[i] for i in kept], dropped, intervals
    )
