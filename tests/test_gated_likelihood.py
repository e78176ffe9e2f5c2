"""The likelihood scores every fix the filter saw, gated or not (navjax/filter.py, step 5 of the
module docstring), and a GNSS position fix by the jump mixture when the Gauss-Markov block has a
jump sigma and probability.  Before, a rejected fix added 0, so a fit could raise its likelihood
by making the gate reject more."""

import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401
from navjax import kalman
from navjax import params as prm
from navjax import runner
from tuning.loss import Problem, make_loss
from tuning.parameters import make_spec, to_unconstrained

K = 90  # the epoch of the outlier
LOG_2PI = kalman.LOG_2PI


@pytest.fixture(scope="module")
def preps(simulated_folder):
    clean = runner.prepare(simulated_folder(180.0, seed=1))
    lla = np.asarray(clean.epochs.gnss_lla).copy()
    lla[K, 0] += 40.0 / 6.4e6  # a 40-m north outlier
    return clean, clean._replace(epochs=clean.epochs._replace(gnss_lla=jnp.asarray(lla)))


def _run(prep, p, config="gnss_ins"):
    """runner.run with the per-epoch likelihood terms (navjax.inputs.LIKELIHOOD_TERMS)."""
    return runner.run(prep, p, config, likelihood_terms=True)


def _gm(p_jump=0.0, jump=0.0):
    return prm.paper().replace(gnss__pos_corr_sigma_m=jnp.asarray(1.0), gnss__pos_corr_tau_s=jnp.asarray(30.0),
                               gnss__pos_jump_sigma_m=jnp.asarray(jump), gnss__pos_jump_prob=jnp.asarray(p_jump))


def _pos_block(res):
    """The clean run's GNSS position block at K: the same prior as the outlier run's gated block
    (the two runs are identical before K; GNSS velocity and barometer rows come after it in S)."""
    return np.asarray(res.epochs.S_used[K, :3, :3])


@pytest.mark.parametrize("params", [prm.paper(), _gm()], ids=["base", "gnss_gm"])
def test_a_gated_fix_scores_its_density(preps, params):
    clean, bad = preps
    rc, rb = _run(clean, params), _run(bad, params)
    assert bool(rb.epochs.gated[K, 0]) and not bool(rc.epochs.gated[K, 0])
    assert not np.any(np.asarray(rc.epochs.gated[:, 0]))
    nis = float(rb.epochs.nis[K, 0])
    S_pos = _pos_block(rc)
    want = -0.5 * (nis + np.linalg.slogdet(S_pos)[1] + 3 * LOG_2PI)
    rest = np.asarray(rb.epochs.loglik_rest)
    assert rest[K, 0] == pytest.approx(want, rel=1e-9)
    assert rest[K, 0] < -0.5 * nis < -200.0  # a 40-m outlier is unlikely, not free
    # the only nonzero remaining term; the clean run has none
    assert np.count_nonzero(rest) == 1 and not np.any(np.asarray(rc.epochs.loglik_rest))
    # the scored rows count the gated block; the total holds the term
    assert int(rb.n_rows) == int(rc.n_rows)
    np.testing.assert_allclose(float(rb.loglik), float(np.sum(np.asarray(rb.epochs.loglik))), rtol=1e-12)
    assert float(rb.loglik) < float(rc.loglik) - 200.0


def test_the_jump_mixture_scores_every_fix(preps):
    """With jump sigma J and probability p, each fix scores log((1-p) N(z; 0, S) + p N(z; 0, S+J)):
    at the outlier the jump hypothesis carries it; at a clean fix the mixture is near the
    Gaussian (never below it by more than log(1 - p))."""
    clean, bad = preps
    p, jump = 0.05, 20.0
    rc_gauss = _run(clean, _gm())
    rb_mix = _run(bad, _gm(p, jump))
    assert bool(rb_mix.epochs.gated[K, 0])
    S_pos = _pos_block(rc_gauss)
    z = np.asarray(rb_mix.epochs.innovation[K, :3])
    scale = np.asarray(bad.epochs.gnss_scale[K])

    def logn(z, S):
        return -0.5 * (z @ np.linalg.solve(S, z) + np.linalg.slogdet(S)[1] + 3 * LOG_2PI)

    want = np.logaddexp(np.log1p(-p) + logn(z, S_pos), np.log(p) + logn(z, S_pos + np.diag((jump * scale) ** 2)))
    rest = np.asarray(rb_mix.epochs.loglik_rest)
    assert rest[K, 0] == pytest.approx(want, rel=1e-9)
    assert want > logn(z, S_pos) + 100.0  # the jump hypothesis explains the outlier
    # clean fixes: a correction above log(1 - p), mostly small and negative (a fix that the
    # Gaussian explains less well than the jump raises it)
    fixes = np.array(rb_mix.epochs.used[:, 0])
    fixes[K] = False
    corr = rest[fixes, 0]
    assert fixes.sum() > 100 and np.all(corr > np.log1p(-p) - 1e-12) and np.median(corr) < 0


