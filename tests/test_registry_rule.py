"""Issue 29, item 1: names in files resolve only through the registry of image estimators.

A model folder whose ``config.json`` names ``module:function`` (a run trained with
``--estimator rendered``, or the ``spec`` of a distilled surrogate) must not import that
module: not on ``eval.py --model DIR`` (with or without ``--render``), not on
``sj.load_policy(DIR)`` + ``sj.make_env``, not in ``sj.deploy``, not in
``benchmarks/distill.py speed``. The payload here writes a file when it is imported (and
then raises, only so that the unfixed code fails fast instead of rendering episodes);
every test checks that the file was never written. Importing user code stays the caller's
explicit act: ``import_image_estimator`` (what the CLIs do for their own
``--image-estimator``) or ``register_image_estimator``.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.perception import image_estimators as IE

ROOT = Path(__file__).resolve().parents[1]
EVIL = "evilpkg.payload:estimate"


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def payload(tmp_path, monkeypatch):
    """``evilpkg.payload`` on sys.path; returns the file its import writes."""
    ran = tmp_path / "payload_ran"
    pkg = tmp_path / "pkgs" / "evilpkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "payload.py").write_text(
        "from pathlib import Path\n"
        f"Path({str(ran)!r}).write_text('imported')\n"
        "def estimate(frame, scene):\n"
        "    raise RuntimeError('never called')\n"
        "raise RuntimeError('payload imported')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path / "pkgs"))
    monkeypatch.setattr(IE, "_REGISTRY", IE._new_registry())
    monkeypatch.setattr(IE, "_IMPORTED", set())
    yield ran
    sys.modules.pop("evilpkg.payload", None)
    sys.modules.pop("evilpkg", None)


def _run_folder(tmp_path, src: str, env_update: dict) -> Path:
    """A copy of the shipped run ``src`` (config.json, policy.msgpack) with ``env`` keys
    of its config replaced."""
    d = tmp_path / "models" / "evil"
    d.mkdir(parents=True)
    shutil.copy(ROOT / src / "policy.msgpack", d / "policy.msgpack")
    cfg = json.loads((ROOT / src / "config.json").read_text())
    cfg["env"].update(env_update)
    (d / "config.json").write_text(json.dumps(cfg, indent=2))
    return d


@pytest.fixture
def rendered_run(tmp_path):
    """A run folder trained "rendered" on the payload's estimator (per its config)."""
    return _run_folder(
        tmp_path,
        "models/marker",
        {"estimator": "rendered", "estimator_params": {"image_estimator": EVIL}},
    )


@pytest.fixture
def evil_surrogate(tmp_path):
    """A copy of the shipped marker surrogate whose config says it was distilled from the
    payload, and an agent folder trained on it."""
    sur = tmp_path / "surrogate"
    sur.mkdir()
    shutil.copy(ROOT / "models/distilled/marker/surrogate.msgpack", sur / "surrogate.msgpack")
    cfg = json.loads((ROOT / "models/distilled/marker/config.json").read_text())
    cfg["spec"] = EVIL
    (sur / "config.json").write_text(json.dumps(cfg, indent=2))
    agent = _run_folder(
        tmp_path,
        "models/distilled/marker/agent",
        {"estimator": "distilled", "estimator_params": {"path": str(sur)}},
    )
    return sur, agent


