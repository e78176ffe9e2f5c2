"""Every figure of navjax.plots on a short simulated run (and a synthetic Monte Carlo study):
a PNG of some size that is not blank, written atomically, with the data it claims to show."""

import jax
import numpy as np
import pytest
from matplotlib.image import imread

import navjax  # noqa: F401
from navjax import metrics, plots, runner
from navjax import mc
from navjax import params as prm

OUTAGE = (110.0, 130.0)


@pytest.fixture(scope="module")
def run(simulated_folder):
    folder = simulated_folder(180.0, seed=1)
    prep = runner.prepare(folder)
    res = runner.run(prep, prm.paper(), "full", [OUTAGE])
    return folder, prep, jax.tree_util.tree_map(np.asarray, res.epochs)


def _check_png(path, min_bytes=15_000):
    assert path.stat().st_size > min_bytes
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    rgb = img[..., :3]
    assert rgb.var() > 0
    assert np.mean(np.any(rgb < 0.9, axis=-1)) > 0.01  # more than a frame on white
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_trajectory_map(run, tmp_path):
    folder, _, out = run
    fig = plots.trajectory_map(out, folder.truth, plots.gnss_fixes(folder.drive), [OUTAGE])
    ax = fig.axes[0]
    assert ax.get_xlabel() == "east [m]" and ax.get_ylabel() == "north [m]"
    seg = [ln for ln in ax.get_lines() if ln.get_label() == "filter in outage"]
    inside = (out.t >= OUTAGE[0]) & (out.t <= OUTAGE[1])
    assert len(seg) == 1 and len(seg[0].get_xdata()) == inside.sum()
    _check_png(plots.save(fig, tmp_path / "sub" / "map.png"))  # creates the folder


def test_error_over_time(run, tmp_path):
    folder, _, out = run
    fig = plots.error_over_time(out, folder.truth, [OUTAGE])
    ax_h, ax_v = fig.axes[:2]
    e = metrics.ned_error(out.lla, metrics.interp_truth(folder.truth, out.t))
    np.testing.assert_allclose(ax_h.get_lines()[0].get_ydata(), np.hypot(e[:, 0], e[:, 1]))
    np.testing.assert_allclose(ax_h.get_lines()[1].get_ydata(), 3 * np.hypot(out.sigma[:, 0], out.sigma[:, 1]))
    np.testing.assert_allclose(ax_v.get_lines()[0].get_ydata(), -e[:, 2])
    assert "[m]" in ax_h.get_ylabel() and "[m]" in ax_v.get_ylabel() and ax_v.get_xlabel() == "time [s]"
    _check_png(plots.save(fig, tmp_path / "err.png"))


def test_height_profile(run, tmp_path):
    folder, prep, out = run
    tb, hb = plots.baro_height(prep)
    no_baro = prep._replace(epochs=prep.epochs._replace(baro_idx=np.full_like(prep.epochs.baro_idx, -1)))
    assert plots.baro_height(no_baro) is None
    assert len(tb) > 50 and np.all(np.diff(tb) > 0)
    # the barometer is within metres of the true height
    h_true = metrics.interp_truth(folder.truth, tb)[:, 2]
    assert np.sqrt(np.nanmean((hb - h_true) ** 2)) < 5.0
    fig = plots.height_profile(out, plots.gnss_fixes(folder.drive), plots.baro_height(prep, out), [OUTAGE])
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert labels == ["GNSS height", "barometer height", "filter height"]
    _check_png(plots.save(fig, tmp_path / "height.png"))


def test_nis_over_time(run, tmp_path):
    _, _, out = run
    fig = plots.nis_over_time(out)
    assert len(fig.axes) == 4
    lo, hi = plots.chi2_bounds(3)
    assert lo == pytest.approx(0.2158, abs=1e-3) and hi == pytest.approx(9.348, abs=1e-3)
    bounds = sorted(ln.get_ydata()[0] for ln in fig.axes[0].get_lines()[1:])
    assert bounds == pytest.approx([lo, hi])
    _check_png(plots.save(fig, tmp_path / "nis.png"))