def test_the_score_is_the_gradient_and_the_information_is_psd(preps, check_score_and_information):
    """The Fisher-scoring score is the exact gradient of the log-likelihood with a gated fix and
    the mixture on (the information adds the outer product of the remaining terms' gradients)."""
    _, bad = preps
    init = _gm(0.05, 10.0)
    spec = make_spec("gnss_ins", init, keys=("gnss__pos_sigma_h_m", "gnss__pos_corr_sigma_m",
                                             "gnss__pos_jump_sigma_m", "gnss__pos_jump_prob"))
    _, info = check_score_and_information(bad, init, spec, "gnss_ins")
    assert info[3, 3] > 0  # the jump probability has information



# --- the GNSS velocity's outlier hypothesis (gnss.vel_outlier_sigma_m_per_s, _prob) -----------------

VEL_OUT_SIGMA, VEL_OUT_PROB = 1.5, 0.06  # m/s, the simulated Doppler outliers


@pytest.fixture(scope="module")
def vel_outliers(preps):
    """The clean drive with heavy-tailed GNSS velocity errors: a share VEL_OUT_PROB of the
    velocities moved by N(0, VEL_OUT_SIGMA^2) per axis (the white 0.1 m/s of the rest stays)."""
    clean, _ = preps
    rng = np.random.default_rng(3)
    ok = np.flatnonzero(np.asarray(clean.epochs.gnss_vel_ok))
    hit = ok[rng.random(ok.size) < VEL_OUT_PROB]
    v = np.asarray(clean.epochs.gnss_vel).copy()
    v[hit] += VEL_OUT_SIGMA * rng.standard_normal((hit.size, 3))
    return clean._replace(epochs=clean.epochs._replace(gnss_vel=jnp.asarray(v))), hit


def _vel_out(sigma=VEL_OUT_SIGMA, prob=VEL_OUT_PROB):
    return prm.paper().replace(gnss__vel_outlier_sigma_m_per_s=jnp.asarray(sigma),
                               gnss__vel_outlier_prob=jnp.asarray(prob))


def test_the_velocity_outlier_mixture_scores_each_velocity(vel_outliers):
    """Each GNSS velocity scores log((1-q) N(z; 0, S) + q N(z; 0, S + J_v)); the trajectory is
    the one without the hypothesis (it is the likelihood's only), the outliers get a high
    responsibility and the clean velocities a low one."""
    prep, hit = vel_outliers
    r0, r1 = _run(prep, prm.paper()), _run(prep, _vel_out())
    np.testing.assert_array_equal(np.asarray(r0.epochs.lla), np.asarray(r1.epochs.lla))
    e = r1.epochs
    vel = np.asarray(e.used[:, 1] | e.gated[:, 1])
    assert int(np.sum(vel)) > 100 and hit.size >= 5
    ll = np.asarray(e.loglik_rest[:, 1]) - np.asarray(r0.epochs.loglik_rest[:, 1])  # the mixture's correction
    S_v = np.asarray(e.S_used[:, 3:6, 3:6]) + np.asarray(e.S_gated[:, 3:6, 3:6]) - np.eye(3)
    z_v = np.asarray(e.z_used[:, 3:6]) + np.asarray(e.z_gated[:, 3:6])
    scale = np.asarray(prep.epochs.gnss_vel_scale)

    def logn(z, S):
        return -0.5 * (z @ np.linalg.solve(S, z) + np.linalg.slogdet(S)[1] + 3 * LOG_2PI)

    for k in np.flatnonzero(vel)[::7]:
        g = logn(z_v[k], S_v[k])
        mix = np.logaddexp(np.log1p(-VEL_OUT_PROB) + g,
                           np.log(VEL_OUT_PROB) + logn(z_v[k], S_v[k] + np.diag((VEL_OUT_SIGMA * scale[k]) ** 2)))
        assert ll[k] == pytest.approx(mix - g, abs=1e-9)
    resp = np.asarray(e.jump_resp[:, 1])
    big = hit[np.asarray(e.nis[hit, 1]) > 30.0]  # the outliers well outside the clean noise
    assert big.size >= 3 and np.all(resp[big] > 0.9)
    clean = np.setdiff1d(np.flatnonzero(vel), hit)
    assert np.median(resp[clean]) < 0.05
    assert float(r1.loglik) > float(r0.loglik) + 50.0  # the outliers are far likelier as outliers


