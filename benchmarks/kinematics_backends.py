"""The two kinematics backends side by side: the compiled chain vs ``mjx.kinematics``.

    python benchmarks/kinematics_backends.py              # every shipped cell, batch 64 and 1024
    python benchmarks/kinematics_backends.py --cell ur5e --batch 64

For each cell and batch size it times, per call after compilation, the jitted FK, the
Jacobian, 15 IK iterations (the environment's per step) and one environment step of the
whole batch (``EnvConfig(kinematics=...)``, marker estimator), on ``"chain"`` (the
default) and on ``"mjx"`` (``mjx.kinematics`` + ``mjx.jac``), and prints the ratio. On a
CPU the chain wins; MJX is the backend for cells the chain compiler refuses, and the one
to time on a GPU, where its per-body parallelism pays.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import squeeze_jax as sj
from squeeze_jax.rl.env import EnvConfig, make_env
from squeeze_jax.robot import kinematics
from squeeze_jax.robot.cell import load_cell, shipped_cells
from squeeze_jax.robot.sampling import sample_pose6
from squeeze_jax.testing import median_seconds


def _compiled(fn, *args):
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t


def bench_cell(name: str, path, batches, env_step: bool) -> list[tuple]:
    cell = load_cell(path)
    rows = []
    for n in batches:
        T = sj.se3.from_pose6(sample_pose6(jax.random.PRNGKey(0), (n,), cell.ranges))
        sc = cell.scene
        rng = np.random.default_rng(0)
        q = jnp.asarray(rng.uniform(sc.q_low, sc.q_high, (n, sc.n_joints)), jnp.float32)
        q0 = jnp.broadcast_to(sc.q_home, (n, sc.n_joints))
        for what in (
            ("fk", "jacobian", "ik x15", "env step") if env_step else ("fk", "jacobian", "ik x15")
        ):
            times, compile_s = {}, {}
            for backend in ("chain", "mjx"):
                s = kinematics.with_backend(sc, backend)
                if what == "fk":
                    f, args = jax.jit(lambda q, s=s: sj.fk(s, q)), (q,)
                elif what == "jacobian":
                    f, args = jax.jit(lambda q, s=s: sj.jacobian(s, q)), (q,)
                elif what == "ik x15":
                    f, args = jax.jit(lambda T, s=s: kinematics.ik_unchecked(s, q0, T, 15).q), (T,)
                else:
                    env = make_env(
                        EnvConfig(
                            estimator="marker",
                            cell=str(path),
                            ranges=cell.ranges,
                            kinematics=backend,
                        )
                    )
                    keys = jax.random.split(jax.random.PRNGKey(1), n)
                    state, _ = jax.jit(
                        jax.vmap(
                            make_env(
                                EnvConfig(estimator="marker", cell=str(path), ranges=cell.ranges)
                            ).reset
                        )
                    )(keys)
                    acts = jax.random.randint(jax.random.PRNGKey(2), (n,), 0, 13)
                    f, args = jax.jit(jax.vmap(env.step)), (keys, state, acts)
                compile_s[backend] = _compiled(f, *args)
                times[backend] = median_seconds(lambda f=f, args=args: f(*args))
            rows.append((name, n, what, times, compile_s))
            t = times
            print(
                f"{name:10s} batch {n:5d} {what:9s} chain {1e3 * t['chain']:9.3f} ms   "
                f"mjx {1e3 * t['mjx']:9.3f} ms   mjx/chain {t['mjx'] / t['chain']:6.1f}x   "
                f"(compile {compile_s['chain']:.1f} s / {compile_s['mjx']:.1f} s)",
                flush=True,
            )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cell", nargs="*", default=None, help="cell names or files (default all)")
    ap.add_argument("--batch", type=int, nargs="*", default=[64, 1024])
    ap.add_argument("--no-env", action="store_true", help="skip the environment step")
    args = ap.parse_args(argv)
    cells = shipped_cells()
    names = args.cell or list(cells)
    print(f"devices: {jax.devices()}")
    for name in names:
        bench_cell(name, cells.get(name, name), args.batch, not args.no_env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
