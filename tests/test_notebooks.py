"""The notebooks: committed without outputs, and each runs end to end at its small size.

Each notebook reads its size from one code cell tagged ``parameters`` (its first code cell).  The
test executes it with nbclient in the ``python3`` kernel of this environment (ipykernel installs
that kernel spec under ``sys.prefix/share/jupyter/kernels``; a last cell checks that the kernel's
``sys.prefix`` is this one) after setting ``SMALL = True`` in that cell, in memory only.  Any cell
error fails the test.  The Kingston notebook needs the real data (``shared/data/kingston2008``)
and is skipped without it.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
NAMES = ("01_tune_noise_parameters.ipynb", "02_gnss_outage_monte_carlo.ipynb", "03_real_drive_kingston.ipynb",
         "04_error_budget.ipynb")
CELL_TIMEOUT_S = 600


def _kingston():
    for p in (os.environ.get("NAVJAX_KINGSTON"), "/work/shared/data/kingston2008",
              ROOT / "shared/data/kingston2008", ROOT.parent / "shared/data/kingston2008"):
        if p and (Path(p) / "2008-06-23_Downtown_Kingston").is_dir():
            return Path(p)
    return None


KINGSTON = _kingston()


def _strip_tool():
    spec = importlib.util.spec_from_file_location("strip_notebook_outputs", ROOT / "tools/strip_notebook_outputs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _parameter_cell(nb):
    tagged = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1, "exactly one cell must be tagged 'parameters'"
    first_code = next(c for c in nb["cells"] if c["cell_type"] == "code")
    assert tagged[0] is first_code, "the parameter cell must be the first code cell"
    return tagged[0]


def _override(cell, **values):
    """Replace the top-level assignment ``NAME = ...`` of each value in the cell's source."""
    lines = cell.source.splitlines()
    for name, value in values.items():
        hits = [i for i, line in enumerate(lines) if re.match(rf"{name}\s*=", line)]
        assert len(hits) == 1, f"{name} must be assigned on exactly one line of the parameter cell"
        lines[hits[0]] = f"{name} = {value}"
    cell.source = "\n".join(lines)


@pytest.mark.parametrize("name", NAMES)
def test_committed_without_outputs(name):
    path = NOTEBOOKS / name
    nb = json.loads(path.read_text(encoding="utf-8"))
    assert _strip_tool().problems(nb) == [], f"{name}: run  python tools/strip_notebook_outputs.py"
    _parameter_cell(nb)
    assert nb["metadata"]["kernelspec"]["name"] == "python3"


@pytest.mark.parametrize("name", NAMES)
def test_runs_at_small_size(name):
    nbformat = pytest.importorskip("nbformat", reason="the notebooks extra: pip install -e '.[notebooks]'")
    nbclient = pytest.importorskip("nbclient", reason="the notebooks extra: pip install -e '.[notebooks]'")
    pytest.importorskip("ipykernel", reason="the notebooks extra: pip install -e '.[notebooks]'")
    overrides = {"SMALL": "True"}
    if name.startswith("03"):
        if KINGSTON is None:
            pytest.skip("Kingston data not present")
        overrides["KINGSTON_SRC"] = repr(str(KINGSTON))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    _override(_parameter_cell(nb), **overrides)
    nb.cells.append(nbformat.v4.new_code_cell("import sys\nprint(sys.prefix)"))
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure was drawn"
    prefix = "".join(o.get("text", "") for o in nb.cells[-1].outputs).strip()
    assert os.path.realpath(prefix) == os.path.realpath(sys.prefix), "the kernel is not this environment's python"