def test_velocity_outlier_score_is_the_gradient_and_the_information_is_psd(vel_outliers, check_score_and_information):
    prep, _ = vel_outliers
    init = _vel_out()
    spec = make_spec("gnss_ins", init, keys=("gnss__vel_sigma_m_per_s", "gnss__vel_outlier_sigma_m_per_s",
                                             "gnss__vel_outlier_prob"))
    assert spec.keys == ("gnss__vel_sigma_m_per_s", "gnss__vel_outlier_sigma_m_per_s", "gnss__vel_outlier_prob")
    _, info = check_score_and_information(prep, init, spec, "gnss_ins")
    assert info[2, 2] > 0


def test_a_fit_with_the_outlier_hypothesis_finds_the_clean_velocity_sigma(vel_outliers):
    """Fitted on velocities with 6 % outliers, the white model takes a velocity sigma well above
    the clean 0.1 m/s; with the outlier hypothesis the fit finds the clean sigma, the outliers'
    share and their sigma (a 180-s drive: within a factor the data can tell)."""
    from tuning import optimize as fm
    from tuning.parameters import bounds, from_unconstrained

    prep, _ = vel_outliers
    keys = ("gnss__vel_sigma_m_per_s", "gnss__vel_outlier_sigma_m_per_s", "gnss__vel_outlier_prob")

    def fit(init, keys):
        spec = make_spec("gnss_ins", init, keys=keys)
        u0 = to_unconstrained(init, spec)
        loss = make_loss(Problem((prep,), init, spec, "gnss_ins", 0.9999), u0)
        out = fm.minimize_fisher(loss.value, loss.score_and_fisher, u0, fm.Options(optimizer="fisher", steps=40),
                                 bounds=bounds(spec))
        return from_unconstrained(jnp.asarray(out.u), init, spec)

    white, mixed = fit(prm.paper(), keys[:1]), fit(_vel_out(1.0, 0.02), keys)
    true_sigma = float(prm.paper()["gnss__vel_sigma_m_per_s"])
    assert float(white["gnss__vel_sigma_m_per_s"]) > 1.5 * true_sigma
    assert abs(float(mixed["gnss__vel_sigma_m_per_s"]) / true_sigma - 1.0) < 0.15
    assert 0.3 * VEL_OUT_PROB < float(mixed["gnss__vel_outlier_prob"]) < 3.0 * VEL_OUT_PROB
    assert 0.5 * VEL_OUT_SIGMA < float(mixed["gnss__vel_outlier_sigma_m_per_s"]) < 2.0 * VEL_OUT_SIGMA


@pytest.mark.parametrize("config", ["gnss_ins", "full"])
def test_a_run_without_the_likelihood_terms_is_the_same_run(preps, config, same_to_rounding):
    """runner.run leaves navjax.inputs.LIKELIHOOD_TERMS out unless asked (they are not computed);
    every other output and the log-likelihood are the same to rounding (two programs:
    conftest._same_to_rounding) and the gated and scored rows the same, with a gated fix in the
    drive."""
    from navjax import inputs

    _, bad = preps
    lean, full = runner.run(bad, prm.paper(), config), _run(bad, prm.paper(), config)
    assert np.any(np.asarray(full.epochs.gated))
    for name in inputs.EpochOut._fields:
        x, y = getattr(lean.epochs, name), getattr(full.epochs, name)
        if name in inputs.LIKELIHOOD_TERMS:
            assert x is None and y is not None, name
        else:
            same_to_rounding(x, y, err_msg=name)
    same_to_rounding(lean.loglik, full.loglik)
    assert int(lean.n_rows) == int(full.n_rows)
