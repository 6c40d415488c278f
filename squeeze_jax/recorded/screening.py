"""Which samples of a recording enter the calibration: duplicates dropped, repeated robot
poses grouped, and the rotation spread that AX = XB needs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["DUPLICATE_TOL", "REPEAT_TOL_M", "REPEAT_TOL_RAD", "duplicates", "rotation_spread"]

DUPLICATE_TOL = 1e-9  # poses equal to this (m, and matrix entries) are the same pose
REPEAT_TOL_M, REPEAT_TOL_RAD = 1e-4, 1e-4  # robot poses this close are one pose (0.1 mm)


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
