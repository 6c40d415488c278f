"""The report's numbers: Tables I-IV of the paper, computed from held-out rollouts.

``evaluate`` rolls every method out from the same held-out initial poses; ``build_report``
turns the rollouts into a JSON-able dict (report.json) with, per method and target, the
statistics of ``sj.summary`` for εt (cm) and εr (°), the ADD AUC and Table III's multi-pose
calibration; ``table_iv`` adds Table IV's AX=XB calibrations. SI units inside, cm / ° only
here, in the reports (``CM``, ``DEG``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.methods import HAND_EYE_METHODS, hand_eye_unchecked
from squeeze_jax.calibration.multi_pose import calibrate_multi_unchecked
from squeeze_jax.core import se3
from squeeze_jax.core.stats import add_auc_unchecked, summary_unchecked
from squeeze_jax.evaluation.paper import METHODS
from squeeze_jax.evaluation.rollouts import (
    end_effector_errors,
    gripper_add,
    hand_eye_errors,
    rollout,
)
from squeeze_jax.geometry.metrics import pose_error_unchecked
from squeeze_jax.rl.env import Env

__all__ = ["CM", "DEG", "evaluate", "state_errors", "multi_pose", "table_iv", "build_report"]

CM, DEG = 100.0, 180.0 / np.pi  # metres -> cm, radians -> degrees


def evaluate(env: Env, policies: dict[str, tuple[Callable, bool]], key, episodes: int):
    """Roll each ``name -> (act, sees_state)`` out over the same ``episodes`` initial poses.

    Returns ``{name: Rollout}`` plus ``"initial"`` (the initial states). All methods are
    one compiled program (the policy chosen by ``lax.switch`` on an index argument), run
    once per method: the environment's reset and step, which dominate the compile, are
    compiled once rather than once per method. All share ``key``, so they start from
    identical poses (checked).
    """
    names = list(policies)
    if not names:
        raise ValueError("evaluate: no policies given")

    def as_state_policy(act, sees_state):
        if sees_state:
            return lambda o, k, s, ek: jnp.asarray(act(o, k, s, ek), jnp.int32)
        return lambda o, k, s, ek: jnp.asarray(act(o, k), jnp.int32)

    branches = [as_state_policy(*policies[n]) for n in names]

    @jax.jit
    def run(k, index):
        def act(o, kk, s, ek):
            return jax.lax.switch(index, branches, o, kk, s, ek)

        return rollout(env, act, k, episodes, sees_state=True)

    out = {}
    initial = None
    for i, name in enumerate(names):
        r = jax.block_until_ready(run(key, jnp.asarray(i, jnp.int32)))
        if initial is None:
            initial = r.initial
        elif not np.array_equal(np.asarray(initial.q), np.asarray(r.initial.q)):
            raise AssertionError("evaluate: rollouts did not start from the same poses")
        out[name] = r
    out["initial"] = initial
    return out


def state_errors(env: Env, states) -> dict:
    """Per episode, of batched states: ``{"hand_eye": (εt, εr), "end_effector": (εt, εr),
    "add": ADD}`` in metres and radians (``hand_eye_errors``, ``end_effector_errors``,
    ``gripper_add``)."""
    he = hand_eye_errors(env, states)
    ee = end_effector_errors(env, states)
    return {"hand_eye": he, "end_effector": ee, "add": gripper_add(env, states)}


def _stats(et, er, add):
    s_t = summary_unchecked(jnp.asarray(et) * CM)
    s_r = summary_unchecked(jnp.asarray(er) * DEG)
    return {
        "et_cm": {k: float(v) for k, v in s_t._asdict().items()},
        "er_deg": {k: float(v) for k, v in s_r._asdict().items()},
        "add_auc": float(add_auc_unchecked(jnp.asarray(add), 0.05)),
    }


def multi_pose(env: Env, states, k: int):
    """Table III: calibrate_multi over groups of k consecutive episodes' final poses."""
    n = (states.q.shape[0] // k) * k
    if n == 0:
        return None
    T_hat = states.T_C_E_hat[:n].reshape(-1, k, 4, 4)
    T_R_E = states.T_R_E[:n].reshape(-1, k, 4, 4)
    P = env.scene.points_E
    w = states.est_valid[:n].reshape(-1, k, 1).astype(T_hat.dtype)
    w = jnp.broadcast_to(w, w.shape[:-1] + (P.shape[0],))  # an invalid pose weighs nothing
    T_C_R, ok = calibrate_multi_unchecked(T_hat, T_R_E, P, w)
    et, er = pose_error_unchecked(jnp.broadcast_to(env.scene.T_C_R, T_C_R.shape), T_C_R)
    et, er = jnp.where(ok, et, jnp.inf), jnp.where(ok, er, jnp.inf)
    return {
        "poses_per_calibration": k,
        "calibrations": int(T_C_R.shape[0]),
        "et_cm": {kk: float(v) for kk, v in summary_unchecked(et * CM)._asdict().items()},
        "er_deg": {kk: float(v) for kk, v in summary_unchecked(er * DEG)._asdict().items()},
    }


def table_iv(env: Env, rollouts: dict, viewpoints: int = 20, methods=HAND_EYE_METHODS):
    """Table IV: AX=XB calibration (each solver) from ``viewpoints`` marker poses.

    Consecutive episodes form one calibration; the marker pose in the camera is the
    estimate's ``T_C_M_hat = T_C_E_hat T_E_M`` with the nominal plate mounting, so a
    mounting error of the estimator's setup is part of what the solvers must absorb.
    """
    sc = env.scene
    T_E_M = se3.inverse_unchecked(sc.T_6_E) @ sc.T_6_M
    out = {}
    for name in ("initial", "agent"):
        st = rollouts[name] if name == "initial" else rollouts[name].final
        n = (st.q.shape[0] // viewpoints) * viewpoints
        if n == 0:
            return None
        T_R_E = st.T_R_E[:n].reshape(-1, viewpoints, 4, 4)
        T_C_M = (st.T_C_E_hat @ T_E_M)[:n].reshape(-1, viewpoints, 4, 4)
        ok_est = jnp.all(st.est_valid[:n].reshape(-1, viewpoints), axis=-1)
        rows = {}
        for m in methods:
            T_C_R, _, ok = hand_eye_unchecked(T_R_E, T_C_M, method=m)
            ok = np.asarray(ok & ok_est)
            et, er = pose_error_unchecked(jnp.broadcast_to(sc.T_C_R, T_C_R.shape), T_C_R)
            # Statistics over the valid calibrations (a calibration with an undetected
            # viewpoint or a degenerate motion set is not made); "valid" is their share.
            et, er = np.asarray(et)[ok], np.asarray(er)[ok]
            nan = {k: float("nan") for k in ("mean", "std", "median", "mad", "iqr_mean", "iqr_std")}
            rows[m] = {
                "et_cm": {k: float(v) for k, v in summary_unchecked(et * CM)._asdict().items()}
                if ok.any()
                else nan,
                "er_deg": {k: float(v) for k, v in summary_unchecked(er * DEG)._asdict().items()}
                if ok.any()
                else nan,
                "valid": float(ok.mean()),
            }
        out[name] = rows
    out["viewpoints"] = viewpoints
    out["calibrations"] = int(n // viewpoints)
    return out


def build_report(env: Env, rollouts: dict, meta: dict, multi_pose_k: int = 10) -> dict:
    """The report.json content: Tables I-III (and IV when given), squeeze ratio, meta."""
    methods = {}
    for name in METHODS:
        if name not in rollouts:
            continue
        states = rollouts[name] if name == "initial" else rollouts[name].final
        err = state_errors(env, states)
        # Table I is over the valid estimates (an invalid one has no pose to score; its
        # placeholder would add metres); Table II's ADD counts an invalid one as +inf.
        ok = np.asarray(states.est_valid, bool)
        row = {
            t: _stats(*(np.asarray(e)[ok] for e in err[t]), err["add"])
            for t in ("hand_eye", "end_effector")
        }
        row["valid"] = float(ok.mean())
        if name != "initial":
            r = rollouts[name]
            row["stopped"] = float(jnp.mean(r.stopped))
            row["mean_length"] = float(jnp.mean(r.length))
        row["multi_pose"] = multi_pose(env, states, multi_pose_k)
        methods[name] = row
    rep = {"meta": meta, "methods": methods}
    he = {m: methods[m]["hand_eye"]["et_cm"]["mean"] for m in methods}
    if {"initial", "agent"} <= he.keys():
        rep["relative_reduction"] = {m: 1.0 - he[m] / he["initial"] for m in he if m != "initial"}
        gain_agent = he["initial"] - he["agent"]
        for oracle, key in (
            ("oracle", "squeeze_ratio"),
            ("oracle_hand_eye", "squeeze_ratio_hand_eye"),
        ):
            if oracle in he:
                gain = he["initial"] - he[oracle]
                rep[key] = gain_agent / gain if gain > 0 else None
    return rep
