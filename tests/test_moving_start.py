"""A start in motion while accelerating (issue 15 item 3, navjax.startup.level_in_motion): the
specific force holds the car's acceleration, so leveling on it alone tilts the start by
atan(a / g) (11.5 deg at 2 m/s^2).  The start-up takes the acceleration out (GNSS velocities,
else the odometer) and widens the prior roll and pitch by what is left."""

import dataclasses

import jax
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import metrics
from navjax import params as prm
from navjax import runner, sim, startup
from navjax.io import read_drive, write_drive
from navjax.io.crop import crop
from navjax.sim.profiles import Route

ACCEL = 2.0  # m/s^2
OUTAGE_AFTER_S, OUTAGE_S = 40.0, 20.0


def _route():
    """Standstill, then 2 m/s^2 up to 15 m/s, a cruise, a corner, a slower stretch, 2 m/s^2 again."""
    r = Route().standstill(10.0).accelerate(15.0, accel_mps2=ACCEL).cruise(distance_m=300.0)
    r.turn(90.0, rate_deg_s=10.0).cruise(distance_m=600.0).decelerate(6.0).turn(-90.0, rate_deg_s=12.0)
    r.accelerate(14.0, accel_mps2=ACCEL).cruise(distance_m=900.0).decelerate(0.0).standstill(5.0)
    return r.profile("accelerating", loop_from=1, lat_deg=36.6, lon_deg=127.4, h_m=60.0)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    d = sim.simulate(_route(), prm.paper(), jax.random.PRNGKey(4), duration_s=200.0)
    arrays = sim.to_folder_arrays(d)
    config = arrays.pop("config")
    path = tmp_path_factory.mktemp("moving") / "accelerating"
    write_drive(path, config=config, **arrays)
    return read_drive(path)


def _truth_at(folder, t):
    k = int(np.searchsorted(folder.truth.t, t))
    return folder.truth.rpy[k]


@pytest.mark.parametrize("t0", [12.0, 13.0, 14.0])
def test_a_start_while_accelerating_levels_within_1_deg(drive, t0):
    """Cut into the 2 m/s^2 stretch: roll and pitch within 1 deg of the truth (leveling on the
    specific force alone is off by about 11 deg in pitch), and the sigma added to the prior is
    the one of the velocities' noise over the span."""
    folder = crop(drive, t0, None)
    info = startup.initialize(folder)
    assert info.moving_start and info.leveling["source"] == "GNSS velocity"
    t_start = folder.drive.t[info.start_index - 1]
    truth = _truth_at(folder, t_start)
    err = np.rad2deg(np.abs(info.rpy0[:2] - truth[:2]))
    assert np.all(err < 1.0), err
    acc = np.asarray(info.leveling["acceleration_n_m_s2"])
    assert np.linalg.norm(acc[:2]) == pytest.approx(ACCEL, abs=0.15)
    # the specific force alone: the acceleration shows up as pitch
    from navjax import alignment
    i = info.start_index - 1
    _, f = startup._span_mean(folder.drive, folder.drive.t[i] - 1e-9, folder.drive.t[i] + 1.0)
    naive = np.rad2deg(np.asarray(alignment.level(f), dtype=float))
    assert abs(naive[1] - np.rad2deg(truth[1])) > 8.0
    assert 0.5 <= info.leveling["sigma_deg"] < 1.0
    assert float(info.start.att_sigma) == pytest.approx(np.deg2rad(info.leveling["sigma_deg"]))


def test_without_gnss_velocity_the_odometer_compensates(drive):
    """With 7-column GNSS (no velocity), the odometer's speed gives the forward acceleration."""
    folder = crop(drive, 13.0, None)
    d = folder.drive._replace(gnss_vel_mask=np.zeros_like(folder.drive.gnss_vel_mask))
    info = startup.initialize(dataclasses.replace(folder, drive=d))
    assert info.moving_start and info.leveling["source"] == "odometer speed"
    truth = _truth_at(folder, folder.drive.t[info.start_index - 1])
    assert np.all(np.rad2deg(np.abs(info.rpy0[:2] - truth[:2])) < 1.5)


@pytest.mark.parametrize("config", ["gnss_ins", "full"])
def test_the_outage_after_a_moving_start_stays_inside_3_sigma(drive, config):
    """A 20-s outage 40 s after the start: the horizontal error inside 3 sigma at >= 95 % of the
    epochs (the whole run) and at the outage's end."""
    folder = crop(drive, 13.0, None)
    prep = runner.prepare(folder)
    t_first = float(np.asarray(prep.epochs.t_end)[0])
    outage = (t_first + OUTAGE_AFTER_S, t_first + OUTAGE_AFTER_S + OUTAGE_S)
    res = runner.run(prep, prm.paper(), config, outages=[outage])
    out = res.epochs
    t = np.asarray(out.t)
    e = metrics.ned_error(np.asarray(out.lla_prior), metrics.interp_truth(folder.truth, t))
    s = np.asarray(out.sigma_pos_prior)
    h, s_h = np.hypot(e[:, 0], e[:, 1]), np.hypot(s[:, 0], s[:, 1])
    assert (h <= 3.0 * s_h).mean() >= 0.95
    k_end = int(np.flatnonzero(t < outage[1])[-1])
    assert h[k_end] <= 3.0 * s_h[k_end], (h[k_end], s_h[k_end])
    assert not np.any(np.asarray(out.fault))
