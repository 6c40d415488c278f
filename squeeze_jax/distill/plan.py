"""Which poses a distillation renders: the fit set, the held-out set and the move set.

* ``train``: ``n`` valid poses in the data-generation ranges (``dataset.DATA_RANGES``, wider
  than the episodes' so that the agent's moves stay inside), one noise draw each, and
  ``draws`` draws at the first ``n_repeat`` (the estimator's repeatability).
* ``heldout``: ``n_heldout`` other valid poses in the same ranges, two draws each (per-pose
  validation; the two draws give the real estimator's own draw-to-draw ceiling).
* ``moves``: ``n_starts`` episode start poses (``PAPER_RANGES``, as ``env.reset`` draws
  them) and where each of the 12 moves of the environment takes them, for every action
  step size asked for, two draws each (per-move validation).

Pose keys are ``PRNGKey(seed * 10 + 1)`` (train), ``+ 2`` (held-out) and ``+ 3`` (moves):
disjoint from training, evaluation (``PRNGKey(1_000_003 + s)``) and validation keys.

``cell`` (a ``Cell``, ``distill.py --cell``): the poses are drawn in that cell's scene, its
data-generation box (``cell.data_ranges``) for the fit and held-out sets and its episode
box (``cell.ranges``) for the move set's starts, with the same keys and the same block
scheme as ``dataset.sample_poses``. Without one, the shipped scene and boxes, as before.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SampleSet", "train_set", "heldout_set", "move_set", "sample_cell_poses", "SPLITS"]

SPLITS = {"train": 0, "heldout": 1, "moves": 2}


class SampleSet(NamedTuple):
    q: np.ndarray  # (M, 6) the configuration of each sample
    pose_index: np.ndarray  # (M,) which pose it is
    draw: np.ndarray  # (M,) which noise draw
    seeds: np.ndarray  # (M,) the image-noise seed
    extra: dict  # split-specific arrays (per pose, or per sample)


def _pose_key(seed: int, split: str) -> int:
    return int(seed) * 10 + 1 + SPLITS[split]


def _expand(q_pose, draws_per_pose, seed, split) -> SampleSet:
    from squeeze_jax.distill.collect import frame_seed

    idx = np.repeat(np.arange(len(q_pose)), draws_per_pose)
    draw = np.concatenate([np.arange(d) for d in draws_per_pose]) if len(idx) else idx
    # Draw-major order: every pose's first draw comes before any second draw, so a
    # partial collection already covers the poses.
    order = np.lexsort((idx, draw))
    idx, draw = idx[order], draw[order]
    seeds = frame_seed(seed, SPLITS[split], idx, draw)
    return SampleSet(q_pose[idx], idx, draw, seeds, {})


_JITTED: dict = {}  # the jitted samplers and move environments, kept for the process


def _cell_sampler(cell, block: int):
    """The jitted ``sample_initial`` of ``cell``'s scene in its data box (kept per cell)."""
    import jax

    from squeeze_jax.distill.cell import view_sha256
    from squeeze_jax.robot import sampling

    r = cell.data_ranges
    k = ("cell_sampler", view_sha256(cell.scene), tuple(r.low), tuple(r.high), block)
    if k not in _JITTED:
        scene = cell.scene
        _JITTED[k] = jax.jit(lambda key: sampling.sample_initial(scene, key, block, ranges=r))
    return _JITTED[k]


def sample_cell_poses(cell, key_seed: int, n: int, block: int = 256, max_blocks: int = 10000):
    """``n`` valid configurations of ``cell``'s scene in its data box, as
    ``dataset.sample_poses`` draws them in the shipped scene (block ``b`` from
    ``fold_in(PRNGKey(key_seed), b)``, invalid samples dropped): q (n, n_joints) and pose6
    (n, 6), float64."""
    from squeeze_jax.robot import sampling

    f = _cell_sampler(cell, block)
    return sampling.collect_valid(
        f, key_seed, n, cell.scene.n_joints, max_blocks=max_blocks, who="sample_cell_poses"
    )


