"""``plan_poses``: which tool poses to visit for a hand-eye calibration, chosen by the
covariance they predict for the camera pose.

    import jax, squeeze_jax as sj
    cell = sj.load_cell("gen3_lite")
    plan = sj.plan_poses(cell, 12, key=jax.random.PRNGKey(0))
    plan.T_R_E        # (12, 4, 4) tool poses in visiting order, metres
    plan.q            # (12, 6) their joint configurations (IK), radians
    plan.half_width_95  # per-axis 95 % error bar of the camera pose (m, m, m, rad, rad, rad)

Steps (each batched over the candidates and jitted; ``planning.candidates``,
``planning.information``, ``planning.greedy``, ``planning.order``):

1. ``n_candidates`` pose6 drawn in the cell's data box, solved by IK from home, kept when
   reachable, collision-free (with ``clearance_m``), the gripper in view and the target
   visible and facing the camera;
2. for each, the pixel refinement's 12x12 information block (target points with corner
   noise ``sigma_px`` per coordinate, times the ``error_model``'s relative weight where
   one is given: a distilled surrogate's predicted error at that pose);
3. greedy next-best-view with exchange passes on the camera block of the covariance
   (``criterion``: ``"logdet"`` or ``"trace"``);
4. a visiting order that keeps the joint-space path short.

The predicted error bar is that of the pixel refinement (``calibration.pixels``) with
exact robot poses and Gaussian corners of ``sigma_px``: the 6x6 covariance of the camera
pose (position in R, m; orientation as the rotation vector in the camera frame, rad, the
refinement's own parameters), its per-axis 95 % half-widths, the rms and mean position
error it implies and its 95 % ellipsoid.

Bad input is a ``PlanError`` (a ``ValueError``) naming the cause: too few poses for a
calibration, more poses than the valid candidates allow (with the count each check
removed), a camera that sees the target from too little of the box.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.planning import candidates as C
from squeeze_jax.calibration.planning import greedy, information, order
from squeeze_jax.calibration.planning.error_model import surrogate_error_model
from squeeze_jax.calibration.planning.prediction import (
    camera_cov64,
    default_target,
    error_bar,
    predict_error,
)
from squeeze_jax.core.checks import check_int, check_real
from squeeze_jax.core.jit import LOOP_EMITTERS, top_level
from squeeze_jax.robot.sampling import PoseRanges, check_ranges

__all__ = [
    "MIN_POSES",
    "MIN_VISIBLE_FRACTION",
    "Plan",
    "PlanError",
    "default_target",
    "draw_candidates",
    "error_bar",
    "plan_poses",
    "predict_error",
    "surrogate_error_model",
]

MIN_POSES = 3  # AX=XB needs two motions with distinct rotation axes
# Below this share of the reachable, collision-free candidates with the target visible,
# the camera sees too little of the box for a plan to be a choice (the error says so).
MIN_VISIBLE_FRACTION = 0.02


class PlanError(ValueError):
    """A plan that cannot be made; the message names the cause."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """A calibration plan: n tool poses in visiting order and the error bar they predict.

    Arrays are numpy float64; positions in metres, angles in radians. ``cov`` is the
    camera pose's 6x6 covariance (position in R, then the rotation vector in the camera
    frame); ``half_width_95`` its per-axis 95 % half-widths; ``position_rms_m`` =
    sqrt(trace of its position block) and ``position_mean_m`` the mean position error
    (E|e|, by 200 000 draws from ``cov``); ``ellipsoid_95_m`` the semi-axes of the
    position's 95 % ellipsoid, largest first.
    """

    cell: str
    T_R_E: np.ndarray  # (n, 4, 4)
    q: np.ndarray  # (n, n_joints)
    pose6: np.ndarray  # (n, 6) the candidates as drawn (IK reaches them to 0.1 mm, 0.05°)
    joint_names: tuple[str, ...]
    cov: np.ndarray  # (6, 6)
    sd: np.ndarray  # (6,)
    half_width_95: np.ndarray  # (6,)
    position_rms_m: float
    position_mean_m: float
    rotation_rms_rad: float
    ellipsoid_95_m: np.ndarray  # (3,)
    path_length_rad: float  # joint-space path from home, sum of each move's largest change
    criterion: str
    sigma_px: float
    score: float  # the criterion of the plan
    greedy_score: np.ndarray  # (n,) the criterion after each greedy step
    candidates: dict  # counts: drawn, reachable, collision_free, in_view, target_visible, valid
    settings: dict = dataclasses.field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(len(self.T_R_E))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the poses in order and the predicted error bar (SI units)."""
        from scipy.spatial.transform import Rotation

        poses = []
        for i in range(self.n):
            T = self.T_R_E[i]
            poses.append(
                {
                    "index": i,
                    "position_m": [float(v) for v in T[:3, 3]],
                    "quaternion_xyzw": [
                        float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat()
                    ],
                    "pose6": [float(v) for v in self.pose6[i]],
                    "T_R_E": [[float(v) for v in row] for row in T],
                    "joints_rad": [float(v) for v in self.q[i]],
                }
            )
        return {
            "cell": self.cell,
            "n_poses": self.n,
            "joint_names": list(self.joint_names),
            "poses": poses,
            "predicted": {
                "model": (
                    f"pixel refinement, exact robot poses, Gaussian corners of {self.sigma_px:g} "
                    "px per coordinate"
                ),
                "cov": [[float(v) for v in row] for row in self.cov],
                "sd": [float(v) for v in self.sd],
                "half_width_95": [float(v) for v in self.half_width_95],
                "position_rms_m": self.position_rms_m,
                "position_mean_m": self.position_mean_m,
                "rotation_rms_rad": self.rotation_rms_rad,
                "ellipsoid_95_m": [float(v) for v in self.ellipsoid_95_m],
                "parameters": ["t_x", "t_y", "t_z", "w_x", "w_y", "w_z"],
            },
            "path_length_rad": self.path_length_rad,
            "criterion": self.criterion,
            "score": self.score,
            "candidates": dict(self.candidates),
            "settings": dict(self.settings),
        }


