"""The marker image path in a cell the project does not ship, from the command line.

The test writes a cell: the UR5e's arm (``cells/ur5e.yaml``'s MJCF and boxes) with the
camera moved to the side (1.35 m out, 0.35 m across, 0.62 m up, aimed at the episode box),
an 800x600 camera with intrinsics to match (fx = fy = 560, principal point at the centre)
and a 12 cm marker. At CI-size settings it runs

    distill.py --cell FILE --image-estimator marker      (the rendered ArUco pipeline's errors)
    train.py --cell FILE --estimator distilled --estimator-path DIR
    eval.py --model RUN --render --cell FILE             (rendered images in the run's cell)

and checks that the surrogate's config.json names the cell, that the frames are the
cell's 800x600 ones read with its intrinsics (the marker is found on them; the Gen3
Lite's detector refuses a frame of another size), that the rendered report names the
cell and its video is 800x600, and that a surrogate of another cell is refused by
train.py, by the estimator itself and by eval.py --cell.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest
import yaml

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.distill import collect as C
from squeeze_jax.distill.model import SurrogateError
from squeeze_jax.robot.view import view_sha256
from squeeze_jax.testing.cells import SIDE_CELL_NAME, SIDE_CELL_SIZE

ROOT = Path(__file__).resolve().parents[2]
NAME, SIZE = SIDE_CELL_NAME, SIDE_CELL_SIZE

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(side_cell_file, tmp_path_factory):
    """The three commands in the test's cell: (surrogate folder, run folder, eval folder)."""
    from squeeze_jax.cli import distill, train
    from squeeze_jax.cli import eval as eval_py

    base = tmp_path_factory.mktemp("image_path")
    sur, run, ev = base / "marker", base / "agent", base / "eval"
    rc = distill.main(
        [
            "--cell", str(side_cell_file), "--image-estimator", "marker", "--out", str(sur),
            "--poses", "30", "--repeat", "5", "--draws", "2", "--heldout", "10",
            "--move-starts", "1", "--fit-steps", "40", "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    rc = train.main(
        [
            "--cell", str(side_cell_file), "--estimator", "distilled", "--estimator-path", str(sur),
            "--steps", "16", "--num-envs", "2", "--chunk-steps", "8", "--learning-starts", "8",
            "--batch-size", "8", "--hidden", "16", "16", "--out", str(run), "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    rc = eval_py.main(
        [
            "--model", str(run), "--render", "--cell", str(side_cell_file), "--episodes", "2",
            "--methods", "agent", "--table4-calibrations", "0", "--video", "1",
            "--out", str(ev),
        ]
    )  # fmt: skip
    assert rc == 0
    return sur, run, ev


def test_the_surrogate_is_fitted_in_the_cell(side_cell_file, runs):
    sur, _, _ = runs
    cell = sj.load_cell(side_cell_file)
    cfg = json.loads((sur / "config.json").read_text())
    rec = cfg["cell"]
    assert rec["name"] == NAME and rec["file"] == str(side_cell_file)
    assert rec["image_size"] == list(SIZE) and rec["marker_side"] == pytest.approx(0.12)
    assert rec["view_sha256"] == view_sha256(cell.scene)
    assert rec["view_sha256"] != view_sha256(sj.load_scene())
    assert rec["data"]["low"] == pytest.approx(list(cell.data_ranges.low))
    assert cfg["spec"] == "marker" and cfg["render"] == {"marker": True, "depth": False}
    # The poses are the cell's (its data box, its arm), their truth its camera's, and the
    # marker is found on the 800x600 frames with the cell's K: the Gen3 Lite's detector
    # would refuse every one of them (status 2: a frame of another size than its K's).
    train = C.load_samples(sur, "train")
    T_C_E = C.true_T_C_E(train["q"], cell.scene)
    np.testing.assert_allclose(train["T_C_E"], T_C_E, atol=1e-9)
    assert train["valid"].mean() > 0.7, np.bincount(train["status"])
    assert not np.any(train["status"] == 2)
    T_R_E = np.linalg.inv(np.asarray(cell.scene.T_C_R, np.float64)) @ train["T_C_E"]
    pose_in_box = (T_R_E[:, :3, 3] >= np.asarray(cell.data_ranges.low[:3]) - 1e-3) & (
        T_R_E[:, :3, 3] <= np.asarray(cell.data_ranges.high[:3]) + 1e-3
    )
    assert pose_in_box.all()


def test_the_agent_trains_on_it_and_is_evaluated_on_the_cells_frames(side_cell_file, runs):
    sur, run, ev = runs
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env"]["cell"] == str(side_cell_file)
    assert cfg["env"]["estimator_params"] == {"path": str(sur)}
    assert yaml.safe_load((run / "cell.yaml").read_text())["name"] == NAME
    rep = json.loads((ev / "rendered" / "report.json").read_text())
    meta = rep["meta"]
    assert meta["cell"]["name"] == NAME and meta["cell"]["trained_with"] == str(side_cell_file)
    assert meta["cell"]["image_size"] == list(SIZE)
    assert meta["cell"]["view_sha256"] == view_sha256(sj.load_cell(side_cell_file).scene)
    assert meta["image_estimator"] == "marker" and meta["valid_initial"] > 0
    md = (ev / "rendered" / "report.md").read_text()
    assert f"Cell: `{NAME}`" in md and "rendered 800x600 image" in md
    video = cv2.VideoCapture(str(ev / "rendered" / "videos" / "episode_000.mp4"))
    ok, frame = video.read()
    video.release()
    assert ok and frame.shape == (SIZE[1], SIZE[0], 3)


def test_a_surrogate_of_another_cell_is_refused(side_cell_file, runs, capsys):
    from squeeze_jax.cli import eval as eval_py
    from squeeze_jax.cli import train

    sur, run, _ = runs
    shipped = ROOT / "models" / "distilled" / "marker"  # the Gen3 Lite's, no cell record
    tiny = ["--steps", "16", "--num-envs", "2", "--no-progress"]
    # train.py: the Gen3 Lite's surrogate in this cell, and this cell's without --cell.
    for k, (argv, said) in enumerate(
        (
            (["--cell", str(side_cell_file), "--estimator-path", str(shipped)], "the shipped Gen3"),
            (["--estimator-path", str(sur)], f"cell '{NAME}'"),
        )
    ):
        out = sur.parent / f"refused{k}"
        with pytest.raises(SystemExit) as e:
            train.main(["--estimator", "distilled", *argv, *tiny, "--out", str(out)])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert f"this surrogate was distilled in {said}" in err, err
        assert "python distill.py" in err and not out.exists()
    # The estimator itself, on a concrete scene of another cell (as make_env runs it).
    est = estimators.make("distilled", path=str(sur))
    gen3, own = sj.load_scene(), sj.load_cell(side_cell_file).scene
    with pytest.raises(SurrogateError, match=f"distilled in cell '{NAME}'"):
        est(jax.random.PRNGKey(0), gen3, np.asarray(gen3.q_home)[None])
    T, _ = est(jax.random.PRNGKey(0), own, np.asarray(own.q_home)[None])  # its own: fine
    assert np.all(np.isfinite(np.asarray(T)))
    # eval.py --cell: a cell other than the run's is refused.
    rc = eval_py.main(["--model", str(run), "--cell", "ur5e", "--episodes", "1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "not in cell 'ur5e'" in err and "evaluated in its own cell" in err