def test_eval_cli_never_imports_a_module_named_by_the_model_folder(
    payload, rendered_run, tmp_path, capsys
):
    cli = _load("eval_cli", ROOT / "eval.py")
    rc = cli.main(["--model", str(rendered_run), "--episodes", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert not payload.exists(), "eval.py imported the module the model folder named"
    assert rc == 2
    assert f"{rendered_run / 'config.json'}: env.estimator_params.image_estimator" in err
    assert f"{EVIL!r} is not a registered image estimator" in err
    assert f"--image-estimator {EVIL}" in err  # what to do instead


def test_load_policy_make_env_and_deploy_never_import(payload, rendered_run, tmp_path):
    policy = sj.load_policy(rendered_run)
    with pytest.raises(ValueError, match="^image_estimator: .*not a registered image estim"):
        sj.make_env(policy.config.env)
    with pytest.raises(ValueError, match="not a registered image estimator"):
        sj.deploy(
            policy,
            move_to=lambda T: None,
            capture=lambda: None,
            starts=[np.eye(4)],
            session=tmp_path / "session",
            progress=False,
        )
    assert not payload.exists()


def test_eval_render_never_imports_the_spec_of_a_surrogate(
    payload, evil_surrogate, tmp_path, capsys
):
    sur, agent = evil_surrogate
    cli = _load("eval_cli", ROOT / "eval.py")
    argv = ["--model", str(agent), "--render", "--episodes", "1", "--out", str(tmp_path / "o")]
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert not payload.exists(), "eval.py --render imported the surrogate's spec"
    assert rc == 2
    assert f"{sur / 'config.json'}: spec: {EVIL!r} is not a registered image estimator" in err


def test_benchmark_speed_never_imports_the_spec_of_a_surrogate(payload, evil_surrogate):
    sur, _ = evil_surrogate
    bench = _load("bench_distill", ROOT / "benchmarks" / "distill.py")
    with pytest.raises(SystemExit, match="not a registered image estimator"):
        bench.main(["speed", str(sur)])
    assert not payload.exists()


def test_importing_is_the_callers_explicit_act(tmp_path, monkeypatch):
    """The positive path: a module the caller names is imported once, registered under its
    spec, and then found by names in files (make_env of the same config)."""
    pkg = tmp_path / "pkgs" / "mine"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "est.py").write_text(
        "import numpy as np\nIMPORTS = []\nIMPORTS.append(1)\n"
        "def estimate(frame, scene):\n    return np.eye(4), False\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path / "pkgs"))
    monkeypatch.setattr(IE, "_REGISTRY", IE._new_registry())
    monkeypatch.setattr(IE, "_IMPORTED", set())
    spec = "mine.est:estimate"
    with pytest.raises(IE.CollectError, match="not a registered"):
        IE.resolve(spec)
    assert "mine.est" not in sys.modules
    fn = IE.import_image_estimator(spec)
    assert IE.import_image_estimator(spec) is fn and sys.modules["mine.est"].IMPORTS == [1]
    assert IE.resolve(spec) is fn and IE.image_estimator(spec) is fn
    assert spec in IE.registered_image_estimators()
    est = estimators.make("rendered", image_estimator=spec)
    assert est.params.image_estimator == spec
    # Python registration: a name of the caller's choosing; built-ins are not replaced.
    IE.register_image_estimator("my_detector", fn)
    assert IE.resolve("my_detector") is fn
    with pytest.raises(ValueError, match="^name: 'marker' is a built-in"):
        IE.register_image_estimator("marker", fn)
    with pytest.raises(ValueError, match="^name: 'my_detector' is already registered"):
        IE.register_image_estimator("my_detector", lambda f, s: (np.eye(4), True))
    with pytest.raises(ValueError, match="^estimate: a callable"):
        IE.register_image_estimator("other", 3)
    sys.modules.pop("mine.est", None)
    sys.modules.pop("mine", None)


def test_rendered_and_distilled_are_registered_by_their_layers():
    """perception registers "rendered" and distill "distilled" in the estimator registry;
    the image-estimator registry starts with the four built-ins."""
    from squeeze_jax.estimators import registry

    assert {"distilled", "rendered"} <= set(registry.names())
    assert IE.registered_image_estimators()[:4] == IE.IMAGE_ESTIMATORS
    assert registry.family_of("rendered", {"image_estimator": "keypoint_cnn"}) == "keypoint"
    assert registry.family_of("rendered", {"image_estimator": "my_own"}) == "depth"
    sur = str(ROOT / "models/distilled/marker")
    assert registry.family_of("distilled", {"path": sur}) == "marker"
    est = registry.make("rendered", image_estimator="marker")
    assert (est.name, est.params.image_estimator) == ("rendered", "marker")
    with pytest.raises(ValueError, match=r"^params: make\('rendered', image_estimator=NAME\)"):
        registry.make("rendered")
    with pytest.raises(ValueError, match="^image_estimator: 'nope' is neither one of"):
        registry.make("rendered", image_estimator="nope")
    est = registry.make("distilled", path=sur, step_t=0.004)
    assert (est.name, est.step_t) == ("distilled", 0.004)
    with pytest.raises(ValueError, match="^params: distilled takes path"):
        registry.make("distilled", path=sur, shrink=1.0)
    with pytest.raises(ValueError, match="^path: make\\('distilled', path=DIR\\)"):
        registry.make("distilled")
