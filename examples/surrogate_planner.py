"""Is there a signal in a distilled surrogate that an agent could use? (issue 14)

A training-free policy reads it directly: at each step it predicts, for each of the 12
moves, the single-pose hand-eye εt (Eq. 4) that the surrogate's systematic field ``μ``
gives at the neighbour, and moves to the best one (it stops when no neighbour is predicted
better than where it is). It sees what an agent sees at test time and nothing more: the
current estimate ``T_C_E_hat`` and the robot's own pose and joints; the neighbour's camera
pose comes from the current single-pose calibration ``T_C_E_hat inv(T_R_E)`` and the
kinematics, as the model-based baseline's does (``evaluation.make_model_based``; both
step with ``evaluation.greedy_neighbour``). A failure or invalid estimate costs
``--fail-cost`` metres times its predicted probability.

It runs beside the agent and random actions, on the surrogate itself and, with
``--render``, with the real estimator on rendered images, on the *validation* episodes
(``PRNGKey(2_000_003)``, never the held-out ones)::

    python examples/surrogate_planner.py --model models/distilled/keypoint_cnn/agent
    python examples/surrogate_planner.py --model models/distilled/keypoint_cnn/agent --render

This is how we found that the agents trained with the paper's reward left most of the
surrogate's signal unused (docs/distill.md, "The systematic field as the training signal").
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np


def make_planner(env, sur, fail_cost: float = 0.05):
    """``act(obs, key, state, env_key)``: greedy descent on the surrogate's predicted εt."""
    from squeeze_jax.calibration.single import calibrate_unchecked
    from squeeze_jax.core import se3
    from squeeze_jax.estimators import se3_perturb
    from squeeze_jax.evaluation import rollouts as E
    from squeeze_jax.geometry.metrics import pose_error_unchecked

    def predicted(T_C_R_hat, T_R_E, q):
        T_C_E = T_C_R_hat @ T_R_E
        out = sur.predict(T_C_E, q)
        T_hat = se3_perturb(T_C_E, out["mu"][:3], out["mu"][3:])
        et = pose_error_unchecked(T_C_R_hat, calibrate_unchecked(T_hat, T_R_E))[0]
        return et + (out["p_fail"] + out["p_invalid"]) * fail_cost

    def act(obs, key, state, env_key):
        T_C_R_hat = state.T_C_E_hat @ se3.inverse_unchecked(state.T_R_E)
        here = predicted(T_C_R_hat, state.T_R_E, state.q)
        return E.greedy_neighbour(env, state, lambda m: predicted(T_C_R_hat, m.T_R_E, m.q), here)

    return act


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="an agent trained on a distilled surrogate")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--render", action="store_true", help="the real estimator on rendered images")
    ap.add_argument("--fail-cost", type=float, default=0.05, help="metres per failure (0.05)")
    args = ap.parse_args(argv)

    import jax

    import squeeze_jax as sj
    from squeeze_jax.distill import model as M
    from squeeze_jax.evaluation import rollouts as E
    from squeeze_jax.evaluation import tables as R

    policy = sj.load_policy(args.model)
    cfg = policy.config.env
    if cfg.estimator != "distilled":
        ap.error(f"{args.model}: trained on {cfg.estimator!r}, not on a distilled surrogate")
    path = dict(cfg.estimator_params)["path"]
    # The surrogate as fitted (an agent trained on its systematic field alone included).
    env = sj.make_env(dataclasses.replace(cfg, estimator_params=(("path", path),)))
    sur = M.load(path)
    methods = {
        "agent": (lambda o, k: policy.act(o, k, True), False),
        "random": (E.random_policy(env), False),
        "surrogate planner": (make_planner(env, sur, args.fail_cost), True),
    }
    key = jax.random.PRNGKey(E.VALIDATION_SEED_OFFSET)
    t0 = time.time()
    if args.render:
        from squeeze_jax.evaluation import rendered as rollout
        from squeeze_jax.perception import aruco, image_estimators

        spec = sur.config.get("spec")
        if spec == "marker":
            est = aruco.RenderedMarker(env.scene, strict=True)
        else:
            est = image_estimators.RenderedEstimator(
                env.scene, image_estimators.image_estimator(spec), strict=True
            )
        finals = {}
        for name, (act, sees_state) in methods.items():
            r = rollout.rollout(
                env, act, key, args.episodes, est, sees_state=sees_state, progress=False
            )
            finals.setdefault("initial pose", r.initial)
            finals[name] = r.final
        where = f"the real estimator {spec!r} on rendered images"
    else:
        ro = R.evaluate(env, methods, key, args.episodes)
        finals = {"initial pose": ro.pop("initial")} | {n: r.final for n, r in ro.items()}
        where = f"the surrogate {path}"
    print(f"{args.episodes} validation episodes, {where} ({time.time() - t0:.0f} s)")
    print("| method | hand-eye εt mean cm | median cm | valid |")  # over the valid (Table I)
    print("|---|---|---|---|")
    for name, st in finals.items():
        ok = np.asarray(st.est_valid, bool)
        et = np.asarray(E.hand_eye_errors(env, st)[0])[ok] * 100
        print(f"| {name} | {np.mean(et):.3f} | {np.median(et):.3f} | {100 * ok.mean():.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