def _cell_and_ranges(cell, ranges):
    from squeeze_jax.robot.cell import Cell, load_cell
    from squeeze_jax.robot.scene import Scene

    if isinstance(cell, (str, Path)):
        cell = load_cell(cell)
    if isinstance(cell, Cell):
        return cell.name, cell.scene, (ranges if ranges is not None else cell.data_ranges)
    if isinstance(cell, Scene):
        if ranges is None:
            raise PlanError(
                "ranges: a Scene has no data box; give ranges= (a PoseRanges) or a Cell"
            )
        return "scene", cell, ranges
    raise PlanError(f"cell: a Cell, a cell file or a Scene, got {type(cell).__name__}")


def _check_ranges(ranges) -> PoseRanges:
    try:
        return check_ranges(ranges)
    except ValueError as e:
        raise PlanError(str(e)) from None


def _candidates_program(
    scene,
    key,
    T_E_A,
    points_A,
    error_fn,
    *,
    n,
    ranges,
    ik_iters,
    clearance_m,
    margin_px,
    max_view_cos,
    min_side_px,
):
    cand = C.draw_candidates_unchecked(
        scene,
        key,
        n,
        ranges,
        T_E_A,
        points_A,
        ik_iters=ik_iters,
        clearance_m=clearance_m,
        margin_px=margin_px,
        max_view_cos=max_view_cos,
        min_side_px=min_side_px,
    )
    if error_fn is None:
        scale = jnp.ones(n, T_E_A.dtype)
    elif getattr(error_fn, "uses_camera", False):  # a surrogate: it reads T_C_E
        scale = error_fn(cand.T_R_E, cand.q, scene.T_C_R)
    else:
        scale = error_fn(cand.T_R_E, cand.q)
    A = information.image_information_unchecked(
        scene.T_R_C, scene.K, cand.T_R_E, T_E_A, points_A, jnp.ones(n, T_E_A.dtype)
    )
    return cand, A, scale


