"""RGB-D pose refinement: register the gripper's model points against the depth image.

The DenseFusion analogue of the image pipeline: a pose ``T_C_E_init`` from an RGB
estimator (e.g. a keypoint network) is refined by registering the gripper's model points
``points_E`` to the depth pixels that the initial pose says belong to the gripper. The
registration itself is small_gicp's (``small_gicp.align``); this module selects and cleans
the depth points and checks the result:

1. Pixels: the convex hull of the model projected with the initial pose, dilated by
   ``margin_px``; of these, the depths within ``depth_gate_m`` of the initial model's depth
   range (this drops the background seen through and around the gripper).
2. Noise: the per-pixel depth noise is estimated from those pixels (robust scale of the
   second differences along image rows) unless ``depth_sigma_m`` is given. It picks the
   ``Regime`` (``REGIMES``): how much to smooth, which registration, and which degrees of
   freedom the depth may correct.
3. Pre-filter: an optional median filter, then a Gaussian smoothing restricted to the gated
   pixels (normalised convolution), so that no background depth leaks in.
4. Back-projection with ``K``; a gate on the distance to the initial model
   (``model_gate_m``), whose camera-facing points (``normals_E``) are the registered model.
5. small_gicp registration, staged over coarse-to-fine maximum correspondence distances.
   Above 6 cm of per-pixel noise (the paper's 0.1 m) only the model centroid's shift along
   its viewing ray is kept: the depth pins the distance down, but at that noise a 6-DoF
   registration does not improve an RGB estimate's orientation (it made the P90 worse).
6. Checks: enough points, convergence, a finite rigid result, a correction within
   ``max_correction_m`` / ``max_correction_rad``.

Measured on 100 rendered poses (``sample_initial`` keys 77000 + i; PAPER_RANGES) from an
initial error of 1-2 cm along the viewing ray, 3 mm laterally and 3-6 deg, median / P90:

=============  ============================  ==============================  ===========
depth sigma    ADD (mm) before -> after      rotation (deg) before -> after  ms / call
=============  ============================  ==============================  ===========
0              15.6 / 19.7 -> 0.62 / 1.96    4.75 / 5.68 -> 0.04 / 0.16      19 / 25
0.01 m         15.6 / 19.7 -> 1.23 / 2.35    4.75 / 5.68 -> 0.77 / 1.67      25 / 33
0.05 m         15.6 / 19.7 -> 3.23 / 5.37    4.75 / 5.68 -> 2.67 / 4.67      26 / 37
0.1 m (paper)  15.6 / 19.7 -> 5.15 / 7.97    unchanged (along the ray only)  13 / 19
=============  ============================  ==============================  ===========

At 0.1 m the centroid's error along the viewing ray drops from 14.7 / 18.8 mm to
1.3 / 2.7 mm; what is left of the ADD is the RGB estimate's orientation and lateral error.

Host code (numpy, OpenCV, small_gicp), not jittable; single-threaded and deterministic.
Nothing here reads a true pose.

Frames: C camera (OpenCV: x right, y down, z forward), E the end-effector.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np
import small_gicp

from squeeze_jax.core.checks import transform_p

__all__ = [
    "METHODS",
    "REGIMES",
    "Refinement",
    "Regime",
    "estimate_depth_sigma",
    "refine",
    "regime_for",
]

METHODS = ("ICP", "PLANE_ICP", "GICP")
DIRECTIONS = ("depth_to_model", "model_to_depth")
DOFS = ("6", "ray")
_FAR = np.float32(1e6)  # stands in for missing / gated-out depth inside the crop


class Regime(NamedTuple):
    """Registration settings for depth noise up to ``max_sigma_m`` (per pixel, metres)."""

    max_sigma_m: float
    method: str  # small_gicp registration type
    direction: str  # "depth_to_model": depth points registered onto the model; or reverse
    dof: str  # "6": the full pose; "ray": the centroid's shift along the viewing ray only
    smooth_px: float  # Gaussian smoothing of the gated depth (pixels); 0: none
    stages_m: tuple[float, ...]  # coarse-to-fine maximum correspondence distances


# Chosen on rendered frames (own seeds, 100 poses per noise level; see the module doc).
REGIMES = (
    Regime(0.001, "GICP", "depth_to_model", "6", 0.0, (0.02, 0.01, 0.005)),
    Regime(0.015, "GICP", "depth_to_model", "6", 1.0, (0.02, 0.01, 0.005)),
    Regime(0.06, "ICP", "depth_to_model", "6", 3.0, (0.02, 0.01, 0.005)),
    Regime(math.inf, "ICP", "model_to_depth", "ray", 8.0, (0.05, 0.02, 0.01)),
)


class Refinement(NamedTuple):
    """Result of ``refine``. ``valid`` False comes with a ``reason``; ``T_C_E`` is then
    the initial pose, unchanged."""

    T_C_E: np.ndarray  # (4, 4) refined end-effector pose in the camera (initial if invalid)
    valid: bool
    reason: str  # "" if valid
    n_points: int  # depth points that entered the registration
    fitness: float  # fraction of them within the last stage's distance of the model surface
    rmse_m: float  # rms distance of those inliers to the model surface (m); NaN if none
    delta_t_m: float  # how far the correction moves the model's centroid (m)
    delta_r_rad: float  # angle of the correction's rotation (rad)
    depth_sigma_m: float  # per-pixel depth noise used to pick the regime (m); NaN if none
    dof: str  # "6" or "ray" (see Regime); "" if no registration ran


# --------------------------------------------------------------------------- checks


def _numeric(name, x, shape_ok, want):
    """A finite real array as float64, or a ValueError naming ``name``."""
    a = np.asarray(x)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name}: expected a real array {want}, got dtype {a.dtype}")
    if not shape_ok(a.shape):
        raise ValueError(f"{name}: expected {want}, got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _check_inputs(depth, K, T_C_E_init, points_E, normals_E):
    d = np.asarray(depth)
    if d.ndim != 2 or min(d.shape) < 16:
        raise ValueError(f"depth: an (H, W) image of at least 16x16 pixels, got {d.shape}")
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth: float metres along the optical axis, got dtype {d.dtype}")
    K = _numeric("K", K, lambda s: s == (3, 3), "(3, 3) intrinsics")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise ValueError("K: intrinsics with fx, fy > 0, K[1, 0] = 0 and last row (0, 0, 1)")
    T = _numeric("T_C_E_init", T_C_E_init, lambda s: s == (4, 4), "a (4, 4) rigid transform")
    if not bool(transform_p(T, 1e-4)):
        raise ValueError("T_C_E_init: not a rigid transform (rotation block, last row 0 0 0 1)")
    P = _numeric(
        "points_E", points_E, lambda s: len(s) == 2 and s[1] == 3 and s[0] >= 4, "(N >= 4, 3)"
    )
    N = None
    if normals_E is not None:
        N = _numeric("normals_E", normals_E, lambda s: s == P.shape, f"{P.shape} like points_E")
    return d.astype(np.float32, copy=False), K, T, P, N


def _check_options(opts):
    """Validate the registration options; stages as a tuple of floats."""
    if opts["method"] not in METHODS:
        raise ValueError(f"method: one of {METHODS}, got {opts['method']!r}")
    if opts["direction"] not in DIRECTIONS:
        raise ValueError(f"direction: one of {DIRECTIONS}, got {opts['direction']!r}")
    if opts["dof"] not in DOFS:
        raise ValueError(f"dof: one of {DOFS}, got {opts['dof']!r}")
    s = _positive("smooth_px", opts["smooth_px"], allow_zero=True)
    if s > 50:
        raise ValueError(f"smooth_px: at most 50 pixels, got {s}")
    try:
        st = tuple(float(x) for x in np.atleast_1d(np.asarray(opts["stages_m"], np.float64)))
    except (TypeError, ValueError):
        st = ()
    if not st or np.ndim(opts["stages_m"]) > 1 or not all(np.isfinite(x) and x > 0 for x in st):
        raise ValueError(f"stages_m: positive finite distances (m), got {opts['stages_m']!r}")
    return dict(opts, smooth_px=s, stages_m=st)


def _positive(name, v, *, allow_zero=False):
    """A finite real scalar > 0 (>= 0 with ``allow_zero``) as float."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise ValueError(f"{name}: expected a real number, got {v!r}")
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: must be finite and {'>=' if allow_zero else '>'} 0, got {v}")
    return float(v)


