"""tools/compare_reports.py: the check that a refactoring moved no result."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location("compare_reports", ROOT / "tools" / "compare_reports.py")
tool = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(tool)


def _reports(folder, value, wall):
    (folder / "run").mkdir(parents=True)
    (folder / "fit.json").write_text(json.dumps({"loss": 1.5, "nan": float("nan"), "timings_s": {"total": wall}}))
    (folder / "run" / "run.json").write_text(json.dumps({"rms": [0.5, value], "wall_s": wall}))


def test_a_moved_value_is_found_and_timings_are_not(tmp_path, capsys):
    _reports(tmp_path / "a", 0.25, 1.0)
    _reports(tmp_path / "b", 0.25, 2.0)
    assert tool.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "4 values compared, 0 differ" in capsys.readouterr().out
    _reports(tmp_path / "c", 0.2500000001, 1.0)
    assert tool.main([str(tmp_path / "a"), str(tmp_path / "c")]) == 1
    out = capsys.readouterr().out
    assert "run/run.json .rms[1] 0.25 0.2500000001" in out and "4 values compared, 1 differ" in out
