"""Plan a calibration: which tool poses to visit in a cell, and the error bar they predict.

    python calibrate.py plan --cell cells/gen3_lite.yaml --poses 12 --out plan/

Draws ``--candidates`` tool poses in the cell's data box, keeps those that are reachable
(IK), collision-free and show the target to the camera, and chooses ``--poses`` of them by
the camera-pose covariance the pixel refinement predicts (``sj.plan_poses``,
docs/handeye.md, "Planning the poses"). Writes ``plan.yaml`` and ``plan.json`` (the tool
poses and joint configurations in visiting order, for a robot program or MoveIt to
replay), ``preview.png`` (the target in the camera's image at each pose, and the cell in
3D) and prints the predicted 95 % error bar. Exit codes: 0 written, 2 bad arguments or a
plan that cannot be made (the cause named).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from squeeze_jax.cli.args import int_at_least, positive

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="calibrate.py plan",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--cell", required=True, help="cell file (or a shipped cell's name)")
    ap.add_argument("--poses", required=True, type=int_at_least(3), help="poses to plan")
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument(
        "--candidates", type=int_at_least(1), default=2048, help="candidate poses drawn"
    )
    ap.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the candidates")
    ap.add_argument(
        "--sigma-px",
        type=positive,
        default=0.5,
        help="corner noise per pixel coordinate of the error model (default 0.5)",
    )
    ap.add_argument("--criterion", choices=("logdet", "trace"), default="logdet")
    ap.add_argument(
        "--surrogate",
        type=Path,
        default=None,
        help="a distilled surrogate folder: weigh each pose by its predicted error",
    )
    ap.add_argument(
        "--max-view-deg",
        type=positive,
        default=60.0,
        help="how far the target's face may turn from the camera (degrees, default 60)",
    )
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    import jax

    from squeeze_jax.calibration.planning import PlanError, plan_poses
    from squeeze_jax.calibration.planning.files import write_plan
    from squeeze_jax.robot.cell import CellError, load_cell

    t0 = time.perf_counter()
    try:
        cell = load_cell(args.cell)
        plan = plan_poses(
            cell,
            args.poses,
            key=jax.random.PRNGKey(args.seed),
            n_candidates=args.candidates,
            sigma_px=args.sigma_px,
            criterion=args.criterion,
            error_model=args.surrogate,
            max_view_angle=float(np.deg2rad(args.max_view_deg)),
        )
    except (PlanError, CellError) as e:
        print(f"calibrate.py plan: error: {e}", file=sys.stderr)
        return 2
    paths = write_plan(plan, args.out, scene=cell.scene)
    c = plan.candidates
    print(
        f"{cell.name}: {plan.n} poses from {c['valid']} valid of {c['drawn']} candidates "
        f"({c['reachable']} reachable, {c['collision_free']} collision-free, "
        f"{c['target_visible']} with the target visible) in {time.perf_counter() - t0:.1f} s"
    )
    print(f"{'#':>3s} {'x y z (m)':>24s} {'joints (rad)':>s}")
    for i in range(plan.n):
        print(
            f"{i + 1:3d} {np.array2string(plan.T_R_E[i, :3, 3], precision=3):>24s} "
            f"{np.array2string(plan.q[i], precision=2)}"
        )
    hw = plan.half_width_95
    print(
        f"predicted 95 % error bar (pixel refinement, {plan.sigma_px:g} px corners): position "
        f"±{hw[0] * 1e3:.2f} / {hw[1] * 1e3:.2f} / {hw[2] * 1e3:.2f} mm, orientation "
        f"±{np.rad2deg(hw[3]):.3f} / {np.rad2deg(hw[4]):.3f} / {np.rad2deg(hw[5]):.3f}°; "
        f"mean position error {plan.position_mean_m * 1e3:.2f} mm"
    )
    print(f"joint-space path {plan.path_length_rad:.2f} rad")
    for name in ("yaml", "json", "preview"):
        print(f"wrote {paths[name]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
