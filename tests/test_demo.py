"""The README's main job, `navjax demo`, end to end at its quick size (about 2 minutes on 2 cores)."""

import json

from navjax.cli import main


def test_demo_quick_writes_the_report_and_plots(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quick"]) == 0
    for name in ("report.md", "commands.sh", "params.toml", "fit.json", "run.json", "mc.json", "mc.md",
                 "fit.png", "run.png", "mc.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    fit = json.loads((out / "fit.json").read_text())
    assert fit["converged"] and fit["final_loss"] < fit["initial_loss"]
    report = (out / "report.md").read_text()
    assert "## Fitted noise parameters" in report and "## Monte Carlo outage study" in report
    assert "nan" not in report.lower()
