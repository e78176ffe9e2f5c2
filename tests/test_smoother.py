"""The closed-loop error-state RTS smoother (navjax.smoother, issue 17, docs/smoother.md)."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

import navjax  # noqa: F401
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import smoother as sm


# --- linear-Gaussian models against the dense batch least-squares solution -----------------------


def _random_model(rng, n, inactive=()):
    """A stable random Phi, Q, R, H generator; ``inactive`` states: zero variance, no coupling."""
    act = np.ones(n)
    act[list(inactive)] = 0.0
    M = np.outer(act, act)

    def phi():
        return np.where(M > 0, np.eye(n) + 0.1 * rng.standard_normal((n, n)), np.eye(n))

    def q():
        A = 0.3 * rng.standard_normal((n, n))
        return (A @ A.T + 0.05 * np.eye(n)) * M

    def meas(m):
        H = rng.standard_normal((m, n)) * act[None, :]
        A = 0.5 * rng.standard_normal((m, m))
        return H, A @ A.T + 0.2 * np.eye(m)

    return act, phi, q, meas


def _batch(m0, P0, steps, act):
    """Dense least squares over all node states: the prior of node 0, each transition
    ``x_j = Phi_j x_{j-1} + w`` and each measurement ``y = H x_j + v``, weighted by the inverse
    covariances; the solution's mean and covariance (the inverse normal matrix) over the active
    states of every node.  ``steps``: list of (Phi, Q, [(H, R, y), ...]) per node j >= 1."""
    a = np.flatnonzero(act)
    na, N = len(a), len(steps) + 1
    rows, rhs = [], []

    def add(block_rows, W, r):
        L = np.linalg.cholesky(np.linalg.inv(W))
        rows.append(L.T @ block_rows)
        rhs.append(L.T @ r)

    def sel(j, A):
        Z = np.zeros((A.shape[0], N * na))
        Z[:, j * na:(j + 1) * na] = A
        return Z

    add(sel(0, np.eye(na)), P0[np.ix_(a, a)], m0[a])
    for j, (Phi, Q, ms) in enumerate(steps, start=1):
        add(sel(j, np.eye(na)) - sel(j - 1, Phi[np.ix_(a, a)]), Q[np.ix_(a, a)], np.zeros(na))
        for H, R, y in ms:
            add(sel(j, H[:, a]), R, y)
    A, b = np.vstack(rows), np.concatenate(rhs)
    N_mat = A.T @ A
    x = np.linalg.solve(N_mat, A.T @ b)
    cov = np.linalg.inv(N_mat)
    return x.reshape(N, na), np.stack([cov[j * na:(j + 1) * na, j * na:(j + 1) * na] for j in range(N)])


def _kf_update(x, P, H, R, y):
    S_ = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_)
    I_KH = np.eye(len(x)) - K @ H
    return K @ (y - H @ x), I_KH @ P @ I_KH.T + K @ R @ K.T


def test_rts_matches_batch_least_squares():
    """Open-loop KF + navjax.smoother.rts on a random linear-Gaussian chain (10 states, 40 nodes,
    a state switched off) equals the dense batch least squares to 1e-8."""
    rng = np.random.default_rng(3)
    n, N = 10, 40
    act, phi, q, meas = _random_model(rng, n, inactive=(4,))
    m0 = rng.standard_normal(n) * act
    P0 = np.diag(rng.uniform(0.5, 2.0, n)) * np.outer(act, act)
    x_true = m0 + np.sqrt(np.diag(P0)) * rng.standard_normal(n)
    x, P = m0.copy(), P0.copy()
    Pp, Phis, Pm, us, xs, steps = [P0], [np.eye(n)], [P0], [np.zeros(n)], [m0], []
    for j in range(1, N):
        F, Q = phi(), q()
        x_true = F @ x_true + np.linalg.cholesky(Q + 1e-300 * np.eye(n) + np.diag(1 - act)) @ rng.standard_normal(n) * act
        H, R = meas(1 + j % 3)
        y = H @ x_true + np.linalg.cholesky(R) @ rng.standard_normal(len(R))
        x_pred, P_pred = F @ x, F @ P @ F.T + Q
        dx, P = _kf_update(x_pred, P_pred, H, R, y)
        x = x_pred + dx
        Phis.append(F), Pm.append(P_pred), Pp.append(P), us.append(dx), xs.append(x)
        steps.append((F, Q, [(H, R, y)]))
    d, Ps = sm.rts(*(jnp.asarray(np.stack(v)) for v in (Pp, Phis, Pm, us)))
    xs_s = np.stack(xs) + np.asarray(d)
    xb, Pb = _batch(m0, P0, steps, act)
    a = np.flatnonzero(act)
    np.testing.assert_allclose(xs_s[:, a], xb, atol=1e-8, rtol=0)
    np.testing.assert_allclose(np.asarray(Ps)[:, a][:, :, a], Pb, atol=1e-8, rtol=0)
    assert np.all(np.asarray(d)[:, 4] == 0.0) and np.all(np.asarray(Ps)[:, 4, :] == 0.0)
    # the filtered solution is not the smoothed one (the check can fail)
    assert np.max(np.abs(np.stack(xs)[:, a] - xb)) > 1e-3


def _closed_loop_tape(rng, n, nb, inactive=()):
    """A closed-loop two-stage filter on a linear model, as navjax.filter runs an epoch: the
    nominal x is propagated (x_a = Phi_A x, x_b = Phi_B x_a), stage A's correction dx_a is
    carried, not fed back, stage B updates with the innovation ``y - H (x_b + Phi_B dx_a)``, the
    sum is fed back and the error reset.  Returns the Tape, the corrected nominal at every epoch
    end, the batch model and the prior."""
    act, phi, q, meas = _random_model(rng, n, inactive)
    m0 = rng.standard_normal(n) * act
    P0 = np.diag(rng.uniform(0.5, 2.0, n)) * np.outer(act, act)
    x_true = m0 + np.sqrt(np.diag(P0)) * rng.standard_normal(n)
    x, P = m0.copy(), P0.copy()
    tape = {"Phi": [], "P_prior": [], "P_post": [], "dx": []}
    nominal, steps = [], []

    def noise(Q):
        return np.linalg.cholesky(Q + np.diag(1 - act)) @ rng.standard_normal(n) * act

    for k in range(nb):
        FA, QA, FB, QB = phi(), q(), phi(), q()
        xa_true = FA @ x_true + noise(QA)
        x_true = FB @ xa_true + noise(QB)
        ms_a = []
        if k % 4 != 1:  # some epochs have no stage-A measurement
            Ha, Ra = meas(2)
            ya = Ha @ xa_true + np.linalg.cholesky(Ra) @ rng.standard_normal(2)
            ms_a.append((Ha, Ra, ya))
        Hb, Rb = meas(3)
        yb = Hb @ x_true + np.linalg.cholesky(Rb) @ rng.standard_normal(3)
        xa = FA @ x
        Pa_m = FA @ P @ FA.T + QA
        dxa, Pa = (_kf_update(np.zeros(n), Pa_m, *ms_a[0][:2], ms_a[0][2] - ms_a[0][0] @ xa) if ms_a
                   else (np.zeros(n), Pa_m))
        xb = FB @ xa
        Pb_m = FB @ Pa @ FB.T + QB
        carried = FB @ dxa
        dxb, P = _kf_update(carried, Pb_m, Hb, Rb, yb - Hb @ xb)
        dxb = dxb  # the increment on top of the carried stage-A correction
        x = xb + carried + dxb  # feedback; the error state is reset to zero
        tape["Phi"].append([FA, FB]), tape["P_prior"].append([Pa_m, Pb_m])
        tape["P_post"].append([Pa, P]), tape["dx"].append([dxa, dxb])
        nominal.append(x)
        steps += [(FA, QA, ms_a), (FB, QB, [(Hb, Rb, yb)])]
    T = inputs.Tape(**{k: jnp.asarray(np.array(v)) for k, v in tape.items()})
    return T, np.stack(nominal), steps, m0, P0, act


@pytest.mark.parametrize("inactive", [(), (9, 10)])
def test_closed_loop_smoother_matches_batch(inactive):
    """navjax.smoother.smooth_tape (the filter's two nodes per epoch, the closed-loop bookkeeping)
    on a linear model: nominal + d at every epoch end equals the batch least squares over all
    nodes to 1e-8, covariance too; switched-off states get d = 0, sigma = 0."""
    rng = np.random.default_rng(7)
    n, nb = 12, 30
    T, nominal, steps, m0, P0, act = _closed_loop_tape(rng, n, nb, inactive)
    d, sigma, P_nav = (np.asarray(v) for v in sm.smooth_tape(T))
    xb, Pb = _batch(m0, P0, steps, act)
    a = np.flatnonzero(act)
    b_nodes = np.arange(2, 2 * nb + 1, 2)  # node 0 is the prior; a_k = 2k+1, b_k = 2k+2
    np.testing.assert_allclose((nominal + d)[:, a], xb[b_nodes], atol=1e-8, rtol=0)
    sig_b = np.sqrt(np.diagonal(Pb[b_nodes], axis1=1, axis2=2))
    np.testing.assert_allclose(sigma[:, a], sig_b, atol=1e-8, rtol=0)
    nav = [i for i in range(9) if act[i]]
    pos = [list(a).index(i) for i in nav]
    np.testing.assert_allclose(P_nav[:, nav][:, :, nav], Pb[b_nodes][:, pos][:, :, pos], atol=1e-8, rtol=0)
    for i in inactive:
        assert np.all(d[:, i] == 0.0) and np.all(sigma[:, i] == 0.0)
    assert np.max(np.abs(nominal[:, a] - xb[b_nodes])) > 1e-3  # smoothing changes the solution


def test_smoother_is_differentiable():
    """jax.grad through the backward scan matches a central difference."""
    rng = np.random.default_rng(11)
    T, *_ = _closed_loop_tape(rng, 10, 12)

    def f(s):
        t = T._replace(P_post=T.P_post * s, dx=T.dx * s)
        d, sig, _ = sm.smooth_tape(t)
        return jnp.sum(d**2) + jnp.sum(sig)

    g = jax.grad(f)(1.0)
    h = 1e-5
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-5 * max(1.0, abs(fd)), (g, fd)


# --- simulated drives: Monte Carlo consistency and the outage bridge ------------------------------

from scipy.stats import chi2  # noqa: E402

from navjax import mc  # noqa: E402
from navjax import params as prm  # noqa: E402
from navjax import protocols, runner  # noqa: E402
from navjax import smoother_mc as smc  # noqa: E402
from navjax.sim import profiles, trajectory  # noqa: E402

PRE, LENGTH = 60, 20
WIN = mc.Window(pre=PRE, length=LENGTH, post=30)


@pytest.fixture(scope="module")
def vehicle():
    return trajectory.ideal_imu(profiles.get("campus"), duration_s=900.0)


def _study(vehicle, runs, config, p_filter=None, seed=0, p_true=None):
    """``runs`` windows with a 20-s outage on a curve after 60 s aided, 30 s aided after it."""
    windows = protocols.on_curves(np.asarray(vehicle.t), np.asarray(vehicle.w_nb_b[:, 2]), LENGTH, 100,
                                  t_min=60.0 + PRE + 1.0, min_gap=10.0)
    windows = [w for w in windows if w[1] + WIN.post + 2 < float(vehicle.t[-1])]
    starts = np.array([windows[i % len(windows)][0] for i in range(runs)])
    keys = jax.random.split(jax.random.PRNGKey(seed), runs)
    p = prm.paper() if p_true is None else p_true
    return smc.run_smoothed(vehicle, p, p_filter or p, keys, starts, config, WIN, gate=runner.gate_thresholds(),
                            chunk=min(runs, 20))


def _bounds(runs, dof=3, prob=0.95):
    """``prob`` two-sided interval of the mean of ``runs`` chi-square(dof) values."""
    a = (1.0 - prob) / 2.0
    return chi2.ppf(a, runs * dof) / runs, chi2.ppf(1.0 - a, runs * dof) / runs


EPOCHS = {"aided": PRE - 10, "mid_outage": PRE + LENGTH // 2, "after": PRE + LENGTH + 10}


def _check_nees(r, runs, prob=0.95):
    lo, hi = _bounds(runs, prob=prob)
    assert np.all(r.faults == 0)
    bad = []
    for where, k in EPOCHS.items():
        for i, name in enumerate(("position", "velocity", "attitude")):
            v = r.nees[:, k, i].mean()
            if not lo <= v <= hi:
                bad.append((where, name, round(float(v), 2)))
    return bad, (lo, hi)


@pytest.mark.parametrize("config", ["gnss_ins", "full"])
def test_smoothed_nees_within_bounds(vehicle, config):
    """The true parameters, 20 runs: the smoothed NEES of position, velocity and attitude (3 dof
    each) before, in the middle of and after a 20-s outage, inside the bounds of the mean of 20
    chi-square(3) values: 95 % for the nine checks together (Bonferroni, 1 - 0.05/9 each; nine
    95 % checks would fail a consistent filter one time in three).  The 100-run versions (slow)
    use 95 % per check."""
    runs = 20
    bad, b = _check_nees(_study(vehicle, runs, config), runs, prob=1.0 - 0.05 / 9)
    assert not bad, (bad, b)


@pytest.mark.parametrize("sigma_h", [0.5, 0.05])
def test_the_barometer_scale_factor_is_estimated_without_bias(vehicle, sigma_h):
    """gnss_ins_baro, the 20 runs, the paper barometer (0.5 m) and a precise one (0.05 m): the
    smoothed K_zb error over sigma has a mean within 3 / sqrt(20) of 0 and a mean square inside the
    99 % chi-square(1) bounds.  With the K_zb column at the noisy reading (errors in variables,
    navjax.measurements) the mean was -1.77 / -0.96 and the mean square 4.50 / 2.28, and the
    smoothed vertical velocity was over-confident through it; at the reading the INS predicts
    (h - h0 - b_h) / (1 + K_zb), whose offset b_h is poorly known at the start, the precise
    barometer's mean square was 5.86.  At the last reading carried by the INS: -0.01 / +0.03 and
    1.27 / 1.40."""
    runs = 20
    p = prm.paper().replace(barometer__height_sigma_m=jnp.asarray(sigma_h))
    r = _study(vehicle, runs, "gnss_ins_baro", p_filter=p, p_true=p)
    assert np.all(r.faults == 0)
    z = r.scale_err[:, -1, 1] / r.scale_sigma[:, -1, 1]
    lo, hi = _bounds(runs, dof=1, prob=0.99)
    assert abs(z.mean()) <= 3.0 / np.sqrt(runs), z
    assert lo <= np.mean(z**2) <= hi, (np.mean(z**2), lo, hi)


@pytest.mark.slow
def test_smoothed_nees_within_bounds_100_runs(vehicle):
    """gnss_ins, 100 runs: every smoothed NEES inside the 95 % bounds."""
    runs = 100
    bad, b = _check_nees(_study(vehicle, runs, "gnss_ins", seed=1), runs)
    assert not bad, (bad, b)


@pytest.mark.slow
def test_smoothed_nees_within_bounds_100_runs_full(vehicle):
    """full, 100 runs (seed 1): every smoothed NEES inside the 95 % bounds.  Before the simulated
    car slipped by the NHC sigma the filter was under-confident here and this failed; before the
    scale-factor columns were taken at the predicted readings (session 17) seed 0 had the velocity
    10 s after the outage out (3.58 against 3.50)."""
    runs = 100
    bad, b = _check_nees(_study(vehicle, runs, "full", seed=1), runs)
    assert not bad, (bad, b)


@pytest.mark.slow
def test_smoothed_nees_follows_the_filter_full(vehicle):
    """full, 100 runs: the smoother adds no inconsistency of its own: the mean of its nine NEES
    (position, velocity, attitude at the three epochs) is within 15 % of the filter's, and the
    position NEES is inside the 95 % bounds."""
    runs = 100
    r = _study(vehicle, runs, "full", seed=1)
    k = list(EPOCHS.values())
    s, f = r.nees[:, k].mean(), r.nees_filt[:, k].mean()
    assert abs(s / f - 1.0) <= 0.15, (s, f)
    lo, hi = _bounds(runs)
    assert all(lo <= r.nees[:, j, 0].mean() <= hi for j in k), r.nees[:, k, 0].mean(axis=0)


@pytest.mark.slow
def test_smoothed_nees_check_can_fail(vehicle):
    """With the GNSS sigma halved in the filter the smoothed position NEES leaves the bounds."""
    runs = 20
    p = prm.paper()
    bad_p = p.replace(gnss__pos_sigma_h_m=p["gnss__pos_sigma_h_m"] * 0.5, gnss__pos_sigma_v_m=p["gnss__pos_sigma_v_m"] * 0.5)
    bad, _ = _check_nees(_study(vehicle, runs, "full", p_filter=bad_p), runs)
    assert any(name == "position" for _, name, _ in bad), bad


def _bridge(r):
    """Per run: the smoothed RMS horizontal error over the outage's epochs and the filtered
    horizontal error at its end (before the first fix after it), and the smoothed RMS over the
    aided epochs before it."""
    inside = np.arange(PRE, PRE + LENGTH)
    rms_in = np.sqrt(np.mean(np.sum(r.e_smooth[:, inside, :2] ** 2, -1), axis=1))
    end = np.hypot(*r.e_prior[:, PRE + LENGTH - 1, :2].T)
    aided = np.arange(10, PRE - 1)
    rms_aided = np.sqrt(np.mean(np.sum(r.e_smooth[:, aided, :2] ** 2, -1), axis=1))
    return rms_in, end, rms_aided


def test_outage_bridge(vehicle):
    """A 20-s outage on a curve, 20 runs: the smoothed RMS horizontal error inside the outage is
    >= 5x below the filtered error at the outage end for gnss_ins (median over the runs); for
    full, whose filtered drift is already near the aided accuracy, the smoothed error inside the
    outage stays within 2x of the smoothed aided error (the bridge is tied at both ends) and below
    the filtered end error."""
    for config in ("gnss_ins", "full"):
        rms_in, end, rms_aided = _bridge(_study(vehicle, 20, config, seed=2))
        ratio = np.median(end) / np.median(rms_in)
        if config == "gnss_ins":
            assert ratio >= 5.0, (config, ratio, np.median(end), np.median(rms_in))
        else:
            assert np.median(rms_in) <= 2.0 * np.median(rms_aided), (np.median(rms_in), np.median(rms_aided))
            assert ratio > 1.0, ratio


# --- the library on a drive folder, and the command ----------------------------------------------


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from navjax import sim
    from navjax.io import read_drive, write_drive

    p = prm.load("paper")
    d = sim.simulate(sim.profiles.get("campus"), p, jax.random.PRNGKey(4), duration_s=330.0)
    arrays = sim.to_folder_arrays(d)
    config = arrays.pop("config")
    path = tmp_path_factory.mktemp("smooth") / "drive"
    write_drive(path, config=config, **arrays)
    return read_drive(path)


def test_tape_does_not_change_the_filter(drive, same_to_rounding):
    """run(tape=True) gives the same epochs as the plain run (the tape is an extra output; the same
    to rounding, conftest._same_to_rounding), and
    the tape's nodes chain: P_prior_b = Phi_B P_post_a Phi_B^T + Qd_B >= Phi_B P_post_a Phi_B^T."""
    prep = runner.prepare(drive)
    p = prm.paper()
    a = runner.run(prep, p, "full")
    b = sm.run_with_tape(prep, p, "full")
    same_to_rounding(a.epochs.lla, b.epochs.lla)
    assert a.tape is None and b.tape.Phi.shape == (len(a.epochs.t), 2, 20, 20)
    T = jax.tree_util.tree_map(np.asarray, b.tape)
    k = 100
    Q = T.P_prior[k, 1] - T.Phi[k, 1] @ T.P_post[k, 0] @ T.Phi[k, 1].T
    assert np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) > -1e-12


