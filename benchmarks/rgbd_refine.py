"""Measure squeeze_jax.perception.rgbd.refine on rendered frames (own seeds).

Poses: sj.sample_initial(scene, PRNGKey(77000 + i), 1), i < n (PAPER_RANGES). Frames:
Renderer(scene, marker=False).render(q, key) with the paper's noise (colour 0.007, depth
0.1 m; key PRNGKey(88000 + i)) and noise-free (key None); intermediate depth noise levels
add N(0, sigma) to the noise-free depth (the renderer's noise model; numpy seed 99000 + i).
Initial error (an RGB keypoint net's): the centroid moved along its viewing ray by
+-U(1, 2) cm and laterally by N(0, 3 mm) per axis, the pose rotated about the centroid by
U(3, 6) deg about a random axis (numpy seed 77).

usage: python benchmarks/rgbd_refine.py [n] [sigmas] [refine kwargs]
  n: poses (default 100); sigmas: comma-separated depth noise levels in m, 'r' = the
  rendered frame (0.1 m); refine kwargs: JSON, e.g. '{"dof": "6"}'
"""

import json
import sys
import time

import jax
import numpy as np
from scipy.spatial.transform import Rotation

import squeeze_jax as sj
from squeeze_jax.perception import rgbd
from squeeze_jax.perception.render import Renderer

n = int(sys.argv[1]) if len(sys.argv) > 1 else 100
levels = (sys.argv[2] if len(sys.argv) > 2 else "0,r").split(",")
kw = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
scene = sj.load_scene()
K = np.asarray(scene.K, np.float64)
P = np.asarray(scene.points_E, np.float64)
Nrm = np.asarray(scene.normals_E, np.float64)
c_E = P.mean(0)
sample1 = jax.jit(lambda k: sj.sample_initial(scene, k, 1))
rng = np.random.default_rng(77)
poses = []
with Renderer(scene, marker=False) as r:
    for i in range(n):
        s = sample1(jax.random.PRNGKey(77000 + i))
        assert bool(s.ok[0])
        q = np.asarray(s.q[0], np.float64)
        T = np.asarray(scene.T_C_R, np.float64) @ np.asarray(s.T_R_E[0], np.float64)
        c = T[:3, :3] @ c_E + T[:3, 3]
        ray = c / np.linalg.norm(c)
        lat = rng.normal(0, 0.003, 3)
        lat -= ray * (lat @ ray)
        dt = ray * rng.choice([-1, 1]) * rng.uniform(0.01, 0.02) + lat
        ax = rng.normal(size=3)
        dR = Rotation.from_rotvec(ax / np.linalg.norm(ax) * np.radians(rng.uniform(3, 6)))
        Ti = np.eye(4)
        Ti[:3, :3] = dR.as_matrix() @ T[:3, :3]
        Ti[:3, 3] = dR.as_matrix() @ (T[:3, 3] - c) + c + dt
        d0 = r.render(q, None).depth
        d1 = r.render(q, jax.random.PRNGKey(88000 + i)).depth if "r" in levels else None
        poses.append((T, Ti, d0, d1))


def errors(T, Tt):
    R = T[:3, :3].T @ Tt[:3, :3]
    er = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    et = np.linalg.norm(T[:3, 3] - Tt[:3, 3])
    add = np.mean(
        np.linalg.norm((P @ T[:3, :3].T + T[:3, 3]) - (P @ Tt[:3, :3].T + Tt[:3, 3]), axis=1)
    )
    ct = Tt[:3, :3] @ c_E + Tt[:3, 3]
    dc = T[:3, :3] @ c_E + T[:3, 3] - ct
    return [et * 1e3, er, add * 1e3, abs(dc @ ct) / np.linalg.norm(ct) * 1e3]


def q(a):
    return f"{np.median(a):5.2f} / {np.percentile(a, 90):5.2f}"


print(f"n={n} poses; cells: median / P90 before -> after; invalid results keep the initial pose")
print(
    "| depth sigma | valid | regime dof | t_E (mm) | rot (deg) | ADD (mm) "
    "| along-ray centroid (mm) | ms/refine (median / P90) |"
)
print("|---|---|---|---|---|---|---|---|")
for lev in levels:
    B, A, ok, ms, dofs, reasons = [], [], [], [], set(), {}
    for i, (T, Ti, d0, d1) in enumerate(poses):
        if lev == "r":
            d = d1
        else:
            sg = float(lev)
            d = (
                d0
                if sg == 0
                else d0
                + np.random.default_rng(99000 + i).normal(0, sg, d0.shape).astype(np.float32)
            )
        t0 = time.perf_counter()
        res = rgbd.refine(d, K, Ti, P, **({"normals_E": Nrm} | kw))
        ms.append((time.perf_counter() - t0) * 1e3)
        B.append(errors(Ti, T))
        A.append(errors(res.T_C_E, T))
        ok.append(res.valid)
        dofs.add(res.dof)
        if not res.valid:
            reasons[res.reason[:30]] = reasons.get(res.reason[:30], 0) + 1
    B, A = np.array(B), np.array(A)
    name = "0.1 (rendered)" if lev == "r" else lev
    cells = " | ".join(f"{q(B[:, j])} -> {q(A[:, j])}" for j in range(4))
    print(
        f"| {name} | {np.mean(ok) * 100:.0f}% | {','.join(sorted(dofs))} | {cells} | {q(ms)} |"
        + (f" {reasons}" if reasons else ""),
        flush=True,
    )
