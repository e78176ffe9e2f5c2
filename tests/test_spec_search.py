"""The spec search (navjax/spec_search.py, ``navjax budget --costs``): the convex step against a
general solver, the search's result a fixed point of its own step (the KKT conditions of the
true problem) that meets the target and costs no more than the sensors' own step, the cases it
cannot meet, and the command's report, table and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

import navjax  # noqa: F401
from navjax import budget as bd
from navjax import params as prm
from navjax import spec_search as ss
from navjax.cli import main
from navjax.sim import profiles, trajectory

WIN = bd.Window(pre=30, length=20)
EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "prices" / "costs.toml")
STARTS = np.array([120.0, 160.0, 205.0])  # as tests/test_budget.py: after the campus standstill
COSTS = """
[costs."imu.gyro_arw_deg_per_sqrt_h"]
per_halving = 150.0
best = 0.05

[costs."gnss.pos_sigma_h_m"]
per_halving = 80.0
best = 0.02

[costs."gnss.pos_sigma_v_m"]
per_halving = 50.0

[costs."odometer.speed_sigma_m_per_s"]
per_halving = 40.0
best = 0.01
worst = 0.3
"""


def _instance(rng, both):
    k = int(rng.integers(2, 7))
    a = rng.uniform(0.01, 1.0, (k, 2))
    rest = rng.uniform(0.0, 0.1, 2)
    c = rng.uniform(10.0, 500.0, k)
    u_k = rng.uniform(-1.0, 0.0, k)
    lo, hi = u_k - rng.uniform(1.0, 4.0, k), u_k + rng.uniform(0.0, 1.0, k)
    tot = a.sum(axis=0) + rest
    t2 = np.array([0.3 * tot[0], 0.5 * tot[1] if both else np.inf])
    return a, rest, t2, c, u_k, lo, hi


@pytest.mark.parametrize("both", [False, True], ids=["horizontal", "both axes"])
def test_the_convex_step_is_the_optimum(both):
    """Random problems under the majorizer: the closed-form step (multipliers by bisection) is
    feasible to rounding and costs no more than SLSQP's answer (which may exceed a constraint by
    ~1e-6), and its specs agree with it to 1e-4 in ln(spec)."""
    rng = np.random.default_rng(7 + both)
    for _ in range(12):
        a, rest, t2, c, u_k, lo, hi = _instance(rng, both)
        u, ok = ss.solve_majorized(a, rest, t2, c, u_k, lo, hi)
        assert ok and np.all(u >= lo) and np.all(u <= hi)
        var = lambda x: (a * np.exp(2.0 * (x - u_k))[:, None]).sum(axis=0) + rest  # noqa: E731
        on = np.isfinite(t2)
        assert np.all(var(u)[on] <= t2[on] * (1.0 + 1e-12))
        cons = [{"type": "ineq", "fun": (lambda x, j=j: t2[j] - var(x)[j])} for j in np.flatnonzero(on)]
        r = minimize(lambda x: -(c * x).sum(), u_k, method="SLSQP", bounds=list(zip(lo, hi)), constraints=cons,
                     options={"ftol": 1e-14, "maxiter": 2000})
        assert -(c * u).sum() <= r.fun * (1.0 + 1e-5) + 1e-9
        np.testing.assert_allclose(u, r.x, atol=1e-4)


def test_a_target_the_box_cannot_meet():
    rng = np.random.default_rng(3)
    a, rest, t2, c, u_k, lo, hi = _instance(rng, False)
    t2[0] = 0.5 * rest[0]  # below what the unpriced sources alone give
    u, ok = ss.solve_majorized(a, rest, t2, c, u_k, lo, hi)
    assert not ok and np.array_equal(u, lo)


@pytest.fixture(scope="module")
def vehicle():
    return trajectory.ideal_imu(profiles.get("campus"), duration_s=300.0, imu_rate_hz=50.0)


@pytest.fixture(scope="module")
def prices(tmp_path_factory):
    f = tmp_path_factory.mktemp("costs") / "costs.toml"
    f.write_text(COSTS)
    return ss.read_costs(f, prm.paper())


def test_the_search_meets_the_target_at_a_fixed_point_of_its_step(vehicle, prices):
    """gnss_ins_odo, sigma_H <= 80 % of the sensors' own: the budget at the chosen specs meets it
    (the constraint active), the chosen specs are a fixed point of the step taken at them (the
    majorizer touches sigma^2 with its gradient there, so that is the KKT point of the true
    problem), and the price is no more than that of the first step (the price never rises)."""
    p = prm.paper()
    a0, rest0, total0 = ss._variances(vehicle, p, STARTS, "gnss_ins_odo", WIN, tuple(prices))
    target = 0.8 * float(np.sqrt(total0[0]))
    s = ss.search(vehicle, p, STARTS, "gnss_ins_odo", WIN, prices, {"horizontal": target})
    assert s.feasible and s.converged and s.steps >= 2
    assert s.sigma_chosen[0] <= target * (1.0 + 1e-9) and s.sigma_chosen[0] >= 0.995 * target
    assert s.sigma_now[0] == pytest.approx(np.sqrt(total0[0]), rel=1e-12)
    now = np.array([prices[k].now for k in s.keys])
    u = np.log(s.chosen / now)
    c = np.array([prices[k].per_halving for k in s.keys]) / np.log(2.0)
    lo = np.log(np.array([prices[k].best for k in s.keys]) / now)
    hi = np.log(np.array([prices[k].worst for k in s.keys]) / now)
    pc = p.replace(**{bd.field(k): p[bd.field(k)] * np.exp(u[i]) for i, k in enumerate(s.keys)})
    a, rest, _ = ss._variances(vehicle, pc, STARTS, "gnss_ins_odo", WIN, s.keys)
    u_next, ok = ss.solve_majorized(a, rest, np.array([target**2, np.inf]), c, u, lo, hi)
    assert ok and np.max(np.abs(u_next - u)) < 5e-3
    u1, _ = ss.solve_majorized(a0, rest0, np.array([target**2, np.inf]), c, np.zeros(len(u)), lo, hi)
    assert np.sum(s.cost) <= -(c * u1).sum() + 1e-6
    # the odometer may be bought worse (worst 0.3 > 0.1 m/s): a saving where it buys little
    assert np.all(s.chosen >= np.array([prices[k].best for k in s.keys]) * (1 - 1e-12))


def test_the_targets_are_checked(vehicle, prices):
    for bad in ({}, {"horiz": 1.0}):
        with pytest.raises(ValueError, match="targets"):
            ss.search(vehicle, prm.paper(), STARTS, "gnss_ins", WIN, prices, bad)


def test_an_unreachable_target_is_reported_not_met(vehicle, prices):
    s = ss.search(vehicle, prm.paper(), STARTS, "gnss_ins", WIN, prices, {"horizontal": 0.01})
    assert not s.feasible and s.sigma_chosen[0] > 0.01
    np.testing.assert_allclose(s.chosen, [prices[k].best for k in s.keys], rtol=1e-12)


def test_command_report_and_table(tmp_path, capsys, check_timings):
    costs, rep, tab = tmp_path / "costs.toml", tmp_path / "b.json", tmp_path / "b.md"
    costs.write_text(COSTS)
    rc = main(["budget", "--params", "paper", "--profile", "campus", "--duration", "300", "--pre", "30",
               "--placements", "3", "--configs", "gnss_ins_odo,full", "--no-sensitivities", "--costs", str(costs),
               "--target-horizontal", "1.0", "--target-vertical", "0.5", "--report", str(rep), "--table", str(tab)])
    assert rc == 0
    r = json.loads(rep.read_text())
    check_timings(r, stages=("read", "prepare", "budget", "spec_search", "write"))
    assert "--costs" in r["command_line"] and "--target-vertical 0.5" in r["command_line"]
    for c in ("gnss_ins_odo", "full"):
        e = r["spec_search"][c]
        assert e["feasible"] and e["targets_m"] == {"horizontal": 1.0, "vertical": 0.5}
        assert e["sigma_chosen_m"]["horizontal"] <= 1.0 + 1e-9 and e["sigma_chosen_m"]["vertical"] <= 0.5 + 1e-9
        assert set(e["specs"]) == {"imu.gyro_arw_deg_per_sqrt_h", "gnss.pos_sigma_h_m", "gnss.pos_sigma_v_m",
                                   "odometer.speed_sigma_m_per_s"}
        assert e["total_cost"] == pytest.approx(sum(v["cost"] for v in e["specs"].values()), rel=1e-12)
    assert "What to buy for `full`" in tab.read_text() and "What to buy" in capsys.readouterr().out


@pytest.mark.parametrize("text, needle", [
    ('[costs."imu.nope"]\nper_halving = 1.0\n', "costs.imu.nope"),
    ('[costs."imu.gyro_arw_deg_per_sqrt_h"]\nper_halving = -1.0\n', "per_halving must be a positive"),
    ('[costs."imu.gyro_arw_deg_per_sqrt_h"]\nbest = 0.1\n', "missing per_halving"),
    ('[costs."imu.gyro_arw_deg_per_sqrt_h"]\nper_halving = 1.0\nbest = 9.0\n', "best <= the sensors' value"),
    ('[costs."imu.gyro_scale_factor_ppm"]\nper_halving = 1.0\n', "not an error source"),
    ('[costs."odometer.slip_sigma_s"]\nper_halving = 1.0\n', "not an error source"),
    ("costs = 3\n", "needs a [costs"),
    ("[costs\n", "not valid TOML"),
])
def test_a_bad_price_table_is_one_line_exit_2(text, needle, tmp_path, capsys):
    costs, rep = tmp_path / "costs.toml", tmp_path / "b.json"
    costs.write_text(text)
    rc = main(["budget", "--duration", "300", "--no-sensitivities", "--costs", str(costs), "--target-horizontal", "1",
               "--report", str(rep)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and "costs.toml" in err, err
    assert len(err.splitlines()) == 1 and err.startswith("navjax: error:") and not rep.exists()


@pytest.mark.parametrize("extra, needle", [
    (["--target-horizontal", "1"], "--target-horizontal"),  # a target without a table
    (["--costs", EXAMPLE], "--costs"),  # a table without a target
    (["--costs", EXAMPLE, "--target-vertical", "-1"], "--target-vertical"),
    (["--costs", "nowhere.toml", "--target-vertical", "1"], "nowhere.toml"),
])
def test_the_search_needs_a_table_and_a_target(extra, needle, capsys):
    rc = main(["budget", "--duration", "300", "--no-sensitivities", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1, err


def test_the_example_table_reads():
    p = prm.paper()
    prices = ss.read_costs(EXAMPLE, p)
    assert prices["imu.gyro_arw_deg_per_sqrt_h"].now == pytest.approx(prm.to_datasheet(p)["imu"]["gyro_arw_deg_per_sqrt_h"])
    assert all(v.best < v.now <= v.worst for v in prices.values())
