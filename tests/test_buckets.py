"""Epoch buckets (navjax.epochs.bucket, "Buckets"): the runner pads the epochs to a bucket of
their count with empty epochs and cuts the outputs back, which changes no result, and drives of
different lengths in one bucket run one compiled program."""

import jax
import numpy as np
import pytest

from navjax import epochs as ep
from navjax import params as prm
from navjax import runner, timing
from navjax import smoother as smo


@pytest.fixture(scope="module")
def prep(simulated_folder):
    return runner.prepare(simulated_folder(180))


def _shorter(prep, n):
    """The first n epochs of a prepared drive (a shorter drive of the same program shape), as NumPy
    slices (an eager slice of a device array would itself compile small programs)."""
    return prep._replace(epochs=jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], prep.epochs))


def test_bucket_ladder():
    ladder = sorted({ep.bucket(n) for n in range(1, 70000)})
    assert ladder[:12] == [4, 5, 6, 7, 8, 10, 12, 14, 16, 20, 24, 28]
    assert all(ep.bucket(b) == b for b in ladder)  # a bucket is its own bucket
    ratios = np.diff(np.log(ladder))
    assert np.exp(ratios.max()) <= 1.25 + 1e-12 and np.exp(ratios.min()) >= 8 / 7 - 1e-12
    n = np.arange(4, 70000)
    b = np.array([ep.bucket(k) for k in n])
    assert np.all(b >= n) and np.all(b < 1.25 * n)  # at most 25 % padding
    assert [ep.bucket(k) for k in (539, 3539, 10739)] == [640, 3584, 12288]  # the 10-min, 1-h, 3-h drives


def test_pad_epochs_adds_empty_epochs(prep):
    nb = prep.epochs.t_end.shape[0]
    p = ep.pad_epochs(jax.device_get(prep.epochs), nb + 3)
    assert p.dt.shape == (nb + 3, prep.K) and np.all(p.dt[nb:] == 0) and np.all(p.dtheta[nb:] == 0)
    for name in ("gnss_idx", "odo_idx", "baro_idx"):
        assert np.all(getattr(p, name)[nb:] == -1)
    assert np.all(np.isinf(p.gnss_t[nb:])) and np.all(p.t_end[nb:] == p.t_end[nb - 1])
    assert not p.gnss_vel_ok[nb:].any() and np.all(p.imu_flag[nb:] == 0)
    assert ep.pad_epochs(prep.epochs, nb) is prep.epochs
    with pytest.raises(ValueError):
        ep.pad_epochs(prep.epochs, nb - 1)


def _assert_same_result(a, b, rtol=1e-12):
    """Every per-epoch output to ``rtol`` relative (of the array's largest magnitude where an
    element is near zero: conftest._same_to_rounding), the totals and the final carry."""
    from conftest import _same_to_rounding

    assert a.epochs.t.shape == b.epochs.t.shape
    for name, x, y in zip(a.epochs._fields, a.epochs, b.epochs):
        if x is None or y is None:  # a field not made (navjax.inputs.LIKELIHOOD_TERMS): by both
            assert x is None and y is None, name
            continue
        _same_to_rounding(x, y, err_msg=name, rtol=rtol)
    assert float(a.loglik) == pytest.approx(float(b.loglik), rel=1e-12, abs=0)
    assert int(a.n_rows) == int(b.n_rows)
    for x, y in zip(jax.tree_util.tree_leaves(a.final), jax.tree_util.tree_leaves(b.final)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("config, gating", [("full", runner.GATE_PROB), ("gnss_ins", None)])
def test_padded_run_equals_the_unpadded_one(prep, config, gating):
    nb = prep.epochs.t_end.shape[0]
    assert ep.bucket(nb) > nb  # the test pads something
    t = np.asarray(prep.epochs.t_end)
    w = [(float(t[40]), float(t[60]))]
    p = prm.paper()
    padded = runner.run(prep, p, config, w, gating=gating, likelihood_terms=True)  # the padding's unit S too
    plain = runner.run(prep, p, config, w, gating=gating, pad=False, likelihood_terms=True)
    _assert_same_result(padded, plain)
    assert padded.epochs.t.shape == (nb,) and isinstance(padded.epochs.lla, np.ndarray)
    assert int(padded.n_rows) > 0 and np.isfinite(float(padded.loglik))


def test_drives_of_one_bucket_share_one_program(prep):
    """A second drive length in the bucket compiles nothing (not even a small eager program); the
    unpadded run of that length compiles the filter anew (the counter sees compilations)."""
    nb = prep.epochs.t_end.shape[0]
    b = ep.bucket(nb)
    short = _shorter(prep, nb - 5)
    assert ep.bucket(nb - 5) == b
    p = prm.paper()
    runner.run(prep, p, "full")
    size = runner._run_jit._cache_size()
    n0 = timing.programs_compiled()
    res = runner.run(short, p, "gnss_ins_odo", [(float(short.epochs.t_end[20]), float(short.epochs.t_end[30]))])
    assert timing.programs_compiled() == n0 and runner._run_jit._cache_size() == size
    assert res.epochs.t.shape == (nb - 5,)
    _assert_same_result(res, runner.run(short, p, "gnss_ins_odo", [(float(short.epochs.t_end[20]),
                                                                     float(short.epochs.t_end[30]))], pad=False))
    assert timing.programs_compiled() > n0  # the unpadded run compiled its own program


def test_padded_smoother_equals_the_unpadded_one(prep):
    p = prm.paper()
    t = np.asarray(prep.epochs.t_end)
    w = [(float(t[50]), float(t[70]))]
    res_p, sm_p = smo.run_and_smooth(prep, p, "full", w)
    res_u, sm_u = smo.run_and_smooth(prep, p, "full", w, pad=False)
    _assert_same_result(res_p, res_u)
    assert sm_p.t.shape == (prep.epochs.t_end.shape[0],)
    for name, x, y in zip(sm_p._fields, sm_p, sm_u):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-15, err_msg=name)
    tape = smo.run_with_tape(prep, p, "full", w)
    assert tape.tape.dx.shape[0] == prep.epochs.t_end.shape[0]


