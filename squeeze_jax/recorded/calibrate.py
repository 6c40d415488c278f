"""Calibrate a real cell from a recording: every solver, consensus, bootstrap intervals,
and a plausibility gate that refuses a confidently wrong answer.

Eye-to-hand: the camera C is fixed, the target M rides on the tool E, and
``T_C_M_k = T_C_R @ T_R_E_k @ T_E_M`` (``sj.hand_eye``); the result is ``T_R_C`` (camera
in base) and ``T_E_M``. Eye-in-hand: the camera rides on the tool and the target is fixed
in the base; inverting the measurements gives the same form,
``T_M_C_k = T_M_R @ T_R_E_k @ T_E_C``, so the same solvers return ``T_E_C`` and ``T_R_M``.

``measure(manifest)`` turns a manifest into the arrays: it reads each image (a file that
cannot be read, of another size than the others, or whose target is not found is a sample
not used, with the reason) and checks the intrinsics against the images' size
(``schema.intrinsics_problem``). ``calibrate_recording`` then:

1. drops exact duplicates (a sample listed twice, whose intervals would otherwise shrink
   by sqrt(2)) and samples that share a target pose but not a robot pose (the same image
   under two poses), and groups repeated robot poses (several images at one pose are one
   pose for the bootstrap);
2. runs every ``sj.handeye.HAND_EYE_METHODS`` solver and ``sj.handeye.refine`` from each;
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
kept samples.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.calibration import handeye
from squeeze_jax.core.checks import check_int, check_real

__all__ = [
    "Calibration",
    "CalibrationError",
    "Gate",
    "ImplausibleCalibration",
    "Measurements",
    "calibrate_manifest",
    "calibrate_recording",
    "measure",
    "residuals",
    "rotation_spread",
]

ROT_SCALE_M = 0.1  # refine: 1 rad of rotation error weighs like 10 cm
DUPLICATE_TOL = 1e-9  # poses equal to this (m, and matrix entries) are the same pose
REPEAT_TOL_M, REPEAT_TOL_RAD = 1e-4, 1e-4  # robot poses this close are one pose (0.1 mm)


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

    @property
    def names(self) -> tuple[str, str]:
        return ("T_R_C", "T_E_M") if self.setup == "eye_to_hand" else ("T_E_C", "T_R_M")


@dataclasses.dataclass
class Measurements:
    """A recording as arrays: the samples whose target pose is known.

    ``observations[k]``: ``(object_points (N, 3) m in M, image_points (N, 2) px)`` of
    sample k's detection, or None for a sample that gave ``camera_target``."""

    T_R_E: np.ndarray  # (K, 4, 4)
    T_C_M: np.ndarray  # (K, 4, 4)
    names: list
    failed: list  # [{"sample": name, "reason": str}]: samples not used
    observations: list
    image_size: tuple[int, int] | None  # (width, height) of the images, if any


TSAI_PAIRS = {"all": None, "opencv": handeye.OPENCV_TSAI_PAIR_ANGLES}


# --------------------------------------------------------------------------- measuring


def measure(manifest, *, progress: bool = False, check_intrinsics: bool = True) -> Measurements:
    """Read every sample of ``manifest`` (``recorded.Manifest``): the given target poses,
    or the target detected in each image (``targets.detect``).

    A sample whose image cannot be read is not used (its reason says why); so is one
    whose image size differs from ``camera.resolution`` or, without it, from the size most
    images have. The intrinsics must be plausible for that size
    (``schema.intrinsics_problem``), else ``ManifestError`` at ``camera`` with the likely
    cause (images resized after the intrinsics were measured, an order mix-up);
    ``check_intrinsics=False`` skips that check (a camera whose principal point is really
    far off centre; the plausibility gate still applies).
    """
    from collections import Counter

    from tqdm.auto import tqdm

    from squeeze_jax.core.schema import intrinsics_problem
    from squeeze_jax.recorded.manifest import ManifestError
    from squeeze_jax.recorded.targets import detect, read_image

    failed, seen = [], {}  # seen: name -> (image size, Detection)
    for s in tqdm(manifest.samples, desc="detect", unit="image", disable=not progress or None):
        if s.T_C_M is None:
            img, why = read_image(s.image)
            if img is None:
                failed.append({"sample": s.name, "reason": why})
            else:
                wh = (img.shape[1], img.shape[0])
                seen[s.name] = wh, detect(img, manifest.target, manifest.K, manifest.dist)
    size = None
    if seen:
        size = manifest.resolution or Counter(wh for wh, _ in seen.values()).most_common(1)[0][0]
        src = "camera.resolution" if manifest.resolution else "most images"
        for n, (wh, _) in list(seen.items()):
            if wh != size:
                why = f"image is {wh[0]}x{wh[1]}; {src}: {size[0]}x{size[1]}"
                failed.append({"sample": n, "reason": why})
                del seen[n]
        K = manifest.K
        why = intrinsics_problem(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *size)
        if why and check_intrinsics:
            raise ManifestError(f"{manifest.source}: camera: {why} (images: {size[0]}x{size[1]})")
    T_R_E, T_C_M, names, obs = [], [], [], []
    for s in manifest.samples:
        if s.T_C_M is not None:
            T_R_E.append(s.T_R_E), T_C_M.append(s.T_C_M), names.append(s.name), obs.append(None)
        elif s.name in seen:
            d = seen[s.name][1]
            if d.ok:
                T_R_E.append(s.T_R_E), T_C_M.append(d.T_C_M), names.append(s.name)
                obs.append((d.object_points, d.image_points))
            else:
                failed.append({"sample": s.name, "reason": d.reason})
    order = {s.name: i for i, s in enumerate(manifest.samples)}
    failed.sort(key=lambda f: order[f["sample"]])
    return Measurements(
        np.array(T_R_E).reshape(-1, 4, 4),
        np.array(T_C_M).reshape(-1, 4, 4),
        names,
        failed,
        obs,
        size,
    )


