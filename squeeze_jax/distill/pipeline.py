"""The whole distillation (``distill.py``): plan, render and estimate, fit, validate.

Each estimator gets a folder; estimators that read the same frames are collected together
(one render per sample). Every stage writes its files atomically and the sample shards
resume, so rerunning the command after an interruption redoes only what is missing.

``cell`` (``distill.py --cell FILE``): everything happens in that cell: the poses are its
scene's in its boxes (``plan``), the frames are rendered with its camera and read with its
intrinsics and marker side (``collect``), the moves are its environment's with its step
sizes (where the cell gives them), the validation's hand-eye errors are against its
camera, and ``config.json`` records it (``cell.cell_record``), so that the distilled
estimator refuses any other cell. Without one, the shipped Gen3 Lite scene, as before.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from squeeze_jax.distill import cell as D
from squeeze_jax.distill import collect as C
from squeeze_jax.distill import plan
from squeeze_jax.estimators import families
from squeeze_jax.perception.image_estimators import FAMILY_OF

__all__ = ["Job", "plan_jobs", "run", "FAMILY_OF", "collect_all"]


@dataclasses.dataclass
class Job:
    spec: str
    name: str
    folder: Path
    family: str
    marker: bool
    depth: bool
    # The cell's action steps (step_t m, step_r rad) where it gives them (None: the family's).
    cell_steps: tuple = (None, None)

    @property
    def steps(self) -> tuple[float, float]:
        _, st, sr = families.FAMILIES[self.family]
        ct, cr = self.cell_steps
        return float(st if ct is None else ct), float(sr if cr is None else cr)


def plan_jobs(specs, out, family=None, cell=None) -> list[Job]:
    """One ``Job`` per image estimator of ``specs`` (its folder under ``out``, its family,
    how to render for it); with ``cell``, its step sizes are the cell's where it gives
    them (as ``train.py --cell`` takes them)."""
    specs = list(specs)
    steps = (None, None)
    if cell is not None:
        c = D.load(cell)
        steps = (c.step_t, c.step_r)
    if len(set(specs)) != len(specs):
        raise C.CollectError(f"image estimator: listed twice in {specs}")
    jobs = []
    for s in specs:
        est = C.resolve(s)
        fam = family or FAMILY_OF.get(s, "depth")
        if fam not in families.FAMILIES:
            raise C.CollectError(f"family: one of {sorted(families.FAMILIES)}, got {fam!r}")
        name = C.spec_name(s)
        folder = Path(out) if len(specs) == 1 else Path(out) / name
        jobs.append(Job(s, name, folder, fam, *C.render_settings(est), cell_steps=steps))
    return jobs


def _groups(jobs):
    g: dict = {}
    for j in jobs:
        g.setdefault((j.marker, j.depth), []).append(j)
    return list(g.values())


def collect_all(
    jobs,
    *,
    seed,
    poses,
    repeat,
    draws,
    heldout,
    move_starts,
    workers,
    progress,
    renderer=None,
    cell=None,
):
    """Render and estimate the three sample sets for every job (in ``cell``, if given);
    returns per job name {"train": samples, "heldout": samples, "moves": samples} and the
    plans."""
    # The cell only where given: without one, every call is the one it always was.
    in_cell = {} if cell is None else {"cell": D.load(cell)}
    sets = {
        "train": plan.train_set(seed, poses, repeat, draws, **in_cell),
        "heldout": plan.heldout_set(seed, heldout, **in_cell),
    }
    out: dict = {j.name: {} for j in jobs}
    for group in _groups(jobs):
        steps = sorted({j.steps for j in group})
        sets_g = dict(sets, moves=plan.move_set(seed, move_starts, steps, **in_cell))
        for split, s in sets_g.items():
            res = C.collect(
                [j.spec for j in group],
                s.q,
                s.seeds,
                [j.folder for j in group],
                split,
                workers=workers,
                progress=progress,
                renderer=renderer,
                **({} if cell is None else {"cell": cell}),
            )
            for j, r in zip(group, res):
                r.update(pose_index=s.pose_index, draw=s.draw)
                out[j.name][split] = r
                out[j.name][f"{split}_plan"] = s
        for j in group:
            out[j.name]["move_steps"] = [list(x) for x in steps]
    return out


def run(
    jobs,
    *,
    seed=0,
    poses=20_000,
    repeat=500,
    draws=3,
    heldout=1000,
    move_starts=150,
    workers=1,
    fit_steps=None,
    fit_kwargs=None,
    collect_only=False,
    progress=True,
    command="",
    renderer=None,
    along=None,
    cell=None,
):
    """Collect, fit and validate every job; returns the collected data per job name.

    ``renderer`` replaces MuJoCo's renderer (see ``collect.collect``); ``fit_kwargs`` go
    to ``model.fit`` (e.g. a smaller ``hidden``). ``along``: ``{"policy": run folder,
    "episodes": N, "states": M, "round": r}`` also renders the states that agent visits
    on its surrogate and the 12 moves from each (``along.along_set``), and fits to the
    base samples and those together. ``cell``: a cell file or a shipped cell's name (or a
    ``Cell`` with its file) to distil in (see the module docstring)."""
    record = None if cell is None else D.cell_record(cell, None if hasattr(cell, "scene") else cell)
    data = collect_all(
        jobs,
        seed=seed,
        poses=poses,
        repeat=repeat,
        draws=draws,
        heldout=heldout,
        move_starts=move_starts,
        workers=workers,
        progress=progress,
        renderer=renderer,
        cell=cell,
    )
    if along is not None:
        _collect_along(
            jobs,
            data,
            along,
            seed=seed,
            workers=workers,
            progress=progress,
            renderer=renderer,
            cell=cell,
        )
    for j in jobs:
        d = data[j.name]
        for split in ("train", "heldout", "moves") + (("along",) if along else ()):
            st = np.bincount(d[split]["status"], minlength=len(C.STATUS))
            print(
                f"{j.name} {split}: {len(d[split]['valid'])} samples, valid "
                f"{100 * d[split]['valid'].mean():.1f} %, "
                + ", ".join(f"{C.STATUS[k]} {v}" for k, v in enumerate(st) if v and k),
                flush=True,
            )
    if collect_only:
        return data
    from squeeze_jax.distill import model, validate

    for j in jobs:
        d = data[j.name]
        settings = {
            "spec": j.spec if isinstance(j.spec, str) else j.name,
            "name": j.name,
            "family": j.family,
            "step_t": j.steps[0],
            "step_r": j.steps[1],
            "render": {"marker": j.marker, "depth": j.depth},
            "seed": seed,
            "poses": poses,
            "repeat": repeat,
            "draws": draws,
            "heldout": heldout,
            "move_starts": move_starts,
            "move_steps": d["move_steps"],
            "command": command,
        }
        if record is not None:
            settings["cell"] = record
        train = d["train"]
        if along is not None:
            settings["along"] = {
                **{k: along[k] for k in ("episodes", "states", "round")},
                "policy": str(along["policy"]),
                "samples": int(len(d["along"]["valid"])),
            }
            train = {k: np.concatenate([train[k], d["along"][k]]) for k in train}
        try:
            fitted = model.fit_and_save(
                j.folder,
                train,
                settings,
                steps=fit_steps,
                progress=progress,
                **(fit_kwargs or {}),
            )
        except model.SurrogateError as e:
            raise model.SurrogateError(_fit_failure(j, train, e)) from e
        if cell is None:
            validate.validate_and_save(j.folder, fitted, d, j.steps)
        else:
            validate.validate_and_save(j.folder, fitted, d, j.steps, scene=D.load(cell).scene)
    return data


def _fit_failure(job, train, e) -> str:
    """``job``'s fit failed with ``e``: the message, with the samples' statuses and the
    likely cause."""
    st = np.bincount(train["status"], minlength=len(C.STATUS))
    seen = ", ".join(f"{C.STATUS[k]} {int(v)}" for k, v in enumerate(st) if v)
    few = np.mean(train["valid"]) < 0.05  # the estimator found next to nothing
    hint = C.render_hint(job.marker, job.depth) if few else ""
    return (
        f"{job.folder}: {e} (image estimator {job.spec if isinstance(job.spec, str) else job.name}"
        f", {len(train['valid'])} samples: {seen}; its messages: "
        f"{job.folder}/samples/*_messages.txt). {hint}"
    ).strip()


def _collect_along(jobs, data, along, *, seed, workers, progress, renderer, cell=None):
    """Render the agent's visited states and their moves for every job (``data[name]
    ["along"]``, with ``along_plan``); the agent must have trained in the same cell."""
    from squeeze_jax.distill.along import along_set
    from squeeze_jax.rl.run_config import read_config

    agent_cell = read_config(Path(along["policy"]) / "config.json").env.cell
    if agent_cell is not None and (Path(along["policy"]) / "cell.yaml").exists():
        agent_cell = str(Path(along["policy"]) / "cell.yaml")  # as load_policy reads it
    if D.view_sha256(D.scene_of(agent_cell)) != D.view_sha256(D.scene_of(cell)):
        here = "the shipped Gen3 Lite scene" if cell is None else f"cell {cell}"
        there = "the shipped Gen3 Lite scene" if agent_cell is None else f"cell {agent_cell}"
        raise C.CollectError(
            f"--along: {along['policy']} trained in {there}, not in {here}: its visited "
            "states belong to another camera"
        )

    s = along_set(
        along["policy"],
        seed=seed,
        round_=along["round"],
        episodes=along["episodes"],
        max_states=along["states"],
    )
    for group in _groups(jobs):
        res = C.collect(
            [j.spec for j in group],
            s.q,
            s.seeds,
            [j.folder for j in group],
            f"along{along['round']}",
            workers=workers,
            progress=progress,
            renderer=renderer,
            **({} if cell is None else {"cell": cell}),
        )
        for j, r in zip(group, res):
            r.update(pose_index=s.pose_index, draw=s.draw)
            data[j.name]["along"] = r
            data[j.name]["along_plan"] = s
