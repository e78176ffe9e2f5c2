"""Compare every value of the JSON reports under two output folders (``navjax demo --out``, a
run's reports), leaving out what changes from run to run: timings, paths, the machine.

    python tools/compare_reports.py BEFORE_DIR AFTER_DIR

Prints each differing value (up to 30) and ``N values compared, M differ``; exits 1 where any
differs.  Used to show that a refactoring moved no result (README, "Results unchanged" in the
notes).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

# substrings of a value's key path that name run-to-run values (times, rates, paths, the machine)
SKIP = ("timing", "wall_s", "_s_per", "path", "machine", "out", "drive", "sources", "per_minute",
        "compiled_programs", "elapsed", "seconds", "speed", "rate_per")


def flatten(x, prefix: str = ""):
    """``(key path, value)`` of every leaf of a JSON value."""
    if isinstance(x, dict):
        for k, v in x.items():
            yield from flatten(v, f"{prefix}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from flatten(v, f"{prefix}[{i}]")
    else:
        yield prefix, x


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def compare(before: Path, after: Path, show: int = 30) -> tuple[int, list]:
    """The number of values compared and the differing ``(file, key, before, after)``."""
    n, diffs = 0, []
    for fa in sorted(Path(before).rglob("*.json")):
        rel = fa.relative_to(before)
        fb = Path(after) / rel
        if not fb.exists():
            diffs.append((str(rel), "(file)", "present", "absent"))
            continue
        va, vb = dict(flatten(json.loads(fa.read_text()))), dict(flatten(json.loads(fb.read_text())))
        for key in sorted(set(va) | set(vb)):
            if any(s in key for s in SKIP):
                continue
            n += 1
            x, y = va.get(key, "<absent>"), vb.get(key, "<absent>")
            if not _same(x, y):
                diffs.append((str(rel), key, x, y))
    return n, diffs


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    n, diffs = compare(Path(argv[0]), Path(argv[1]))
    for d in diffs[:30]:
        print(*d)
    print(f"{n} values compared, {len(diffs)} differ")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
