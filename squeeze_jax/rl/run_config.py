"""A training run's configuration on disk: ``RunConfig``, config.json and the cell copy.

``config_to_dict`` / ``config_from_dict`` give config.json's form (``FORMAT_VERSION``),
``read_config`` reads and validates a run's config.json, ``config_diff`` names the fields
where two configurations differ, and ``save_cell`` copies the cell file a run trained in
into its folder. Errors about a run folder's files are ``RunError`` (a ``SchemaError``, so a
``ValueError``), whose message starts with the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from squeeze_jax.core.io import write_text
from squeeze_jax.core.schema import SchemaError, read_text
from squeeze_jax.rl import sac
from squeeze_jax.rl.env import EnvConfig
from squeeze_jax.robot.sampling import PoseRanges

__all__ = [
    "FORMAT_VERSION",
    "RunError",
    "RunConfig",
    "save_cell",
    "config_to_dict",
    "config_from_dict",
    "read_config",
    "config_diff",
]

FORMAT_VERSION = 1


class RunError(SchemaError):
    """A run folder's file that cannot be used; the message starts with the file."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A training run's configuration: the environment's, SAC's and the training seed."""

    env: EnvConfig = EnvConfig()
    sac: sac.SACConfig = sac.SACConfig()
    seed: int = 0

    def validate(self):
        self.env.validate()
        self.sac.validate()
        if not isinstance(self.env.estimator, str):
            raise ValueError("env.estimator: a run on disk needs a family name, not a function")


def save_cell(cell_path, out: Path) -> Path:
    """Copy a cell file into the run folder as ``cell.yaml``, its ``mjcf`` made relative
    to the folder (and its ``name`` written where the file had none: the original's
    stem), so that ``load_policy`` (and eval.py) read the cell the run used."""
    import yaml

    from squeeze_jax.robot.cell import load_cell

    cell = load_cell(cell_path, check=False)
    spec = dict(cell.spec)
    if spec.get("name") is None:  # the copy keeps the cell's name, not "cell" (its stem)
        spec.pop("name", None)
        spec = {"name": cell.name, **spec}
    mjcf = (Path(cell.path).parent / spec["mjcf"]).resolve()
    spec["mjcf"] = os.path.relpath(mjcf, Path(out).resolve())
    dest = Path(out) / "cell.yaml"
    head = f"# The cell this run trained in (a copy of {cell_path}, mjcf relative to here).\n"
    write_text(dest, head + yaml.safe_dump(spec, sort_keys=False))
    return dest


def config_to_dict(cfg: RunConfig) -> dict:
    env = dataclasses.asdict(cfg.env)
    env["ranges"] = {"low": list(cfg.env.ranges.low), "high": list(cfg.env.ranges.high)}
    env["estimator_params"] = dict(cfg.env.estimator_params)
    s = dataclasses.asdict(cfg.sac)
    return {"format": FORMAT_VERSION, "seed": cfg.seed, "env": env, "sac": s}


def config_from_dict(d: dict) -> RunConfig:
    if d.get("format") != FORMAT_VERSION:
        raise ValueError(f"config: unsupported format {d.get('format')!r}")
    env = dict(d["env"])
    env["ranges"] = PoseRanges(tuple(env["ranges"]["low"]), tuple(env["ranges"]["high"]))
    env["estimator_params"] = tuple(sorted(env["estimator_params"].items()))
    for k in ("obs_ref_rpy_R", "obs_ref_rpy_C"):
        env[k] = tuple(env[k])
    s = dict(d["sac"])
    s["hidden"] = tuple(s["hidden"])
    return RunConfig(EnvConfig(**env), sac.SACConfig(**s), int(d["seed"]))


def read_config(path) -> RunConfig:
    """The validated ``RunConfig`` of a run's config.json; ``RunError`` naming the file if it
    is unreadable, not JSON, not a run config or holds an invalid value."""
    path = Path(path)
    text = read_text(path, error=RunError)
    try:
        cfg = config_from_dict(json.loads(text))
        cfg.validate()
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise RunError(f"{path}: not a valid run config ({type(e).__name__}: {e})") from None
    return cfg


def config_diff(a: RunConfig, b: RunConfig) -> dict[str, tuple]:
    """``{dotted field: (value in a, value in b)}`` where two configurations differ, as their
    JSON form says (``"sac.hidden": ([16, 16], [32, 32])``, ``"env.estimator_params.path"``)."""
    out: dict[str, tuple] = {}

    def walk(x, y, name):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                walk(x.get(k), y.get(k), f"{name}.{k}" if name else k)
        elif x != y:
            out[name] = (x, y)

    da, db = (json.loads(json.dumps(config_to_dict(c))) for c in (a, b))
    walk(da, db, "")
    return out
