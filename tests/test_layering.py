"""The package's layers: every module imports only from its own layer or the ones below,
there is no import circle, and no module reaches into another module's private names.

The layers, bottom to top, are the folders of ``squeeze_jax/`` (``LAYERS``). The checker
reads every module with ``ast``, including the imports inside functions, so a lazy import
cannot hide an upward dependency. Tests may white-box the module they test; the rule is
for the library.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "squeeze_jax"

# Bottom to top: a module may import its own layer and the layers before it.
LAYERS = (
    "core",  # checks, SE(3), linear algebra, schema, statistics, atomic I/O, plotting
    "robot",  # scene, cell, kinematics, camera, validity, sampling
    "geometry",  # PnP, IPPE, registration, pose-error metrics
    "estimators",  # the protocol, the registry, the jitted families
    "perception",  # renderer, ArUco, network, keypoints, RGB-D, dataset, image estimators
    "rl",  # reward, env, Gymnasium, training runs, SAC
    "distill",  # image estimators distilled into jitted surrogates
    "calibration",  # single-pose, AX=XB, robot-world, conditioning, multi-pose, refine
    "evaluation",  # rollouts, statistics, tables, markdown, figures
    "recorded",  # recorded data: manifests, targets, calibrating a recording
    "deployment",  # the live loop
    "cli",  # the command lines
    "testing",  # helpers for tests, benchmarks and examples
    "__init__",  # the facade: ``import squeeze_jax as sj``
)


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    """Index in ``LAYERS`` of a dotted module name inside the package."""
    parts = module.split(".")
    return LAYERS.index("__init__" if len(parts) == 1 else parts[1])


def imports_of(path: Path, module: str, modules: set[str]):
    """``(line, imported module, names)`` for every import of the package in ``path``,
    top-level or inside a function. ``from a import b`` where ``a.b`` is a module counts
    as importing ``a.b``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == PACKAGE or a.name.startswith(PACKAGE + "."):
                    yield node.lineno, a.name, ()
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target != PACKAGE and not target.startswith(PACKAGE + "."):
                continue
            plain = []
            for a in node.names:
                sub = f"{target}.{a.name}"
                if sub in modules:
                    yield node.lineno, sub, ()
                else:
                    plain.append(a.name)
            if plain or not node.names:
                yield node.lineno, target, tuple(plain)


