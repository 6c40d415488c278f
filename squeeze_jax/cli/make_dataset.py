"""Render the keypoint dataset (squeeze_jax.perception.dataset) into shards.

    python make_dataset.py --out data/keypoints             # 8000 / 500 / 500 frames
    python make_dataset.py --out data/keypoints --resume    # finish an interrupted run
    python make_dataset.py --out data/keypoints --preview 8 # docs/figures/keypoint_dataset.png
    python make_dataset.py --cell ur5e --out data/keypoints_ur5e   # a cell's scene
    python make_dataset.py --plate-fraction 0.35 --held-fraction 0.35 --out data/kp_occ

``--cell FILE`` (a cell file, or a shipped cell's name) renders that cell: its arm, its
camera at its resolution and intrinsics, poses in its data box (``ranges.data``); without
it the shipped Gen3 Lite scene at 640x480.

``--preview N`` draws the first N training frames (from the dataset at --out if it is
complete, else rendered here, identically) and writes nothing else.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from squeeze_jax.perception import dataset


def main(argv=None) -> int:
    d = dataset.DatasetConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="data/keypoints", help="dataset folder")
    p.add_argument("--train", type=int, default=d.train)
    p.add_argument("--val", type=int, default=d.val)
    p.add_argument("--test", type=int, default=d.test)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--workers", type=int, default=2, help="render processes")
    p.add_argument("--shard-size", type=int, default=d.shard_size)
    p.add_argument("--nominal-fraction", type=float, default=d.nominal_fraction)
    p.add_argument(
        "--plate-fraction",
        type=float,
        default=d.plate_fraction,
        help="share of frames that draw the target plate on the gripper (default 0)",
    )
    p.add_argument(
        "--held-fraction",
        type=float,
        default=d.held_fraction,
        help="share of frames with an occluder held across the gripper (default 0)",
    )
    p.add_argument(
        "--cell",
        default=None,
        metavar="FILE",
        help="a cell file (or a shipped cell's name, e.g. ur5e); default the shipped scene",
    )
    p.add_argument("--resume", action="store_true", help="keep valid shards already written")
    p.add_argument(
        "--preview",
        type=int,
        default=0,
        metavar="N",
        help="only write a PNG grid of the first N training examples",
    )
    p.add_argument("--preview-path", default="docs/figures/keypoint_dataset.png")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        if a.cell is not None:
            from squeeze_jax.robot.cell import load_cell

            load_cell(dataset.cell_path(a.cell))  # with its checks, once (CellError)
        config = dataset.DatasetConfig(
            train=a.train,
            val=a.val,
            test=a.test,
            seed=a.seed,
            shard_size=a.shard_size,
            nominal_fraction=a.nominal_fraction,
            plate_fraction=a.plate_fraction,
            held_fraction=a.held_fraction,
            cell=a.cell,
        )
    except ValueError as e:
        p.error(str(e))
    if a.preview:
        try:
            meta = json.loads((Path(a.out) / "meta.json").read_text())
            same = meta.get("complete") and meta["params"] == config.to_dict()
        except (OSError, ValueError, KeyError):
            same = False
        if same and a.train >= a.preview:
            full = dataset.load_split(a.out, "train")
            ex = {k: v[: a.preview] for k, v in full.items()}
        else:
            ex = dataset.make_examples(config, "train", a.preview)
        print(dataset.preview_figure(ex, a.preview_path, a.preview, config))
        return 0
    meta = dataset.generate(
        a.out,
        config,
        workers=a.workers,
        resume=a.resume,
        command=" ".join(["python", "make_dataset.py", *(sys.argv[1:] if argv is None else argv)]),
        progress=not a.no_progress,
    )
    print(
        json.dumps(
            {
                "out": a.out,
                **meta["run"],
                "counts": {s: v["count"] for s, v in meta["splits"].items()},
            }
        )
    )
    return 0
