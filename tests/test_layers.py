"""Layers point one way (issue 20, docs/DATA.md "Who owns what"): nothing under envs/ imports
leevla_jax (collection in envs returns episodes, the data layer writes them), and
leevla_jax/training knows nothing of leevla_jax.model.pretrained. Parsed with `ast` (every
import statement, also those inside functions), nothing is imported: milliseconds."""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def imported_modules(path: str, root: str = ROOT) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in the file at `path`; a relative import is
    resolved against the file's package (`from . import x` in leevla_jax/data/y.py ->
    leevla_jax.data.x)."""
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read(), filename=path)
    package = os.path.relpath(os.path.dirname(path), root).replace(os.sep, ".")
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out += [(node.lineno, mod)] + [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def python_files(folder: str, root: str = ROOT) -> list[str]:
    found = [
        os.path.join(d, f)
        for d, _, fs in os.walk(os.path.join(root, folder))
        for f in fs
        if f.endswith(".py")
    ]
    assert found, f"no Python files under {folder}"
    return sorted(found)


def violations(folder: str, forbidden: str, root: str = ROOT) -> list[str]:
    """'path:line imports module' for each import statement of `forbidden` (or a submodule) in the
    Python files under folder (one entry per statement)."""
    found: dict[str, str] = {}
    for p in python_files(folder, root):
        for line, mod in imported_modules(p, root):
            if mod == forbidden or mod.startswith(forbidden + "."):
                found.setdefault(f"{os.path.relpath(p, root)}:{line}", mod)
    return [f"{where} imports {mod}" for where, mod in found.items()]


@pytest.mark.parametrize(
    "folder, forbidden",
    [
        ("envs", "leevla_jax"),
        ("leevla_jax/training", "leevla_jax.model.pretrained"),
    ],
)
def test_layers_point_one_way(folder, forbidden):
    assert violations(folder, forbidden) == []


def test_the_checker_sees_every_import_form(tmp_path):
    """The parser catches plain, from-, nested and relative imports (else the test above would
    pass vacuously)."""
    pkg = tmp_path / "leevla_jax" / "training"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("import leevla_jax.model.pretrained.finetune as f\n")
    (pkg / "b.py").write_text("from leevla_jax.model import pretrained\n")
    (pkg / "c.py").write_text("def f():\n    from ..model.pretrained import x\n")
    (pkg / "d.py").write_text("from leevla_jax.model import policy\nimport leevla_jax.model\n")
    got = violations("leevla_jax/training", "leevla_jax.model.pretrained", str(tmp_path))
    assert [g.split(" imports ")[0] for g in got] == [
        "leevla_jax/training/a.py:1",
        "leevla_jax/training/b.py:1",
        "leevla_jax/training/c.py:2",
    ]
