"""``python benchmarks/bench.py --report bench.json [...]``: the speed benchmark, as ``navjax bench``.

The suite lives in the package (:mod:`navjax.bench.suite`); this script is its ``main``, kept for
the commands in benchmarks/README.md."""

import sys

from navjax.bench.suite import main

if __name__ == "__main__":
    sys.exit(main())