# --------------------------------------------------------------------------- steps


def _to_C(T_C_E, points_E):
    return points_E @ T_C_E[:3, :3].T + T_C_E[:3, 3]


def _to_E(T_C_E, points_C):
    return (points_C - T_C_E[:3, 3]) @ T_C_E[:3, :3]


def _roi_mask(shape, uv, margin_px):
    """Pixels inside the convex hull of ``uv``, dilated by ``margin_px`` (bool (H, W))."""
    H, W = shape
    mask = np.zeros((H, W), np.uint8)
    lim = 4.0 * max(H, W)  # keep OpenCV's int coordinates sane for wild poses
    pts = np.clip(np.rint(uv), -lim, lim).astype(np.int32)
    cv2.fillConvexPoly(mask, cv2.convexHull(pts.reshape(-1, 1, 2)), 1)
    r = int(np.ceil(margin_px))
    if r > 0:
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    return mask.astype(bool)


def _gated_crop(depth, mask, z_lo, z_hi, pad):
    """The mask's bounding box grown by ``pad``: depth crop with gated-out pixels set far,
    the gate (bool), the mask, and the crop's (row, col) offset."""
    rows, cols = np.nonzero(mask)
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, depth.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, depth.shape[1])
    crop = np.ascontiguousarray(depth[r0:r1, c0:c1], np.float32)
    m = mask[r0:r1, c0:c1]
    ok = m & np.isfinite(crop) & (crop >= z_lo) & (crop <= z_hi)
    return np.where(ok, crop, _FAR), ok, m, (r0, c0)


