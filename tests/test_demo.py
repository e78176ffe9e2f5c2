"""The README's main job, `navjax demo`, end to end at its quick size (about 2 minutes on 2 cores)."""

import json

import pytest

from navjax.cli import main


def test_demo_quick_writes_the_report_and_plots(tmp_path, check_timings):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quick", "--report", str(tmp_path / "demo.json")]) == 0
    rep = json.loads((tmp_path / "demo.json").read_text())
    t = check_timings(rep, ("simulate", "read", "prepare", "fit", "filter", "montecarlo", "plot", "write"))
    assert [s["command"].split()[1] for s in rep["steps"]] == ["simulate", "fit", "run", "run", "montecarlo"]
    for s in rep["steps"]:
        check_timings({**s, "compiled_programs": 0}, ())
    # the demo's stages are its steps' stages added up
    assert t["fit"] == pytest.approx(sum(s["timings_s"].get("fit", 0.0) for s in rep["steps"]), rel=0.05, abs=0.05)
    for name in ("report.md", "commands.sh", "params.toml", "fit.json", "run.json", "mc.json", "mc.md",
                 "fit.png", "run.png", "mc.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    fit = json.loads((out / "fit.json").read_text())
    assert fit["converged"] and fit["final_loss"] < fit["initial_loss"]
    report = (out / "report.md").read_text()
    assert "## Fitted noise parameters" in report and "## Monte Carlo outage study" in report
    assert "nan" not in report.lower()
    # the "true" column is what the simulator used: its car slips by the paper's NHC sigma
    nhc = next(line for line in report.splitlines() if line.startswith("| odometer.nhc_sigma_m_per_s |"))
    assert float(nhc.split("|")[3]) == pytest.approx(0.02), nhc