def test_run_overview(run, tmp_path):
    folder, prep, out = run
    fx = plots.gnss_fixes(folder.drive)
    _check_png(plots.save(plots.run_overview(out, folder.truth, fx, plots.baro_height(prep, out), [OUTAGE]),
                          tmp_path / "a.png"))
    _check_png(plots.save(plots.run_overview(out, None, fx, None, [OUTAGE]), tmp_path / "b.png"))


def test_fit_convergence(tmp_path):
    loss = -1000.0 + 50.0 * np.exp(-np.arange(40) / 8.0)  # a log-likelihood loss may be negative
    path = {"imu__gyro_arw_deg_per_sqrt_h": list(3.0 * (1 + 0.5 * (1 - np.exp(-np.arange(40) / 5.0)))),
            "gnss__pos_sigma_h_m": list(1.5 * np.exp(-np.arange(40) / 20.0)),
            "odometer__scale_factor_rw_per_sqrt_h": [0.0] * 40}  # starts at 0: not drawn
    fig = plots.fit_convergence(loss, path)
    rel = fig.axes[1].get_lines()
    assert len(rel) == 3  # two paths and the reference line at 1
    assert rel[0].get_ydata()[0] == 1.0 and rel[0].get_ydata()[-1] == pytest.approx(path[
        "imu__gyro_arw_deg_per_sqrt_h"][-1] / 3.0)
    assert fig.axes[1].get_yscale() == "log"
    _check_png(plots.save(fig, tmp_path / "fit.png"))


def _study(runs=40, lengths=(10, 20), configs=("gnss_ins", "full")):
    rng = np.random.default_rng(0)
    L, C = max(lengths), len(configs)
    lens = np.repeat(lengths, runs)
    R = len(lens)
    grow = np.array([1.0, 0.2])[:C, None] * np.arange(1, L + 1) ** 1.5 * 0.1
    sig = np.broadcast_to(grow, (R, C, L)).copy()
    err = np.abs(rng.normal(size=(R, C, L))) * sig
    after = np.broadcast_to(np.arange(1, L + 1)[None, None, :] > lens[:, None, None], err.shape)
    err[after], sig[after] = np.nan, np.nan
    end = lens - 1
    pick = lambda x: x[np.arange(R), :, end]  # noqa: E731
    z = np.zeros((R, C))
    m = mc.RunMetrics(pick(err), pick(err) / 3, pick(err), z + 100.0, pick(sig), pick(sig) / 3, err, err / 3, sig,
                      sig / 3, z, np.zeros((R, C, 3)), np.zeros((R, C, 4)), np.zeros((R, C, 4)), z.astype(int))
    return mc.Study(m, tuple(configs), lens, np.full(R, 100.0))


def test_mc_cdfs(tmp_path):
    st = _study()
    fig = plots.mc_cdfs(st, ["gnss_ins", "full"], length=20)
    steps = [ln for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert len(steps) == 2 and len(steps[0].get_xdata()) == 40  # only the 20-s runs
    assert "[m]" in fig.axes[0].get_xlabel()
    _check_png(plots.save(fig, tmp_path / "cdf.png"))
    arrays = {"full": {"horizontal_error_m": np.arange(10.0), "vertical_error_m": np.arange(10.0) / 2}}
    _check_png(plots.save(plots.mc_cdfs(arrays, ["full"]), tmp_path / "cdf2.png"))


def test_mc_error_growth(tmp_path):
    st = _study()
    fig = plots.mc_error_growth(st, ["gnss_ins", "full"])
    lines = fig.axes[0].get_lines()
    sel = st.lengths == 20
    rms = np.sqrt(np.nanmean(st.metrics.h_error_curve[sel, 0] ** 2, axis=0))
    np.testing.assert_allclose(lines[0].get_ydata(), rms)
    np.testing.assert_allclose(lines[1].get_ydata(), st.metrics.h_sigma_curve[sel, 0].mean(axis=0))
    assert len(fig.axes) == 4  # horizontal and height, one column per configuration
    assert fig.axes[0].get_ylabel() == "horizontal error [m]" and fig.axes[2].get_ylabel() == "height error [m]"
    assert fig.axes[2].get_xlabel() == "time into the outage [s]"
    _check_png(plots.save(fig, tmp_path / "growth.png"))
    _check_png(plots.save(plots.mc_overview(st, length=20, title="t"), tmp_path / "mc.png"))
