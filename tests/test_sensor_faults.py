"""Faults of real sensors (issue 13 item 1, navjax/filter.py GATE_MAX_STREAK): a run of rejected
measurements inflates the sigma of what the sensor measures instead of forcing one in.  Each case
is a 300-s simulated campus drive with one fault written into the filter's inputs; each asserts
that the filter comes back (horizontal error below 2 m within 30 s of the fault's end) and that
its sigma covered its error while it lasted (error <= 3 sigma at >= 95 % of the epochs)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import filter as flt
from navjax import metrics
from navjax import params as prm
from navjax import runner
from navjax.commands.run import sensor_events

T0, T1 = 150.0, 160.0  # the fault's window (drive time)


@pytest.fixture(scope="module")
def case(simulated_folder):
    folder = simulated_folder(300.0, seed=3)
    return folder, runner.prepare(folder)


def _errors(res, folder):
    out = res.epochs
    t = np.asarray(out.t)
    e = metrics.ned_error(np.asarray(out.lla), metrics.interp_truth(folder.truth, t))
    s = np.asarray(out.sigma)[:, :3]
    return t, e, s


def _assert_recovers(res, folder, t_end=T1, *, vertical=False):
    t, e, s = _errors(res, folder)
    ok = np.all(np.isfinite(e), axis=1)
    h = np.hypot(e[:, 0], e[:, 1])
    back = ok & (t >= t_end + 30.0)
    assert back.any() and np.max(h[back]) < 2.0, float(np.max(h[back]))
    s_h = np.hypot(s[:, 0], s[:, 1])
    covered = h <= 3.0 * s_h
    assert covered[ok].mean() >= 0.95, covered[ok].mean()
    if vertical:
        assert np.max(np.abs(e[back, 2])) < 2.0, float(np.max(np.abs(e[back, 2])))
        assert (np.abs(e[ok, 2]) <= 3.0 * s[ok, 2]).mean() >= 0.95
    assert not np.any(np.asarray(res.epochs.fault))


def _edit(prep, **arrays):
    return prep._replace(epochs=prep.epochs._replace(**{k: jnp.asarray(v) for k, v in arrays.items()}))


def _window(prep, t0=T0, t1=T1):
    t = np.asarray(prep.epochs.t_end)
    return (t >= t0) & (t < t1)


def test_a_300_m_gnss_jump_for_10_s_is_rejected_for_its_whole_length(case):
    folder, prep = case
    w = _window(prep) & (np.asarray(prep.epochs.gnss_idx) >= 0)
    lla = np.array(prep.epochs.gnss_lla)
    lla[w, 0] += 300.0 / 6.4e6
    res = runner.run(_edit(prep, gnss_lla=lla), prm.paper(), "full")
    gated = np.asarray(res.epochs.gated)[:, 0]
    assert w.sum() == 10 and gated[w].all()  # every jumped fix, none forced in
    assert not gated[np.asarray(prep.epochs.t_end) >= T1 + 5.0].any()
    assert np.asarray(res.epochs.inflated)[w, 0].sum() == 6  # the 5th rejection on
    _assert_recovers(res, folder)
    ev = sensor_events(jax.tree_util.tree_map(np.asarray, res.epochs))  # the run report's
    t_w = np.asarray(prep.epochs.t_end)[w]
    assert ev["gnss_pos"] == {"long_rejection_runs": 1, "inflated_epochs": 6, "runs": [[t_w[0], t_w[-1]]]}
    assert ev["gnss_vel"]["long_rejection_runs"] == 0 and ev["odo"]["long_rejection_runs"] == 0


def test_a_bad_start_takes_the_gnss_back(case):
    """The start-up put the car 100 m north of where it is, with the prior's few-metre sigma: the
    first fixes are rejected, the position and velocity sigma double per rejection from the fifth
    on until a fix passes (about log2(100 m / sigma) more epochs), and the filter is back."""
    folder, prep = case
    nav = prep.start.nav
    lla = np.array(nav.lla)
    lla[0] += 100.0 / 6.4e6
    bad = prep._replace(start=prep.start._replace(nav=nav._replace(lla=jnp.asarray(lla))))
    res = runner.run(bad, prm.paper(), "full")
    out = res.epochs
    gated = np.asarray(out.gated)[:, 0]
    first = int(np.argmax(np.asarray(out.used)[:, 0]))
    assert 5 <= first <= 15 and gated[:first].sum() >= 5
    assert np.asarray(out.inflated)[:first, 0].sum() >= 1
    assert not gated[first + 5:].any()
    _assert_recovers(res, folder, float(np.asarray(out.t)[first]))


def test_a_dead_odometer_is_rejected_and_the_gnss_keeps_the_filter(case):
    folder, prep = case
    w = _window(prep, T0, T0 + 30.0)
    odo = np.array(prep.epochs.odo_speed)
    moving = w & (np.abs(odo) > 2.0)
    assert moving.sum() > 10
    odo[w] = 0.0
    res = runner.run(_edit(prep, odo_speed=odo), prm.paper(), "full")
    out = res.epochs
    assert np.asarray(out.gated)[moving, 2].all()  # never forced in
    assert not np.asarray(out.gated)[w, 0].any()  # the GNSS is not the one rejected
    assert not np.asarray(out.inflated)[:, 2].any()  # the odometer inflates nothing
    _assert_recovers(res, folder, T0 + 30.0)


def test_a_barometer_step_is_taken_up_by_its_height_offset(case):
    """A 5-hPa weather step (about 40 m of barometric height) at T0 that stays: b_h takes it up."""
    folder, prep = case
    dh = np.array(prep.epochs.baro_dh)
    step = np.asarray(prep.epochs.t_end) >= T0
    dh[step & (np.asarray(prep.epochs.baro_idx) >= 0)] += 40.0
    res = runner.run(_edit(prep, baro_dh=dh), prm.paper(), "full")
    out = res.epochs
    b_h = np.asarray(out.sensor_est)[:, 10]
    t = np.asarray(out.t)
    assert np.asarray(out.inflated)[:, 3].any()
    assert abs(b_h[t >= T0 + 60.0].mean() - b_h[t < T0].mean()) == pytest.approx(40.0, abs=2.0)
    _assert_recovers(res, folder, T0 + 30.0, vertical=True)


def test_inflation_keeps_p_symmetric_positive_definite():
    P = np.diag(np.arange(1.0, 21.0)) + 0.1
    out = np.asarray(flt._inflate(jnp.asarray(P), jnp.array([True, False, False, True]), 20))
    d = np.ones(20)
    d[0:6] = 2.0  # GNSS position: position and velocity
    d[19] = 2.0  # barometer: its height offset
    np.testing.assert_allclose(out, d[:, None] * P * d[None, :], rtol=1e-15)
    assert np.all(np.linalg.eigvalsh(out) > 0)
