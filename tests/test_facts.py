"""The constants of docs/facts.md as the code uses them, and the repository's docstrings cite only
files that are in it."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from navjax import barometer, units
from navjax.sim import sensors

ROOT = Path(__file__).resolve().parents[1]


def test_noise_units():
    assert units.deg_per_sqrt_h(1.0) == pytest.approx(2.909e-4, rel=1e-3)  # rad/sqrt(s)
    assert units.deg_per_s_per_sqrt_hz(1.0) == pytest.approx(units.deg_per_sqrt_h(60.0), rel=1e-12)
    assert units.m_per_s_per_sqrt_h(1.0) == pytest.approx(1.0 / 60.0, rel=1e-12)  # m/s/sqrt(s)
    assert units.ug_per_sqrt_hz(1.0) == pytest.approx(9.80665e-6, rel=1e-12)
    assert units.to_m_per_s_per_sqrt_h(units.ug_per_sqrt_hz(1.0)) == pytest.approx(5.884e-4, rel=1e-3)
    assert units.deg_per_h(1.0) == pytest.approx(4.848e-6, rel=1e-3)
    assert units.mg(1.0) == pytest.approx(9.80665e-3, rel=1e-12)
    assert units.ppm(1.0) == 1e-6
    for to, back in ((units.deg_per_sqrt_h, units.to_deg_per_sqrt_h), (units.mg, units.to_mg)):
        assert back(to(0.37)) == pytest.approx(0.37, rel=1e-12)


def test_barometric_height():
    assert barometer.EXPONENT == pytest.approx(0.19026, abs=1e-5)
    assert (barometer.L, barometer.R, barometer.G) == (0.0065, 287.052, 9.80665)
    assert (barometer.ISA_T0, barometer.ISA_P0) == (288.15, 101325.0)
    # near sea level 1 mbar is about 8.3 m
    dh = float(barometer.relative_height(barometer.ISA_P0 - 100.0, barometer.ISA_P0, barometer.ISA_T0))
    assert dh == pytest.approx(8.3, abs=0.1)


def test_gauss_markov_sequence_has_the_stated_sigma_and_correlation():
    import jax

    x = np.asarray(sensors.gauss_markov(jax.random.PRNGKey(0), 200_000, 1.0, 2.0, 10.0))[:, 0]
    assert np.std(x) == pytest.approx(2.0, rel=0.03)
    rho = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0 / 10.0), abs=0.01)


def test_docstrings_cite_only_files_of_the_repository():
    outside = re.compile(r"(FACTS|DESIGN|STYLE)\.md|\.\./shared/")
    cited = re.compile(r"\bdocs/[\w./-]+\.md")
    bad, missing = [], []
    for path in list((ROOT / "navjax").rglob("*.py")) + list((ROOT / "tuning").rglob("*.py")):
        text = path.read_text()
        if outside.search(text):
            bad.append(str(path.relative_to(ROOT)))
        missing += [f"{path.relative_to(ROOT)}: {m}" for m in cited.findall(text) if not (ROOT / m).is_file()]
    assert not bad, f"cite files outside the repository: {bad}"
    assert not missing, missing