def private_uses(path: Path, module: str, modules: set[str]):
    """``(line, module, name)`` for every private name (``_x``, not dunder) of another
    package module that ``path`` imports or reads as an attribute of an imported module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases = {}
    for line, target, names in imports_of(path, module, modules):
        for n in names:
            if n.startswith("_") and not n.startswith("__") and target != module:
                yield line, target, n
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in modules:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and aliases[node.value.id] != module
        ):
            yield node.lineno, aliases[node.value.id], node.attr


def check(root: Path) -> list[str]:
    """Every violation in the package under ``root`` (its parent folder is the import
    root), as ``file:line: message`` strings; empty when the layering holds."""
    pkg = root / PACKAGE
    files = sorted(pkg.rglob("*.py"))
    modules = {module_name(p, root) for p in files}
    problems, graph = [], {}
    for p in files:
        mod = module_name(p, root)
        rel = p.relative_to(root)
        try:
            here = layer_of(mod)
        except ValueError:
            problems.append(f"{rel}:1: {mod} is in no layer; add its folder to LAYERS")
            continue
        graph[mod] = set()
        for line, target, names in imports_of(p, mod, modules):
            if target == mod:
                continue
            graph[mod].add(target)
            there = layer_of(target)
            if there > here:
                what = f"{target} ({', '.join(names)})" if names else target
                problems.append(
                    f"{rel}:{line}: imports {what} from layer {LAYERS[there]!r}, above "
                    f"its own layer {LAYERS[here]!r}"
                )
        for line, target, name in private_uses(p, mod, modules):
            problems.append(f"{rel}:{line}: uses {target}.{name}, a private name of another module")
    problems += [f"import circle: {' -> '.join(c)}" for c in cycles(graph)]
    return problems


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle (as a closed path) per strongly connected component with more than one
    module, by Tarjan's algorithm."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(_path(graph, set(comp)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _path(graph, comp: set[str]) -> list[str]:
    """A shortest closed path through the component, from its smallest module back to it."""
    start = min(comp)
    prev, todo, seen = {}, [start], {start}
    while todo:
        v = todo.pop(0)
        for w in sorted(graph[v] & comp):
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return [*reversed(path), start]
            if w not in seen:
                seen.add(w)
                prev[w] = v
                todo.append(w)
    return sorted(comp)


def test_the_package_is_layered_without_circles_or_private_reaches():
    problems = check(ROOT)
    assert not problems, "\n".join(problems)


def test_every_folder_of_the_package_is_a_layer():
    folders = {p.name for p in (ROOT / PACKAGE).iterdir() if p.is_dir() and p.name[0] != "_"}
    folders |= {p.stem for p in (ROOT / PACKAGE).glob("*.py") if p.stem != "__init__"}
    folders.discard("assets")
    folders.discard("cells")
    assert folders <= set(LAYERS), sorted(folders - set(LAYERS))


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, src in files.items():
        p = tmp_path / PACKAGE / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(src)
    return tmp_path


@pytest.fixture
def clean(tmp_path):
    return {
        "__init__.py": "from squeeze_jax.robot import kin\n",
        "core/__init__.py": "",
        "core/se3.py": "def _twin(x):\n    return x\n\ndef inverse(x):\n    return _twin(x)\n",
        "robot/__init__.py": "",
        "robot/kin.py": (
            "from squeeze_jax.core import se3\n\ndef fk(q):\n    return se3.inverse(q)\n"
        ),
        "robot/names.py": "JOINTS = ('j1', 'j2')\n",
    }


def test_checker_passes_a_clean_tree(tmp_path, clean):
    assert check(_tree(tmp_path, clean)) == []


def test_checker_names_an_upward_import_inside_a_function(tmp_path, clean):
    clean["core/se3.py"] += "\ndef lazy():\n    from squeeze_jax.robot.names import JOINTS\n"
    (problem,) = check(_tree(tmp_path, clean))
    assert problem == (
        "squeeze_jax/core/se3.py:8: imports squeeze_jax.robot.names (JOINTS) from layer "
        "'robot', above its own layer 'core'"
    )


def test_checker_names_an_import_of_the_facade_and_the_circle_it_closes(tmp_path, clean):
    clean["robot/kin.py"] += "import squeeze_jax\n"
    assert check(_tree(tmp_path, clean)) == [
        "squeeze_jax/robot/kin.py:5: imports squeeze_jax from layer '__init__', above its "
        "own layer 'robot'",
        "import circle: squeeze_jax -> squeeze_jax.robot.kin -> squeeze_jax",
    ]


def test_checker_names_a_circle_within_a_layer(tmp_path, clean):
    clean["robot/a.py"] = "from squeeze_jax.robot import b\n"
    clean["robot/b.py"] = "def f():\n    from squeeze_jax.robot.a import g\n"
    problems = check(_tree(tmp_path, clean))
    assert problems == [
        "import circle: squeeze_jax.robot.a -> squeeze_jax.robot.b -> squeeze_jax.robot.a"
    ]


def test_checker_names_a_private_reach(tmp_path, clean):
    clean["robot/kin.py"] += "\ndef fast(q):\n    return se3._twin(q)\n"
    clean["robot/other.py"] = "from squeeze_jax.core.se3 import _twin\n"
    problems = check(_tree(tmp_path, clean))
    private = "uses squeeze_jax.core.se3._twin, a private name of another module"
    assert problems == [
        f"squeeze_jax/robot/kin.py:7: {private}",
        f"squeeze_jax/robot/other.py:1: {private}",
    ]


def test_checker_names_a_folder_outside_the_layers(tmp_path, clean):
    clean["misc/__init__.py"] = ""
    assert check(_tree(tmp_path, clean)) == [
        "squeeze_jax/misc/__init__.py:1: squeeze_jax.misc is in no layer; add its folder to LAYERS"
    ]
