"""Statistical acceptance of the filter on simulated drives (issue 3 item 7), with error bars.

Each run: a window of the campus drive, ``pre`` s of GNSS-aided filtering from a start drawn
from the filter's own P0, then a 20-s outage on a curve (navjax.mc).
"""

import jax
import numpy as np
import pytest
from scipy.stats import chi2

import navjax  # noqa: F401
from navjax import mc
from navjax import params as prm
from navjax import protocols, runner
from navjax.sim import profiles, trajectory


@pytest.fixture(scope="module")
def vehicle():
    return trajectory.ideal_imu(profiles.get("campus"), duration_s=900.0)


def _study(vehicle, runs, pre, configs, p_filter=None, seed=0):
    p = prm.paper()
    win = mc.Window(pre=pre, length=20)
    windows = protocols.on_curves(np.asarray(vehicle.t), np.asarray(vehicle.w_nb_b[:, 2]), 20, 100,
                                  t_min=60.0 + pre + 1.0, min_gap=10.0)  # after the 60-s standstill
    starts = np.array([windows[i % len(windows)][0] for i in range(runs)])
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    return mc.run_study(vehicle, p, p_filter or p, keys, starts, np.full(runs, 20), configs, win,
                        gate=runner.gate_thresholds(), chunk=runs)


def _bounds(mean_dof, runs):
    """95 % two-sided interval of the mean of ``runs`` chi-square(m) values, m = mean_dof."""
    k = runs * mean_dof
    return chi2.ppf(0.025, k) / runs, chi2.ppf(0.975, k) / runs


def test_nees_and_nis_within_chi_square_bounds(vehicle):
    """gnss_ins with the true parameters: position, velocity and attitude NEES and the NIS of
    GNSS position and velocity, at the last aided epoch, over 100 runs."""
    runs = 100
    st = _study(vehicle, runs, pre=60, configs=("gnss_ins",))
    m = jax.tree_util.tree_map(lambda x: x[:, 0], st.metrics)
    lo, hi = _bounds(3, runs)
    nees = m.nees_aided.mean(axis=0)
    for name, v in zip(("position", "velocity", "attitude"), nees):
        assert lo <= v <= hi, (name, v, lo, hi)
    for j, name in ((0, "gnss_pos"), (1, "gnss_vel")):
        assert np.all(m.nis_dof[:, j] == 3)
        v = m.nis_aided[:, j].mean()
        assert lo <= v <= hi, (name, v, lo, hi)
    # and the outage-end position NEES (the filter's predicted drift is honest)
    assert lo <= m.nees_pos.mean() <= hi, m.nees_pos.mean()


def test_nees_check_can_fail(vehicle):
    """The same check with the GNSS sigma halved in the filter fails (the test can fail)."""
    runs = 100
    p = prm.paper()
    bad = p.replace(gnss__pos_sigma_h_m=p["gnss__pos_sigma_h_m"] * 0.5, gnss__pos_sigma_v_m=p["gnss__pos_sigma_v_m"] * 0.5)
    st = _study(vehicle, runs, pre=60, configs=("gnss_ins",), p_filter=bad)
    lo, hi = _bounds(3, runs)
    assert not lo <= st.metrics.nees_aided[:, 0, 0].mean() <= hi


def test_paper_result_full_beats_gnss_ins_3x(vehicle):
    """Seed Table 4: after a 20-s outage on a curve, over 100 seeds, the full filter's median
    horizontal and height errors are each at least 3x smaller than GNSS/INS's."""
    st = _study(vehicle, 100, pre=120, configs=("gnss_ins", "full"), seed=1)
    h = np.median(st.metrics.horizontal_error_m, axis=0)
    v = np.median(st.metrics.vertical_error_m, axis=0)
    assert h[0] >= 3.0 * h[1], h
    assert v[0] >= 3.0 * v[1], v
    assert np.all(st.metrics.faults == 0)
