"""Calibrate a real cell from a recording: every solver, consensus, bootstrap intervals,
and a plausibility gate that refuses a confidently wrong answer.

Eye-to-hand: the camera C is fixed, the target M rides on the tool E, and
``T_C_M_k = T_C_R @ T_R_E_k @ T_E_M`` (``sj.hand_eye``); the result is ``T_R_C`` (camera
in base) and ``T_E_M``. Eye-in-hand: the camera rides on the tool and the target is fixed
in the base; inverting the measurements gives the same form,
``T_M_C_k = T_M_R @ T_R_E_k @ T_E_C``, so the same solvers return ``T_E_C`` and ``T_R_M``.

``measure(manifest)`` (``recorded.measure``) turns a manifest into the arrays.
``calibrate_recording`` then:

1. drops exact duplicates (a sample listed twice, whose intervals would otherwise shrink
   by sqrt(2)) and samples that share a target pose but not a robot pose (the same image
   under two poses), and groups repeated robot poses (several images at one pose are one
   pose for the bootstrap);
2. runs every ``sj.calibration.HAND_EYE_METHODS`` solver and ``sj.calibration.refine`` from each;
3. a consensus step drops, one at a time, the sample whose refined residual is largest
   while that residual is beyond ``max(k * 1.4826 * MAD, floor)`` of the rest (at most
   ``max_dropped`` of the samples), recording the reason;
4. bootstraps percentile intervals of the translation (m) and of the rotation (the
   rotation vector of ``R_hat^T R_b``, rad) over the kept poses;
5. gates the result (``Gate``): if the kept samples' pose residuals, or the target
   corners' reprojection through the calibrated chain, are beyond what a correct model
   leaves, it raises ``ImplausibleCalibration`` with the likely cause, found by solving
   again under the usual mistakes (quaternions written scalar-first, robot or target poses
   inverted, the other setup) and reporting the one that fits.

The recommendation is the solver whose refined result has the smallest residual on the
kept samples. Refinements that end within ``SAME_MINIMUM_REL`` (relative) of the smallest
reached the same minimum (they differ by where the LM stopped, which rounding moves): of
those, the first in ``HAND_EYE_METHODS`` is recommended.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.calibration.methods import HAND_EYE_METHODS
from squeeze_jax.core.checks import check_int, check_real
from squeeze_jax.recorded.gate import Gate, mistake_hints, plausibility, refusal
from squeeze_jax.recorded.measure import measure
from squeeze_jax.recorded.pixels import (
    PixelRefinementError,
    compile_recording_pixels,
    refine_recording_pixels,
)
from squeeze_jax.recorded.screening import duplicates, rotation_spread
from squeeze_jax.recorded.solve import ROT_SCALE_M, TSAI_PAIRS, residuals, solve, solve_all

__all__ = [
    "Calibration",
    "CalibrationError",
    "ImplausibleCalibration",
    "calibrate_manifest",
    "calibrate_recording",
]


class CalibrationError(ValueError):
    """Data that cannot be calibrated; the message says why and what to record."""


class ImplausibleCalibration(CalibrationError):
    """A calibration whose residuals no correct model leaves: refused, with the likely
    cause. ``calibration`` holds the refused result (for a diagnosis, not for use),
    ``hints`` the alternatives tried, each ``{"cause", "field", "rms_t_m", "rms_r_rad",
    "plausible"}``."""

    def __init__(self, msg, calibration=None, hints=()):
        super().__init__(msg)
        self.calibration = calibration
        self.hints = list(hints)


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
    plausibility: dict = dataclasses.field(default_factory=dict)  # the gate's numbers
    # "pixels": T_fixed / T_moving, used, dropped and intervals are the pixel refinement's
    # (``recorded.pixels``; its numbers in ``pixels``, the pose-space result in ``pose``);
    # "pose": the pose-space refinement's, as before.
    refinement: str = "pose"
    pixels: dict = dataclasses.field(default_factory=dict)
    pose: dict = dataclasses.field(default_factory=dict)

    @property
    def names(self) -> tuple[str, str]:
        return ("T_R_C", "T_E_M") if self.setup == "eye_to_hand" else ("T_E_C", "T_R_M")


def _robust_limit(x, k):
    """median + k * 1.4826 * MAD: a residual beyond it is inconsistent with the others."""
    med = np.median(x)
    return float(med + k * 1.4826 * np.median(np.abs(x - med)))


def _cost(dt, dr):
    return np.sqrt(np.mean(dt**2 + (ROT_SCALE_M * dr) ** 2))


SAME_MINIMUM_REL = 1e-4  # refined costs this close (relative) are one minimum


def _recommend(results) -> str:
    """The first solver (``HAND_EYE_METHODS`` order) whose refined cost is within
    ``SAME_MINIMUM_REL`` of the smallest (``results[m]["cost"]``, inf where invalid)."""
    low = min(r["cost"] for r in results.values())
    return next(m for m in results if results[m]["cost"] <= low * (1.0 + SAME_MINIMUM_REL))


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
    gate: Gate | None = Gate(),  # noqa: B008 (a frozen dataclass)
    observations=None,
    K=None,
    dist=None,
    image_size=None,
    sources=None,
    refine: str = "pixels",
    refine_intrinsics: bool = False,
) -> Calibration:
    """Calibrate from ``K`` robot poses ``T_R_E`` (K, 4, 4) and target poses ``T_C_M``.

    ``method``: use this solver instead of the recommended one. ``tsai_pairs``: ``"all"``
    (every pose pair) or ``"opencv"`` (the pairs OpenCV's Tsai keeps, so that the tsai row
    is ``cv2.calibrateHandEye``'s answer; ``calibration.OPENCV_TSAI_PAIR_ANGLES``).
    ``bootstrap`` >= 20 resamples of the kept robot poses. ``gate``: the plausibility
    limits (``Gate``; None skips the gate, for studies of the solvers only).
    ``observations`` (per sample ``(object_points, image_points)`` or None; see
    ``measure``), with ``K``, ``dist`` and ``image_size``, add the reprojection check.
    ``sources``: how the poses were given, ``{"robot": "q" | "matrix", "target": "q" |
    "matrix" | "image"}`` (default: quaternions for both), so that the gate's hints try
    only the mistakes that can have happened.
    ``refine``: ``"pixels"`` (default) refines the recommended solver's result on every
    detected corner's reprojection error where ``observations`` are given
    (``recorded.pixels``: a consensus step in pixels, the covariance's intervals, a
    bootstrap over samples and leave-one-out errors; ``refine_intrinsics`` also refines
    fx fy cx cy k1 k2 p1 p2 k3); ``"pose"`` keeps the pose-space result and its bootstrap.
    Without observations (target poses given, not detected) the result is the pose
    space's either way (``Calibration.refinement`` says which).

    Raises a ``CalibrationError`` for fewer than ``min_samples`` distinct poses, poses
    that do not rotate about two axes, when no solver gives a valid answer or the
    consensus step would drop more than ``gate.max_dropped`` of the samples; and
    ``ImplausibleCalibration`` (a ``CalibrationError``) when the gate refuses the result.
    """
    T_R_E = np.asarray(T_R_E, np.float64)
    T_C_M = np.asarray(T_C_M, np.float64)
    if setup not in ("eye_to_hand", "eye_in_hand"):
        raise ValueError(f"setup: eye_to_hand or eye_in_hand, got {setup!r}")
    if method is not None and method not in HAND_EYE_METHODS:
        raise ValueError(f"method: one of {HAND_EYE_METHODS}, got {method!r}")
    if refine not in ("pixels", "pose"):
        raise ValueError(f"refine: pixels or pose, got {refine!r}")
    if tsai_pairs not in TSAI_PAIRS:
        raise ValueError(f"tsai_pairs: one of {tuple(TSAI_PAIRS)}, got {tsai_pairs!r}")
    for name, arr in (("T_R_E", T_R_E), ("T_C_M", T_C_M)):
        if arr.ndim != 3 or arr.shape[1:] != (4, 4) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: a finite (K, 4, 4) array, got shape {arr.shape}")
    if T_R_E.shape != T_C_M.shape:
        raise ValueError(
            f"T_R_E and T_C_M: one target pose per robot pose, got {T_R_E.shape} and {T_C_M.shape}"
        )
    for name, v in (("consensus_k", consensus_k), ("floor_t_m", floor_t_m),
                    ("floor_r_rad", floor_r_rad)):  # fmt: skip
        check_real(name, v, positive=True)
    check_int("bootstrap", bootstrap, minimum=20)
    check_int("seed", seed, minimum=0)
    check_int("min_samples", min_samples, minimum=3)
    if gate is not None and not isinstance(gate, Gate):
        raise ValueError(f"gate: a Gate or None, got {gate!r}")
    sources = {"robot": "q", "target": "q", **(sources or {})}
    if observations is not None:
        observations = list(observations)
        if len(observations) != len(T_R_E) or K is None:
            raise ValueError("observations: one per sample, with K (and dist) given")
        K = np.asarray(K, np.float64)
        dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    N = len(T_R_E)
    names = [str(i) for i in range(N)] if names is None else [str(n) for n in names]
    if len(names) != N:
        raise ValueError(f"names: one per sample ({N}), got {len(names)}")

    keep, dropped, group = duplicates(T_R_E, T_C_M, names)
    distinct = keep.copy()  # the samples after duplicates, before the consensus step
    n_poses = int(group.max()) + 1 if keep.any() else 0
    if n_poses < min_samples:
        raise CalibrationError(
            f"{n_poses} distinct robot poses with the target found; hand-eye calibration "
            f"needs at least {min_samples} (better 10-20)"
        )
    spread = rotation_spread(T_R_E[keep])
    if spread < np.deg2rad(2.0):
        raise CalibrationError(
            f"the robot poses rotate about one axis only (second rotation spread "
            f"{np.degrees(spread):.2f} deg < 2 deg); record poses turned about two "
            "different axes, by 15-30 deg"
        )
    meas = T_C_M if setup == "eye_to_hand" else np.linalg.inv(T_C_M)
    ahead = None  # the pixel refinement compiles in the background while pose space runs
    if refine == "pixels" and observations is not None:
        idx = np.flatnonzero(distinct)
        ahead = compile_recording_pixels(
            T_R_E[idx], [observations[i] for i in idx], setup=setup,
            intrinsics=refine_intrinsics, bootstrap=bootstrap,
        )  # fmt: skip
    try:
        return _calibrate(
            T_R_E, T_C_M, meas, setup, names, method, tsai_pairs, gate, sources, keep, dropped,
            group, distinct, observations, K, dist, image_size, refine, refine_intrinsics,
            bootstrap, seed, consensus_k, floor_t_m, floor_r_rad, min_samples, ahead,
        )  # fmt: skip
    finally:
        if ahead is not None:
            ahead.join()


def _calibrate(T_R_E, T_C_M, meas, setup, names, method, tsai_pairs, gate, sources, keep,
               dropped, group, distinct, observations, K, dist, image_size, refine,
               refine_intrinsics, bootstrap, seed, consensus_k, floor_t_m, floor_r_rad,
               min_samples, ahead):  # fmt: skip
    """``calibrate_recording`` after its checks: the solvers, the consensus step, the
    bootstrap, the gate and the pixel refinement (``ahead``: its compile, joined first)."""

    def fixed_moving(T_X, T_Y):
        """The solver's (X, Y) of T_meas = X T_R_E Y as (T_R_C, T_E_M) for eye-to-hand,
        (T_E_C, T_R_M) for eye-in-hand (the measurements were inverted)."""
        if setup == "eye_to_hand":
            return np.linalg.inv(T_X), T_Y
        return T_Y, np.linalg.inv(T_X)

    def run_all(keep):
        out = {}
        every = [np.asarray(v) for v in solve_all(T_R_E[keep], meas[keep], tsai_pairs)]
        for i, m in enumerate(HAND_EYE_METHODS):
            T_X, T_Y, ok, T_Xr, T_Yr, okr = (v[i] for v in every)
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
    n_given = int(keep.sum())
    res_all = run_all(keep)
    best = method or _recommend(res_all)
    if not np.isfinite(res_all[best]["cost"]):
        raise CalibrationError(
            "no solver gave a valid answer on these samples (each flags data it cannot "
            "trust: poses that barely turn, or that contradict each other; check that the "
            "samples share one unit and one convention)"
        )
    n_consensus = 0
    while True:
        if n_consensus == 0:  # every sample: the solve above
            T_Xr, T_Yr, okr = (res_all[best][k] for k in ("T_Xr", "T_Yr", "valid_refined"))
        else:
            *_, T_Xr, T_Yr, okr = (
                np.asarray(v) for v in solve(T_R_E[keep], meas[keep], best, tsai_pairs)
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
        n_consensus += 1
    # Bootstrap over the kept robot poses (one draw per pose group), one batched solve.
    kept = np.flatnonzero(keep)
    groups = [kept[group[kept] == g] for g in np.unique(group[kept])]
    rng = np.random.default_rng(seed)
    gidx = rng.integers(0, len(groups), (bootstrap, len(groups)))
    if all(len(g) == 1 for g in groups):  # every pose once: plain resampling of samples
        idx = np.array([g[0] for g in groups])[gidx]
    else:  # a random one of each drawn pose's samples
        pick = rng.random(gidx.shape)
        idx = np.array(
            [
                [groups[g][int(p * len(groups[g]))] for g, p in zip(row, prow)]
                for row, prow in zip(gidx, pick)
            ]
        )
    A, B = jnp.asarray(T_R_E[idx]), jnp.asarray(meas[idx])
    # Batched: the solvers broadcast over the resamples.
    *_, T_Xb, T_Yb, okb = (np.asarray(v) for v in solve(A, B, best, tsai_pairs))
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
    if len(groups) < len(kept):
        intervals["poses"] = len(groups)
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
    cal = Calibration(
        setup, best, T_fix, T_mov, methods, dt, dr, [names[i] for i in kept], dropped, intervals
    )
    if gate is not None:  # ---- the plausibility gate (``recorded.gate``)
        pred = obs = None
        if observations is not None and image_size is not None:
            pred = T_Xr @ T_R_E[kept] @ T_Yr
            if setup == "eye_in_hand":
                pred = np.linalg.inv(pred)
            obs = [observations[i] for i in kept]
        p, problems = plausibility(
            gate, T_C_M[kept], dt, dr, n_consensus, n_given, pred, obs, K, dist, image_size
        )
        cal.plausibility = p
        if problems:
            hints = mistake_hints(
                T_R_E[distinct], T_C_M[distinct], setup, sources, p["limit_t_m"], gate.r_rad
            )
            p["hints"] = hints
            raise ImplausibleCalibration(refusal(problems, hints), cal, hints)
    if refine == "pixels" and observations is not None:
        if ahead is not None:
            ahead.join()
        _refine_in_pixels(
            cal, T_R_E, T_C_M, meas, observations, K, dist, distinct, names, n_consensus,
            refine_intrinsics=refine_intrinsics, bootstrap=bootstrap, seed=seed,
            consensus_k=consensus_k, min_samples=min_samples, image_size=image_size,
            max_dropped=gate.max_dropped if gate is not None else Gate().max_dropped,
        )  # fmt: skip
    return cal


def _refine_in_pixels(cal, T_R_E, T_C_M, meas, observations, K, dist, distinct, names,
                      n_consensus, **kw):  # fmt: skip
    """Replace ``cal``'s result by the pixel refinement of the distinct samples, started
    from the pose-space result (kept in ``cal.pose``); its consensus step in pixels decides
    which samples stay."""
    idx = np.flatnonzero(distinct)
    n_dup = len(cal.dropped) - n_consensus  # the duplicates' drops come first
    try:
        px, px_dropped = refine_recording_pixels(
            T_R_E[idx], T_C_M[idx], [observations[i] for i in idx], K, dist,
            setup=cal.setup, T_fixed=cal.T_fixed, T_moving=cal.T_moving,
            names=[names[i] for i in idx], intrinsics=kw.pop("refine_intrinsics"), **kw,
        )  # fmt: skip
    except PixelRefinementError as e:
        raise CalibrationError(f"pixel refinement: {e}") from None
    cal.pose = {
        "T_fixed": cal.T_fixed,
        "T_moving": cal.T_moving,
        "used": cal.used,
        "dropped": cal.dropped[n_dup:],
        "intervals": cal.intervals,
        "residual_t_m": cal.residual_t_m,
        "residual_r_rad": cal.residual_r_rad,
    }
    cal.T_fixed, cal.T_moving = px.pop("T_fixed"), px.pop("T_moving")
    cal.refinement = "pixels"
    cal.pixels = px
    cal.used = px["used"]
    cal.dropped = cal.dropped[:n_dup] + px_dropped
    cal.intervals = px["intervals"]
    keep = np.isin(np.asarray(names), cal.used)
    if cal.setup == "eye_to_hand":  # meas = T_C_R T_R_E T_E_M
        T_X, T_Y = np.linalg.inv(cal.T_fixed), cal.T_moving
    else:  # meas = inv(T_C_M) = T_M_R T_R_E T_E_C
        T_X, T_Y = np.linalg.inv(cal.T_moving), cal.T_fixed
    cal.residual_t_m, cal.residual_r_rad = residuals(T_R_E[keep], meas[keep], T_X, T_Y)


def calibrate_manifest(manifest, *, measurements=None, progress: bool = False, **kwargs):
    """``measure(manifest)`` (or the ``measurements`` it gave) then
    ``calibrate_recording`` on what it measured, with the
    reprojection check and the gate's hints set from the manifest (how its poses were
    written). Returns ``(Calibration, Measurements)``; ``kwargs`` go to
    ``calibrate_recording``. Raises ``ManifestError`` (a file or image problem) or
    ``CalibrationError`` (the data cannot be calibrated, or the gate refuses it)."""
    meas = measure(manifest, progress=progress) if measurements is None else measurements
    if not meas.names:
        what = manifest.target.get("type", "target")
        raise CalibrationError(
            f"the {what} target was found in none of the {len(manifest.samples)} images; "
            "check target.dictionary, the sizes and the intrinsics"
        )
    images = any(o is not None for o in meas.observations)
    cal = calibrate_recording(
        meas.T_R_E,
        meas.T_C_M,
        setup=manifest.setup,
        names=meas.names,
        observations=meas.observations if images else None,
        K=manifest.K,
        dist=manifest.dist,
        image_size=meas.image_size,
        sources={
            "robot": manifest.robot_form,
            "target": "image" if images else manifest.target_form,
        },
        **kwargs,
    )
    return cal, meas
