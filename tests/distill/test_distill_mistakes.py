"""Issue 29, item 23: distillation mistakes are clear errors, found early.

``distill.py --image-estimator`` with a spec whose import fails in any way is a usage error
(exit code 2, the spec and the cause), not a traceback; a fit with no valid samples is a
clear error; a collection whose first ``STOP_INVALID`` frames are all invalid stops there,
with the hint about ``needs_marker`` / ``needs_depth``; and shards rendered with other
render settings are redone on resume. No OpenGL: a fake renderer hands the estimator the
true pose (as in test_distill).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from squeeze_jax.distill import collect as C
from squeeze_jax.distill import pipeline as P
from squeeze_jax.perception import image_estimators as IE
from squeeze_jax.testing import FakeRenderer


@pytest.fixture(scope="module")
def renderer():
    return FakeRenderer()


@pytest.fixture
def user_pkgs(tmp_path, monkeypatch):
    """A folder on sys.path for the user's modules (removed from sys.modules after)."""
    root = tmp_path / "pkgs"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setattr(IE, "_REGISTRY", IE._new_registry())
    monkeypatch.setattr(IE, "_IMPORTED", set())
    before = set(__import__("sys").modules)
    yield root
    import sys

    for name in set(sys.modules) - before:
        if name.startswith(("userest", "brokenpkg")):
            sys.modules.pop(name, None)


MODULES = {
    "syntax.py": "def estimate(frame, scene:\n    return None\n",
    "raises.py": "raise RuntimeError('no camera attached')\n",
    "exits.py": "import sys\nsys.exit(3)\n",
    "ok.py": "ANSWER = 42\n",
}
BAD_SPECS = [
    ("..x:estimate", "relative imports are refused"),
    (":estimate", "the module name is empty"),
    ("brokenpkg.ok:", "the function name is empty"),
    ("brokenpkg.syntax:estimate", "SyntaxError"),
    ("brokenpkg.raises:estimate", "RuntimeError: no camera attached"),
    ("brokenpkg.exits:estimate", "SystemExit: 3"),
    ("brokenpkg.ok:ANSWER", "ANSWER is not callable"),
]


@pytest.mark.parametrize("spec,cause", BAD_SPECS, ids=[s for s, _ in BAD_SPECS])
def test_distill_cli_refuses_a_spec_whose_import_fails(spec, cause, user_pkgs, tmp_path, capsys):
    import distill

    (user_pkgs / "brokenpkg").mkdir()
    (user_pkgs / "brokenpkg" / "__init__.py").write_text("")
    for name, text in MODULES.items():
        (user_pkgs / "brokenpkg" / name).write_text(text)
    with pytest.raises(SystemExit) as e:
        distill.main(["--image-estimator", spec, "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"error: image estimator {spec!r}: " in err and cause in err
    assert not (tmp_path / "out").exists()  # refused before anything is written


def _user_estimator(root, text: str) -> str:
    (root / "userest").mkdir(exist_ok=True)
    (root / "userest" / "__init__.py").write_text("")
    (root / "userest" / "est.py").write_text(text)
    return "userest.est:estimate"


FORGOT_MARKER = """
import numpy as np
CALLS = []

def estimate(frame, scene):  # reads the marker plate, but forgot needs_marker = True
    CALLS.append(frame.seed)
    return np.eye(4), False
"""


def test_distill_cli_reports_a_fit_without_valid_samples(
    user_pkgs, tmp_path, capsys, monkeypatch, renderer
):
    """Fewer frames than STOP_INVALID, all invalid: the fit's SurrogateError is caught."""
    import distill
    from squeeze_jax.distill import plan

    spec = _user_estimator(user_pkgs, FORGOT_MARKER)
    monkeypatch.setattr(P, "run", functools.partial(P.run, renderer=renderer))
    # The move plan jit-compiles the environment (about a minute cold here); the fit fails
    # before the moves would be used, so a few held-out poses stand in for them.
    monkeypatch.setattr(plan, "move_set", lambda seed, n, steps: plan.heldout_set(seed + 1, 13))
    out = tmp_path / "out"
    argv = ["--image-estimator", spec, "--family", "marker", "--out", str(out), "--poses", "40"]
    argv += ["--repeat", "0", "--heldout", "12", "--move-starts", "2", "--no-progress"]
    assert distill.main(argv) == 2
    err = capsys.readouterr().err
    assert f"distill.py: error: {out}: fit: only 0 valid samples" in err
    assert "estimator: invalid 40" in err and "needs_marker = True" in err


def test_collection_stops_when_the_first_frames_are_all_invalid(
    user_pkgs, tmp_path, random_q, renderer
):
    spec = _user_estimator(user_pkgs, FORGOT_MARKER)
    fn = IE.import_image_estimator(spec)
    q, seeds = random_q, np.arange(len(random_q), dtype=np.int64)  # 1000 configurations
    kw = dict(shard_size=100, progress=False, renderer=renderer)
    with pytest.raises(C.CollectError) as e:
        C.collect([spec], q, seeds, [tmp_path / "a"], "train", **kw)
    msg = str(e.value)
    assert msg.startswith(f"image estimator {spec}: all of the first 200 frames are invalid")
    assert "(estimator: invalid 200)" in msg and "needs_marker = True" in msg
    assert "needs_depth" not in msg  # depth was rendered (its default)
    assert len(fn.__globals__["CALLS"]) == 200  # not the other 800
    assert not list((tmp_path / "a" / "samples").glob("train_*.npz"))  # nothing stale kept


def test_shards_rendered_otherwise_are_redone(tmp_path, random_q, renderer):
    """The fix for a forgotten needs_marker is rerun on every frame: shards rendered
    without the plate are not reused for an estimator that needs it."""
    q, seeds = random_q[:16], np.arange(16, dtype=np.int64)
    calls = []

    def est(frame, sc):
        calls.append(frame.seed)
        return frame.T_C_E, True

    kw = dict(shard_size=8, progress=False, renderer=renderer)
    C.collect([est], q, seeds, [tmp_path], "train", **kw)
    C.collect([est], q, seeds, [tmp_path], "train", **kw)
    assert len(calls) == 16  # the same settings: resumed, nothing redone
    est.needs_marker = True
    C.collect([est], q, seeds, [tmp_path], "train", **kw)
    assert len(calls) == 32  # rendered with the plate now: every shard redone
