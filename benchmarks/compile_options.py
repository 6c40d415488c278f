"""What calibrate.py's compiles cost, with XLA's defaults and with ``squeeze_jax.core.jit``.

    python benchmarks/compile_options.py              # K = 15 samples, n = 200 resamples
    python benchmarks/compile_options.py --samples 30

On a CPU a short command is mostly XLA compiling. This times, in one process, the three
kinds of program ``calibrate.py`` compiles, each the way a user would write it (plain
``jax.jit``) and the way ``calibrate.py`` compiles it, side by side:

* the seven closed-form hand-eye solvers (``HAND_EYE_METHODS``) on K poses: seven
  ``jax.jit`` programs, against ``recorded.solve.solve_all``'s one program compiled
  without LLVM's passes (``QUICK_COMPILE``);
* the pose-space refinement (``refine_unchecked``) on K poses, default against
  ``QUICK_COMPILE``;
* the pixel refinement's batch of 1 + n refits (``refine_pixels_unchecked``): XLA's
  defaults against the loop emitters (``LOOP_EMITTERS``), compile and run.

Each program is compiled once (``lower().compile()``; the caches are cleared between the
two sides) and each answer is compared with the default compile's. Prints seconds and the
ratio default / ours.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.methods import HAND_EYE_METHODS, hand_eye_unchecked
from squeeze_jax.calibration.pixels import pad_observations, refine_pixels_unchecked
from squeeze_jax.calibration.refinement import refine_unchecked
from squeeze_jax.core.jit import LOOP_EMITTERS, top_level
from squeeze_jax.geometry.camera_model import pad_dist
from squeeze_jax.recorded.solve import ROT_SCALE_M, solve_all
from squeeze_jax.testing.pixel_recordings import simulated_pixel_recording

PIXEL_STATIC = ("setup", "intrinsics", "robust", "iters", "irls_rounds")


def timed(f):
    t = time.perf_counter()
    out = jax.block_until_ready(f())
    return time.perf_counter() - t, out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=15, help="K poses (default 15)")
    ap.add_argument("--resamples", type=int, default=200, help="bootstrap refits (default 200)")
    args = ap.parse_args(argv)
    rec = simulated_pixel_recording(
        np.random.default_rng(0), args.samples, setup="eye_to_hand", noise_px=0.5
    )
    A, B = jnp.asarray(rec.T_R_E, jnp.float32), jnp.asarray(rec.T_C_M, jnp.float32)
    rows = []

    # The seven closed forms and their refinements.
    jax.clear_caches()
    t_def, ref = 0.0, []
    for m in HAND_EYE_METHODS:
        f = jax.jit(hand_eye_unchecked.__wrapped__, static_argnames=("method", "pair_angles"))
        t, out = timed(lambda: f.lower(A, B, method=m).compile()(A, B))
        t_def += t
        ref.append(out)
    X = jnp.stack([r[0] for r in ref])
    Y = jnp.stack([r[1] for r in ref])
    r_def = jax.jit(refine_unchecked.__wrapped__, static_argnames=("iters",))
    t_rdef, ref_r = timed(
        lambda: r_def.lower(A, B, X, Y, iters=20, scale=ROT_SCALE_M).compile()(
            A, B, X, Y, scale=ROT_SCALE_M
        )
    )
    jax.clear_caches()
    t_ours, ours = timed(lambda: solve_all(A, B))
    diff = max(
        float(jnp.max(jnp.abs(ours[0] - X))),
        float(jnp.max(jnp.abs(ours[1] - Y))),
        float(jnp.max(jnp.abs(ours[3] - ref_r[0]))),
        float(jnp.max(jnp.abs(ours[4] - ref_r[1]))),
    )
    rows.append(("7 solvers + refinement, compile + run", t_def + t_rdef, t_ours, diff))

    # The pixel refinement's batch of refits.
    data = pad_observations(rec.observations, rec.T_R_E)
    S = data.sample_mask.shape[0]
    W = np.zeros((1 + args.resamples, S))
    W[0, : args.samples] = 1.0
    W[1:, : args.samples] = np.random.default_rng(1).multinomial(
        args.samples, np.full(args.samples, 1 / args.samples), size=args.resamples
    )
    kw = dict(setup="eye_to_hand", intrinsics=False, robust=True, iters=4, irls_rounds=3)
    with jax.enable_x64(True):
        poses = (rec.T_fixed, rec.T_moving, rec.K)
        a = (*(jnp.asarray(x) for x in (*data[:4], W, *poses)), pad_dist(jnp.asarray(rec.dist)))
        out = {}
        for name, opts in (("default", {}), ("loops", LOOP_EMITTERS)):
            jax.clear_caches()
            f = top_level(refine_pixels_unchecked.__wrapped__, opts, PIXEL_STATIC)
            tc, c = timed(lambda: f.lower(*a, **kw).compile())
            tr, fit = timed(lambda: c(*a))
            out[name] = (tc, tr, fit)
    d = float(np.max(np.abs(np.asarray(out["loops"][2][0]) - np.asarray(out["default"][2][0]))))
    rows.append(
        (f"pixel refits (1 + {args.resamples}), compile", out["default"][0], out["loops"][0], d)
    )
    rows.append(
        (f"pixel refits (1 + {args.resamples}), run", out["default"][1], out["loops"][1], d)
    )

    print(f"K = {args.samples} poses, {jax.devices()[0].platform}, jax {jax.__version__}\n")
    print("| program | jax.jit defaults (s) | squeeze_jax (s) | ratio | max difference |")
    print("|---|---|---|---|---|")
    for name, t0, t1, dd in rows:
        print(f"| {name} | {t0:.2f} | {t1:.2f} | {t0 / t1:.2f}x | {dd:.1e} |")


if __name__ == "__main__":
    main()
