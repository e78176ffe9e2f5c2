"""The start-up in NumPy (navjax.eager) computes what the jax functions did, and compiles nothing.

``runner.prepare`` used to call jax.numpy eagerly (about 50 small XLA programs, 2-3 s cold for a
1-hour drive).  Each NumPy twin is compared here with the jax function it replaces, on random
input and on a simulated drive, to rounding; the start state the filter gets is compared with
the one the jax start-up computed.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from navjax import alignment, earth, eager, ins, rotations, runner, startup, timing
from navjax.epochs import sample_dt


@pytest.fixture(scope="module")
def folder(simulated_folder):
    return simulated_folder(240.0, seed=7)


def _jax_mechanize_last(lla, v, q, dtheta, dvel, dt):
    navs = ins.mechanize(ins.NavState(jnp.asarray(lla), jnp.asarray(v), jnp.asarray(q)), jnp.asarray(dtheta),
                         jnp.asarray(dvel), jnp.asarray(dt))
    return tuple(np.asarray(a[-1]) for a in navs)


def test_mechanize_matches_ins_mechanize_while_driving(folder):
    d = folder.drive
    sl = slice(3200, 3900)  # the car accelerates and turns
    rng = np.random.default_rng(1)
    lla0 = np.array([np.radians(47.3), np.radians(8.5), 420.0])
    v0 = np.array([12.0, -3.0, 0.2])
    q0 = rng.normal(size=4)
    q0 /= np.linalg.norm(q0)
    dt = sample_dt(d.t)[sl]
    got = eager.mechanize(lla0, v0, q0, d.dtheta[sl], d.dvel[sl], dt)
    want = _jax_mechanize_last(lla0, v0, q0, d.dtheta[sl], d.dvel[sl], dt)
    # after 700 steps of free inertial drift: rounding only (the height, unstable, to a nanometre)
    np.testing.assert_allclose(got[0][:2], want[0][:2], rtol=0, atol=1e-15)
    assert abs(got[0][2] - want[0][2]) < 1e-9
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(got[2], want[2], rtol=0, atol=1e-13)
    # metres on the ground: far below a micrometre
    assert np.max(np.abs(eager.dlla_to_ned(got[0] - want[0], want[0]))) < 1e-8
    # a scalar dt and a rotation below the series threshold
    z = np.full((5, 3), 1e-8)
    np.testing.assert_allclose(eager.mechanize(lla0, v0, q0, z, z, 0.02)[2],
                               _jax_mechanize_last(lla0, v0, q0, z, z, np.full(5, 0.02))[2], rtol=1e-14, atol=1e-15)


def test_rotations_and_earth_twins():
    rng = np.random.default_rng(2)
    for _ in range(50):
        rpy = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi])
        q = eager.quat_from_euler(rpy)
        np.testing.assert_allclose(q, np.asarray(rotations.quat_from_euler(jnp.asarray(rpy))), rtol=0, atol=2e-16)
        assert q[0] >= 0.0
        q4 = rng.normal(size=4)
        q4 /= np.linalg.norm(q4)
        assert eager.yaw_from_quat(q4) == pytest.approx(float(rotations.euler_from_quat(jnp.asarray(q4))[2]),
                                                        abs=1e-15)
    lla = np.column_stack([rng.uniform(-1.4, 1.4, 20), rng.uniform(-3, 3, 20), rng.uniform(-100, 3000, 20)])
    dlla = rng.normal(scale=[1e-6, 1e-6, 1.0], size=(20, 3))
    np.testing.assert_allclose(eager.dlla_to_ned(dlla, lla), np.asarray(earth.dlla_to_ned(dlla, lla)), rtol=1e-15)


def test_alignment_takes_numpy_and_stays_traceable():
    import jax

    rng = np.random.default_rng(3)
    f = rng.normal(size=3) + [0.0, 0.0, -9.8]
    for a, b in zip(alignment.level(f), alignment.level(jnp.asarray(f))):
        assert isinstance(a, np.floating) and a == pytest.approx(float(b), abs=1e-16)
    v = rng.normal(size=(5, 3)) * 10
    assert alignment.heading_from_velocity(v) == pytest.approx(float(alignment.heading_from_velocity(jnp.asarray(v))),
                                                               abs=1e-15)
    dth, dv = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    for a, b in zip(alignment.static_mean(dth, dv, 2.0), alignment.static_mean(jnp.asarray(dth), jnp.asarray(dv), 2.0)):
        np.testing.assert_allclose(a, np.asarray(b), rtol=1e-13)
    jax.vmap(alignment.heading_from_velocity)(jnp.asarray(v))  # still a jax function under vmap


def _jax_start(folder):
    """The start-up's yaw and aligned start state as the jax code computed them (the code before
    navjax.eager), from the same roll, pitch and windows."""
    info = startup.initialize(folder)
    d = folder.drive
    i_end = startup._static_end(d, folder.config, folder.path)
    yaw_gnss, i_h = startup._course(d, i_end)
    roll, pitch, _ = info.rpy0
    lla0 = d.gnss_lla[np.flatnonzero(d.gnss_mask[: i_end + 1])].mean(axis=0)
    sl = slice(i_end + 1, i_h + 1)
    q0 = rotations.quat_from_euler(jnp.array([roll, pitch, 0.0]))
    navs = ins.mechanize(ins.NavState(jnp.asarray(lla0), jnp.zeros(3), q0), jnp.asarray(d.dtheta[sl]),
                         jnp.asarray(d.dvel[sl]), jnp.asarray(sample_dt(d.t)[sl]))
    dyaw = float(rotations.euler_from_quat(navs.q_nb[-1])[2])
    yaw = float(np.arctan2(np.sin(yaw_gnss - dyaw), np.cos(yaw_gnss - dyaw)))
    return info, yaw


def test_start_state_is_the_jax_start_up(folder):
    info, yaw = _jax_start(folder)
    assert info.rpy0[2] == pytest.approx(yaw, abs=1e-14)
    np.testing.assert_allclose(np.asarray(info.start.nav.q_nb),
                               np.asarray(rotations.quat_from_euler(jnp.asarray(info.rpy0))), atol=2e-16)
    # the aligned start: the jax mechanization of the same samples from the same state
    prep = runner.prepare(folder)
    i0 = prep.info.start_index
    assert i0 > info.start_index  # the sample after the next fix: runner._advance ran
    sl = slice(info.start_index, i0)
    s = info.start.nav
    want = _jax_mechanize_last(np.asarray(s.lla), np.asarray(s.v_n), np.asarray(s.q_nb), folder.drive.dtheta[sl],
                               folder.drive.dvel[sl], sample_dt(folder.drive.t)[sl])
    for g, w in zip(prep.start.nav, want):
        np.testing.assert_allclose(np.asarray(g), w, rtol=1e-13, atol=1e-14)
    for leaf in (*prep.start.nav, prep.start.h0, prep.start.lever_b, prep.start.h0_sigma):
        assert leaf.dtype == np.float64 and hasattr(leaf, "block_until_ready")  # jax arrays, float64


def test_course_from_positions_without_gnss_velocity(folder):
    d = folder.drive
    no_vel = dataclasses.replace(folder, drive=d._replace(gnss_vel_mask=np.zeros_like(d.gnss_vel_mask)))
    i_end = startup._static_end(no_vel.drive, {"alignment": {"static_s": 50.0}}, folder.path)
    yaw, i_h = startup._course(no_vel.drive, i_end)
    g = np.flatnonzero(d.gnss_mask)
    g = g[g >= i_end]
    ned = np.asarray(earth.dlla_to_ned(np.diff(d.gnss_lla[g], axis=0), d.gnss_lla[g[1:]]))
    np.testing.assert_allclose(eager.dlla_to_ned(np.diff(d.gnss_lla[g], axis=0), d.gnss_lla[g[1:]]), ned, rtol=1e-15)
    assert abs(yaw - startup._course(d, i_end)[0]) < np.radians(5.0)  # near the course of the velocity


@pytest.mark.parametrize("seed", [3, 5])
def test_course_from_a_track_of_noisy_fixes(simulated_folder, seed):
    """Without GNSS velocity the course is that of a fitted track of fixes with the paper's 1.5 m
    of noise, within 3 of its largest standard error of the truth's course (seed 3: 1-s
    differences of the fixes found no straight stretch in its 3 minutes)."""
    f = simulated_folder(180.0, seed=seed)
    d = f.drive._replace(gnss_vel_mask=np.zeros_like(f.drive.gnss_vel_mask))
    i_end = startup._static_end(d, f.config, f.path)
    yaw, i_h = startup._course(d, i_end)
    v = f.truth.v_n[np.searchsorted(f.truth.t, d.t[i_h])]
    err = np.angle(np.exp(1j * (yaw - np.arctan2(v[1], v[0]))))
    assert abs(err) < 3.0 * startup.TRACK_YAW_SIGMA
    assert d.t[i_h] - d.t[i_end] < 3.0 * startup.TRACK_S  # the first straight track after the standstill
    info = startup.initialize(dataclasses.replace(f, drive=d))
    assert info.heading["source"] == "gnss_track" and info.heading["t"] == d.t[i_h]
    assert startup.initialize(f).heading["source"] == "gnss_velocity"


def test_no_straight_track_is_a_clear_error(simulated_folder):
    """A drive that never covers a straight track at >= 5 m/s (its fixes stop at the standstill's
    end plus a few seconds) says so."""
    f = simulated_folder(180.0, seed=3)
    d = f.drive
    i_end = startup._static_end(d, f.config, f.path)
    keep = d.t <= d.t[i_end] + 8.0
    d = d._replace(gnss_vel_mask=np.zeros_like(d.gnss_vel_mask), gnss_mask=d.gnss_mask & keep)
    with pytest.raises(startup.NavjaxError, match="no straight track of GNSS fixes at >= 5 m/s over 10 to 30 s"):
        startup._course(d, i_end)


def test_prepare_compiles_nothing(simulated_folder):
    f = simulated_folder(200.0, seed=11)
    n = timing.programs_compiled()
    prep = runner.prepare(f)
    assert timing.programs_compiled() == n, "runner.prepare compiled XLA programs (an eager jax.numpy call?)"
    assert prep.epochs.dt.shape[1] == prep.K


@pytest.mark.parametrize("dof", [1, 2, 3])
def test_gate_quantiles_in_closed_form_match_gammainc(dof):
    from jax.scipy.special import gammainc

    for p in (runner.GATE_PROB, 0.975, 0.5, 0.025):
        lo, hi = 0.0, 10.0 * dof + 100.0
        for _ in range(100):  # the bisection on jax's gammainc (the code before)
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if float(gammainc(dof / 2.0, mid / 2.0)) < p else (lo, mid)
        assert runner.chi2_quantile(p, dof) == pytest.approx(0.5 * (lo + hi), rel=1e-13)
    n = timing.programs_compiled()
    runner.chi2_quantile.cache_clear()
    g = np.asarray(runner.gate_thresholds())
    assert timing.programs_compiled() == n and np.isinf(g[0]) and np.all(np.diff(g[1:]) > 0)
    assert runner.chi2_quantile(0.5, 2.5) > 0  # other degrees of freedom still work (gammainc)
