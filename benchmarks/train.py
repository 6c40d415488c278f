"""Environment steps/s of the batched jitted MDP vs a one-arm-at-a-time reference loop, and
SAC-Discrete gradient updates/s.

    python benchmarks/train.py            # batches 64 and 1024
    python benchmarks/train.py --quick

The reference is what a user would write without JAX, doing the same work per step for the
keypoint (DOPE-like) family: the action's target pose, Levenberg-Marquardt IK with MuJoCo C
(``mj_kinematics`` + ``mj_jacSite``, same iterations), validity through ``mj_forward``'s
contacts and the keypoints' projection (``cv2.projectPoints``), the keypoint measurement
(the same bias field, occlusion tests and noise, in numpy), ``cv2.solvePnP`` and the ADD.
"""

from __future__ import annotations

import argparse
import time

import cv2
import jax
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.rl import sac
from squeeze_jax.rl.env import EnvConfig, make_env
from squeeze_jax.testing import IK_ITERS, mujoco_ik_loop


class ReferenceKeypointEnv:
    """One arm, Python loop: MuJoCo C, numpy and OpenCV."""

    def __init__(self, scene, est: estimators.Estimator, ik_iters: int):
        self.s, self.p = scene, est.params
        self.m = scene.mj_model
        self.d = mujoco.MjData(self.m)
        self.site = self.m.site("tool_frame").id
        self.K = np.asarray(scene.K, np.float64)
        self.kp = np.asarray(scene.keypoints_E, np.float64)
        self.pts = np.asarray(scene.points_E, np.float64)
        self.T_C_R = np.asarray(scene.T_C_R, np.float64)
        self.lo, self.hi = np.asarray(scene.q_low, float), np.asarray(scene.q_high, float)
        field = estimators.fourier_field(jax.random.PRNGKey(est.seed), 4, 18, self.p.n_features)
        self.field = [np.asarray(x, np.float64) for x in field]
        self.caps = [
            np.asarray(x, np.float64)
            for x in (scene.capsule_a, scene.capsule_b, scene.capsule_radius)
        ]
        self.cap_geoms = [self.m.geom(n).id for n in scene.capsule_names]
        self.skip = estimators.gripper_capsules(scene)
        self.rng = np.random.default_rng(0)
        self.ik_iters = ik_iters
        idx = np.arange(8)
        self.signs = np.stack([(idx >> 2) & 1, (idx >> 1) & 1, idx & 1], -1) * 2.0 - 1.0

    def fk(self, q):
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        T = np.eye(4)
        T[:3, :3] = self.d.site_xmat[self.site].reshape(3, 3)
        T[:3, 3] = self.d.site_xpos[self.site]
        return T

    def valid(self, q, T_R_E):
        self.d.qpos[:] = q
        mujoco.mj_forward(self.m, self.d)
        if self.d.ncon > 0 or np.any(q < self.lo) or np.any(q > self.hi):
            return False
        T_C_E = self.T_C_R @ T_R_E
        uv, _ = cv2.projectPoints(
            self.kp, cv2.Rodrigues(T_C_E[:3, :3])[0], T_C_E[:3, 3], self.K, None
        )
        uv = uv.reshape(-1, 2)
        return bool(np.all((uv >= 10) & (uv <= np.array([629, 469]))))

    def _seg_dist(self, p1, q1, p2, q2):
        # numpy twin of validity.segment_distance, vectorised over capsules
        d1, d2, r = q1 - p1, q2 - p2, p1 - p2
        a, e = d1 @ d1, np.sum(d2 * d2, -1)
        f, c, b = np.sum(d2 * r, -1), r @ d1, d2 @ d1
        den = a * e - b * b
        s = np.where(den > 1e-12, np.clip((b * f - c * e) / np.maximum(den, 1e-12), 0, 1), 0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
        t = np.clip(t, 0, 1)
        return np.linalg.norm(p1 + np.outer(s, d1) - (p2 + d2 * t[:, None]), axis=-1)

    def estimate(self, q, T_R_E):
        p = self.p
        T_C_E = self.T_C_R @ T_R_E
        rvec = cv2.Rodrigues(T_C_E[:3, :3])[0]
        uv, _ = cv2.projectPoints(self.kp, rvec, T_C_E[:3, 3], self.K, None)
        uv = uv.reshape(-1, 2)
        p_C = self.kp[:8] @ T_C_E[:3, :3].T + T_C_E[:3, 3]
        facing = np.einsum("kfi,ki->kf", self.signs[:, :, None] * T_C_E[:3, :3].T[None], p_C) < 0
        occ = np.r_[~facing.any(-1), False]
        # arm occlusion: camera-to-keypoint segments against the arm capsules (MuJoCo's poses)
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        axis = self.d.geom_xmat[self.cap_geoms].reshape(-1, 3, 3)[:, :, 2]
        half = self.m.geom_size[self.cap_geoms, 1][:, None]
        a = self.d.geom_xpos[self.cap_geoms] - half * axis
        b = self.d.geom_xpos[self.cap_geoms] + half * axis
        o = np.linalg.inv(self.T_C_R)[:3, 3]
        kp_R = self.kp @ T_R_E[:3, :3].T + T_R_E[:3, 3]
        for k in range(9):
            end = kp_R[k] - 0.005 * (kp_R[k] - o) / np.linalg.norm(kp_R[k] - o)
            hit = (self._seg_dist(o, end, a, b) < self.caps[2]) & ~self.skip
            occ[k] |= hit.any()
        t = T_C_E[:3, 3]
        dist = np.linalg.norm(t)
        v = -(T_C_E[:3, :3].T @ t) / dist
        x = np.r_[v / p.bias_length, (dist - 1.0) / p.bias_length_m]
        om, ph, w = self.field
        bias = p.bias_px * (np.cos(om @ x + ph) @ w).reshape(9, 2)
        sigma = p.sigma_px + p.occluded_sigma_px * occ
        uv_hat = uv + bias + sigma[:, None] * self.rng.standard_normal(uv.shape)
        ok, rv, tv = cv2.solvePnP(self.kp, uv_hat, self.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rv)[0]
        T[:3, 3] = tv.ravel()
        return T, T_C_E

    def step(self, q, pose6, action, step_t, step_r):
        if action == 12:
            return q, pose6
        d = np.zeros(6)
        d[action // 2] = (step_t if action < 6 else step_r) * (1 if action % 2 == 0 else -1)
        target6 = pose6 + d
        T_t = np.eye(4)
        T_t[:3, :3] = Rotation.from_euler("xyz", target6[3:]).as_matrix()
        T_t[:3, 3] = target6[:3]
        q_new = mujoco_ik_loop(self.m, self.d, self.site, q, T_t[None], self.lo, self.hi)[0]
        T_R_E = self.fk(q_new)
        if self.valid(q_new, T_R_E):
            q, pose6 = q_new, target6
        T_R_E = self.fk(q)
        T_hat, T_C_E = self.estimate(q, T_R_E)
        pts_t = self.pts @ T_C_E[:3, :3].T + T_C_E[:3, 3]
        pts_e = self.pts @ T_hat[:3, :3].T + T_hat[:3, 3]
        _ = np.mean(np.linalg.norm(pts_t - pts_e, axis=-1))  # ADD
        return q, pose6


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 1024])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    scene = sj.load_scene()
    cfg = EnvConfig(estimator="keypoint", ik_iters=IK_ITERS)
    env = make_env(cfg, scene)
    est = estimators.make("keypoint")
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; keypoint estimator, IK "
        f"{IK_ITERS} LM iterations per step, random actions"
    )

    # Reference: one arm at a time.
    ref = ReferenceKeypointEnv(scene, est, IK_ITERS)
    state, _ = env.reset(jax.random.PRNGKey(0))
    q, pose6 = np.asarray(state.q, np.float64), np.asarray(state.pose6_cmd, np.float64)
    rng = np.random.default_rng(1)
    n_ref = 20 if args.quick else 100
    t = time.perf_counter()
    for _ in range(n_ref):
        q, pose6 = ref.step(q, pose6, int(rng.integers(0, 12)), env.step_t, env.step_r)
    t_ref = (time.perf_counter() - t) / n_ref
    print(f"\nreference loop (MuJoCo C + numpy + cv2.solvePnP): {1 / t_ref:,.0f} env steps/s")

    step = jax.jit(jax.vmap(env.step))
    reset = jax.jit(jax.vmap(env.reset))
    print(f"{'batch':>6} | {'ours env steps/s':>17} | {'ratio':>7}")
    for n in args.batches:
        keys = jax.random.split(jax.random.PRNGKey(2), n)
        s, _ = reset(keys)
        a = jax.random.randint(jax.random.PRNGKey(3), (n,), 0, 12)
        jax.block_until_ready(step(keys, s, a))
        reps = 3 if args.quick else 10
        t = time.perf_counter()
        for _ in range(reps):
            s, *_ = step(keys, s, a)
        jax.block_until_ready(s)
        t_ours = (time.perf_counter() - t) / reps / n
        print(f"{n:>6} | {1 / t_ours:>17,.0f} | {t_ref / t_ours:>6.1f}x")

    # SAC updates per second, default networks and batch.
    cfg_sac = sac.SACConfig()
    fns = sac.make_train(cfg_sac, env)
    st = jax.jit(fns.init)(jax.random.PRNGKey(0))
    upd = jax.jit(fns.update)
    st2, _ = upd(st)
    jax.block_until_ready(st2)
    reps = 20 if args.quick else 100
    t = time.perf_counter()
    for _ in range(reps):
        st2, _ = upd(st2)
    jax.block_until_ready(st2)
    dt = (time.perf_counter() - t) / reps
    print(
        f"\nSAC-Discrete updates/s (hidden {cfg_sac.hidden}, batch {cfg_sac.batch_size}, "
        f"{cfg_sac.updates_per_step} per call): {cfg_sac.updates_per_step / dt:,.0f}"
    )


if __name__ == "__main__":
    main()