_PROGRAMS: dict = {}


def _compiled(name, fun, static):
    if name not in _PROGRAMS:
        _PROGRAMS[name] = top_level(fun, LOOP_EMITTERS, static_argnames=static)
    return _PROGRAMS[name]


def _run_candidates(
    scene,
    key,
    T_E_A,
    points_A,
    error_fn,
    *,
    n_candidates,
    ranges,
    ik_iters,
    clearance_m,
    margin_px,
    max_view_angle,
    min_side_px,
):
    """The compiled candidates program (one per shape, settings and error function):
    ``(Candidates, A (S, 12, 12), scale (S,))``, the candidates as numpy."""
    prog = _compiled("candidates", _candidates_program, ("error_fn", *_STATICS))
    dtype = scene.q_low.dtype
    cand, A, scale = prog(
        scene,
        key,
        jnp.asarray(T_E_A, dtype),
        jnp.asarray(points_A, dtype),
        error_fn=error_fn,
        n=n_candidates,
        ranges=ranges,
        ik_iters=ik_iters,
        clearance_m=clearance_m,
        margin_px=margin_px,
        max_view_cos=math.cos(max_view_angle),
        min_side_px=min_side_px,
    )
    return jax.tree_util.tree_map(np.asarray, cand), A, scale


_STATICS = ("n", "ranges", "ik_iters", "clearance_m", "margin_px", "max_view_cos", "min_side_px")


def draw_candidates(
    scene,
    key,
    n_candidates: int,
    ranges,
    *,
    target=None,
    max_view_angle: float = math.radians(60.0),
    min_side_px: float = 20.0,
    clearance_m: float = 0.0,
    margin_px: float = 10.0,
    ik_iters: int = 30,
):
    """The candidates ``plan_poses`` chooses from (``planning.candidates.Candidates``, numpy
    arrays), with its defaults: what a random set of valid poses is drawn from too."""
    T_E_A, points_A = default_target(scene) if target is None else target
    cand, _, _ = _run_candidates(
        scene,
        key,
        T_E_A,
        points_A,
        None,
        n_candidates=check_int("n_candidates", n_candidates, minimum=1),
        ranges=_check_ranges(ranges),
        ik_iters=ik_iters,
        clearance_m=clearance_m,
        margin_px=margin_px,
        max_view_angle=max_view_angle,
        min_side_px=min_side_px,
    )
    return jax.tree_util.tree_map(np.asarray, cand)