def test_smooth_library_on_a_drive(drive):
    """smooth(run_result) on a simulated drive: smaller RMS error than the filter against the
    truth, smoothed sigma <= filtered sigma (a smoother only adds information), the last epoch
    unchanged, and the gradient of the smoothed error with respect to a noise parameter finite."""
    from navjax import metrics

    prep = runner.prepare(drive)
    p = prm.paper()
    t0 = float(drive.drive.t[0])
    res, s = sm.run_and_smooth(prep, p, "gnss_ins", [(t0 + 200, t0 + 220)])
    out = jax.tree_util.tree_map(np.asarray, res.epochs)
    rf = metrics.position_rms(out.t, out.lla, drive.truth)
    rs = metrics.position_rms(out.t, np.asarray(s.lla), drive.truth)
    assert rs["horizontal"] < rf["horizontal"] and rs["vertical"] < rf["vertical"], (rf, rs)
    assert np.all(np.asarray(s.sigma) <= out.sigma + 1e-9)
    np.testing.assert_allclose(np.asarray(s.lla)[-1], out.lla[-1], rtol=0, atol=1e-12)

    layout = noisemap.layout_for(p)
    noise = noisemap.noise_from_params(p, layout)
    aid = inputs.aiding("gnss_ins", layout)
    ow, gate = runner.outage_array([(t0 + 200, t0 + 220)]), runner.gate_thresholds()
    truth = metrics.interp_truth(drive.truth, out.t)

    def loss(scale):
        n = noise._replace(gnss_pos_h=noise.gnss_pos_h * scale)
        r = flt.run(prep.epochs, prep.start, n, aid, ow, gate, tape=True)
        return jnp.mean((sm.smooth(r).lla[:, 0] - truth[:, 0]) ** 2) * 1e12

    g = jax.jit(jax.grad(loss))(1.0)
    assert np.isfinite(g)