def estimate_depth_sigma(crop, ok) -> float:
    """Per-pixel depth noise (m) from pixels ``ok`` of a depth crop: 1.4826 MAD of the
    second differences along rows (noise variance 6 sigma^2; planes cancel), NaN if fewer
    than 50 triples."""
    crop, ok = np.asarray(crop, np.float64), np.asarray(ok, bool)
    if crop.ndim != 2 or ok.shape != crop.shape:
        raise ValueError(f"ok: a bool mask of the crop's shape {crop.shape}, got {ok.shape}")
    both = ok[:, :-2] & ok[:, 1:-1] & ok[:, 2:]
    e = (crop[:, :-2] - 2.0 * crop[:, 1:-1] + crop[:, 2:])[both]
    if e.size < 50:
        return float("nan")
    return float(1.4826 * np.median(np.abs(e - np.median(e))) / np.sqrt(6.0))


def _prefilter(crop, ok, median_ksize, smooth_px):
    """Median filter, then Gaussian smoothing over the gated pixels only."""
    out = crop
    if median_ksize > 1:
        out = cv2.medianBlur(out, median_ksize)
        ok = ok & (out < _FAR)  # a median is one of its inputs: in the gate, or far
        out = np.where(ok, out, _FAR)
    if smooth_px > 0:
        w = ok.astype(np.float32)
        num = cv2.GaussianBlur(np.where(ok, out, 0.0).astype(np.float32), (0, 0), smooth_px)
        den = cv2.GaussianBlur(w, (0, 0), smooth_px)
        out = np.where(ok & (den > 0.25), num / np.maximum(den, 1e-6), _FAR)
    return out


def _backproject(K, crop, m, offset):
    """3-D points in C (M, 3) of the crop's pixels in ``m`` (pixel centres at integers)."""
    rows, cols = np.nonzero(m)
    z = crop[rows, cols].astype(np.float64)
    u = (cols + offset[1]).astype(np.float64)
    v = (rows + offset[0]).astype(np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], -1)


def _outward_normals(points_E, k_neighbors):
    """Normals of the model points by small_gicp (local PCA), turned away from the
    centroid (right for a convex-ish model such as the gripper's boxes)."""
    pc = small_gicp.PointCloud(np.ascontiguousarray(points_E, np.float64))
    small_gicp.estimate_normals(pc, small_gicp.KdTree(pc), k_neighbors)
    n = np.asarray(pc.normals())[:, :3]
    flip = np.sum(n * (points_E - points_E.mean(0)), -1) < 0
    return np.where(flip[:, None], -n, n)