def plan_poses(
    cell,
    n: int,
    *,
    key,
    n_candidates: int = 2048,
    sigma_px: float = 0.5,
    criterion: str = "logdet",
    ranges: PoseRanges | None = None,
    error_model=None,
    target: tuple | None = None,
    max_view_angle: float = math.radians(60.0),
    min_side_px: float = 20.0,
    clearance_m: float = 0.0,
    margin_px: float = 10.0,
    ik_iters: int = 30,
    rounds: int = 2,
    prior_sd: tuple[float, float] = (1.0, 1.0),
) -> Plan:
    """Plan ``n`` tool poses for a calibration of ``cell``; see the module docstring.

    ``cell``: a ``Cell``, a cell file (or a shipped cell's name) or a ``Scene`` with
    ``ranges``. ``ranges``: the box candidates are drawn in (default the cell's data box).
    ``error_model``: None (every pose alike), a distilled surrogate's folder, or a jittable
    ``f(T_R_E (S, 4, 4), q (S, n)) -> (S,)`` relative error (1 = ``sigma_px``); a pose's
    information is divided by its square. ``target``: ``(T_E_A (4, 4), points_A (N, 3))``
    for a target other than the cell's marker (a board: its corners, z out of its face).
    ``max_view_angle`` (rad): how far the target's face may turn from the camera;
    ``min_side_px``: the least projected length between its first two points.
    ``clearance_m``: the least distance between the arm's collision capsules (and to the
    table). ``rounds``: exchange passes after the greedy. ``prior_sd``: (m, rad) of the
    weak prior that keeps the first steps invertible.
    """
    name, scene, ranges = _cell_and_ranges(cell, ranges)
    ranges = _check_ranges(ranges)
    n = check_int("n", n, minimum=1)
    if n < MIN_POSES:
        raise PlanError(
            f"n: a calibration needs at least {MIN_POSES} poses (two motions with distinct "
            f"rotation axes), got {n}"
        )
    n_candidates = check_int("n_candidates", n_candidates, minimum=1)
    sigma_px = check_real("sigma_px", sigma_px, positive=True)
    if criterion not in greedy.CRITERIA:
        raise PlanError(f"criterion: one of {greedy.CRITERIA}, got {criterion!r}")
    max_view_angle = check_real("max_view_angle", max_view_angle, positive=True)
    if max_view_angle > math.pi / 2:
        raise PlanError(
            f"max_view_angle: {max_view_angle:.4g} rad is beyond 90° (the target's back); "
            "angles are radians"
        )
    min_side_px = check_real("min_side_px", min_side_px)
    clearance_m = check_real("clearance_m", clearance_m)
    margin_px = check_real("margin_px", margin_px)
    ik_iters = check_int("ik_iters", ik_iters, minimum=1)
    rounds = check_int("rounds", rounds, minimum=0)
    sd_m, sd_rad = (check_real(f"prior_sd[{i}]", v, positive=True) for i, v in enumerate(prior_sd))
    if target is None:
        T_E_A, points_A = default_target(scene)
    else:
        try:
            T_E_A, points_A = (np.asarray(x, float) for x in target)
        except (TypeError, ValueError) as e:
            raise PlanError("target: a pair (T_E_A (4, 4), points_A (N, 3))") from e
        if (
            T_E_A.shape != (4, 4)
            or points_A.ndim != 2
            or points_A.shape[1] != 3
            or len(points_A) < 3
        ):
            raise PlanError(
                f"target: T_E_A (4, 4) and at least 3 points (N, 3), got {T_E_A.shape} and "
                f"{points_A.shape}"
            )
    surrogate = None
    if isinstance(error_model, (str, Path)):
        surrogate = str(error_model)
        error_model = surrogate_error_model(error_model)
    if error_model is not None and not callable(error_model):
        raise PlanError("error_model: None, a surrogate folder or a function f(T_R_E, q) -> (S,)")

    cand, A, scale = _run_candidates(
        scene,
        key,
        T_E_A,
        points_A,
        error_model,
        n_candidates=n_candidates,
        ranges=ranges,
        ik_iters=ik_iters,
        clearance_m=clearance_m,
        margin_px=margin_px,
        max_view_angle=max_view_angle,
        min_side_px=min_side_px,
    )
    counts = _counts(cand)
    valid = np.asarray(cand.valid)
    _check_enough(name, n, counts)

    scale = np.asarray(scale, float)
    if error_model is not None:
        good = valid & np.isfinite(scale) & (scale > 0)
        if good.sum() < n:
            raise PlanError(
                f"error_model: only {int(good.sum())} of the {counts['valid']} valid candidates "
                f"have a finite, positive predicted error (need {n})"
            )
        valid = good
        scale = np.where(good, scale / np.median(scale[good]), 1.0)
    dtype = scene.q_low.dtype
    weight = 1.0 / (sigma_px * scale) ** 2
    A_w = jnp.asarray(np.asarray(A, float) * weight[:, None, None], dtype)
    H0 = information.prior_information(sd_m, sd_rad, dtype)
    select = _compiled("select", greedy.select_unchecked, ("n", "criterion", "rounds"))
    sel = select(A_w, jnp.asarray(valid), H0, n=n, criterion=criterion, rounds=rounds)
    index = np.asarray(sel.index)

    # The predicted covariance in float64 from the chosen blocks.
    H = np.asarray(H0, float) + np.sum(np.asarray(A, float)[index] * weight[index, None, None], 0)
    cov = camera_cov64(H)
    if not np.all(np.isfinite(cov)) or np.min(np.linalg.eigvalsh(cov)) <= 0:
        raise PlanError(
            "the candidates do not determine the camera (a degenerate set of poses: the box "
            "allows rotations about one axis only?); widen the box's rotations"
        )
    q_sel = np.asarray(cand.q, float)[index]
    visit = order.visiting_order(q_sel, np.asarray(scene.q_home, float))
    index = index[visit]
    q_sel = q_sel[visit]
    bar = error_bar(cov)
    settings = {
        "n_candidates": n_candidates,
        "ranges": {"low": list(ranges.low), "high": list(ranges.high)},
        "max_view_angle_rad": max_view_angle,
        "min_side_px": min_side_px,
        "clearance_m": clearance_m,
        "margin_px": margin_px,
        "ik_iters": ik_iters,
        "rounds": rounds,
        "prior_sd": [sd_m, sd_rad],
        "error_model": surrogate
        if surrogate is not None
        else (None if error_model is None else "function"),
        "target_points": int(len(points_A)),
    }
    return Plan(
        cell=name,
        T_R_E=np.asarray(cand.T_R_E, float)[index],
        q=q_sel,
        pose6=np.asarray(cand.pose6, float)[index],
        joint_names=tuple(scene.joint_names),
        **bar,
        path_length_rad=order.path_length(q_sel, np.asarray(scene.q_home, float)),
        criterion=criterion,
        sigma_px=sigma_px,
        score=float(sel.score),
        greedy_score=np.asarray(sel.greedy_score, float),
        candidates=counts,
        settings=settings,
    )


