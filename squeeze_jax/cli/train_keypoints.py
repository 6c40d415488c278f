"""Train the two-stage keypoint network (the DOPE analogue) on rendered shards.

    python make_dataset.py                      # data/keypoints: 8000 / 500 / 500 frames
    python train_keypoints.py                   # -> models/keypoint_cnn (the shipped network)
    python train_keypoints.py --steps 200 --out /tmp/kp-test   # a quick try
    python make_dataset.py --cell ur5e --out data/kp_ur5e
    python train_keypoints.py --cell ur5e --data data/kp_ur5e --out models/kp_ur5e

Writes to --out: keypoint_net.msgpack (both stages' weights, what
``squeeze_jax.perception.keypoints.load_weights`` reads), config.json (the configuration,
the data, the final validation errors), log.jsonl, loss_curve.png, and checkpoint.msgpack
(written atomically at every validation; a run that is interrupted resumes from it when
started again with the same arguments). A thin CLI over
``squeeze_jax.perception.keypoint_training``.

The input sizes follow the dataset (its frames' resolution); the frame shape (H, W) and
the dataset's cell are recorded in the weights' meta and config.json, and the network
then reads frames of that size only. ``--cell FILE`` (a cell file or a shipped cell's
name) must be the cell the dataset was rendered in (an error otherwise).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    from squeeze_jax.perception.keypoint_training import KeypointTrainConfig

    d = KeypointTrainConfig()
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--data", type=Path, default=Path("data/keypoints"), help="make_dataset.py's --out"
    )
    ap.add_argument("--out", type=Path, default=Path("models/keypoint_cnn"))
    ap.add_argument(
        "--cell",
        default=None,
        metavar="FILE",
        help="the cell the dataset was rendered in (checked against its meta.json)",
    )
    for f in dataclasses.fields(KeypointTrainConfig):
        ap.add_argument(
            "--" + f.name.replace("_", "-"), type=type(getattr(d, f.name)), default=None
        )
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    overrides = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(KeypointTrainConfig)
        if getattr(args, f.name) is not None
    }
    try:
        cfg = dataclasses.replace(d, **overrides)
        cfg.validate()
    except ValueError as e:
        ap.error(str(e))

    from squeeze_jax.perception import keypoint_training
    from squeeze_jax.perception.dataset import DatasetError

    command = "python train_keypoints.py " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    t0 = time.time()
    try:
        final = keypoint_training.run(
            cfg,
            args.data,
            args.out,
            progress=not args.no_progress,
            command=command.strip(),
            cell=args.cell,
        )
    except (DatasetError, FileNotFoundError, ValueError) as e:
        print(f"train_keypoints.py: error: {e}", file=sys.stderr)
        return 2
    print(
        f"validation: keypoint error median {final['kp_err_px_median']:.2f} px, "
        f"P90 {final['kp_err_px_p90']:.2f} px; coarse centroid median "
        f"{final['centroid_coarse_err_px_median']:.2f} px"
    )
    print(f"wrote {args.out}/keypoint_net.msgpack in {time.time() - t0:.0f} s")
    return 0