def _smooth_cli(args):
    from navjax.cli import main

    return main(["smooth", *map(str, args)])


def test_smooth_command_outputs(drive, tmp_path, check_timings, capsys):
    """navjax smooth: the smoothed trajectory (CSV columns of navjax run, NPZ with the filtered
    solution), the report with both solutions' outage metrics and timings_s, the plot."""
    out, rep, png = tmp_path / "out", tmp_path / "r.json", tmp_path / "p.png"
    rc = _smooth_cli([drive.path, "--config", "gnss_ins", "--outage", "+200:220", "--out", out, "--report", rep,
                      "--plot", png])
    assert rc == 0
    import json

    r = json.loads(rep.read_text())
    check_timings(r, ("read", "prepare", "filter_smooth", "summary", "plot", "write"))
    assert r["reference"]["source"] == "truth.nav"
    o = r["outages_compared"][0]
    assert o["valid"] and o["smoothed_max_horizontal_error_m"] < o["filtered_max_horizontal_error_m"]
    assert r["smoothed"]["outages"][0]["valid"] and r["outages"][0]["valid"]
    cols = np.loadtxt(out / "trajectory.csv")
    assert cols.shape == (r["epochs"], 19)
    z = np.load(out / "trajectory.npz")
    assert {"lla", "sigma", "filtered_lla", "filtered_sigma", "smoothed_dx"} <= set(z.files)
    np.testing.assert_allclose(np.rad2deg(z["lla"][:, 0]), cols[:, 1], atol=1e-9)
    assert np.all(z["sigma"] <= z["filtered_sigma"] + 1e-9)
    assert png.stat().st_size > 10_000
    assert "smoothed" in capsys.readouterr().out


