"""Conditioning of the hand-eye solvers: actual rounding error against the predicted one.

    python benchmarks/hand_eye_conditioning.py              # ~40 s on 2 CPU cores
    python benchmarks/hand_eye_conditioning.py --problems 2000 --poses 5,10,20

Noise-free eye-to-hand problems (random T_C_R, T_E_M; translations L in 0.1-2 m) from six
motion classes: ``tiny`` (K-1 rotations of 10^-U(0.5, 7) rad about random axes), ``scaled``
(random axes, angles scaled down to 1e-7), ``aniso`` (rotations about one axis with off-axis
components down to 1e-7 rad), ``near_pi`` (poses I and exp((π - δ) n_k), δ down to 1e-12 or
0), ``exact_pi`` (I, Rx(π), Ry(π), Rz(π)) and ``rx_pi`` (generic motions, the unknown R_X
within δ of 180 degrees). For every method and dtype it prints, on the unmasked answers:

* ``c``: the largest error / (eps ((1 + L) / s1)^3) over the problems whose error is
  above round-off and below 1e-2 (the envelope; ``calibration.COND_LIMITS`` holds twice it);
* ``lies``: problems with ``valid`` True but an error above the acceptance tolerance
  (1e-3 in float32, 1e-6 in float64), which must be 0;
* ``valid``: the share of valid problems per class (how much the flag refuses);
* ``max err valid``: the largest error of a valid answer.

The error is the larger of the rotation angle (rad) and the translation norm (m) of the
errors of T_C_R and T_E_M.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation as Rot

from squeeze_jax import calibration
from squeeze_jax.calibration.methods import hand_eye_raw
from squeeze_jax.testing import transform, unit_vectors

CLASSES = ("tiny", "scaled", "aniso", "near_pi", "exact_pi", "rx_pi")
TOL = {"float32": 1e-3, "float64": 1e-6}


def motions(rng, cls, K):
    """K hand rotations (K, 3, 3) of class ``cls`` (before a random common rotation)."""
    if cls == "tiny":
        v = unit_vectors(rng, K) * 10 ** -rng.uniform(0.5, 7)
        v[0] = 0
    elif cls == "scaled":
        v = unit_vectors(rng, K) * rng.uniform(0.2, 1.5, (K, 1)) * 10 ** -rng.uniform(0, 7)
    elif cls == "aniso":
        v = np.zeros((K, 3))
        v[:, 2] = rng.uniform(-1, 1, K) * rng.uniform(0.3, 1.4)
        v[:, :2] = rng.normal(size=(K, 2)) * 10 ** -rng.uniform(1, 7)
    elif cls == "near_pi":
        d = 0.0 if rng.random() < 0.2 else 10 ** -rng.uniform(0, 12)
        v = unit_vectors(rng, K) * (np.pi - d)
        v[0] = 0
    elif cls == "exact_pi":
        R = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
        return np.stack([R[k % 4] for k in range(K)])
    else:  # rx_pi: generic motions
        v = unit_vectors(rng, K) * rng.uniform(0.3, 1.5, (K, 1))
    return Rot.from_rotvec(v).as_matrix()


def problems(rng, n, K):
    """n problems per class: dict class -> (T_R_E, T_C_M, T_C_R, T_E_M) stacked."""
    out = {}
    for cls in CLASSES:
        P = []
        for _ in range(n):
            L = 10 ** rng.uniform(-1, np.log10(2))
            R = motions(rng, cls, K) @ Rot.random(random_state=rng).as_matrix()
            T_R_E = transform(R, rng.uniform(-1, 1, (K, 3)) * L)
            if cls == "rx_pi":
                d = 0.0 if rng.random() < 0.2 else 10 ** -rng.uniform(0, 12)
                R_C_R = Rot.from_rotvec(unit_vectors(rng, 1)[0] * (np.pi - d)).as_matrix()
            else:
                R_C_R = Rot.random(random_state=rng).as_matrix()
            T_C_R = transform(R_C_R, rng.uniform(-1, 1, 3) * L)
            T_E_M = transform(
                Rot.random(random_state=rng).as_matrix(), rng.uniform(-1, 1, 3) * 0.1 * L
            )
            P.append((T_R_E, T_C_R @ T_R_E @ T_E_M, T_C_R, T_E_M))
        out[cls] = tuple(np.stack([p[i] for p in P]) for i in range(4))
    return out


def errors(Z, X, T_C_R, T_E_M):
    """max(rotation angle, translation norm) of the errors of T_C_R and T_E_M."""
    out = []
    for A, B in ((Z, T_C_R), (X, T_E_M)):
        A = np.asarray(A, np.float64)
        dR = np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]
        s = np.linalg.norm(dR - np.eye(3), axis=(-2, -1)) / (2 * np.sqrt(2))
        out.append(2 * np.arcsin(np.clip(s, 0, 1)))  # accurate for small angles
        out.append(np.linalg.norm(A[..., :3, 3] - B[..., :3, 3], axis=-1))
    e = np.max(out, axis=0)
    return np.where(np.isfinite(e), e, np.inf)


def spread_model(T_R_E, T_C_M, L):
    """((1 + L) / s1)^3 with s1 from the exact (float64) data, as ``_conditioning``."""
    s1 = []
    for T in (T_R_E, T_C_M):
        K = T.shape[-3]
        pairs = [(i, i + d) for d in range(1, K) for i in range(K - d)]
        R = T[..., :3, :3]
        Rij = R[:, [j for _, j in pairs]] @ np.swapaxes(R[:, [i for i, _ in pairs]], -1, -2)
        q = Rot.from_matrix(Rij.reshape(-1, 3, 3)).as_quat().reshape(Rij.shape[:-2] + (4,))
        v = 2 * q[..., :3]
        G = np.swapaxes(v, -1, -2) @ v / len(pairs)
        s1.append(np.sqrt(np.clip(np.linalg.eigvalsh(G)[..., 1], 0, None)))
    return ((1 + L) / np.maximum(np.minimum(*s1), 1e-300)) ** 3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problems", type=int, default=150, help="per class and K")
    ap.add_argument("--poses", default="5,10")
    ap.add_argument("--methods", default=",".join(calibration.HAND_EYE_METHODS))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.time()
    rng = np.random.default_rng(args.seed)
    data = {int(K): problems(rng, args.problems, int(K)) for K in args.poses.split(",")}
    print(
        f"{args.problems} noise-free problems per class and K (K = {args.poses}); "
        f"error = max(rotation rad, translation m) of T_C_R and T_E_M"
    )
    hdr = " | ".join(f"valid {c}" for c in CLASSES)
    print(f"| method | dtype | c (env.) | c used | lies | max err valid | {hdr} |")
    print("|---" * (6 + len(CLASSES)) + "|")
    for m in args.methods.split(","):
        for dt in ("float32", "float64"):
            eps = float(np.finfo(dt).eps)
            c_env, lies, emax = 0.0, 0, 0.0
            valid = {c: [] for c in CLASSES}
            with jax.enable_x64(True) if dt == "float64" else contextlib.nullcontext():
                for d in data.values():
                    A, B, Z0, X0 = (np.concatenate([d[c][i] for c in CLASSES]) for i in range(4))
                    Z, X, v, _ = hand_eye_raw(jnp.asarray(A, dt), jnp.asarray(B, dt), method=m)
                    e, v = errors(Z, X, Z0, X0), np.asarray(v)
                    lies += int(np.sum(v & (e > TOL[dt])))
                    emax = max(emax, float(np.max(e[v], initial=0.0)))
                    cls = np.repeat(np.arange(len(CLASSES)), len(A) // len(CLASSES))
                    for i, c in enumerate(CLASSES):
                        valid[c].append(v[cls == i])
                    L = np.maximum(
                        np.abs(A[..., :3, 3]).max((-1, -2)), np.abs(B[..., :3, 3]).max((-1, -2))
                    )
                    mid = (e > 100 * eps) & (e < 1e-2) & (cls < 3)  # tiny, scaled, aniso
                    r = e[mid] / (eps * spread_model(A, B, L)[mid])
                    c_env = max(c_env, float(np.max(r, initial=0.0)))
            c_used = calibration.COND_LIMITS[m][0 if dt == "float32" else 1]
            vs = " | ".join(f"{np.mean(np.concatenate(valid[c])):.2f}" for c in CLASSES)
            print(
                f"| {m} | {dt} | {c_env:.2g} | {c_used:g} | {lies} | {emax:.1e} | {vs} |",
                flush=True,
            )
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
