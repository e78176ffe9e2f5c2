"""Physical bounds in the fit (issue 12, item 3): every optimizer keeps each fitted value inside its
range (navjax.params.BOUNDS), the report flags values on a bound or moved more than 30x, and
`navjax fit` says what to do about them and keeps unidentifiable keys at their start values."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import params as prm
from navjax.cli import main
from tuning import optimize as fm
from tuning import parameters as tp

# a quadratic whose optimum (3, 0.2, -4) lies outside the box [-1, 1]^3 in two coordinates
C = np.array([3.0, 0.2, -4.0])
W = np.array([1.0, 2.0, 0.5])
LO, HI = np.full(3, -1.0), np.full(3, 1.0)


def _value(u):
    return jnp.sum(W * (u - C) ** 2)


def _score_and_fisher(u):  # of the log-likelihood -value
    return -2.0 * W * (np.asarray(u) - C), np.diag(2.0 * W)


def _minimize(optimizer, bounds):
    opt = fm.Options(optimizer=optimizer)
    if optimizer == "fisher":
        return fm.minimize_fisher(lambda u: float(_value(u)), _score_and_fisher, np.zeros(3), opt, bounds=bounds)
    return fm.minimize(jax.value_and_grad(_value), _value, jnp.zeros(3), opt, bounds=bounds)


def test_spec_bounds_are_the_ln_of_the_physical_ranges():
    p = prm.paper()
    spec = tp.make_spec("full", p)
    lo, hi = tp.bounds(spec)
    for i, k in enumerate(spec.keys):
        a, b = prm.bounds_si(k)
        assert lo[i] == pytest.approx(math.log(a), rel=1e-14) and hi[i] == pytest.approx(math.log(b), rel=1e-14)
    assert np.all(lo < np.asarray(tp.to_unconstrained(p, spec))) and np.all(np.asarray(tp.to_unconstrained(p, spec)) < hi)
    free = tp.make_spec("full", p, bounded=False)
    assert free.lower is None and np.all(np.isinf(tp.bounds(free)[0]))
    sub = tp.subset(spec, [2, 0])
    assert sub.keys == (spec.keys[2], spec.keys[0]) and sub.lower[0] == spec.lower[2]


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs", "fisher"])
def test_an_optimum_outside_the_bound_ends_on_the_bound(optimizer):
    out = _minimize(optimizer, (LO, HI))
    u = np.asarray(out.u)
    assert np.all(u >= LO) and np.all(u <= HI)
    spec = tp.FitSpec(("a", "b", "c"), jnp.ones(3), jnp.full(3, jnp.inf), LO, HI)
    flags = tp.bound_flags(u, np.zeros(3), spec)
    assert flags["a"]["on_bound"] and flags["a"]["bound"] == "upper"
    assert flags["c"]["on_bound"] and flags["c"]["bound"] == "lower"
    assert not flags["b"]["on_bound"]
    assert abs(u[1] - C[1]) < 0.01  # the free coordinate still reaches its optimum
    assert not any(f["moved_over_30x"] for f in flags.values())  # |ln factor| <= 1 here
    # without the bounds the same optimizer goes past them
    assert np.asarray(_minimize(optimizer, None).u)[0] > 1.5


def test_fisher_scoring_holds_a_pinned_coordinate_and_stops_on_the_free_ones():
    out = _minimize("fisher", (LO, HI))
    assert out.converged and out.reason == "newton_decrement"
    assert out.newton_decrement < fm.Options().decrement_tol  # of the free coordinate only
    # the full score still pushes the pinned coordinates out of the box
    s, _ = _score_and_fisher(out.u)
    assert s[0] > 0 and s[2] < 0


def test_bound_flags_moved_over_30x():
    spec = tp.FitSpec(("a", "b"), jnp.ones(2), jnp.full(2, jnp.inf), np.full(2, -10.0), np.full(2, 10.0))
    f = tp.bound_flags(np.array([math.log(31.0), -math.log(29.0)]), np.zeros(2), spec)
    assert f["a"]["moved_over_30x"] and not f["b"]["moved_over_30x"]
    assert f["a"]["factor"] == pytest.approx(31.0) and not f["a"]["on_bound"]


def _sensor_file(tmp_path_factory, sections):
    path = tmp_path_factory.mktemp("sensors") / "s.toml"
    prm.dump(prm.from_datasheet(sections), path)
    return path


@pytest.fixture(scope="module")
def tight_gnss(tmp_path_factory):
    """Sensors with a GNSS position sigma of 0.5 m and velocity sigma of 0.03 m/s (the paper's 1.5 m
    and 0.1 m/s otherwise)."""
    return _sensor_file(tmp_path_factory, {"gnss": {"pos_sigma_h_m": 0.5, "vel_sigma_m_per_s": 0.03}})


def test_fit_cli_says_what_to_do_and_keeps_unidentifiable_keys_at_their_start(
        simulated_folder, tight_gnss, tmp_path_factory, tmp_path, capsys, monkeypatch):
    """A fit whose GNSS position sigma (true 0.5 m) is bounded below at 1 m ends on that bound; its
    velocity sigma started at 1.5 m/s (true 0.03) moves more than 30x; the bias random walks of a
    3-minute span are unidentifiable and are written at their start values (the data cannot tell
    them from the fit's: tuning.fitting.held_value)."""
    folder = simulated_folder(300.0, seed=5, sensors=tight_gnss)
    monkeypatch.setitem(prm.BOUNDS, "gnss__pos_sigma_h_m", (1.0, 100.0))
    init = _sensor_file(tmp_path_factory, {"gnss": {"vel_sigma_m_per_s": 1.5}})
    out, rep = tmp_path / "fitted.toml", tmp_path / "fit.json"
    capsys.readouterr()
    assert main(["fit", str(folder.path), "--init", str(init), "--config", "gnss_ins", "--optimizer", "fisher",
                 "--steps", "8", "--span", ":180", "--out", str(out), "--report", str(rep)]) == 0
    lines = capsys.readouterr().out.splitlines()
    r = json.loads(rep.read_text())
    written = prm.to_datasheet(prm.load(out))
    start = prm.to_datasheet(prm.load(init))

    f = r["flags"]["gnss.pos_sigma_h_m"]
    assert f["on_bound"] and f["bound"] == "lower"
    assert written["gnss"]["pos_sigma_h_m"] == pytest.approx(1.0, rel=1e-9)
    assert r["flags"]["gnss.vel_sigma_m_per_s"]["moved_over_30x"]
    assert {"gnss.pos_sigma_h_m", "gnss.vel_sigma_m_per_s"} <= set(r["flagged"])
    for key, what in (("gnss.pos_sigma_h_m", "ended on its lower bound"), ("gnss.vel_sigma_m_per_s", "moved")):
        hit = [x for x in lines if x.strip().startswith(f"{key}: {what}")]
        assert len(hit) == 1, lines
        assert f"--freeze {key}" in hit[0] and "--prior-sigma" in hit[0] and "longer or livelier drive" in hit[0]

    frozen = r["frozen_unidentifiable"]
    assert frozen and set(frozen) == set(r["unidentifiable"])  # the refits leave none unidentifiable written
    for key, z in frozen.items():
        sec, k = key.split(".")
        assert z["held"] == "start"
        assert written[sec][k] == pytest.approx(start[sec][k], rel=1e-12), key  # the start, not the fit
        assert z["written"] == pytest.approx(start[sec][k], rel=1e-12)
        assert r["std_errors"][sec][k] is None
        assert sum(1 for x in lines if x.strip().startswith(f"{key}: not identifiable")) == 1
    assert any(z["fitted"] != pytest.approx(z["written"], rel=1e-6) for z in frozen.values())
    assert r["refit"] and set(r["refit"]["fitted"]) == set(r["fitted"]) - set(frozen)
    assert "held at the start value" in out.read_text()


def test_an_unidentifiable_key_is_held_as_near_its_start_as_the_data_allow():
    """tuning.fitting.held_value on a loss that is flat below 0 and rises above it (a noise the data
    bound from above only): a start inside the flat part is kept; a start the data reject is
    replaced by the point where the log-likelihood has fallen by HOLD_NATS, found to 1e-3."""
    from tuning.fitting import HOLD_NATS, held_value

    rows = 100.0

    def value(u):  # per-row loss: flat for u[0] <= 0, then 2 nats per unit squared
        return (2.0 * max(float(u[0]), 0.0) ** 2 + 0.3 * float(u[1]) ** 2) / rows

    u = np.array([-3.0, 0.5])
    assert held_value(value, u, 0, np.array([-0.5, 0.0]), rows) == (-0.5, "start")
    x, how = held_value(value, u, 0, np.array([2.0, 0.0]), rows)
    assert how == "limit" and x == pytest.approx(np.sqrt(HOLD_NATS / 2.0), abs=1e-3)
    assert value(np.array([x, 0.5])) <= value(u) + HOLD_NATS / rows


def test_keep_unidentifiable_writes_the_fitted_values_and_a_start_outside_its_range_is_clipped(
        simulated_folder, tmp_path_factory, tmp_path, capsys):
    from navjax.io import read_drive
    from navjax.io.crop import apply_span
    from tuning.fitting import fit_drives, verdict_lines

    folder = simulated_folder(300.0, seed=5)
    bad = _sensor_file(tmp_path_factory, {"imu": {"gyro_arw_deg_per_sqrt_h": 1e-5}})  # below 1e-3
    out = tmp_path / "fitted.toml"
    capsys.readouterr()
    # a parameter file outside the physical range is refused (one line, nothing written) ...
    assert main(["fit", str(folder.path), "--init", str(bad), "--config", "gnss_ins", "--optimizer", "fisher",
                 "--steps", "2", "--span", ":180", "--keep-unidentifiable", "--out", str(out)]) == 2
    assert "outside the physical range [0.001, 30] of imu.gyro_arw_deg_per_sqrt_h" in capsys.readouterr().err
    assert not out.exists()
    # ... and a start built in code is clipped into it, and the report says so
    init = prm.from_datasheet({"imu": {"gyro_arw_deg_per_sqrt_h": 1e-5}})
    fitted, r, _ = fit_drives([apply_span(read_drive(folder.path), ":180")], init, "gnss_ins", gating=0.9999,
                              options=fm.Options(optimizer="fisher", steps=2))
    text = "\n".join(verdict_lines(r))
    assert r["start_clipped"]["imu.gyro_arw_deg_per_sqrt_h"]["given"] == pytest.approx(1e-5)
    assert r["start_clipped"]["imu.gyro_arw_deg_per_sqrt_h"]["used"] == pytest.approx(1e-3, rel=1e-9)
    assert "imu.gyro_arw_deg_per_sqrt_h: the start 1e-05 is outside its physical range" in text
    assert r["param_path"]["imu.gyro_arw_deg_per_sqrt_h"][0] == pytest.approx(1e-3, rel=1e-9)  # deg/sqrt(h)
    assert r["unidentifiable"] and not r["frozen_unidentifiable"] and r["refit"] is None
    written = prm.to_datasheet(fitted)
    start = prm.to_datasheet(init)
    moved = 0
    for key in r["unidentifiable"]:  # written where the fit ended, not at the start
        sec, k = key.split(".")
        assert written[sec][k] == pytest.approx(r["param_path"][key][-1], rel=1e-9)
        moved += written[sec][k] != pytest.approx(start[sec][k], rel=1e-6)
    assert moved
    for f in r["flags"].values():
        lo, hi = f["range"]
        assert lo * (1 - 1e-9) <= f["value"] <= hi * (1 + 1e-9)
