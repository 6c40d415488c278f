"""Distil an image estimator into a jitted surrogate (perception error model).

    python distill.py --image-estimator marker --out models/distilled/marker
    python distill.py --image-estimator keypoint_cnn keypoint_cnn_rgbd --out models/distilled
    python distill.py --image-estimator mypkg.pose:estimate --family depth --out runs/mine
    python distill.py --cell cells/ur5e.yaml --image-estimator marker --out runs/ur5e_marker

Renders --poses poses (default 20k) in the data-generation ranges with the paper's image
noise, runs the estimator on every frame (several noise draws at --repeat of them), fits
the error model (squeeze_jax.distill.model) and validates it against the real estimator
on held-out poses and on the 12 moves from held-out episode starts. Each estimator's
folder gets surrogate.msgpack, config.json, fit_log.jsonl, validation.json,
validation.md, fit.png and samples/ (the rendered samples, no images). Several
estimators that read the same frames share one render per sample and get DIR/<name>/.
Interrupted runs resume from the sample shards already written. A collection whose first
200 frames are all invalid for an estimator stops there, with the statuses and the likely
cause (``needs_marker`` / ``needs_depth``).

``--cell FILE`` (a cell file or a shipped cell's name, docs/cell.md) distils in that cell:
the poses are drawn in its data-generation box (``ranges.data``; the moves from its
episode box with its step sizes), the frames are rendered with its camera (pose,
intrinsics, resolution), arm and marker, and read by the estimator with its intrinsics
and marker side. config.json records the cell (``cell``: name, file, image size, boxes,
``view_sha256``), and the surrogate refuses any other cell (``squeeze_jax.distill.cell``).
Without --cell: the shipped Gen3 Lite scene at 640x480, as before.

``module:function`` is imported because you named it on this command line; a name in a
file (a surrogate's or a run's config.json) is never imported
(``squeeze_jax.perception.image_estimators``).

Then: python train.py [--cell FILE] --estimator distilled --estimator-path DIR[/NAME]
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="distill.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--image-estimator",
        nargs="+",
        required=True,
        metavar="NAME|module:function",
        help="marker, keypoint_cnn, keypoint_cnn_tta, keypoint_cnn_rgbd, or module:function with "
        "estimate(frame, scene) -> (T_C_E_hat, valid)",
    )
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument(
        "--cell",
        default=None,
        metavar="FILE",
        help="a cell file (docs/cell.md) or a shipped cell's name (gen3_lite, ur5e): render "
        "and fit in that cell (default: the shipped Gen3 Lite scene)",
    )
    ap.add_argument("--poses", type=int, default=20_000, help="fit poses (default 20000)")
    ap.add_argument("--seed", type=int, default=0, help="pose and noise seed (default 0)")
    ap.add_argument(
        "--repeat", type=int, default=500, help="fit poses rendered with several draws (500)"
    )
    ap.add_argument("--draws", type=int, default=3, help="noise draws at those (default 3)")
    ap.add_argument("--heldout", type=int, default=1000, help="held-out poses (default 1000)")
    ap.add_argument(
        "--move-starts",
        type=int,
        default=150,
        help="held-out episode starts for the per-move validation, 12 moves each (default 150)",
    )
    ap.add_argument(
        "--family",
        default=None,
        help="estimator family whose action steps and agent recipe the surrogate uses "
        "(default: marker for marker, keypoint for keypoint_cnn and keypoint_cnn_tta, depth "
        "otherwise)",
    )
    ap.add_argument(
        "--along",
        type=Path,
        default=None,
        metavar="RUN",
        help="also render the states the agent in RUN (trained on a surrogate) visits and "
        "the 12 moves from each, and fit to those too (DAgger-style; see docs/distill.md)",
    )
    ap.add_argument("--along-episodes", type=int, default=300, help="its episodes rolled out (300)")
    ap.add_argument(
        "--along-states", type=int, default=900, help="visited states kept, 13 renders each (900)"
    )
    ap.add_argument("--along-round", type=int, default=0, help="round: its episode keys (0)")
    ap.add_argument("--fit-steps", type=int, default=None, help="optimizer steps of the fit")
    ap.add_argument("--workers", type=int, default=1, help="render processes (default 1)")
    ap.add_argument("--collect-only", action="store_true", help="render and estimate, no fit")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    from squeeze_jax.distill import pipeline as P
    from squeeze_jax.distill.model import SurrogateError
    from squeeze_jax.perception.image_estimators import CollectError, import_image_estimator

    for name in (
        "poses",
        "heldout",
        "move_starts",
        "draws",
        "workers",
        "along_episodes",
        "along_states",
    ):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')}: must be >= 1")
    if args.repeat < 0 or args.repeat > args.poses:
        ap.error("--repeat: between 0 and --poses")
    if args.along is not None and not (args.along / "policy.msgpack").is_file():
        ap.error(f"--along: {args.along} holds no trained agent (policy.msgpack)")
    along = None
    if args.along is not None:
        along = {
            "policy": args.along,
            "episodes": args.along_episodes,
            "states": args.along_states,
            "round": args.along_round,
        }
    command = "python distill.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    t0 = time.time()
    in_cell = {} if args.cell is None else {"cell": args.cell}
    if args.cell is not None:
        from squeeze_jax.robot.cell import load_cell

        try:
            cell = load_cell(args.cell)  # checked once here; the stages reuse it
        except ValueError as e:  # CellError names the file and the field
            ap.error(f"--cell: {e}")
        print(
            f"distilling in cell {cell.name!r} ({cell.path}): "
            f"{'x'.join(map(str, cell.scene.image_size))}, marker {cell.scene.marker_side:g} m",
            flush=True,
        )
    try:
        for spec in args.image_estimator:  # the user's own module:function: imported here
            import_image_estimator(spec)
        jobs = P.plan_jobs(args.image_estimator, args.out, family=args.family, **in_cell)
    except CollectError as e:
        ap.error(str(e))
    try:
        P.run(
            jobs,
            seed=args.seed,
            poses=args.poses,
            repeat=args.repeat,
            draws=args.draws,
            heldout=args.heldout,
            move_starts=args.move_starts,
            workers=args.workers,
            fit_steps=args.fit_steps,
            collect_only=args.collect_only,
            progress=not args.no_progress,
            command=command,
            along=along,
            **in_cell,
        )
    except (CollectError, SurrogateError, FileNotFoundError, PermissionError) as e:
        print(f"distill.py: error: {e}", file=sys.stderr)
        return 2
    print(f"done in {time.time() - t0:.0f} s")
    return 0
