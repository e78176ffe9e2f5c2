"""The API reference builds from the docstrings, and no docstring cross-reference is broken
(tools/api_docs.py; README "Use it as a library")."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location("api_docs", ROOT / "tools" / "api_docs.py")
api_docs = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(api_docs)


def test_every_docstring_reference_resolves():
    assert api_docs.broken_references() == []


def test_a_broken_reference_is_found(tmp_path, monkeypatch):
    import navjax.units

    assert not api_docs._resolve("navjax.units.no_such_function", navjax.units)
    assert not api_docs._resolve("no_such_name", navjax.units)
    assert api_docs._resolve("mbar", navjax.units) and api_docs._resolve("navjax.units.mbar", navjax.units)


def test_the_reference_builds(tmp_path):
    assert api_docs.build(tmp_path) == []  # no pdoc warning beyond the known NamedTuple one
    for page in ("index.html", "navjax.html", "navjax/api.html", "navjax/filter.html", "navjax/sim/sensors.html",
                 "tuning/api.html", "tuning/optimize.html"):
        assert (tmp_path / page).is_file(), page
    top = (tmp_path / "navjax.html").read_text()
    for name in ("simulate", "read_drive", "run", "montecarlo"):  # the lazy library exports are documented
        assert f"navjax.{name}" in top or f'id="{name}"' in top, name
