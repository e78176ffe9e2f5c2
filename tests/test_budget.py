"""The error budget (navjax/budget.py, ``navjax budget``): the terms add up to the whole, one source
alone is its term, the filter's P is the filter's own, the sensitivities against central finite
differences, and the predicted sigma against Monte Carlo (a short study in CI; the issue's full
1000-run studies with ``-m slow``)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import budget as bd
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import mc
from navjax import params as prm
from navjax import runner
from navjax import states as S
from navjax.cli import main
from navjax.sim import profiles, trajectory

CONFIGS = inputs.CONFIGS
WIN = bd.Window(pre=30, length=20)
STARTS = np.array([120.0, 160.0, 205.0])  # outage starts [s of the campus profile], after the standstill


@pytest.fixture(scope="module")
def vehicle():
    return trajectory.ideal_imu(profiles.get("campus"), duration_s=300.0, imu_rate_hz=50.0)


def worse_arw(factor=3.0):
    p = prm.paper()
    return p.replace(imu__gyro_arw_deg_per_sqrt_h=p["imu__gyro_arw_deg_per_sqrt_h"] * factor)


def only(p, source):
    """``p`` with every budget source at 0 but ``source``."""
    kw = {bd.field(s): jnp.zeros(()) for s in bd.SOURCES if s != source}
    return p.replace(**kw)


@pytest.fixture(scope="module")
def mismatched(vehicle):
    """Filter ``paper``, sensors with 3x the gyro ARW: the general case."""
    return bd.budget(vehicle, worse_arw(), prm.paper(), STARTS, CONFIGS, WIN)


def test_terms_add_up_to_the_whole(mismatched):
    b = mismatched
    assert b.terms.shape[-2] == len(b.sources) and "imu.gyro_arw_deg_per_sqrt_h" in b.sources
    total = b.terms.sum(axis=-2)  # (C, P, 2)
    assert np.all(b.total > 0)
    np.testing.assert_allclose(total, b.total, rtol=1e-9, atol=0)
    s = bd.summary(b)
    for c in CONFIGS:
        assert max(s[c]["terms_sum_relative_error"]) < 1e-9
        assert sum(t["horizontal_share"] for t in s[c]["terms"].values()) == pytest.approx(1.0, abs=1e-9)


def test_one_source_alone_is_its_term(vehicle, mismatched):
    """The truth with only the gyro ARW on (every other source 0; the start's priors are the
    filter's) has the ARW and prior terms of the full budget as its whole: the terms do not depend
    on each other (the gains are the filter's), and the adjoint sweep's terms are the forward
    recursion's."""
    k = "imu.gyro_arw_deg_per_sqrt_h"
    h0f = bd.h0_var(bd.true_params(worse_arw(), prm.paper()))  # the filter's b_h prior follows the data: hold it
    alone = bd.budget(vehicle, only(worse_arw(), k), prm.paper(), STARTS, CONFIGS, WIN, h0_var_filter=h0f,
                      sources=mismatched.sources)  # the same program; the other sources are 0
    i = mismatched.sources.index(k)
    assert np.all(alone.terms[:, :, [j for j, s in enumerate(alone.sources) if s not in (k,) + bd.PRIORS]] == 0)
    np.testing.assert_allclose(alone.terms[:, :, i], mismatched.terms[:, :, i], rtol=1e-9)
    # the forward recursion of that truth against the adjoint sweep's terms of the full budget
    on = [j for j, s in enumerate(mismatched.sources) if s in (k,) + bd.PRIORS]
    np.testing.assert_allclose(alone.total, mismatched.terms[:, :, on].sum(axis=2), rtol=1e-9)
    np.testing.assert_allclose(alone.predicted, mismatched.predicted, rtol=1e-12)


def test_matched_filter_sees_its_own_truth(vehicle, mismatched):
    """Filter and truth the same: P_t = P_f in every configuration (the simulated car slips by the
    NHC sigma, so the NHC rows' noise is in the truth too; the filter-only terms are 0 in both)."""
    p = prm.paper().replace(odometer__nhc_sigma_m_per_s=jnp.asarray(1e-3, dtype=jnp.float64))
    assert "odometer.nhc_sigma_m_per_s" in mismatched.sources
    b = bd.budget(vehicle, p, p, STARTS, CONFIGS, WIN, sources=mismatched.sources)
    np.testing.assert_allclose(b.total, b.predicted, rtol=1e-9)


def test_unknown_worse_gyro_is_worse_than_the_filter_thinks(mismatched):
    assert np.all(mismatched.total[..., 0] > mismatched.predicted[..., 0])


def test_shared_discretization_is_each_configurations_own(vehicle):
    """window_run discretizes once for all configurations and masks: the same Phi, Qd as
    navjax.filter._transitions with each configuration's states (F has no sensor-state entries)."""
    p = prm.paper().replace(odometer__scale_factor_rw_per_sqrt_h=jnp.asarray(1e-4),
                            barometer__bias_rw_m_per_sqrt_h=jnp.asarray(1e-3))
    noise = noisemap.noise_from_params(p, S.BASE)
    ep, navs, prev, nav0, _ = bd._window(vehicle, 120 * 50, WIN)
    blk = jax.tree_util.tree_map(lambda x: x[7], ep)
    nv = jax.tree_util.tree_map(lambda x: x[7], navs)
    nv0 = jax.tree_util.tree_map(lambda x: x[7], prev)

    @jax.jit
    def phi_qd(act):
        lin, T = flt._segments(nv0, nv, blk.dvel, blk.dtheta, blk.dt, blk.odo_idx, S.BASE)
        return flt._transitions(lin, T, noise, act, S.BASE, blk.gnss_scale)

    Phi1, Qd1 = phi_qd(jnp.ones(S.N))
    for c in CONFIGS:
        act = inputs.aiding(c).states
        Phi, Qd = phi_qd(act)
        mask = jnp.outer(act, act)
        np.testing.assert_allclose(Phi1 * mask + jnp.diag(1.0 - act), Phi, rtol=0, atol=1e-15)
        np.testing.assert_allclose(Qd1 * mask, Qd, rtol=1e-13, atol=1e-20)


@pytest.mark.slow  # 30 s, most of it compiling navjax.filter.run
def test_filter_P_is_the_filters_own(vehicle):
    """The budget's filter recursion along the truth and navjax.filter.run on the same noise-free
    epochs (gate off; it mechanizes and stays on the truth) give the same outage-end sigma (``full``;
    the other configurations are the same program with other flags)."""
    p = prm.paper()
    noise = noisemap.noise_from_params(p, S.BASE)
    b = bd.budget(vehicle, p, p, STARTS[:1], CONFIGS, WIN)
    i0 = bd.start_indices(STARTS[:1], WIN, vehicle)[0]
    ep, _, _, nav0, t_out = bd._window(vehicle, int(i0), WIN)
    start = inputs.Start(nav0, ep.gnss_lla[0, 2] - ep.baro_dh[0], jnp.zeros(3), jnp.sqrt(bd.h0_var(bd.true_params(p, p))))
    outages = jnp.full((4, 2), jnp.inf).at[0].set(jnp.stack([t_out, t_out + WIN.length]))
    gate = runner.gate_thresholds(None)
    j = CONFIGS.index("full")
    sig = jax.jit(lambda aid: flt.run(ep, start, noise, aid, outages, gate, checkpoint=False)
                  .epochs.sigma_pos_prior[-1])(inputs.aiding("full"))
    # the filter linearizes at its mechanized state, a few cm off the truth after the outage: 2e-3
    sig = np.asarray(sig)
    np.testing.assert_allclose([sig[0] ** 2 + sig[1] ** 2, sig[2] ** 2], b.predicted[j, 0], rtol=2e-3)


@pytest.mark.parametrize("retune", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_sensitivities_against_central_differences(vehicle, retune):
    keys = ("imu.gyro_arw_deg_per_sqrt_h", "gnss.vel_sigma_m_per_s", "odometer.speed_sigma_m_per_s",
            "imu.accel_bias_mg", "barometer.height_sigma_m", "priors.yaw_sigma_deg")
    pt, pf = worse_arw(), prm.paper()
    pl = bd.placements(STARTS[:1], WIN, vehicle)
    aid = inputs.aiding("full")
    u0 = jnp.zeros(len(keys))
    J = np.asarray(bd.outage_sigma_jacobian(u0, vehicle, pl, aid, pt, pf, win=WIN, keys=keys, retune=retune))
    h = 1e-4
    for k in range(len(keys)):
        e = u0.at[k].set(h)
        fd = (np.asarray(bd.outage_sigma(e, vehicle, pl, aid, pt, pf, win=WIN, keys=keys, retune=retune))
              - np.asarray(bd.outage_sigma(-e, vehicle, pl, aid, pt, pf, win=WIN, keys=keys, retune=retune))) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-9 * np.abs(J).max(), err_msg=keys[k])
    # the filter fixed: sigma^2 is linear in spec^2, so d sigma / d ln spec = term / sigma (but for
    # the keys of the b_h start, whose spread the filter's prior follows: navjax.budget.H0_KEYS)
    if not retune:
        b = bd.budget(vehicle, pt, pf, STARTS[:1], ("full",), WIN)
        s = bd.summary(b)["full"]
        for k, key in enumerate(keys):
            if key in bd.H0_KEYS:
                continue
            t = s["terms"][key]
            np.testing.assert_allclose(J[:, k], [t["horizontal_variance_m2"] / s["horizontal_sigma_m"],
                                                 t["vertical_variance_m2"] / s["vertical_sigma_m"]], rtol=1e-9)


@pytest.mark.parametrize("retune", [True, False])
def test_split_sensitivities_are_the_whole_reverse_pass(vehicle, mismatched, retune, same_to_rounding):
    """navjax.budget.sensitivities (split_jacobians: the gains-held part from the terms, the gains'
    part by a reverse pass of the filter alone) against reverse mode through the whole recursion
    (outage_sigma_jacobian, checked against central differences above), every configuration, the
    mismatched filter (where the gains' part is not zero).  The budget that the same program
    gives (budget_and_sensitivities) is navjax.budget.budget's."""
    pt, pf = worse_arw(), prm.paper()
    b, (keys, J) = bd.budget_and_sensitivities(vehicle, pt, pf, STARTS, CONFIGS, WIN, retune=retune)
    assert b.configs == mismatched.configs and b.sources == mismatched.sources == keys
    for name in ("predicted", "total", "terms", "curves_t", "curves_f"):
        same_to_rounding(getattr(b, name), getattr(mismatched, name), err_msg=name, rtol=1e-12)
    assert "imu.gyro_arw_deg_per_sqrt_h" in keys and "priors.yaw_sigma_deg" in keys and "gnss.pos_sigma_v_m" in keys
    pl = bd.placements(STARTS, WIN, vehicle)
    for c in CONFIGS:
        ref = np.asarray(bd.outage_sigma_jacobian(jnp.zeros(len(keys)), vehicle, pl, inputs.aiding(c), bd._strong(pt),
                                                  bd._strong(pf), win=WIN, keys=keys, retune=retune))
        np.testing.assert_allclose(J[c], ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max(), err_msg=c)
    with pytest.raises(ValueError, match="budget sources"):
        bd.sensitivities(vehicle, pt, pf, STARTS, CONFIGS[:1], WIN, keys=("imu.gyro_quantization_mdps",))


def _mc_rms(vehicle, p_true, p_filter, starts, configs, win, runs, seed=0, gate=None):
    """Monte Carlo RMS of the outage-end horizontal and vertical error (runs cycle the placements) and
    the relative standard error of each RMS, from the sample (se of the mean square / 2).  ``gate``:
    the gate's probability (None: off, as in the budget; runner.GATE_PROB: navjax montecarlo's)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    st = starts[np.arange(runs) % len(starts)]
    mwin = mc.Window(pre=win.pre, length=win.length)
    study = mc.run_study(vehicle, p_true, p_filter, keys, st, np.full(runs, win.length), configs, mwin,
                         gate=runner.gate_thresholds(gate), chunk=256)
    out = {}
    for j, c in enumerate(configs):
        h2 = np.asarray(study.metrics.horizontal_error_m[:, j]) ** 2
        v2 = np.asarray(study.metrics.vertical_error_m[:, j]) ** 2
        out[c] = [(float(np.sqrt(x.mean())), float(0.5 * x.std(ddof=1) / np.sqrt(len(x)) / x.mean())) for x in (h2, v2)]
    return out


def _agree(b, mcr, configs, tol, budget_axis=None):
    """(config, axis, budget sigma, MC RMS, ratio, allowed) rows, and whether all are within."""
    s = bd.summary(b)
    rows = []
    for c in configs:
        for a, axis in enumerate(("horizontal", "vertical")):
            sig = s[c][f"{axis}_sigma_m"] if budget_axis is None else budget_axis(s[c], axis)
            rms, rel = mcr[c][a]
            allowed = tol(rel)
            rows.append((c, axis, sig, rms, sig / rms, allowed))
    return rows, all(abs(r[4] - 1.0) <= r[5] for r in rows)


def test_budget_agrees_with_a_short_monte_carlo(vehicle, mismatched):
    """Fast version of the issue's check: 240 runs over the three placements (80 each), all four
    configurations on the same runs, the mismatched sensors, the gate off (the budget is linear).
    Allowed: 3.5 standard errors of the Monte Carlo RMS (from the sample: 4-6 % at 240 runs) plus 3 %
    for what the linear analysis leaves out (the linearization at the truth, the odometer's mean
    speed, the start's nonlinear transient: docs/budget.md).  Most of the time is the Monte Carlo's
    compilation (about 50 s)."""
    pt, pf = worse_arw(), prm.paper()
    mcr = _mc_rms(vehicle, pt, pf, STARTS, CONFIGS, WIN, runs=240)
    rows, ok = _agree(mismatched, mcr, CONFIGS, lambda rel: 3.5 * rel + 0.03)
    assert ok, rows


def test_command_report_table_plot(tmp_path, capsys, check_timings):
    rep, tab, png = tmp_path / "b.json", tmp_path / "b.md", tmp_path / "b.png"
    rc = main(["budget", "--params", "paper", "--profile", "campus", "--duration", "300", "--pre", "30",
               "--placements", "3", "--configs", ",".join(CONFIGS), "--report", str(rep),
               "--table", str(tab), "--plot", str(png)])
    assert rc == 0
    r = json.loads(rep.read_text())
    check_timings(r, stages=("read", "prepare", "budget_and_sensitivities", "plot", "write"))
    assert r["placement"]["count"] == 3 and r["configs_used"] == list(CONFIGS)
    for c in CONFIGS:
        cfg = r["configs"][c]
        for k in ("horizontal_sigma_m", "vertical_sigma_m", "predicted_horizontal_sigma_m"):
            assert cfg[k] > 0
        assert set(cfg["terms"]) == set(bd.SOURCES)
        t = cfg["terms"]["imu.gyro_arw_deg_per_sqrt_h"]
        assert t["horizontal_variance_m2"] > 0 and t["vertical_variance_m2"] > 0
        h = sum(v["horizontal_variance_m2"] for v in cfg["terms"].values())
        assert h == pytest.approx(cfg["horizontal_sigma_m"] ** 2, rel=1e-9)
        sens = cfg["sensitivities"]["imu.gyro_arw_deg_per_sqrt_h"]
        assert "d_horizontal_sigma_d_ln_fixed_filter" in sens and sens["d_horizontal_sigma_d_ln"] > 0
    assert "| gnss_ins |" in tab.read_text() and png.stat().st_size > 10_000
    assert "σ_H true" in capsys.readouterr().out


@pytest.mark.parametrize("extra, needle", [
    (["--configs", "gnss_ins,nope"], "--configs"),
    (["--sensors", "missing.toml"], "missing.toml"),
    (["--outage-length", "2.5"], "--outage-length"),
    (["--placements", "0"], "--placements"),
])
def test_bad_input_is_one_line_exit_2(extra, needle, capsys, tmp_path):
    rc = main(["budget", "--duration", "300", "--no-sensitivities", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1 and err.startswith("navjax: error:")


def test_budget_along_a_drive_is_the_profile_budget(simulated_folder, tmp_path):
    """``--drive``: along a simulated drive's reference (truth.nav) with its own noisy IMU, the
    budget draws the profile's random placements and finds its sigmas: horizontal within 2 %,
    vertical within 5 % (the real increments carry the sensor errors; measured on 18 curve
    placements of a 400-s drive: 0.4 % and 2.7 % for gnss_ins, 0.05 % with the odometer).  The
    curve placements follow the gyro's yaw rate, so a start at a threshold may differ."""
    folder = simulated_folder(300.0, 3)
    common = ["--outage-length", "20", "--pre", "30", "--duration", "300", "--configs", "gnss_ins,gnss_ins_odo",
              "--no-sensitivities", "--placement", "random", "--placements", "8", "--seed", "1"]
    assert main(["budget", "--drive", str(folder.path), *common, "--report", str(tmp_path / "d.json")]) == 0
    assert main(["budget", "--profile", "campus", *common, "--report", str(tmp_path / "p.json")]) == 0
    d, p = (json.loads((tmp_path / f).read_text()) for f in ("d.json", "p.json"))
    assert d["placement"]["starts_s"] == p["placement"]["starts_s"] and len(d["placement"]["starts_s"]) == 8
    assert d["drive"] == str(folder.path) and d["profile"]["name"] is None and "--drive" in d["command_line"]
    for c in ("gnss_ins", "gnss_ins_odo"):
        dc, pc = d["configs"][c], p["configs"][c]
        assert dc["horizontal_sigma_m"] == pytest.approx(pc["horizontal_sigma_m"], rel=0.02), c
        assert dc["vertical_sigma_m"] == pytest.approx(pc["vertical_sigma_m"], rel=0.05), c
        assert dc["predicted_horizontal_sigma_m"] == pytest.approx(pc["predicted_horizontal_sigma_m"], rel=0.02), c


def test_budget_along_a_drive_needs_its_reference(simulated_folder, tmp_path, capsys):
    """A drive without truth.nav, or with an uneven IMU rate, is one line naming the file or folder."""
    import shutil

    src = simulated_folder(300.0, 3).path
    bare = tmp_path / "bare"
    shutil.copytree(src, bare)
    (bare / "truth.nav").unlink()
    rc = main(["budget", "--drive", str(bare), "--duration", "300", "--no-sensitivities"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "truth.nav" in err and len(err.splitlines()) == 1
    uneven = tmp_path / "uneven"
    shutil.copytree(src, uneven)
    rows = np.loadtxt(uneven / "imu.txt")
    rows[1::2, 0] += 0.004  # the intervals alternate 24 and 16 ms: a 20 % jitter the reader takes
    np.savetxt(uneven / "imu.txt", rows, fmt="%.12f")
    rc = main(["budget", "--drive", str(uneven), "--duration", "300", "--no-sensitivities"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "uniform IMU rate" in err and len(err.splitlines()) == 1


def test_optional_states_are_refused(tmp_path, capsys):
    f = tmp_path / "gm.toml"
    f.write_text("[gnss]\npos_corr_sigma_m = 1.0\n")
    rc = main(["budget", "--params", str(f), "--duration", "300", "--no-sensitivities"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--params" in err and "19+1" in err


# ------------------------------------------------------------------------- the full studies


@pytest.fixture(scope="module")
def campus():
    """The montecarlo command's default campus set-up: its vehicle and curve placements."""
    from navjax import mcplan

    setup = mcplan.Setup(configs=CONFIGS, outage_length=20, pre=60)
    veh = trajectory.ideal_imu(setup.profile, duration_s=setup.duration, imu_rate_hz=50.0)
    starts = mcplan.placements(setup, "curve", 1000, veh, jax.random.PRNGKey(1))
    return veh, starts, bd.Window(60, 20)


@pytest.mark.slow
@pytest.mark.parametrize("case, gate", [("matched", runner.GATE_PROB), ("matched", None), ("arw3x", None)])
def test_full_agreement_with_1000_runs(campus, case, gate):
    """The issue: every configuration within 10 % of the 1000-run Monte Carlo RMS, with the filter and
    the sensors both ``paper`` (with navjax montecarlo's gate, and without) and with the sensors' gyro
    ARW 3x the filter's.  The budget is a linear analysis (the gate off); with the mismatched filter the
    Monte Carlo runs with the gate off too (test_the_gate_departs_from_the_linear_analysis: why)."""
    veh, starts, win = campus
    pt = prm.paper() if case == "matched" else worse_arw()
    b = bd.budget(veh, pt, prm.paper(), starts, CONFIGS, win)
    mcr = _mc_rms(veh, pt, prm.paper(), starts, CONFIGS, win, runs=1000, gate=gate)
    rows, ok = _agree(b, mcr, CONFIGS, lambda rel: 0.10)
    print(case, gate, *rows, sep="\n")
    assert ok, rows


@pytest.mark.slow
def test_the_gate_departs_from_the_linear_analysis(campus):
    """What the linear analysis cannot see: a filter that believes its gyro 3x better than it is
    (sensors 3x the ARW) is over-confident in the outage, and navjax montecarlo's chi-square gate then
    rejects odometer updates that disagree with its drifted INS; the drift of the odometer
    configurations is well above the budget's (with the gate off they agree,
    test_full_agreement_with_1000_runs)."""
    veh, starts, win = campus
    configs = ("gnss_ins_odo", "full")
    b = bd.budget(veh, worse_arw(), prm.paper(), starts, configs, win)
    mcr = _mc_rms(veh, worse_arw(), prm.paper(), starts, configs, win, runs=1000, gate=runner.GATE_PROB)
    rows, _ = _agree(b, mcr, configs, lambda rel: 0.10)
    print(*rows, sep="\n")
    assert all(r[4] < 0.7 for r in rows if r[1] == "horizontal"), rows


@pytest.mark.slow
@pytest.mark.parametrize("source", ["imu.gyro_arw_deg_per_sqrt_h", "imu.gyro_bias_deg_per_h",
                                    "odometer.scale_factor_error"])
def test_single_source_on_in_the_simulator(campus, source):
    """One source on in the simulator (every other one 0; the filter ``paper``): what switching it on
    adds to the Monte Carlo's mean square horizontal error, within 15 % (in sigma) of the budget's term
    for it.  The difference is taken against the same 1000 runs (same keys, so the same starts) with
    every source off: montecarlo always draws the start from the filter's P0, and the odometer
    configurations have a floor the linear analysis does not see (about 6 cm with nothing on and an
    exact start: the odometer's mean speed over its interval is not the speed at its mid-sample; about
    13 cm with the paper start, whose 5-deg yaw transient is not linear), which is as large as the
    gyro bias and odometer scale-factor terms themselves (8 cm each)."""
    veh, starts, win = campus
    pt = only(prm.paper(), source)
    off = pt.replace(**{bd.field(source): jnp.zeros(())})
    configs = ("gnss_ins_odo", "full") if source.startswith("odometer") else CONFIGS
    b = bd.budget(veh, pt, prm.paper(), starts, configs, win)  # the same sensors as the Monte Carlo
    s = bd.summary(b)
    on = _mc_rms(veh, pt, prm.paper(), starts, configs, win, runs=1000)
    nul = _mc_rms(veh, off, prm.paper(), starts, configs, win, runs=1000)
    rows = []
    for c in configs:
        term = s[c]["terms"][source]["horizontal_variance_m2"]
        added = on[c][0][0] ** 2 - nul[c][0][0] ** 2
        rows.append((c, source, np.sqrt(term), np.sqrt(max(added, 0.0)), np.sqrt(term / max(added, 1e-300)),
                     on[c][0][0], nul[c][0][0]))
    print(*rows, sep="\n")
    assert all(abs(r[4] - 1.0) <= 0.15 for r in rows), rows
