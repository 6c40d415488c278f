"""Pose-estimator surrogates: pure, jittable ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

The paper's estimators are networks trained on synthetic images (DOPE, DenseFusion,
FoundationPose) and an ArUco marker pipeline. Here each family's error depends on the
end-effector pose for the same physical reasons (DESIGN §5), and never on what an agent
does:

* ``keypoint`` (DOPE-like): the 8 corners and the centroid of the gripper's box are
  projected with the intrinsics; each gets a smooth, seeded pixel bias (the network's
  systematic error, a random Fourier field over viewing direction and distance) plus noise
  that grows when the keypoint is hidden by the gripper itself or by an arm link (ray tests
  against the arm's capsules); then a real PnP solve (``solvers.pnp``).
* ``depth`` (DenseFusion-like): the visible model points are measured along their camera
  rays with depth noise whose bias grows with incidence angle and distance, then
  registered to the model (``solvers.register``); the network's regression bias is a
  smooth seeded SE(3) field on top.
* ``zero_shot`` (FoundationPose-like): a smooth seeded SE(3) bias field plus noise.
* ``marker`` (ArUco 20 cm): the 4 corners projected with sub-pixel noise that grows with
  foreshortening, plus blur; planar-square PnP (``solvers.pnp_square``) with its real
  two-fold ambiguity; a marker seen nearly edge-on or outside the image is invalid.

``seed`` picks the "network instance" (the bias fields); ``key`` draws the per-image noise.
The same seed and key give the same estimate bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import finite_p
from squeeze_jax.geometry import solvers
from squeeze_jax.robot import camera, kinematics, validity
from squeeze_jax.robot.scene import Scene

__all__ = [
    "Estimator",
    "KeypointParams",
    "DepthParams",
    "ZeroShotParams",
    "MarkerParams",
    "PAPER_LEVEL_MARKER",
    "FAMILIES",
    "NAMES",
    "family_of",
    "make",
    "marker_corners",
]

_DEG = np.pi / 180.0


# --------------------------------------------------------------------------- parameters


@dataclasses.dataclass(frozen=True)
class KeypointParams:
    """DOPE-like keypoints + PnP. Pixels are at 640x480."""

    sigma_px: float = 1.8  # noise std of a visible keypoint
    occluded_sigma_px: float = 5.0  # extra noise std of a self- or arm-occluded keypoint
    bias_px: float = 4.5  # rms of the systematic bias field per keypoint and axis
    bias_length: float = 0.5  # correlation length of the field over view direction (rad)
    bias_length_m: float = 0.3  # ... and over camera distance (m)
    n_features: int = 32
    pnp_iters: int = 5  # LM iterations (converged: 5, 10 and 40 agree to 1e-5 px rms)
    max_rms_px: float = 30.0  # PnP fails above this reprojection rms


@dataclasses.dataclass(frozen=True)
class DepthParams:
    """DenseFusion-like depth measurement + registration."""

    depth_sigma_m: float = 0.0007  # depth noise std at 1 m, normal incidence
    depth_bias_m: float = 0.0004  # depth bias at 1 m, normal incidence
    incidence_gain: float = 4.0  # bias and noise grow by (1 + gain (1 - cos theta))
    min_cos_incidence: float = 0.1  # grazing surfaces are not measured
    min_points: int = 20
    rot_bias_deg: float = 0.62  # rms per axis of the regression's rotation bias field
    trans_bias_m: float = 0.0004  # rms per axis of its translation bias field
    bias_length: float = 0.5
    bias_length_m: float = 0.3
    n_features: int = 32


@dataclasses.dataclass(frozen=True)
class ZeroShotParams:
    """FoundationPose-like: smooth SE(3) bias plus noise."""

    rot_bias_deg: float = 4.7  # rms per axis
    trans_bias_m: float = 0.0032  # rms per axis
    rot_sigma_deg: float = 0.5
    trans_sigma_m: float = 0.0005
    bias_length: float = 1.0
    bias_length_m: float = 0.5
    n_features: int = 16


@dataclasses.dataclass(frozen=True)
class MarkerParams:
    """ArUco DICT_4X4_50 id 1, 20 cm, corner detection + IPPE_SQUARE.

    The defaults follow the rendered pipeline (``squeeze_jax.render``: MuJoCo's renderer,
    cv2.aruco with sub-pixel refinement, 1000 initial poses, docs/rendering.md): its corners
    show no inward bias and its end-effector errors are matched in median by
    sigma_px + blur_px = 0.115 px of independent corner noise. The rendered camera is an
    ideal pinhole and the plate sits exactly where the MJCF puts it, so the distortion
    field and the mounting error are off; ``PAPER_LEVEL_MARKER`` restores the earlier
    setting that matched the paper's Gazebo errors (0.689 cm / 0.892° median).
    """

    side_m: float | None = None  # marker side (m); None: the scene's (``Scene.marker_side``)
    sigma_px: float = 0.10  # corner noise std, fronto-parallel
    foreshortening_gain: float = 1.0  # noise *= 1 + gain (1/cos - 1)
    blur_px: float = 0.015  # extra isotropic noise std
    shrink_px: float = 0.0  # corners detected this far inside the true quad (blur, threshold)
    distortion_px: float = 0.0  # rms of the residual lens distortion field over the image
    distortion_length: float = 0.3  # its correlation length, in image widths
    mount_error_m: float = 0.0  # rms of the plate's mounting error per axis
    mount_error_deg: float = 0.0
    max_view_deg: float = 80.0  # beyond this the marker is not detected
    margin_px: float = 2.0
    # Below this perimeter, as a share of the image's larger side, the marker is not
    # detected: OpenCV's ArucoDetector default (minMarkerPerimeterRate 0.03: 19 px at
    # 640x480). A marker far away (a camera pose given in millimetres) is then invalid.
    min_perimeter_rate: float = 0.03
    pnp_iters: int = 10
    max_rms_px: float = 3.0


# The marker setting that matched the paper's Gazebo error levels before the rendered
# pipeline existed: estimators.make("marker", **PAPER_LEVEL_MARKER).
PAPER_LEVEL_MARKER = {
    "sigma_px": 0.22,
    "blur_px": 0.1,
    "shrink_px": 0.7,
    "distortion_px": 0.3,
    "mount_error_m": 0.001,
    "mount_error_deg": 0.2,
}


FAMILIES = {
    # name: (params class, default delta_t [m], default delta_r [rad]) -- paper IV-F2.
    "keypoint": (KeypointParams, 0.002, 1.0 * _DEG),
    "depth": (DepthParams, 0.002, 2.0 * _DEG),
    "zero_shot": (ZeroShotParams, 0.002, 4.0 * _DEG),
    "marker": (MarkerParams, 0.002, 2.0 * _DEG),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Estimator:
    """A pose estimator: call it as ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

    ``q`` (..., n) for the scene's n joints; outputs (..., 4, 4) and (...,). ``step_t`` /
    ``step_r`` are the family's action step sizes in the paper (metres, radians), used by
    the environment.
    """

    name: str
    seed: int
    params: Any
    step_t: float
    step_r: float
    measure: Callable = dataclasses.field(repr=False)  # (key, scene, q) -> measurement
    solve: Callable = dataclasses.field(repr=False)  # (scene, q, measurement) -> (T, valid)

    def single(self, key, scene: Scene, q):
        """Unbatched estimate for one configuration (n,), for use inside jit (the env's).

        ``valid`` is the family's own test (PnP converged, enough points, marker seen...)
        AND the joints are finite and inside their limits AND the estimate is finite.
        Joints that are not valid are measured at home (so no NaN enters the solvers) and
        give the identity; so does a non-finite estimate. Where only the family's test
        fails, the estimate is the solver's own (finite) output, flagged invalid.
        """
        q = jnp.asarray(q, scene.q_low.dtype)
        q_ok = kinematics.within_limits(scene, q)
        q = jnp.where(q_ok, q, scene.q_home)
        T, valid = self.solve(scene, q, self.measure(key, scene, q))
        T = T.astype(scene.q_low.dtype)
        keep = q_ok & finite_p(T, 2)
        return jnp.where(keep, T, jnp.eye(4, dtype=T.dtype)), valid & keep

    def __call__(self, key, scene: Scene, q):
        """Estimates ``(T_C_E_hat (..., 4, 4), valid (...,))`` for joints ``q`` (..., n).

        Eagerly, non-finite or out-of-limit ``q`` raises a ``ValueError``; under ``jit``
        they give ``valid = False`` and the identity (see ``single``).
        """
        q = kinematics.check_q(scene, q)
        batch = q.shape[:-1]
        n = int(np.prod(batch, dtype=int))
        keys = jax.random.split(key, max(n, 1))[:n]
        flat = q.reshape(-1, scene.n_joints)
        T, valid = jax.vmap(lambda k, qq: self.single(k, scene, qq))(keys, flat)
        return T.reshape(batch + (4, 4)), valid.reshape(batch)

    def measurements(self, key, scene: Scene, q):
        """The simulated measurements (pixels, depth points, ...) for ``q`` (..., n), with
        the same keys as ``__call__``: feed them to another solver to compare."""
        q = kinematics.check_q(scene, q)
        batch = q.shape[:-1]
        n = int(np.prod(batch, dtype=int))
        keys = jax.random.split(key, max(n, 1))[:n]
        m = jax.vmap(lambda k, qq: self.measure(k, scene, qq))(keys, q.reshape(-1, scene.n_joints))
        return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), m)


# --------------------------------------------------------------------------- fields


def fourier_field(key, n_in: int, n_out: int, n_features: int):
    """Parameters of a smooth random field R^n_in -> R^n_out with unit rms per output
    (random Fourier features of a unit-length squared-exponential kernel)."""
    k1, k2, k3 = jax.random.split(key, 3)
    # float32 whatever jax_enable_x64 says, so a seed gives the same field either way.
    f32 = jnp.float32
    omega = jax.random.normal(k1, (n_features, n_in), f32)
    phase = jax.random.uniform(k2, (n_features,), f32, minval=0.0, maxval=2 * np.pi)
    weight = jax.random.normal(k3, (n_features, n_out), f32) * float(np.sqrt(2.0 / n_features))
    return omega, phase, weight


def _eval_field(field, x):
    omega, phase, weight = field
    return jnp.cos(x @ omega.T + phase) @ weight


def _view_features(T_C_E, length, length_m):
    """Viewing direction (camera seen from E, unit vector in E) and distance, scaled."""
    t = T_C_E[:3, 3]
    dist = jnp.linalg.norm(t)
    v_E = -(T_C_E[:3, :3].T @ t) / jnp.maximum(dist, 1e-9)
    return jnp.concatenate([v_E / length, ((dist - 1.0) / length_m)[None]])


def se3_perturb(T, rotvec, trans):
    """Left-multiply T by a small motion: rotation about T's origin, then translation."""
    R = se3.exp_so3_unchecked(rotvec) @ T[:3, :3]
    return se3.make_unchecked(R, T[:3, 3] + trans)


# --------------------------------------------------------------------------- visibility


def _arm_occluded(scene: Scene, q, points_R, skip):
    """(N,) True where the ray from the camera to a point passes through an arm capsule."""
    a, b = validity.capsules_R(scene, q)  # (G, 3)
    o = scene.T_R_C[:3, 3]
    # Stop the ray 5 mm short of the point so the point's own surface does not count.
    d = points_R - o
    end = points_R - 0.005 * d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    dist = validity.segment_distance(
        o[None, None, :], end[:, None, :], a[None, :, :], b[None, :, :]
    )  # (N, G)
    hit = (dist < scene.capsule_radius[None, :]) & ~skip[None, :]
    return jnp.any(hit, axis=-1)


def gripper_capsules(scene: Scene) -> np.ndarray:
    """Static mask of the capsules that belong to the gripper (the estimated object)."""
    return np.array([n.startswith("gripper") for n in scene.capsule_names], bool)


def _corner_self_hidden(T_C_E, keypoints_E):
    """(9,) True for box corners whose three adjacent faces all face away from the camera.

    ``keypoints_E`` are the 8 corners of an axis-aligned box (index = 4 ix + 2 iy + iz)
    followed by the centroid; the centroid is a virtual point, never "hidden".
    """
    idx = np.arange(8)
    signs = np.stack([(idx >> 2) & 1, (idx >> 1) & 1, idx & 1], -1) * 2.0 - 1.0  # (8, 3)
    p_C = se3.transform_points_unchecked(T_C_E, keypoints_E[:8])  # (8, 3)
    # Face normal of axis j on the corner's side: sign_j * column j of R_C_E.
    signs = jnp.asarray(signs, T_C_E.dtype)
    n_C = signs[:, :, None] * T_C_E[:3, :3].T[None, :, :]  # (8, 3 faces, 3)
    facing = jnp.einsum("kfi,ki->kf", n_C, p_C) < 0
    hidden = ~jnp.any(facing, axis=-1)
    return jnp.concatenate([hidden, jnp.zeros((1,), bool)])


# --------------------------------------------------------------------------- families


def _make_keypoint(seed: int, p: KeypointParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 9 * 2, p.n_features)

    def measure(key, scene: Scene, q):
        skip = jnp.asarray(gripper_capsules(scene))
        T_R_E = kinematics.fk_unchecked(scene, q)
        T_C_E = scene.T_C_R @ T_R_E
        kp = scene.keypoints_E
        uv, z = camera.project_unchecked(scene.K, T_C_E, kp)
        occluded = _corner_self_hidden(T_C_E, kp) | _arm_occluded(
            scene, q, se3.transform_points_unchecked(T_R_E, kp), skip
        )
        x = _view_features(T_C_E, p.bias_length, p.bias_length_m)
        bias = p.bias_px * _eval_field(field, x).reshape(9, 2)
        sigma = p.sigma_px + p.occluded_sigma_px * occluded.astype(uv.dtype)
        uv_hat = uv + bias + sigma[:, None] * jax.random.normal(key, uv.shape, uv.dtype)
        seen = camera.in_image(uv_hat, z, scene.image_size)
        return {"uv": uv_hat, "weights": seen.astype(uv.dtype), "occluded": occluded}

    def solve(scene: Scene, q, m):
        del q
        T_hat, ok = solvers.pnp(
            scene.K,
            scene.keypoints_E,
            m["uv"],
            weights=m["weights"],
            iters=p.pnp_iters,
            max_rms_px=p.max_rms_px,
            fast=True,
        )
        return T_hat, ok & (jnp.sum(m["weights"]) >= 6)

    return measure, solve


def _make_depth(seed: int, p: DepthParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 6, p.n_features)

    def measure(key, scene: Scene, q):
        skip = jnp.asarray(gripper_capsules(scene))
        T_R_E = kinematics.fk_unchecked(scene, q)
        T_C_E = scene.T_C_R @ T_R_E
        p_C = se3.transform_points_unchecked(T_C_E, scene.points_E)  # (M, 3)
        n_C = scene.normals_E @ T_C_E[:3, :3].T
        rng = jnp.linalg.norm(p_C, axis=-1)
        cos_inc = -jnp.sum(n_C * p_C, -1) / rng
        uv, z = camera.project_unchecked(scene.K, T_C_E, scene.points_E)
        occluded = _arm_occluded(
            scene, q, se3.transform_points_unchecked(T_R_E, scene.points_E), skip
        )
        visible = (cos_inc > p.min_cos_incidence) & ~occluded
        visible = visible & camera.in_image(uv, z, scene.image_size)
        grow = (1.0 + p.incidence_gain * (1.0 - cos_inc)) * z**2  # z in metres, at 1 m -> 1
        dz = p.depth_bias_m * grow + p.depth_sigma_m * grow * jax.random.normal(
            key, z.shape, z.dtype
        )
        p_hat = p_C * ((z + dz) / jnp.maximum(z, 1e-6))[:, None]
        return {"points_C": p_hat, "weights": visible.astype(z.dtype)}

    def solve(scene: Scene, q, m):
        T_reg, ok = solvers.register(scene.points_E, m["points_C"], weights=m["weights"])
        # The network's regression bias depends on how it sees the gripper (true view).
        T_C_E = scene.T_C_R @ kinematics.fk_unchecked(scene, q)
        f = _eval_field(field, _view_features(T_C_E, p.bias_length, p.bias_length_m))
        T_hat = se3_perturb(T_reg, p.rot_bias_deg * _DEG * f[:3], p.trans_bias_m * f[3:])
        return T_hat, ok & (jnp.sum(m["weights"]) >= p.min_points)

    return measure, solve


def _make_zero_shot(seed: int, p: ZeroShotParams):
    field = fourier_field(jax.random.PRNGKey(seed), 4, 6, p.n_features)

    def measure(key, scene: Scene, q):
        # Needs the gripper in the image (a segmentation mask) like FoundationPose.
        seen = validity.in_view_unchecked(scene, kinematics.fk_unchecked(scene, q), 0.0)
        return {"noise": jax.random.normal(key, (6,), scene.q_low.dtype), "seen": seen}

    def solve(scene: Scene, q, m):
        T_C_E = scene.T_C_R @ kinematics.fk_unchecked(scene, q)
        f = _eval_field(field, _view_features(T_C_E, p.bias_length, p.bias_length_m))
        n = m["noise"].astype(T_C_E.dtype)
        rot = p.rot_bias_deg * _DEG * f[:3] + p.rot_sigma_deg * _DEG * n[:3]
        trans = p.trans_bias_m * f[3:] + p.trans_sigma_m * n[3:]
        return se3_perturb(T_C_E, rot, trans), m["seen"]

    return measure, solve


# OpenCV's ArUco frame: z out of the printed face, toward a camera that sees it. The plate's
# MJCF frame M has +z toward the gripper, so the printed face (the side the camera sees) is
# its -z side: the detection frame is M rotated by pi about x.
T_M_ARUCO = np.diag([1.0, -1.0, -1.0, 1.0]).astype(np.float32)


def marker_corners(side: float) -> np.ndarray:
    """The 4 corners (4, 3) in the ArUco frame, in OpenCV's IPPE_SQUARE order."""
    h = side / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])


