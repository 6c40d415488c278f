"""Accuracy of the kinematics against its oracles (the figures quoted in docs and notes).

    python benchmarks/kinematics_accuracy.py

FK against MuJoCo C (mj_kinematics) and mjx.kinematics on 1000 random in-limit
configurations; IK from the MoveIt home pose to 1000 targets in the paper's ranges, re-checked
with MuJoCo C; and the rejected fraction of the initial-pose sampler.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.testing import mujoco_fk, random_joints


def angle(Ra, Rb):
    Rb = np.asarray(sj.se3.project_to_so3(jnp.asarray(Rb, jnp.float32)), np.float64)
    return (Rotation.from_matrix(Ra).inv() * Rotation.from_matrix(Rb)).magnitude()


def main():
    scene = sj.load_scene()
    qs = random_joints(scene, 1000, seed=1234)
    q32 = jnp.asarray(qs, jnp.float32)
    T = np.asarray(jax.jit(lambda q: sj.fk(scene, q))(q32), np.float64)
    ref = mujoco_fk(scene.mj_model, qs)
    dt = np.abs(T[:, :3, 3] - ref[:, :3, 3]).max()
    print(
        f"FK vs mj_kinematics (1000 random in-limit q): max |dt| = {dt:.2e} m, "
        f"max angle = {angle(ref[:, :3, :3], T[:, :3, :3]).max():.2e} rad"
    )
    T_mjx = np.asarray(sj.fk_mjx(scene, q32))
    print(f"FK vs mjx.kinematics (1000 q): max |dT| = {np.abs(T_mjx - T).max():.2e}")

    T_t = sj.se3.from_pose6(sj.sample_pose6(jax.random.PRNGKey(7), (1000,)))
    q, ok = jax.jit(lambda T: sj.ik(scene, scene.q_home, T))(T_t)
    T_ik = mujoco_fk(scene.mj_model, np.asarray(q, np.float64))
    et = np.linalg.norm(T_ik[:, :3, 3] - np.asarray(T_t[:, :3, 3]), axis=-1)
    er = angle(np.asarray(T_t[:, :3, :3], np.float64), T_ik[:, :3, :3])
    reached = (et < 1e-4) & (er < np.deg2rad(0.05))
    print(
        f"IK from home, 1000 targets in the paper's ranges (checked with MuJoCo C): "
        f"ok {float(ok.mean()) * 100:.1f} %, within 0.1 mm & 0.05 deg: "
        f"{reached.mean() * 100:.1f} %, max et {et.max() * 1e3:.4f} mm, "
        f"max er {np.rad2deg(er.max()):.5f} deg"
    )

    s = jax.jit(lambda k: sj.sample_initial(scene, k, 1000))(jax.random.PRNGKey(0))
    tries = int(s.tries.sum())
    print(
        f"sample_initial(1000): valid {int(s.ok.sum())}, candidates {tries}, "
        f"rejected fraction {1 - 1000 / tries:.3f}"
    )


if __name__ == "__main__":
    main()
