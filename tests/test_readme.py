"""Every library name the README and docs/ name exists, and the README's "library in one
screen" block runs as written.

Names are read from the Markdown files: ``sj.a.b`` chains and ``from squeeze_jax... import``
lines in code blocks, and ``squeeze_jax.a.b`` / ``sj.a.b`` in inline code. Each is resolved
by importing the longest module prefix and reading the rest as attributes, so a name that
moved without its docs fails here with the file that still names it.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
CHAIN = re.compile(r"(?<![\w.])(sj|squeeze_jax)((?:\.[A-Za-z_]\w*)+)")
INLINE = re.compile(r"`([^`\n]+)`")
IMPORT = re.compile(r"(from squeeze_jax[\w.]* import [\w, ]+|import squeeze_jax[\w.]*)$")


def code_blocks(text: str, lang: str = "python") -> list[str]:
    return [body for fence, body in FENCE.findall(text) if fence == lang]


def names_in(path: Path) -> set[str]:
    """Dotted ``squeeze_jax.x.y`` names that ``path`` uses."""
    text = path.read_text()
    out = set()
    for block in code_blocks(text):
        for _root, rest in CHAIN.findall(block):
            out.add("squeeze_jax" + rest)
        try:
            tree = ast.parse(block)
        except SyntaxError:  # a signature or a fragment: read its import lines alone
            lines = [ln.strip() for ln in block.splitlines()]
            tree = ast.parse("\n".join(ln for ln in lines if IMPORT.match(ln)))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("squeeze_jax"):
                out |= {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name.startswith("squeeze_jax")}
    prose = FENCE.sub("", text)
    for span in INLINE.findall(prose):
        for _root, rest in CHAIN.findall(span):
            out.add("squeeze_jax" + rest)
    return out


def resolve(dotted: str):
    """The object a dotted name names: the longest importable module prefix, then
    attributes. Raises ``LookupError`` naming the part that is missing."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for j, attr in enumerate(parts[i:], start=i):
            if not hasattr(obj, attr):
                raise LookupError(f"{'.'.join(parts[:j])} has no attribute {attr!r}")
            obj = getattr(obj, attr)
        return obj
    raise LookupError(f"no module {parts[0]!r}")


def test_the_docs_name_something():
    names = {n for p in DOCS for n in names_in(p)}
    # a check that found nothing would pass for the wrong reason
    assert len(names) > 50 and "squeeze_jax.hand_eye" in names, sorted(names)[:20]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_name_the_docs_use_exists(doc):
    missing = []
    for name in sorted(names_in(doc)):
        try:
            resolve(name)
        except LookupError as e:
            missing.append(f"{name}: {e}")
    assert not missing, f"{doc.name} names what the library lacks:\n" + "\n".join(missing)


def test_resolve_reports_the_missing_part():
    assert resolve("squeeze_jax.hand_eye") is importlib.import_module("squeeze_jax").hand_eye
    with pytest.raises(LookupError, match="squeeze_jax.perception has no attribute 'nothing'"):
        resolve("squeeze_jax.perception.nothing.at_all")


@pytest.mark.slow
def test_the_library_in_one_screen_runs(monkeypatch):
    text = (ROOT / "README.md").read_text()
    section = text.split("## The library in one screen", 1)[1]
    (block, *_) = code_blocks(section)
    monkeypatch.chdir(ROOT)  # the block loads models/depth by its relative path
    ns: dict = {}
    exec(compile(block, "README.md: the library in one screen", "exec"), ns)  # noqa: S102
    # what the block computes is what its comments say
    T_C_R = np.asarray(ns["scene"].T_C_R)
    assert ns["T_R_E"].shape == (4, 4) and ns["T_C_R"].shape == (128, 4, 4)
    assert float(np.max(ns["et"])) < 1e-4  # calibrating from true poses gives the truth
    assert bool(ns["ok"]) and np.abs(np.asarray(ns["T_C_R_he"]) - T_C_R).max() < 1e-3
    assert ns["det"].valid and ns["action"].shape == ()