# --------------------------------------------------------------------------- solving


def _solve(T_R_E, T_C_M, method, tsai_pairs="all"):
    """The solver, then ``refine`` from its answer. Two compiled programs, not one: the
    refinement (its shape depends on K only) is then compiled once for every solver.
    ``tsai_pairs``: the pose pairs Tsai solves on (``TSAI_PAIRS``)."""
    T_R_E, T_C_M = jnp.asarray(T_R_E), jnp.asarray(T_C_M)
    pa = TSAI_PAIRS[tsai_pairs] if method == "tsai" else None
    T_C_R, T_E_M, ok = handeye.hand_eye_unchecked(T_R_E, T_C_M, method=method, pair_angles=pa)
    T_C_R2, T_E_M2, ok2 = handeye.refine_unchecked(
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


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


# --------------------------------------------------------------------------- duplicates


def _close(A, B, tol_m, tol_rad) -> np.ndarray:
    """(K, K): A[i] and B[j] within tol_m (translation) and tol_rad (rotation angle, from
    ``|R_i - R_j|_F = 2 sqrt(2) sin(angle / 2)``, exact at 0 even for float32-made
    rotations, where ``arccos`` of the trace is not)."""
    dt = np.linalg.norm(A[:, None, :3, 3] - B[None, :, :3, 3], axis=-1)
    dR = np.linalg.norm(A[:, None, :3, :3] - B[None, :, :3, :3], axis=(-2, -1))
    ang = 2 * np.arcsin(np.clip(dR / (2 * np.sqrt(2)), 0, 1))
    return (dt <= tol_m) & (ang <= tol_rad)


def duplicates(T_R_E, T_C_M, names) -> tuple[np.ndarray, list, np.ndarray]:
    """Samples that repeat others: ``(keep (K,) bool, dropped, group (K,) int)``.

    A sample whose robot and target poses both equal an earlier one's (to
    ``DUPLICATE_TOL``) is a duplicate and dropped; two samples with the same target pose
    but different robot poses (the same image listed under two poses) are both dropped.
    Robot poses within ``REPEAT_TOL_M`` / ``REPEAT_TOL_RAD`` of each other are one pose:
    the kept samples get one ``group`` per distinct robot pose, which the bootstrap
    resamples (two images at one pose are not two poses)."""
    K = len(T_R_E)
    same_robot = _close(T_R_E, T_R_E, DUPLICATE_TOL, DUPLICATE_TOL)
    same_target = _close(T_C_M, T_C_M, DUPLICATE_TOL, DUPLICATE_TOL)
    keep, dropped = np.ones(K, bool), []
    for j in range(K):
        for i in range(j):
            if not same_target[i, j]:
                continue
            if same_robot[i, j]:
                reason = f"duplicate of sample {names[i]} (same robot and target pose)"
                keep[j] = False
                dropped.append({"sample": names[j], "reason": reason})
                break
            for a, b in ((i, j), (j, i)):
                if keep[a]:
                    keep[a] = False
                    reason = (
                        f"same target pose as sample {names[b]} but another robot pose "
                        "(the same image under two poses?)"
                    )
                    dropped.append({"sample": names[a], "reason": reason})
            break
    near = _close(T_R_E, T_R_E, REPEAT_TOL_M, REPEAT_TOL_RAD)
    group = np.full(K, -1)
    g = 0
    for i in range(K):
        if keep[i] and group[i] < 0:
            members = np.flatnonzero(near[i] & keep & (group < 0))
            group[members] = g
            g += 1
    return keep, dropped, group


# --------------------------------------------------------------------------- the gate


def _scalar_first(T):
    """The poses as they would be had their quaternions been written [qw, qx, qy, qz] and
    read as [qx, qy, qz, qw]: the rotation of the quaternion (q1, q2, q3, q0)."""
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # what was read, x y z w
    out = T.copy()
    out[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return out


def _quick_fit(T_R_E, meas):
    """rms residuals (m, rad) of park + refine on every sample."""
    *_, T_Xr, T_Yr, okr = (np.asarray(v) for v in _solve(T_R_E, meas, "park"))
    if not okr:
        return math.inf, math.inf
    dt, dr = residuals(T_R_E, meas, T_Xr, T_Yr)
    return _rms(dt), _rms(dr)


def _hints(T_R_E, T_C_M, setup, sources, limit_t, limit_r) -> list[dict]:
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
    gate: Gate | None = Gate(),
    observations=None,
    K=None,
    dist=None,
    image_size=None,
    sources=None,
) -> Calibration:
    """Calibrate from ``K`` robot poses ``T_R_E`` (K, 4, 4) and target poses ``T_C_M``.

    ``method``: use this solver instead of the recommended one. ``tsai_pairs``: ``"all"``
    (every pose pair) or ``"opencv"`` (the pairs OpenCV's Tsai keeps, so that the tsai row
    is ``cv2.calibrateHandEye``'s answer; ``handeye.OPENCV_TSAI_PAIR_ANGLES``).
    ``bootstrap`` >= 20 resamples of the kept robot poses. ``gate``: the plausibility
    limits (``Gate``; None skips the gate, for studies of the solvers only).
    ``observations`` (per sample ``(object_points, image_points)`` or None; see
    ``measure``), with ``K``, ``dist`` and ``image_size``, add the reprojection check.
    ``sources``: how the poses were given, ``{"robot": "q" | "matrix", "target": "q" |
    "matrix" | "image"}`` (default: quaternions for both), so that the gate's hints try
    only the mistakes that can have happened.

    Raises a ``CalibrationError`` for fewer than ``min_samples`` distinct poses, poses
    that do not rotate about two axes, when no solver gives a valid answer or the
    consensus step would drop more than ``gate.max_dropped`` of the samples; and
    ``ImplausibleCalibration`` (a ``CalibrationError``) when the gate refuses the result.
    """
    T_R_E = np.asarray(T_R_E, np.float64)
    T_C_M = np.asarray(T_C_M, np.float64)
    if setup not in ("eye_to_hand", "eye_in_hand"):
        raise ValueError(f"setup: eye_to_hand or eye_in_hand, got {setup!r}")
    if method is not None and method not in handeye.HAND_EYE_METHODS:
        raise ValueError(f"method: one of {handeye.HAND_EYE_METHODS}, got {method!r}")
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
    n_given = int(keep.sum())
    res_all = run_all(keep)
    best = method or min(res_all, key=lambda m: res_all[m]["cost"])
    if not np.isfinite(res_all[best]["cost"]):
        raise CalibrationError(
            "no solver gave a valid answer on these samples (each flags data it cannot "
            "trust: poses that barely turn, or that contradict each other; check that the "
            "samples share one unit and one convention)"
        )
    n_consensus = 0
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
    if gate is None:
        return cal
    # ---- the plausibility gate
    dist_m = float(np.median(np.linalg.norm(T_C_M[kept, :3, 3], axis=1)))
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
    if observations is not None and image_size is not None:
        pred = T_Xr @ T_R_E[kept] @ T_Yr
        if setup == "eye_in_hand":
            pred = np.linalg.inv(pred)
        e = reprojection(pred, [observations[i] for i in kept], K, dist)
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
    cal.plausibility = p
    if problems:
        hints = _hints(T_R_E[distinct], T_C_M[distinct], setup, sources, limit_t, gate.r_rad)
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
        p["hints"] = hints
        raise ImplausibleCalibration(
            "calibration refused: " + "; ".join(problems) + ". " + advice, cal, hints
        )
    return cal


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
