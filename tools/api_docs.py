"""The API reference of navjax and tuning, built from the docstrings with pdoc, and a check that
every cross-reference in a docstring (``:func:`...```, ``:class:`...```, ``:mod:`...``` and the
other roles) names something that exists.

    python tools/api_docs.py --out site/api        # HTML; exit 1 on a broken reference or a pdoc warning

tests/test_api_docs.py runs both, so a docstring that names a moved or renamed function fails CI.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import re
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("navjax", "tuning")
ROLE = re.compile(r":(?:mod|func|class|meth|attr|data|obj|exc):`~?\.?([\w.]+)`")


def modules() -> list[str]:
    """Every module of the packages, by name (the packages first)."""
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        names += [m.name for m in pkgutil.walk_packages(mod.__path__, pkg + ".")]
    return names


def _resolve(target: str, module) -> bool:
    """Whether ``target`` names an object: dotted from an importable module, or in ``module``."""
    parts = target.split(".")
    for i in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for p in parts[i:]:
                obj = getattr(obj, p)
            return True
        except AttributeError:
            break
    obj = module
    try:
        for p in parts:
            obj = getattr(obj, p)
        return True
    except AttributeError:
        return False


def broken_references() -> list[str]:
    """``module: role target`` for each docstring cross-reference that resolves to nothing."""
    bad = []
    for name in modules():
        mod = importlib.import_module(name)
        text = Path(mod.__file__).read_text()
        for target in sorted(set(ROLE.findall(text))):
            if not _resolve(target, mod):
                bad.append(f"{name}: {target}")
    return bad


def _expose_lazy_exports() -> None:
    """navjax's library names load on first use (``navjax.__getattr__``); pdoc reads a module's
    ``__dict__``, so put them there before it looks."""
    import navjax

    for name in navjax.__all__:
        setattr(navjax, name, getattr(navjax, name))


def build(out: Path) -> list[str]:
    """Write the HTML reference to ``out``; returns pdoc's warnings."""
    import pdoc

    _expose_lazy_exports()
    # the packages and their direct modules: pdoc walks a subpackage (navjax.sim, ...) itself
    specs = [m for m in modules() if m.count(".") <= 1]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*specs, output_directory=Path(out))
    return [str(w.message) for w in caught if not _known(str(w.message))]


def _known(message: str) -> bool:
    """pdoc's warning about a NamedTuple's generated ``__init__`` under ``from __future__ import
    annotations``: its annotations are strings pdoc evaluates outside the module (the fields
    themselves are documented with their types)."""
    return message.startswith("Error parsing type annotation") and message.rstrip(".").count(".__init__") > 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "site" / "api")
    a = ap.parse_args(argv)
    problems = broken_references() + build(a.out)
    for p in problems:
        print(p, file=sys.stderr)
    print(f"wrote {a.out / 'index.html'}" if not problems else f"{len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