def _counts(cand) -> dict:
    reach = np.asarray(cand.reachable)
    free = reach & np.asarray(cand.collision_free)
    view = free & np.asarray(cand.in_view)
    seen = view & np.asarray(cand.target_visible)
    return {
        "drawn": int(len(reach)),
        "reachable": int(reach.sum()),
        "collision_free": int(free.sum()),
        "in_view": int(view.sum()),
        "target_visible": int(seen.sum()),
        "valid": int(np.asarray(cand.valid).sum()),
    }


def _check_enough(name: str, n: int, c: dict) -> None:
    """The clear errors: a camera that sees too little of the box, or too few candidates."""
    funnel = (
        f"of {c['drawn']} candidates drawn in the box, {c['reachable']} are reachable, "
        f"{c['collision_free']} of those collision-free, {c['in_view']} with the gripper in "
        f"view and {c['target_visible']} with the target visible and facing the camera"
    )
    if c["collision_free"] > 0 and c["target_visible"] < MIN_VISIBLE_FRACTION * c["collision_free"]:
        raise PlanError(
            f"{name}: the camera sees too little of the box: {funnel} "
            f"({100 * c['target_visible'] / c['collision_free']:.1f} % of the reachable, "
            "collision-free poses; move the camera, or the data box, ranges.data, toward "
            "where it looks)"
        )
    if c["valid"] < n:
        worst = min(
            (
                ("reachable", c["reachable"] / max(c["drawn"], 1)),
                ("collision-free", c["collision_free"] / max(c["reachable"], 1)),
                ("in view", c["in_view"] / max(c["collision_free"], 1)),
                ("target visible", c["target_visible"] / max(c["in_view"], 1)),
            ),
            key=lambda kv: kv[1],
        )
        raise PlanError(
            f"{name}: {n} poses asked but only {c['valid']} candidates are valid: {funnel}. "
            f"Most were lost at '{worst[0]}' ({100 * worst[1]:.0f} % kept). Ask for at most "
            f"{c['valid']} poses, draw more candidates (n_candidates) or widen the box"
        )