def test_truth_free_reference(drive, tmp_path):
    """Without truth.nav (or --reference smoothed) the outage metrics are against the smoothed
    full drive, the report says so with its sigma, and on this drive they are close to the ones
    against the truth (within 20 % for the filtered errors of the KF-GINS protocol)."""
    import json
    import shutil

    rep = tmp_path / "r.json"
    assert _smooth_cli([drive.path, "--config", "gnss_ins", "--outage-protocol", "kfgins", "--settle", "30",
                        "--reference", "smoothed", "--report", rep]) == 0
    r = json.loads(rep.read_text())
    assert r["reference"]["source"] == "smoothed_full_drive"
    assert r["reference"]["sigma_in_protocol_windows"]["horizontal_m"]["max"] > 0
    pr = r["protocol"]
    f_ref = np.array([w["filtered_max_horizontal_error_m"] for w in pr["windows"]])
    f_truth = np.array([w["filtered_max_horizontal_error_m"] for w in pr["against_truth"]["windows"]])
    assert len(f_ref) == len(f_truth) >= 3
    np.testing.assert_allclose(f_ref, f_truth, rtol=0.2)
    # the same drive without truth.nav: the smoothed reference is used by default
    bare = tmp_path / "bare"
    shutil.copytree(drive.path, bare)
    (bare / "truth.nav").unlink()
    rep2 = tmp_path / "r2.json"
    assert _smooth_cli([bare, "--config", "gnss_ins", "--outage", "+200:220", "--report", rep2]) == 0
    r2 = json.loads(rep2.read_text())
    assert r2["reference"]["source"] == "smoothed_full_drive" and r2["outages_compared"][0]["valid"]
    assert r2["smoothed"].get("position_rms_m") is None and r2["reference"]["sigma_in_windows"]["epochs"] > 0


