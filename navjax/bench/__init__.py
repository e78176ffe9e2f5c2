"""The speed benchmark behind ``navjax bench`` (and ``python benchmarks/bench.py``).

A shell-layer package, like :mod:`navjax.commands`: it times the library and the fit, so it
imports both (``navjax`` < ``tuning`` < the shells; tests/test_layers.py checks it).

- :mod:`navjax.bench.suite`: the suite's sections, the report and its summary lines.
- :mod:`navjax.bench.numpy_reference`: the filter re-implemented sample by sample in NumPy, the
  reference the jitted filter is checked against and the baseline of ``speedup_vs_numpy``.
- :mod:`navjax.bench.pyins_peer`: the same drive through pyins (PyPI ``python-ins``), optional.
"""