def _visible(T_C_E, points_E, normals_E):
    """Model points (and normals) whose outward normal faces the camera under T_C_E."""
    vis = np.sum((normals_E @ T_C_E[:3, :3].T) * _to_C(T_C_E, points_E), -1) < 0.0
    if np.count_nonzero(vis) < 4:
        return points_E, normals_E
    return points_E[vis], normals_E[vis]


def _cloud(points, k_neighbors, method):
    """small_gicp cloud and KdTree, with the normals / covariances ``method`` needs."""
    pc = small_gicp.PointCloud(np.ascontiguousarray(points, np.float64))
    tree = small_gicp.KdTree(pc)
    if method == "GICP":
        small_gicp.estimate_normals_covariances(pc, tree, k_neighbors)
    elif method == "PLANE_ICP":
        small_gicp.estimate_normals(pc, tree, k_neighbors)
    return pc, tree


def _nearest(tree, pts):
    """Index and squared distance of each point's nearest neighbour in ``tree``."""
    idx, sq = tree.batch_nearest_neighbor_search(np.ascontiguousarray(pts, np.float64))
    return np.asarray(idx, np.int64).ravel(), np.asarray(sq, np.float64).ravel()


def _surface_distance(tree, points, normals, pts):
    """Distance of ``pts`` to the tangent plane of their nearest model point (the model
    points are ~1 cm apart, so the point-to-point distance would overstate it)."""
    idx, _ = _nearest(tree, pts)
    return np.abs(np.sum((pts - points[idx]) * normals[idx], -1))


