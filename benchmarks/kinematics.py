"""FK poses/s and IK solves/s: our compiled chain vs mjx.kinematics vs a MuJoCo C loop.

    python benchmarks/kinematics.py            # batches 1, 64, 1024
    python benchmarks/kinematics.py --quick    # fewer repetitions

The alternatives are what a user would otherwise write:
- "mujoco-c": a Python loop over ``mujoco.mj_kinematics`` (FK) and, for IK, the same
  Levenberg-Marquardt iteration in numpy with ``mj_jacSite`` for the Jacobian
  (``squeeze_jax.testing.mujoco_ik_loop``);
- "mjx": ``jax.vmap`` of ``mjx.kinematics`` (FK) and the same LM iteration with the MJX
  FK and its autodiff Jacobian (IK), jitted.
All three run the same number of IK iterations from the MoveIt home pose to targets drawn
in the paper's ranges. Times are per call after compilation (compile time printed apart).
The MuJoCo C IK loop is timed on up to 256 targets and the MJX IK on up to 64 (it takes
minutes beyond that on a CPU); both are reported per solve.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import squeeze_jax as sj
from squeeze_jax.core import se3
from squeeze_jax.robot.kinematics import pose_residual
from squeeze_jax.robot.scene import import_mjx
from squeeze_jax.testing import IK_ITERS, median_seconds, mujoco_ik_loop


def _block(x):
    return jax.tree_util.tree_map(lambda a: a.block_until_ready(), x)


# ----------------------------------------------------------------------------- MuJoCo C


def mujoco_fk_loop(m, d, site, qs):
    out = np.empty((len(qs), 4, 4))
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[i, :3, :3] = d.site_xmat[site].reshape(3, 3)
        out[i, :3, 3] = d.site_xpos[site]
        out[i, 3] = (0, 0, 0, 1)
    return out


# ----------------------------------------------------------------------------- MJX


def make_mjx_fns(scene):
    mjx = import_mjx()
    mx = scene.mjx_model
    site = scene.mj_model.site("tool_frame").id

    def fk1(q):
        d = mjx.make_data(mx).replace(qpos=q)
        d = mjx.kinematics(mx, d)
        return se3.make_unchecked(d.site_xmat[site].reshape(3, 3), d.site_xpos[site])

    fk = jax.jit(jax.vmap(fk1))

    def ik1(q0, T):
        def res(q):
            Tq = fk1(q)
            e, _, _ = pose_residual(Tq, T, 0.1)
            return e

        def body(_, c):
            q, cost, lam = c
            e = res(q)
            J = -jax.jacfwd(res)(q)
            dq = jnp.linalg.solve(J.T @ J + lam * jnp.eye(6), J.T @ e)
            q_new = jnp.clip(q + dq, scene.q_low, scene.q_high)
            c_new = jnp.sum(res(q_new) ** 2)
            ok = c_new < cost
            return (
                jnp.where(ok, q_new, q),
                jnp.where(ok, c_new, cost),
                jnp.clip(jnp.where(ok, lam * 0.3, lam * 5.0), 1e-9, 1e6),
            )

        q, *_ = jax.lax.fori_loop(0, IK_ITERS, body, (q0, jnp.sum(res(q0) ** 2), 1e-2))
        return q

    ik = jax.jit(jax.vmap(ik1, in_axes=(None, 0)))
    return fk, ik


# ----------------------------------------------------------------------------- main


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--no-mjx-ik", action="store_true", help="skip the (slow) MJX IK column")
    args = ap.parse_args()
    reps = 5 if args.quick else 20

    scene = sj.load_scene()
    m = scene.mj_model
    d = mujoco.MjData(m)
    site = m.site("tool_frame").id
    lo, hi = np.asarray(scene.q_low, np.float64), np.asarray(scene.q_high, np.float64)
    rng = np.random.default_rng(0)

    ours_fk = jax.jit(lambda q: sj.fk(scene, q))
    ours_ik = jax.jit(lambda T: sj.ik(scene, scene.q_home, T, iters=IK_ITERS))
    mjx_fk, mjx_ik = make_mjx_fns(scene)

    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}, mujoco {mujoco.__version__}; "
        f"IK: {IK_ITERS} LM iterations from home, targets in the paper's ranges"
    )
    header = (
        f"{'batch':>6} | {'ours':>12} {'mjx':>12} {'mujoco-c':>12} | {'ours/mjx':>9} {'ours/C':>8}"
    )

    print("\nFK, poses per second (higher is better); per-pose time of ours vs MuJoCo C")
    print(header)
    for n in args.batches:
        q = rng.uniform(lo, hi, size=(n, 6))
        qj = jnp.asarray(q, jnp.float32)
        t0 = time.perf_counter()
        _block(ours_fk(qj))
        _block(mjx_fk(qj))
        compile_s = time.perf_counter() - t0
        t_ours = median_seconds(lambda: _block(ours_fk(qj)), reps * 5)
        t_mjx = median_seconds(lambda: _block(mjx_fk(qj)), reps)
        t_c = median_seconds(lambda: mujoco_fk_loop(m, d, site, q), reps)
        print(
            f"{n:>6} | {n / t_ours:>12,.0f} {n / t_mjx:>12,.0f} {n / t_c:>12,.0f} | "
            f"{t_mjx / t_ours:>8.1f}x {t_c / t_ours:>7.1f}x   "
            f"(ours {t_ours / n * 1e6:.3f} us/pose, C {t_c / n * 1e6:.3f} us/pose; "
            f"first calls {compile_s:.1f} s)"
        )

    print("\nIK, solves per second (higher is better)")
    print(header)
    for n in args.batches:
        p = np.asarray(sj.sample_pose6(jax.random.PRNGKey(n), (n,)))
        T = np.asarray(sj.se3.from_pose6(jnp.asarray(p, jnp.float32)), np.float64)
        Tj = jnp.asarray(T, jnp.float32)
        _block(ours_ik(Tj))
        t_ours = median_seconds(lambda: _block(ours_ik(Tj)), reps)
        nm = min(n, 64)  # MJX IK is timed on up to 64 targets and scaled per solve
        if args.no_mjx_ik:
            t_mjx = float("nan")
        else:
            _block(mjx_ik(scene.q_home, Tj[:nm]))
            t_mjx = (
                median_seconds(
                    lambda: _block(mjx_ik(scene.q_home, Tj[:nm])), max(1, reps // 4), budget_s=3
                )
                * n
                / nm
            )
        nc = min(n, 256)  # the C loop is timed on up to 256 targets and scaled per solve
        t_c = (
            median_seconds(
                lambda: mujoco_ik_loop(m, d, site, np.asarray(sj.Q_HOME), T[:nc], lo, hi),
                max(1, reps // 4),
                budget_s=5,
            )
            * n
            / nc
        )
        q_ours, ok = ours_ik(Tj)
        print(
            f"{n:>6} | {n / t_ours:>12,.0f} {n / t_mjx:>12,.0f} {n / t_c:>12,.0f} | "
            f"{t_mjx / t_ours:>8.1f}x {t_c / t_ours:>7.1f}x   "
            f"(ours converged {float(ok.mean()):.1%})"
        )


if __name__ == "__main__":
    main()
