"""Strip the outputs of Jupyter notebooks, so that they are committed clean.

    python tools/strip_notebook_outputs.py                 # every notebooks/*.ipynb, in place
    python tools/strip_notebook_outputs.py NB.ipynb ...    # the given notebooks
    python tools/strip_notebook_outputs.py --check         # exit 1 and list those not stripped

Stripped means: every code cell has no outputs and ``execution_count`` None, and no cell keeps the
run-time metadata Jupyter adds (``execution``, ``collapsed``, ``scrolled``); the notebook keeps no
``widgets`` state.  Only the standard library is used; the file is written as nbformat writes it
(sorted keys, indent 1, UTF-8, a final newline), so stripping a clean notebook changes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_CELL_METADATA = ("execution", "collapsed", "scrolled")


def problems(nb: dict) -> list[str]:
    """What keeps the notebook (a parsed .ipynb) from being stripped; empty when it is clean."""
    out = []
    for i, cell in enumerate(nb.get("cells", [])):
        if cell.get("cell_type") == "code":
            if cell.get("outputs"):
                out.append(f"cell {i}: {len(cell['outputs'])} output(s)")
            if cell.get("execution_count") is not None:
                out.append(f"cell {i}: execution_count {cell['execution_count']}")
        for key in RUNTIME_CELL_METADATA:
            if key in cell.get("metadata", {}):
                out.append(f"cell {i}: metadata {key!r}")
    if "widgets" in nb.get("metadata", {}):
        out.append("notebook metadata 'widgets'")
    return out


def strip(nb: dict) -> dict:
    """The notebook without outputs, execution counts and run-time metadata (modified in place)."""
    for cell in nb.get("cells", []):
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
        for key in RUNTIME_CELL_METADATA:
            cell.get("metadata", {}).pop(key, None)
    nb.get("metadata", {}).pop("widgets", None)
    return nb


def dumps(nb: dict) -> str:
    return json.dumps(nb, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebooks", nargs="*", type=Path, help="default: notebooks/*.ipynb")
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a notebook is not stripped")
    args = ap.parse_args(argv)
    paths = args.notebooks or sorted((ROOT / "notebooks").glob("*.ipynb"))
    dirty = 0
    for path in paths:
        text = path.read_text(encoding="utf-8")
        nb = json.loads(text)
        found = problems(nb)
        if args.check:
            if found:
                dirty += 1
                print(f"{path}: not stripped ({'; '.join(found)})")
            continue
        new = dumps(strip(nb))
        if new != text:
            path.write_text(new, encoding="utf-8")
            print(f"{path}: stripped")
    if args.check and dirty:
        print(f"{dirty} notebook(s) with outputs: run  python tools/strip_notebook_outputs.py")
    return 1 if dirty else 0


if __name__ == "__main__":
    sys.exit(main())