def _make_marker(seed: int, p: MarkerParams):
    # The seed picks the physical setup: a residual lens-distortion field over the image
    # (what remains after intrinsic calibration) and the plate's mounting error on the tool.
    k_dist, k_mount = jax.random.split(jax.random.PRNGKey(seed))
    distortion = fourier_field(k_dist, 2, 2, 16)

    @jax.jit  # one compiled call, not one per op
    def mounting(k):
        mount = jax.random.normal(k, (6,), jnp.float32)
        return se3.make_unchecked(
            se3.exp_so3_unchecked(p.mount_error_deg * _DEG * mount[:3]), p.mount_error_m * mount[3:]
        )

    T_mount = mounting(k_mount)  # true plate pose in the nominal plate frame
    cos_max = float(np.cos(p.max_view_deg * _DEG))

    def side_of(scene: Scene) -> float:
        return float(p.side_m if p.side_m is not None else scene.marker_side)

    def measure(key, scene: Scene, q):
        corners = jnp.asarray(marker_corners(side_of(scene)), jnp.float32)
        T_R_M = kinematics.fk_marker_unchecked(scene, q)
        T_C_A = scene.T_C_R @ T_R_M @ T_mount.astype(T_R_M.dtype) @ T_M_ARUCO
        uv, z = camera.project_unchecked(scene.K, T_C_A, corners)
        W = scene.image_size[0]
        uv = uv + p.distortion_px * _eval_field(distortion, uv / (W * p.distortion_length))
        t = T_C_A[:3, 3]
        cos_view = -(T_C_A[:3, 2] @ t) / jnp.linalg.norm(t)
        sigma = p.sigma_px * (1 + p.foreshortening_gain * (1 / jnp.maximum(cos_view, 1e-3) - 1))
        sigma = sigma + p.blur_px
        centre = jnp.mean(uv, axis=0)
        inward = (centre - uv) / jnp.maximum(
            jnp.linalg.norm(centre - uv, axis=-1, keepdims=True), 1e-6
        )
        uv_hat = uv + p.shrink_px * inward + sigma * jax.random.normal(key, uv.shape, uv.dtype)
        seen = jnp.all(camera.in_image(uv_hat, z, scene.image_size, p.margin_px))
        perimeter = jnp.sum(jnp.linalg.norm(uv_hat - jnp.roll(uv_hat, 1, axis=0), axis=-1))
        big = perimeter >= p.min_perimeter_rate * max(scene.image_size)
        return {"uv": uv_hat, "detected": seen & big & (cos_view > cos_max)}

    def solve(scene: Scene, q, m):
        del q
        T_C_A_hat, _, ok = solvers.pnp_square(
            scene.K, side_of(scene), m["uv"], iters=p.pnp_iters, max_rms_px=p.max_rms_px
        )
        T_E_M = se3.inverse_unchecked(scene.T_6_E) @ scene.T_6_M
        T_A_E = se3.inverse_unchecked(T_E_M @ jnp.asarray(T_M_ARUCO, T_E_M.dtype))
        return T_C_A_hat @ T_A_E, ok & m["detected"]

    return measure, solve


