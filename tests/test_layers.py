"""The import graph has three layers, and no module loads one above its own (README.md, "Architecture"):

1. the library: ``navjax`` and its subpackages, but the shells below;
2. the fit: ``tuning`` (imports the library), but ``tuning.cli``;
3. the shells: ``navjax.cli``, ``navjax.commands.*``, ``navjax.bench.*`` and ``tuning.cli``, which
   parse arguments, call the two layers above and write files.

Every ``import`` and ``from ... import`` counts, the ones inside functions too, and no module loads
code by name or by path (``importlib``, ``__import__``) where an import would say what it needs."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHELLS = ("navjax.cli", "navjax.commands", "navjax.bench", "tuning.cli")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> int | None:
    """1 library, 2 fit, 3 shell; None for a module outside navjax and tuning."""
    if any(module == s or module.startswith(s + ".") for s in SHELLS):
        return 3
    top = module.split(".", 1)[0]
    return {"navjax": 1, "tuning": 2}.get(top)


def _imports(path: Path, module: str):
    """(line, module) of every import in ``path`` (the module ``module``); a relative import is
    resolved against its package."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            yield node.lineno, base
            for a in node.names:  # ``from navjax import commands`` names a module too
                yield node.lineno, f"{base}.{a.name}"


def upward_imports(path: Path, module: str) -> list[str]:
    """The imports of ``path`` (the module ``module``) that reach a higher layer."""
    own = layer(module)
    return [f"{path.name}:{line}: imports {m} (layer {layer(m)} > {own})"
            for line, m in _imports(path, module) if layer(m) is not None and layer(m) > own]


def dynamic_loads(path: Path) -> list[str]:
    """What in ``path`` loads code by name or by file path."""
    text = path.read_text(encoding="utf-8")
    return [n for n in ("import_module", "__import__", "spec_from_file_location", "import importlib") if n in text]


def _sources():
    return sorted(p for d in ("navjax", "tuning") for p in (ROOT / d).rglob("*.py"))


def test_the_layers_are_found():
    """The rule sees every package: the walk finds modules of all three layers."""
    found = {layer(_module_name(p)) for p in _sources()}
    assert found == {1, 2, 3}, found
    assert layer("navjax.commands.run") == 3 and layer("tuning.loss") == 2 and layer("navjax.filter") == 1
    assert layer("numpy") is None


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_a_higher_layer(path):
    up = upward_imports(path, _module_name(path))
    assert not up, "\n".join(up)


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_loads_code_by_name_or_path(path):
    assert not dynamic_loads(path), (path, dynamic_loads(path))


def test_the_checks_can_fail(tmp_path):
    """A library module that imports the fit inside a function, a relative import of the shells,
    and one that loads a file by path are all caught; the library importing itself is not."""
    probe = tmp_path / "probe.py"
    probe.write_text("import numpy\nfrom navjax import earth\n\ndef f():\n    from tuning import loss\n", encoding="utf-8")
    assert [m for m in upward_imports(probe, "navjax.probe")] == ["probe.py:5: imports tuning (layer 2 > 1)",
                                                                 "probe.py:5: imports tuning.loss (layer 2 > 1)"]
    probe.write_text("from .commands import run\n", encoding="utf-8")
    assert len(upward_imports(probe, "navjax.probe")) == 2
    assert not upward_imports(probe, "navjax.cli")
    probe.write_text("import importlib.util\n", encoding="utf-8")
    assert dynamic_loads(probe) == ["import importlib"]