def _register(pts_C, model_E, T0, opts, k_neighbors, max_iterations):
    """small_gicp over the stages: (T_C_E, converged: bool) or (None, reason: str)."""
    d2m = opts["direction"] == "depth_to_model"
    target, tree = _cloud(model_E if d2m else pts_C, k_neighbors, opts["method"])
    source, _ = _cloud(pts_C if d2m else model_E, k_neighbors, opts["method"])
    T = np.linalg.inv(T0) if d2m else T0.copy()
    converged = True
    for s in opts["stages_m"]:
        res = small_gicp.align(
            target,
            source,
            tree,
            init_T_target_source=T,
            registration_type=opts["method"],
            max_correspondence_distance=float(s),
            max_iterations=int(max_iterations),
        )
        T = np.asarray(res.T_target_source, np.float64)
        converged = bool(res.converged)
        if not np.all(np.isfinite(T)):
            return None, "registration returned a non-finite transform"
    T = np.linalg.inv(T) if d2m else T
    # small_gicp's rotations are orthonormal to a few 1e-6 (measured up to 3.8e-6): accept
    # float32-level rounding (our float32 tolerance, 1e-4) and project onto SO(3).
    if not bool(transform_p(T, 1e-4)):
        return None, "registration returned a non-rigid transform"
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T = T.copy()
    T[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return T, converged


def _along_ray(T_C_E, T0, points_E):
    """The initial pose moved by the refined pose's centroid shift along the viewing ray."""
    c = points_E.mean(0)
    c0 = T0[:3, :3] @ c + T0[:3, 3]
    ray = c0 / np.linalg.norm(c0)
    d = T_C_E[:3, :3] @ c + T_C_E[:3, 3] - c0
    out = T0.copy()
    out[:3, 3] += ray * (d @ ray)
    return out


def _correction(T_C_E, T0, points_E):
    """Centroid displacement (m) and rotation angle (rad) from T0 to T_C_E."""
    c = points_E.mean(0)
    dt = (T_C_E[:3, :3] - T0[:3, :3]) @ c + T_C_E[:3, 3] - T0[:3, 3]
    cos = np.clip((np.trace(T0[:3, :3].T @ T_C_E[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(dt)), float(np.arccos(cos))


def regime_for(depth_sigma_m: float) -> Regime:
    """The first of ``REGIMES`` whose ``max_sigma_m`` covers ``depth_sigma_m``."""
    for r in REGIMES:
        if depth_sigma_m <= r.max_sigma_m:
            return r
    return REGIMES[-1]


# --------------------------------------------------------------------------- refine


def refine(
    depth,
    K,
    T_C_E_init,
    points_E,
    *,
    normals_E,
    depth_sigma_m: float | None = None,
    method: str | None = None,
    direction: str | None = None,
    dof: str | None = None,
    smooth_px: float | None = None,
    stages_m=None,
    median_ksize: int = 1,
    margin_px: float = 8.0,
    depth_gate_m: float = 0.3,
    model_gate_m: float = 0.05,
    k_neighbors: int = 10,
    max_iterations: int = 30,
    min_points: int = 100,
    max_correction_m: float = 0.05,
    max_correction_rad: float = math.radians(20.0),
) -> Refinement:
    """Refine an initial gripper pose by registering its model to the depth image.

    Parameters
    ----------
    depth : (H, W) float
        Depth in metres along the optical axis of camera C (``Renderer.render(...).depth``);
        NaN / inf pixels are treated as missing.
    K : (3, 3)
        Pinhole intrinsics of C (OpenCV convention, pixel centres at integers, no
        distortion).
    T_C_E_init : (4, 4)
        Initial pose of the end-effector E in C (e.g. from an RGB keypoint estimator).
    points_E : (N, 3)
        The gripper's model points in E, metres (``scene.points_E``).
    normals_E : (N, 3) or None
        Outward normals at ``points_E`` (``scene.normals_E``): only the model points that
        face the camera under the initial pose are registered. Required; None estimates
        normals from the points (small_gicp) and turns them away from the centroid, which
        is wrong on the fingers' inner faces: at zero noise the rotation's P90 grew from
        0.16 to 9.9 deg.
    depth_sigma_m : float, optional
        The sensor's per-pixel depth noise (m); None estimates it from the frame
        (``estimate_depth_sigma``). It picks the ``Regime`` that sets the defaults of
        ``method``, ``direction``, ``dof``, ``smooth_px`` and ``stages_m``.
    method : "ICP", "PLANE_ICP" or "GICP", optional
        small_gicp's registration type.
    direction : "depth_to_model" or "model_to_depth", optional
        Which cloud is small_gicp's source (the other is the target).
    dof : "6" or "ray", optional
        Correct the full pose, or only the model centroid's distance along its viewing ray.
    smooth_px : float, optional
        Gaussian smoothing (sigma, pixels) of the gated depth; 0: none.
    stages_m : sequence of float, optional
        Maximum correspondence distances (m) of the successive registration stages.
    median_ksize : 1, 3 or 5
        Median filter of the depth crop before smoothing (1: none; it did not help).
    margin_px : float
        Dilation of the projected model's hull (pixels).
    depth_gate_m : float
        Depths farther than this from the initial model's depth range are dropped (m).
    model_gate_m : float
        Depth points farther than this from the initial model are dropped (m).
    k_neighbors : int
        Neighbours for small_gicp's normal / covariance estimation.
    max_iterations : int
        Gauss-Newton iterations per stage.
    min_points : int
        Fewer depth points than this gives ``valid=False``.
    max_correction_m, max_correction_rad : float
        A correction that moves the model's centroid farther, or rotates it more, gives
        ``valid=False``.

    Returns
    -------
    Refinement
        Invalid (with a reason, ``T_C_E`` the initial pose) for too few depth points, no
        convergence, a non-finite result or a correction beyond the bounds.

    Raises
    ------
    ValueError
        For malformed arrays or options, naming the argument.
    """
    depth, K, T0, P, Nrm = _check_inputs(depth, K, T_C_E_init, points_E, normals_E)
    if median_ksize not in (1, 3, 5):
        raise ValueError(f"median_ksize: 1, 3 or 5, got {median_ksize!r}")
    margin_px = _positive("margin_px", margin_px, allow_zero=True)
    depth_gate_m = _positive("depth_gate_m", depth_gate_m)
    model_gate_m = _positive("model_gate_m", model_gate_m)
    max_correction_m = _positive("max_correction_m", max_correction_m)
    max_correction_rad = _positive("max_correction_rad", max_correction_rad)
    for name, v, lo in (
        ("k_neighbors", k_neighbors, 5),
        ("max_iterations", max_iterations, 1),
        ("min_points", min_points, 1),
    ):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ValueError(f"{name}: an integer >= {lo}, got {v!r}")
    if depth_sigma_m is not None:
        depth_sigma_m = _positive("depth_sigma_m", depth_sigma_m, allow_zero=True)
    given = dict(method=method, direction=direction, dof=dof, smooth_px=smooth_px)
    given["stages_m"] = stages_m
    # Options given explicitly are checked now, whatever the frame holds.
    _check_options({k: (v if v is not None else REGIMES[0]._asdict()[k]) for k, v in given.items()})

    nan = float("nan")

    def invalid(reason, n=0, sigma=nan, dof_=""):
        return Refinement(T0.copy(), False, reason, int(n), 0.0, nan, 0.0, 0.0, sigma, dof_)

    p_C = _to_C(T0, P)
    if np.any(p_C[:, 2] <= 1e-6):
        return invalid("the initial pose puts model points at or behind the camera")
    uv = p_C[:, :2] / p_C[:, 2:] @ K[:2, :2].T + K[:2, 2]
    mask = _roi_mask(depth.shape, uv, margin_px)
    if not mask.any():
        return invalid(f"too few depth points on the gripper (0 < {min_points})")
    z_lo, z_hi = p_C[:, 2].min() - depth_gate_m, p_C[:, 2].max() + depth_gate_m
    smooth_max = max([r.smooth_px for r in REGIMES] + [smooth_px or 0.0])
    pad = median_ksize // 2 + int(np.ceil(3 * smooth_max))
    crop, ok, m, off = _gated_crop(depth, mask, z_lo, z_hi, pad)
    if np.count_nonzero(ok) < min_points:
        n_ok = int(np.count_nonzero(ok))
        return invalid(f"too few depth points on the gripper ({n_ok} < {min_points})", n_ok)

    sigma = estimate_depth_sigma(crop, ok) if depth_sigma_m is None else depth_sigma_m
    reg = regime_for(math.inf if np.isnan(sigma) else sigma)._asdict()  # unknown: cautious
    opts = _check_options({k: (reg[k] if v is None else v) for k, v in given.items()})

    filt = _prefilter(crop, ok, median_ksize, opts["smooth_px"])
    keep = m & (filt >= z_lo) & (filt <= z_hi)
    pts_C = _backproject(K, filt, keep, off)
    model, model_n = _visible(T0, P, _outward_normals(P, k_neighbors) if Nrm is None else Nrm)
    tree_m = small_gicp.KdTree(np.ascontiguousarray(model))
    if len(pts_C):
        pts_C = pts_C[_nearest(tree_m, _to_E(T0, pts_C))[1] <= model_gate_m**2]
    n = len(pts_C)
    if n < min_points:
        return invalid(f"too few depth points on the gripper ({n} < {min_points})", n, sigma)

    T, status = _register(pts_C, model, T0, opts, k_neighbors, max_iterations)
    if T is None:
        return invalid(status, n, sigma, opts["dof"])
    if opts["dof"] == "ray":
        T = _along_ray(T, T0, P)
    dist = _surface_distance(tree_m, model, model_n, _to_E(T, pts_C))
    inl = dist <= opts["stages_m"][-1]
    fitness = float(np.mean(inl))
    rmse = float(np.sqrt(np.mean(dist[inl] ** 2))) if np.any(inl) else nan
    dt, dr = _correction(T, T0, P)
    out = Refinement(T, True, "", n, fitness, rmse, dt, dr, sigma, opts["dof"])
    if not status:
        return out._replace(T_C_E=T0.copy(), valid=False, reason="registration did not converge")
    if dt > max_correction_m or dr > max_correction_rad:
        reason = (
            f"correction {dt * 100:.1f} cm / {np.degrees(dr):.1f} deg beyond the bound "
            f"{max_correction_m * 100:.1f} cm / {np.degrees(max_correction_rad):.1f} deg"
        )
        return out._replace(T_C_E=T0.copy(), valid=False, reason=reason)
    return out