# Every name ``make`` takes: the four jitted families and the distilled surrogates.
NAMES = (*FAMILIES, "distilled", "rendered")

_BUILDERS = {
    "keypoint": _make_keypoint,
    "depth": _make_depth,
    "zero_shot": _make_zero_shot,
    "marker": _make_marker,
}


def _make_distilled(seed: int, params: dict) -> Estimator:
    from squeeze_jax.distill.surrogate import make_estimator

    params = dict(params)
    path = params.pop("path", None)
    if path is None:
        raise ValueError("path: make('distilled', path=DIR) needs a folder written by distill.py")
    steps = {k: params.pop(k) for k in ("step_t", "step_r") if k in params}
    scales = {k: params.pop(k) for k in ("noise", "failures") if k in params}
    if params:
        raise ValueError(
            "params: distilled takes path, step_t, step_r, noise and failures, "
            f"not {sorted(params)}"
        )
    est = make_estimator(path, seed, **scales)
    for k, v in steps.items():
        if not (np.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"params: {k} must be > 0, got {v}")
    return dataclasses.replace(est, **{k: float(v) for k, v in steps.items()})


def family_of(name, params=()) -> str | None:
    """The family whose physics and step sizes ``name`` follows: itself for the four
    families, the distilled estimator's (``config.json``'s ``family``) for "distilled"."""
    if name == "distilled":
        from squeeze_jax.distill.model import load

        return str(load(dict(params)["path"]).config.get("family", "depth"))
    if name == "rendered":
        from squeeze_jax.distill.pipeline import FAMILY_OF

        return FAMILY_OF.get(dict(params).get("image_estimator"), "depth")
    return name if isinstance(name, str) and name in FAMILIES else None


