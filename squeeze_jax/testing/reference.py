"""Reference kinematics that the library is checked and timed against: MuJoCo C's forward
kinematics, UR's published DH formula of the UR5e, and the library's Levenberg-Marquardt IK
written with MuJoCo C calls and numpy.
"""

from __future__ import annotations

import mujoco
import numpy as np

# The IK iterations of the benchmarks' comparisons (benchmarks/kinematics.py, train.py).
IK_ITERS = 30

# UR5e standard DH (UR's DH page): frame_i = frame_{i-1} @ Rz(q_i) @ Tz(d_i) @ Tx(a_i) @
# Rx(alpha_i), frame 0 the robot base R (the DH base), frame 6 the flange (tool0).
UR5E_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)


def mujoco_fk(m, qs, site="tool_frame"):
    """MuJoCo C (``mj_kinematics``): the pose (n, 4, 4) of ``site`` in the world for each
    configuration of ``qs`` (n, nq), float64."""
    d = mujoco.MjData(m)
    out = np.tile(np.eye(4), (len(qs), 1, 1))
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[i, :3, :3] = d.site(site).xmat.reshape(3, 3)
        out[i, :3, 3] = d.site(site).xpos
    return out


def ur5e_dh_flange(q) -> np.ndarray:
    """T_R_flange (4, 4) of the UR5e from the standard DH product."""
    T = np.eye(4)
    for qi, d, a, al in zip(q, UR5E_D, UR5E_A, UR5E_ALPHA):
        c, s = np.cos(qi), np.sin(qi)
        ca, sa = np.cos(al), np.sin(al)
        T = T @ np.array(
            [
                [c, -s * ca, s * sa, a * c],
                [s, c * ca, -c * sa, a * s],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T


def _log_so3_np(R):
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    s = np.linalg.norm(w)
    th = np.arctan2(s, c)
    if s < 1e-9:
        return w
    if th > np.pi - 1e-4:  # near pi: axis from the symmetric part
        A = (R + R.T) / 2 - c * np.eye(3)
        k = np.argmax(np.diag(A))
        axis = A[k] / np.linalg.norm(A[k])
        return th * axis * (np.sign(axis @ w) or 1.0)
    return w * th / s


def mujoco_ik_loop(
    m, d, site, q0, targets, lo, hi, rot_weight=0.1, lam0=1e-2, iters: int = IK_ITERS
):
    """The same LM as ``sj.ik`` written with MuJoCo C calls and numpy, one target at a time
    (``site`` is the site's id, ``d`` the MjData it runs on)."""
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    w = np.r_[np.ones(3), np.full(3, rot_weight)]
    out = np.empty((len(targets), 6))

    def residual(q, T):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        R = d.site_xmat[site].reshape(3, 3)
        e = np.r_[T[:3, 3] - d.site_xpos[site], rot_weight * _log_so3_np(T[:3, :3] @ R.T)]
        mujoco.mj_jacSite(m, d, jp, jr, site)
        return e @ e, e, np.vstack([jp, jr]) * w[:, None]

    for i, T in enumerate(targets):
        q, lam = q0.copy(), lam0
        cost, e, J = residual(q, T)
        for _ in range(iters):
            dq = np.linalg.solve(J.T @ J + lam * np.eye(6), J.T @ e)
            q_new = np.clip(q + dq, lo, hi)
            c_new, e_new, J_new = residual(q_new, T)
            if c_new < cost:
                q, cost, e, J, lam = q_new, c_new, e_new, J_new, max(lam * 0.3, 1e-9)
            else:
                lam = min(lam * 5.0, 1e6)
        out[i] = q
    return out