def test_padded_fit_loss_equals_the_unpadded_one(prep):
    """The fit's loss, gradient, score and Fisher information (tuning.loss.make_loss) are those of
    the real epochs."""
    from tuning import parameters as tp
    from tuning.loss import Problem, make_loss

    p = prm.paper()
    spec = tp.make_spec("full", p)
    u0 = tp.to_unconstrained(p, spec)
    prob = Problem((prep,), p, spec, "full", None)
    a, b = make_loss(prob, u0), make_loss(prob, u0, pad=False)
    assert a.rows == b.rows
    va, ga = a.value_and_grad(u0)
    vb, gb = b.value_and_grad(u0)
    assert float(va) == pytest.approx(float(vb), rel=1e-12)
    np.testing.assert_allclose(np.asarray(ga), np.asarray(gb), rtol=1e-9, atol=1e-14)
    # the score and Fisher information, on three keys (one forward-mode column each): one GNSS,
    # one odometer (stage A) and one IMU key
    spec3 = tp.make_spec("full", p, keys=("gnss__pos_sigma_h_m", "odometer__speed_sigma_m_per_s",
                                          "imu__gyro_arw_deg_per_sqrt_h"))
    u3 = tp.to_unconstrained(p, spec3)
    prob3 = Problem((prep,), p, spec3, "full", None)
    (sa, ia), (sb, ib) = make_loss(prob3, u3).score_and_fisher(u3), make_loss(prob3, u3, pad=False).score_and_fisher(u3)
    assert np.all(np.asarray(sa) != 0.0) and np.all(np.linalg.eigvalsh(np.asarray(ia)) > 0)
    np.testing.assert_allclose(np.asarray(sa), np.asarray(sb), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ia), np.asarray(ib), rtol=1e-9, atol=1e-9)


def test_cli_second_length_hits_the_persistent_cache(tmp_path):
    """``navjax run`` as fresh processes with one compilation cache (navjax.bench.suite,
    section compile_by_length, at 120 s): a drive of another length in the same bucket finds every
    program in the cache (it adds no entry), as the same drive run again does."""
    from navjax.bench import suite

    r = suite.bench_compile_by_length((120.0,), tmp_path)
    row = r["lengths"][0]
    assert row["other_length"]["epochs"] != row["epochs"] and row["other_length_bucket"] == row["bucket"]
    assert row["cold"]["cache_entries_added"] > 0
    assert row["warm"]["cache_entries_added"] == 0 and row["other_length"]["cache_entries_added"] == 0
    assert row["other_length"]["compiled_programs"] == row["warm"]["compiled_programs"]
    assert set(r["compile_s_by_length"]["120"]) == {"compile_cold_s", "compile_warm_s", "compile_other_length_s"}
