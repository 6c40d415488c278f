"""A tuning session with ``sj.deploy`` on the simulated cell, the way a real cell runs one.

    python examples/deploy_simulated.py                      # 10 episodes, models/marker
    python examples/deploy_simulated.py --faults             # with injected faults
    python examples/deploy_simulated.py --session runs/demo  # Ctrl-C it, rerun: it resumes
    python examples/deploy_simulated.py --kills 10           # resume after random kills

On a real cell, replace ``sim.move_to`` and ``sim.capture`` by your robot's and camera's
calls (``move_to(T_R_E) -> T_R_E_reached``, ``capture() -> RGB image``) and ``starts`` by
poses where your camera sees the target. The simulated cell knows the true calibration,
so this script also prints the hand-eye error of the start poses and of the tuned ones.
Start poses come from the policy's episode box (``sample_starts``, seed 1000 + --seed,
never used in training).

``--kills N`` then measures the resume promise: N more copies of the session, each killed
at three random ``move_to`` / ``capture`` calls (after the call took effect: the arm moved
or the frame was taken, and the process died before recording it) and resumed each time
by a new process's cell, compared with the uninterrupted session. The new cell keeps the
arm's joints (``SimulatedCell(joints_file=...)``, as a real arm stays where it is), or
with ``--restart-home`` starts at home.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _err(T_C_R, T_true):
    """(εt cm, εr deg) of a calibration T_C_R against the truth."""
    from scipy.spatial.transform import Rotation

    T_R_C, T_R_C_true = np.linalg.inv(T_C_R), np.linalg.inv(T_true)
    dt = 100 * np.linalg.norm(T_R_C[:3, 3] - T_R_C_true[:3, 3])
    dr = np.degrees(Rotation.from_matrix(T_R_C[:3, :3].T @ T_R_C_true[:3, :3]).magnitude())
    return dt, dr


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default="models/marker", help="a trained run folder")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--session", type=Path, default=None, help="default: a temporary folder")
    ap.add_argument("--faults", action="store_true", help="inject refusals, timeouts, black frames")
    ap.add_argument("--kills", type=int, default=0, help="resumed copies to compare (see above)")
    ap.add_argument("--restart-home", action="store_true", help="--kills: the arm forgets")
    args = ap.parse_args(argv)
    if args.kills and args.faults:
        ap.error("--kills: without --faults (injected faults are counted per cell)")

    import squeeze_jax as sj
    from squeeze_jax import deployment

    policy = sj.load_policy(args.model)
    scene = sj.make_env(policy.config.env).scene
    starts = deployment.sample_starts(policy, 1000 + args.seed, args.episodes, scene)
    faults = None
    if args.faults:
        faults = {"refuse": {3, 11}, "fail": {7}, "timeout": {2, 9}, "blank": {5}, "hang": {13}}
    session = args.session or Path(tempfile.mkdtemp(prefix="deploy_"))
    t0 = time.monotonic()
    with deployment.SimulatedCell(scene, faults=faults, hang_s=3.0) as sim:
        res = sj.deploy(
            policy,
            move_to=sim.move_to,
            capture=sim.capture,
            starts=starts,
            session=session,
            scene=scene,
            seed=args.seed,
            capture_timeout_s=2.0,
        )
        T_true = sim.T_C_R
        calls = sim.moves + sim.captures
    print(f"session: {session} ({time.monotonic() - t0:.0f} s)")
    print(
        f"{'ep':>3s} {'status':>12s} {'actions':>7s} {'faults':>6s} "
        f"{'εt start cm':>12s} {'εt tuned cm':>12s}"
    )
    per0, per1 = [], []
    for ep in res.episodes:
        if ep["T_R_E"] is None:
            print(f"{ep['episode']:3d} {ep['status']:>12s}")
            continue
        T0 = np.array(ep["T_C_E_hat"]) @ np.linalg.inv(np.array(ep["T_R_E"]))
        rec = [r for r in deployment.read_session(session) if r["episode"] == ep["episode"]]
        start = next(r for r in rec if r["event"] == "start")
        Ts = np.array(start["T_C_E_hat"]) @ np.linalg.inv(np.array(start["T_R_E"]))
        per0.append(_err(Ts, T_true)[0])
        per1.append(_err(T0, T_true)[0])
        print(
            f"{ep['episode']:3d} {ep['status']:>12s} {ep['n']:7d} {ep['faults']:6d} "
            f"{per0[-1]:12.3f} {per1[-1]:12.3f}"
        )
    if per0:
        print(
            f"single-pose εt (cm), mean over episodes: start {np.mean(per0):.3f}, "
            f"tuned {np.mean(per1):.3f}; median start {np.median(per0):.3f}, "
            f"tuned {np.median(per1):.3f}"
        )
    et0, er0 = _err(res.T_C_R_initial, T_true)
    et1, er1 = _err(res.T_C_R, T_true)
    print(
        f"{res.method} over the {len(res.T_R_E)} episodes: start poses {et0:.3f} cm / "
        f"{er0:.3f} deg, tuned poses {et1:.3f} cm / {er1:.3f} deg (valid: {res.valid})"
    )
    if args.kills:
        rng = np.random.default_rng(args.seed)
        worst = 0.0
        for _ in range(args.kills):
            at = sorted(int(x) for x in rng.choice(np.arange(1, calls + 1), 3, replace=False))
            d = _kill_and_resume(policy, scene, starts, session, res.T_C_R, at, args)
            worst = max(worst, d["dt_mm"])
            print(
                f"kills at calls {at}: same steps and actions {d['same']}, reached poses within "
                f"{d['pose']:.1e} m, calibration {d['dt_mm']:.2e} mm / {d['dr_deg']:.1e} deg "
                "from the uninterrupted one"
            )
        print(f"largest calibration difference over {args.kills} resumed sessions: {worst:.2e} mm")
    return 0


class _Kill(BaseException):
    """Stands in for SIGKILL: nothing in the loop catches it."""


def _kill_and_resume(policy, scene, starts, ref, T_C_R_ref, at, args) -> dict:
    """A copy of the session killed after the calls ``at`` (1-based, move_to and capture
    counted together) and resumed each time with a new cell; how it differs from the
    session ``ref`` and its calibration ``T_C_R_ref``."""
    import squeeze_jax as sj
    from squeeze_jax import deployment

    path = Path(tempfile.mkdtemp(prefix="deploy_killed_"))
    joints = None if args.restart_home else path / "arm_joints.npy"
    n, left = [0], list(at)

    def dying(fn):
        def call(*a):
            out = fn(*a)
            n[0] += 1
            if left and n[0] == left[0]:
                left.pop(0)
                raise _Kill()
            return out

        return call

    while True:
        with deployment.SimulatedCell(scene, joints_file=joints) as sim:
            try:
                res = sj.deploy(
                    policy,
                    move_to=dying(sim.move_to),
                    capture=dying(sim.capture),
                    starts=starts,
                    session=path,
                    scene=scene,
                    seed=args.seed,
                    capture_timeout_s=2.0,
                    progress=False,
                )
                break
            except _Kill:
                continue
    keys = ("episode", "event", "action")
    a, b = deployment.read_session(path), deployment.read_session(ref)
    a, b = ([r for r in x if r["event"] != "fault"] for x in (a, b))
    same = [tuple(r.get(k) for k in keys) for r in a] == [tuple(r.get(k) for k in keys) for r in b]
    pose = max(
        (np.abs(np.subtract(x["T_R_E"], y["T_R_E"])).max() for x, y in zip(a, b) if "T_R_E" in x),
        default=0.0,
    )
    dt, dr = _err(res.T_C_R, T_C_R_ref)
    return {"same": same, "pose": float(pose), "dt_mm": 10 * dt, "dr_deg": dr}


if __name__ == "__main__":
    raise SystemExit(main())