def make(name: str, seed: int = 0, **params) -> Estimator:
    """Build an estimator of family ``name`` ("keypoint", "depth", "zero_shot", "marker"),
    or a distilled surrogate of an image estimator: ``make("distilled", path=DIR)`` with
    ``DIR`` written by ``distill.py`` (``squeeze_jax.distill``); its ``noise`` and
    ``failures`` (in [0, 1], default 1) scale the residual noise and the failure and invalid
    probabilities (0 and 0: the systematic field alone, ``distill.surrogate``); or
    ``make("rendered", image_estimator=NAME)``, a real image estimator on rendered images,
    ``NAME`` registered in this process (``perception.image_estimators``: a name from a file
    never imports code).

    ``seed`` selects the network instance (its bias fields); ``params`` override the
    family's physics parameters (see ``KeypointParams`` etc.) and ``step_t`` / ``step_r``
    the action step sizes.
    """
    if name not in NAMES:
        raise ValueError(f"name: unknown estimator {name!r}; choose from {sorted(NAMES)}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if name == "distilled":
        return _make_distilled(int(seed), params)
    if name == "rendered":
        from squeeze_jax.perception.callback import make_estimator

        params = dict(params)
        spec = params.pop("image_estimator", None)
        if spec is None or params:
            raise ValueError("params: make('rendered', image_estimator=NAME) (a registered name)")
        try:
            return make_estimator(spec, int(seed))
        except Exception as e:  # noqa: BLE001 - a bad spec is a bad argument
            raise ValueError(f"image_estimator: {str(e).removeprefix('image estimator: ')}") from e
    cls, step_t, step_r = FAMILIES[name]
    step_t = float(params.pop("step_t", step_t))
    step_r = float(params.pop("step_r", step_r))
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"params: {name} has no parameter(s) {unknown}; known: {sorted(fields)}")
    p = cls(**params)
    for f in dataclasses.fields(p):
        v = getattr(p, f.name)
        if v is None and f.name == "side_m":  # the scene's marker side
            continue
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"params: {f.name} must be finite and >= 0, got {v}")
    if step_t <= 0 or step_r <= 0:
        raise ValueError("params: step_t and step_r must be > 0")
    measure, solve = _BUILDERS[name](int(seed), p)
    return Estimator(name, int(seed), p, step_t, step_r, measure, solve)