def test_smooth_bad_input(drive, tmp_path, capsys):
    """Bad input: one line naming the field, exit 2, nothing written."""
    rep, out = tmp_path / "r.json", tmp_path / "out"
    assert _smooth_cli([drive.path, "--config", "nope", "--report", rep, "--out", out]) == 2
    assert _smooth_cli([drive.path, "--outage", "+200:900", "--report", rep, "--out", out]) == 2
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(drive.path, bare)
    (bare / "truth.nav").unlink()
    assert _smooth_cli([bare, "--reference", "truth", "--report", rep, "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("navjax: error:") for e in err), err
    assert "--config" in err[0] and "--outage" in err[1] and "truth.nav" in err[2]
    assert not rep.exists() and not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name not in ("bare",)]


@pytest.mark.slow
@pytest.mark.parametrize("odo_rate_hz", [1.0, 10.0])
def test_three_hour_drive_smooths_in_under_2_gb(tmp_path, odo_rate_hz):
    """navjax smooth on a 3-h simulated drive (540 000 IMU samples; 10 800 epochs, or 108 000 with
    a 10-Hz odometer, smoothed in blocks): the smoothing process's peak RSS (reading the text
    files included) stays under 2 GB."""
    import subprocess
    import sys

    drive = tmp_path / "drive3h"
    sim_code = ("import sys, jax, navjax; from navjax import params, sim; from navjax.io import write_drive; "
                "d = sim.simulate(sim.profiles.get('campus'), params.load('paper'), jax.random.PRNGKey(1), "
                f"duration_s=10800.0, odo_rate_hz={odo_rate_hz}); a = sim.to_folder_arrays(d); "
                f"c = a.pop('config'); write_drive({str(drive)!r}, config=c, **a)")
    subprocess.run([sys.executable, "-c", sim_code], check=True, capture_output=True)
    code = ("import resource, sys; from navjax.cli import main; "
            f"rc = main(['smooth', {str(drive)!r}, '--config', 'full', '--outage', '+5000:5020', "
            f"'--out', {str(tmp_path / 'out')!r}]); "
            "print('maxrss_kb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    kb = int(r.stdout.split("maxrss_kb")[-1])
    assert kb < 2 * 1024 * 1024, kb


def test_optional_layouts(drive):
    """The optional state blocks: switched on with zero variance the smoothed solution is the
    20-state one (1e-9: the zero-variance states decouple in the gain's solve, d = 0 there);
    the Gauss-Markov GNSS block switched on smooths to finite values with sigma <= filtered."""
    from navjax import states as S

    prep = runner.prepare(drive)
    p = prm.paper()
    ow, gate = runner.outage_array([(float(drive.drive.t[0]) + 200, float(drive.drive.t[0]) + 220)]), runner.gate_thresholds()

    def go(p, layout):
        noise = noisemap.noise_from_params(p, layout)
        r = sm._run_tape(prep.epochs, prep.start, noise, inputs.aiding("full", layout), ow, gate, layout=layout)
        return r, jax.tree_util.tree_map(np.asarray, sm._smooth_jit(r))

    _, base = go(p, S.BASE)
    for layout in (S.Layout(gnss_gm=True), S.Layout(True, True)):
        _, ext = go(p, layout)
        assert np.max(np.abs(ext.lla - base.lla)[:, :2]) * 6.4e6 < 1e-9
        np.testing.assert_allclose(ext.sigma[:, :S.N], base.sigma, rtol=0, atol=1e-9)
        assert np.all(ext.dx[:, S.N:] == 0.0) and np.all(ext.sigma[:, S.N:] == 0.0)
    pg = p.replace(gnss__pos_corr_sigma_m=jnp.asarray(0.5), gnss__pos_corr_tau_s=jnp.asarray(60.0))
    lay = noisemap.layout_for(pg)
    assert lay.gnss_gm
    r, s = go(pg, lay)
    assert np.all(np.isfinite(s.lla)) and np.all(s.sigma <= np.asarray(r.epochs.sigma) + 1e-9)
    assert s.sensor_est.shape[1] == lay.n - 9


def test_blocked_smoother_matches_the_whole_run(drive):
    """smooth_blocked (bounded memory: blocks of 64 epochs, the tape recomputed per block, the
    tail padded with empty epochs) gives the numbers of run_and_smooth (1e-9 m, 1e-9 of sigma)."""
    prep = runner.prepare(drive)
    p = prm.paper()
    t0 = float(drive.drive.t[0])
    w = [(t0 + 200, t0 + 220)]
    res, s = sm.run_and_smooth(prep, p, "full", w)
    rb, sb = sm.smooth_blocked(prep, p, "full", w, block=64)
    assert len(prep.epochs.t_end) % 64 != 0  # the padding is exercised
    np.testing.assert_allclose(rb.epochs.lla[:, :2] * 6.4e6, np.asarray(res.epochs.lla)[:, :2] * 6.4e6, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sb.lla[:, :2] * 6.4e6, np.asarray(s.lla)[:, :2] * 6.4e6, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sb.lla[:, 2], np.asarray(s.lla)[:, 2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sb.sigma, np.asarray(s.sigma), rtol=0, atol=1e-9)
    np.testing.assert_allclose(sb.P_nav, np.asarray(s.P_nav), rtol=0, atol=1e-9)
    assert float(rb.loglik) == pytest.approx(float(res.loglik), abs=1e-6)
