"""Shared fixtures: one scene and one set of compiled functions for the whole session."""

from __future__ import annotations

import os
from pathlib import Path

FULL = os.environ.get("SQUEEZE_JAX_FULL") == "1"

# Compile time dominates this suite on a CPU. XLA's legacy CPU loop emitters compile
# 20-25 % faster than its default fusion emitters (measured: the seven hand-eye solvers at
# K = 20, 30.3 -> 24.3 s; test_training's run fixture 43.5 -> 33.3 s), so the CI suite uses
# them; it is set before JAX starts its backend and reaches the CLI tests' subprocesses.
# The full suite (SQUEEZE_JAX_FULL=1) keeps XLA's defaults, as users run them.
if not FULL and "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false"
    ).strip()

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import squeeze_jax as sj  # noqa: E402
from squeeze_jax.testing import random_joints  # noqa: E402

# One persistent XLA compilation cache for the whole run: a function that several test
# files (or both pytest-xdist workers, or a CLI test's subprocess) compile with the same
# shapes is compiled once. It lives in pytest's own cache folder, so a fresh clone (CI)
# starts cold; delete the folder to time a cold run locally.
_JIT_CACHE = Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax-compilation"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_JIT_CACHE))
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture(scope="session")
def scene() -> sj.Scene:
    return sj.load_scene()


@pytest.fixture(scope="session")
def random_q(scene):
    """1000 random in-limit configurations (float64 numpy, seeded)."""
    return random_joints(scene, 1000, seed=1234)


@pytest.fixture(scope="session")
def side_cell_file(tmp_path_factory) -> Path:
    """The cell the project does not ship (``testing.cells.write_side_cell``), written once
    per session for the image-path tests; skipped where no headless OpenGL backend is."""
    from squeeze_jax.perception import render
    from squeeze_jax.testing.cells import write_side_cell

    try:
        render.gl_backend()
    except render.RenderError as e:
        pytest.skip(str(e))
    return write_side_cell(tmp_path_factory.mktemp("side_cell"))


@pytest.fixture(scope="session")
def jitted(scene):
    """Compiled library functions shared across test files (compile once per session)."""
    return {
        "fk": jax.jit(lambda q: sj.fk(scene, q)),
        "ik": jax.jit(lambda q0, T: sj.ik(scene, q0, T, full_output=True)),
        "validity": jax.jit(lambda q: sj.validity.validity(scene, q)),
    }


# Hypothesis (tests/test_fuzz_*.py). "ci", the default, is derandomized so that a CI run is
# reproducible, and small enough for CI's time; "thorough" (HYPOTHESIS_PROFILE=thorough)
# draws fresh, many more examples for a local fuzzing session.
settings.register_profile(
    "ci",
    deadline=None,
    derandomize=True,
    max_examples=30,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "thorough",
    deadline=None,
    max_examples=500,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# The files that take longest, first: with ``--dist loadfile`` (pyproject.toml) a file runs
# whole on one worker, and starting the long ones first keeps a long one from running alone
# at the end (longest-first scheduling). Within a file the order is unchanged.
_LONG_FIRST = (  # per-file totals of a cold CI run, longest first (``--durations=0``)
    "test_distill.py",
    "test_recorded_mistakes.py",
    "test_evaluation.py",
    "test_training.py",
    "test_hand_eye.py",
    "test_estimators.py",
    "test_cell.py",
    "test_keypoints.py",
    "test_readme.py",
    "test_env.py",
    "test_fuzz_hand_eye.py",
    "test_recorded.py",
    "test_render.py",
    "test_fuzz_robot.py",
    "test_solvers.py",
    "test_gym.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(_LONG_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))
    # Tests marked ``full`` run only with SQUEEZE_JAX_FULL=1 (the full suite; README).
    if not FULL:
        skip = pytest.mark.skip(reason="full suite only: set SQUEEZE_JAX_FULL=1")
        for item in items:
            if "full" in item.keywords:
                item.add_marker(skip)