def _poses(seed: int, split: str, n: int, cell):
    if cell is not None:
        return sample_cell_poses(cell, _pose_key(seed, split), n)
    from squeeze_jax.perception.dataset import DATA_RANGES, sample_poses

    return sample_poses(_pose_key(seed, split), n, DATA_RANGES)


def train_set(seed: int, n: int, n_repeat: int = 500, draws: int = 3, *, cell=None) -> SampleSet:
    q, pose6 = _poses(seed, "train", n, cell)
    per = np.ones(n, int)
    per[: min(n_repeat, n)] = draws
    s = _expand(q, per, seed, "train")
    return s._replace(extra={"pose6": pose6})


def heldout_set(seed: int, n: int = 1000, draws: int = 2, *, cell=None) -> SampleSet:
    q, pose6 = _poses(seed, "heldout", n, cell)
    s = _expand(q, np.full(n, draws), seed, "heldout")
    return s._replace(extra={"pose6": pose6})


def move_set(
    seed: int, n_starts: int, steps: list[tuple[float, float]], draws: int = 2, *, cell=None
) -> SampleSet:
    """Start poses and their moves. ``steps`` lists (step_t m, step_r rad) settings; the 6
    translation moves are shared between settings with the same step_t. ``cell``: the
    starts and moves are ``env.reset``'s and ``env.move``'s in that cell (its scene and
    episode box), as ``train.py --cell`` builds the environment.

    ``extra``: ``configs`` (n_starts, C, 6) the start (column 0) and moved configurations;
    ``feasible`` (n_starts, C); ``moves`` {(step_t, step_r): (12,) column of each action}.
    """
    import jax

    from squeeze_jax.rl.env import EnvConfig, make_env

    cols, moves, qs, feas = {}, {}, [], []
    key = jax.random.PRNGKey(_pose_key(seed, "moves"))
    state0 = None
    for st, sr in steps:
        k = ("move_env", float(st), float(sr))
        if cell is not None:
            from squeeze_jax.distill.cell import view_sha256

            k += (view_sha256(cell.scene), tuple(cell.ranges.low), tuple(cell.ranges.high))
        if k not in _JITTED:  # kept for the process: a second move set retraces nothing
            if cell is None:
                env = make_env(EnvConfig(estimator="zero_shot", step_t=float(st), step_r=float(sr)))
            else:
                env = make_env(
                    EnvConfig(
                        estimator="zero_shot",
                        ranges=cell.ranges,
                        obs_ref_rpy_R=cell.obs_ref_rpy_R,
                        step_t=float(st),
                        step_r=float(sr),
                    ),
                    scene=cell.scene,
                )
            _JITTED[k] = (
                jax.jit(jax.vmap(env.reset)),
                jax.jit(jax.vmap(env.move, in_axes=(0, None))),
            )
        reset, mv = _JITTED[k]
        if state0 is None:
            state0, _ = reset(jax.random.split(key, n_starts))
            qs.append(np.asarray(state0.q, np.float64))
            feas.append(np.asarray(state0.reset_ok, bool))
        table = []
        for a in range(12):
            tag = ("t", float(st), a) if a < 6 else ("r", float(sr), a)
            if tag not in cols:
                m = mv(state0, np.int32(a))
                cols[tag] = len(qs)
                qs.append(np.asarray(m.q, np.float64))
                feas.append(np.asarray(m.feasible, bool))
            table.append(cols[tag])
        moves[(float(st), float(sr))] = np.array(table)
    configs = np.stack(qs, 1)  # (n_starts, C, n_joints)
    feasible = np.stack(feas, 1)
    C = configs.shape[1]
    s = _expand(configs.reshape(-1, configs.shape[-1]), np.full(n_starts * C, draws), seed, "moves")
    return s._replace(extra={"configs": configs, "feasible": feasible, "moves": moves})
