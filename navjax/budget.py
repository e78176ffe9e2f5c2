"""Covariance analysis of GNSS outages without data: the error budget and spec sensitivities.

For each outage placement (the windows of ``navjax montecarlo``: ``pre`` GNSS-aided seconds,
then the outage) the filter's covariance recursion runs along the *true* trajectory of the
profile, with the filter's own model (:func:`navjax.filter.epoch_model`: Phi, Qd of the epoch's
two segments, the stacked H, R, the rows each configuration uses; no second copy of the model)
and its gains, computed from its own P and R (docs/budget.md):

    filter     P_f <- Phi P_f Phi^T + Qd_f,   K = P_f H^T (H P_f H^T + R_f)^-1,
               P_f <- (I - K H) P_f (I - K H)^T + K R_f K^T                       (Joseph form)
    truth      P_t <- Phi P_t Phi^T + Qd_t,
               P_t <- (I - K H) P_t (I - K H)^T + K R_t K^T                       (the same K)

once per stage (A: the odometer at its sample; B: GNSS and barometer at the epoch end), from
``P_f(0) = P0_f`` and ``P_t(0) = P0_t``.  ``Qd_t, R_t, P0_t`` are the filter's builders applied to
the sensors' true values; with the filter matched to the sensors P_t = P_f.  The gate is off (a
linear analysis: every measurement is applied), and the IMU is taken within its range.

**The budget.** With the gains fixed, P_t is linear in (Qd_t, R_t, P0_t), and each of those is a
sum over the error sources (each source a disjoint set of variances): the truth recursion with
only source i on gives its term P_t,i, and ``sum_i P_t,i = P_t`` (to rounding).  The terms are
not run as m recursions: the read-out is linear in each stage's noise, so one sweep backwards
over the epochs with the read-out's rows (:func:`_adjoint_terms`) gives all of them, and the
total is still its own forward recursion (the check that they add up).  The outage-end
horizontal variance is ``P_NN + P_EE`` and the vertical ``P_DD`` of the stage-B prior at the
epoch whose end is the outage end (where navjax.mc reads its errors); the RMS over the
placements is the square root of their mean.

**Sensitivities.** ``d sigma / d ln(spec)``: the spec is multiplied by ``exp(u)`` in the sensors
and, with ``retune`` (the default: a better sensor is bought and the filter told), in the filter
too.  With the filter fixed, ``d sigma / d ln(spec) = term / sigma`` exactly (a term scales with
the spec squared); with a matched filter the two agree, because the Joseph form is stationary in K
at the optimal gain.  :func:`split_jacobians` computes them as that part plus the gains' part,
reverse mode through the filter's recursion alone; :func:`outage_sigma_jacobian` is reverse mode
through the whole recursion (the reference the tests hold it to).

The true start follows navjax.mc: its position, velocity and attitude errors come from
the *filter's* priors (montecarlo draws the start from the filter's P0); the barometer offset
b_h has the variance of one fix's ``sigma_gnss_v^2 + sigma_baro^2`` in both (the filter's
start-up takes it from the spread of the fixes it averages).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navjax import exportcache
from navjax import filter as flt
from navjax import inputs, noisemap
from navjax import params as prm
from navjax import kalman
from navjax import states as S
from navjax.ins import NavState

# The error sources of the budget: a parameter key ("section.key", datasheet names) and the kind of
# input it is.  The true values come from the sensors, except the start's position, velocity and
# attitude (the filter's priors, as navjax.mc draws them).
PROCESS = ("imu.accel_vrw_m_per_s_per_sqrt_h", "imu.gyro_arw_deg_per_sqrt_h", "imu.accel_bias_rw_mg_per_sqrt_h",
           "imu.gyro_bias_rw_deg_per_h_per_sqrt_h", "odometer.scale_factor_rw_per_sqrt_h",
           "barometer.scale_factor_rw_per_sqrt_h")
INITIAL = ("priors.pos_sigma_m", "priors.vel_sigma_m_per_s", "priors.roll_pitch_sigma_deg", "priors.yaw_sigma_deg",
           "imu.accel_bias_mg", "imu.gyro_bias_deg_per_h", "odometer.scale_factor_error",
           "odometer.yaw_misalignment_deg", "odometer.pitch_misalignment_deg", "barometer.scale_factor_error")
MEASUREMENT = ("gnss.pos_sigma_h_m", "gnss.pos_sigma_v_m", "gnss.vel_sigma_m_per_s", "odometer.speed_sigma_m_per_s",
               "odometer.nhc_sigma_m_per_s", "barometer.height_sigma_m")
SOURCES = PROCESS + INITIAL + MEASUREMENT
PRIORS = INITIAL[:4]
# filter-side terms the simulated truth does not have (0 in the truth): navjax.params.FILTER_ONLY
FILTER_ONLY = prm.FILTER_ONLY
# what the simulator draws that the 19+1-state model does not represent (not in the budget)
UNMODELLED = ("imu.gyro_quantization_mdps", "imu.accel_quantization_mg", "barometer.drift_sigma_m",
              "odometer.pulses_per_count")
H0_KEYS = ("gnss.pos_sigma_v_m", "barometer.height_sigma_m")  # the b_h start: one fix's spread


def field(name: str) -> str:
    """``section.key`` -> the Params field ``section__key``."""
    return name.replace(".", "__", 1)


class Window(NamedTuple):
    """Static geometry: ``pre`` aided seconds, then an outage of ``length`` s (1-s epochs)."""

    pre: int
    length: int
    imu_rate_hz: float = 50.0

    @property
    def K(self) -> int:
        return int(round(self.imu_rate_hz))

    @property
    def epochs(self) -> int:
        return self.pre + self.length


class Truth(NamedTuple):
    """The true error inputs, stacked over ``m`` recursions (sources, or one total)."""

    noise: inputs.Noise  # leaves (m, ...): Qd_t from .process, R_t from the sigmas, P0_t from .P0_diag
    h0_var: jnp.ndarray  # (m,) variance of the b_h start


def true_params(p_true, p_filter):
    """The sensors' values with the start's priors from the filter and the filter-only terms at 0."""
    kw = {field(k): p_filter[field(k)] for k in PRIORS}
    kw.update({field(k): jnp.zeros(()) for k in FILTER_ONLY})
    return p_true.replace(**kw)


def h0_var(p):
    return sum(p[field(k)] ** 2 for k in H0_KEYS)


def scaled(p, keys, u):
    """``p`` with each of ``keys`` multiplied by ``exp(u_i)`` (the sensitivities' direction)."""
    return p.replace(**{field(k): p[field(k)] * jnp.exp(u[i]) for i, k in enumerate(keys)})


def source_truth(pt, sources) -> Truth:
    """One truth per source: ``pt`` (:func:`true_params`) with every other source at 0."""
    zero = {field(k): jnp.zeros(()) for k in SOURCES}
    items = []
    for s in sources:
        p = pt.replace(**{**zero, field(s): pt[field(s)]})
        items.append((noisemap.noise_from_params(p, S.BASE), h0_var(p)))
    noise = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in x]),
                                   *[n for n, _ in items])
    return Truth(noise, jnp.stack([h for _, h in items]))


def total_truth(pt) -> Truth:
    noise = noisemap.noise_from_params(pt, S.BASE)
    noise = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.float64)[None], noise)
    return Truth(noise, h0_var(pt)[None])


def _epochs_at(vehicle, js, win: Window):
    """The noise-free epochs that start at the samples ``js`` (U,): GNSS and barometer at each
    epoch end, the odometer's mean speed at mid-epoch (as navjax.mc.window_epochs lays them out),
    the true navigation state at every sample and at the sample before.  ``baro_dh`` is the
    height at the epoch end; a window's reading is relative to its first epoch's."""
    K = win.K
    idx = js[:, None] + jnp.arange(K)[None, :]
    end, before = js + K - 1, js - 1
    U = js.shape[0]
    full = lambda val: jnp.full(U, val, dtype=jnp.int32)  # noqa: E731
    ones = jnp.ones((U, 3))
    ep = inputs.Epochs(
        dtheta=vehicle.dtheta[idx], dvel=vehicle.dvel[idx], dt=jnp.full((U, K), 1.0 / win.imu_rate_hz),
        t_end=vehicle.t[end], gnss_idx=full(K - 1), gnss_t=vehicle.t[end], gnss_age=jnp.zeros(U),
        gnss_lla=vehicle.lla[end], gnss_scale=ones, gnss_vel_ok=jnp.ones(U, dtype=bool), gnss_vel=vehicle.v_n[end],
        gnss_vel_scale=ones, odo_idx=full(K // 2 - 1), odo_speed=vehicle.dist[end] - vehicle.dist[before],
        baro_idx=full(K - 1), baro_dh=vehicle.lla[end, 2],
    )
    navs = NavState(vehicle.lla[idx], vehicle.v_n[idx], vehicle.q_nb[idx])
    prev = NavState(vehicle.lla[before], vehicle.v_n[before], vehicle.q_nb[before])
    return ep, navs, prev


def _window(vehicle, i0, win: Window):
    """The epochs of the window starting at sample i0 (:func:`_epochs_at`, the barometer's
    reading relative to the first epoch's end), the true state at every sample, the start and
    the outage's start time."""
    ep, navs, prev = _epochs_at(vehicle, i0 + win.K * jnp.arange(win.epochs), win)
    ep = ep._replace(baro_dh=ep.baro_dh - ep.baro_dh[0])
    nav0 = jax.tree_util.tree_map(lambda x: x[0], prev)
    return ep, navs, prev, nav0, _outage_start(vehicle, i0, win)


def _outage_start(vehicle, i0, win: Window):
    return vehicle.t[i0] - 1.0 / win.imu_rate_hz + win.pre


def _joseph(P, K, H, R):
    """``(I - K H) P (I - K H)^T + K R K^T`` for any gain K (the truth's is not its own optimum),
    as ``P - K (H P) - (K (H P))^T + K (H P H^T + R) K^T``: the same terms with the products of
    the r measurement rows (r x n) instead of two n x n ones."""
    HP = H @ P
    KHP = K @ HP
    P = P - KHP - KHP.T + K @ (HP @ H.T + R) @ K.T
    return 0.5 * (P + P.T)


def _propagate(P, Phi, Qd, nd=S.BASE.driven):
    """``Phi P Phi^T + Qd`` for ``Phi = [[Phi_a, Gamma], [0, I]]``: the rows of Phi after the
    first ``nd`` (navjax.states.Layout.driven: the sensor errors, random constants and walks)
    are the identity's, so only the first ``nd`` rows and columns are products."""
    M = P.at[:nd].set(Phi[:nd] @ P)  # Phi P
    P = M.at[:, :nd].set(M @ Phi[:nd].T) + Qd  # (Phi P) Phi^T
    return 0.5 * (P + P.T)


def _hv(P):
    """(..., 2): horizontal ``P_NN + P_EE`` and vertical ``P_DD`` variance."""
    d = jnp.diagonal(P, axis1=-2, axis2=-1)
    return jnp.stack([d[..., 0] + d[..., 1], d[..., 2]], axis=-1)


class Shared(NamedTuple):
    """The model of each epoch that a window may contain (leading axis U), the same in every window
    through it: an outage changes only the rows applied, a window's start only the barometer's
    K_zb column (its reading is relative to the window's first epoch)."""

    ep: inputs.Epochs  # for the rows available (the fix times)
    Phi: jnp.ndarray  # (U, 2, n, n) segments A and B, unmasked (every state on)
    Qd_f: jnp.ndarray  # (U, 2, n, n) the filter's
    H: jnp.ndarray  # (U, 10, n), the barometer's K_zb entry set per window
    R_f: jnp.ndarray  # (U, 10, 10)
    h_end: jnp.ndarray  # (U,) the true height at the epoch end
    Qd_t: jnp.ndarray | None = None  # (U, 2, n, n) the total truth's (None: the filter alone)
    R_t: jnp.ndarray | None = None  # (U, 10, 10)
    Qd_s: jnp.ndarray | None = None  # (U, p, 2, n, n) each process source's
    R_s: jnp.ndarray | None = None  # (U, m, 10, 10) each source's


def epoch_grid(i0s, win: Window):
    """The distinct epochs of the windows starting at samples i0s (host): their first samples
    (U,) and each window's epochs as indices into them (P, nb).  Outage starts on whole seconds
    share most of their epochs."""
    first = np.asarray(i0s, dtype=np.int64)[:, None] + win.K * np.arange(win.epochs)[None, :]
    js, idx = np.unique(first, return_inverse=True)
    return js.astype(np.int32), idx.reshape(first.shape).astype(np.int32)


def shared_models(vehicle, js, noise_f, total: Truth | None, win: Window, sources: Truth | None = None, process=()):
    """:class:`Shared` of the epochs starting at samples ``js``: the filter's own model
    (navjax.filter.epoch_model: Phi, Qd of the two segments, cut at the odometer sample, and the
    stacked H, R) along the true trajectory, with the ``total`` truth's Qd and R from the same
    builders (None: the filter alone), and with ``sources`` each source's (``process``: static
    indices of those with process noise)."""
    lay = S.BASE
    ep, navs, prev = _epochs_at(vehicle, js, win)
    ones = inputs.aiding("full", lay)._replace(states=jnp.ones(lay.n))
    no_outage = jnp.full((4, 2), jnp.inf)

    def one(blk, nv, nv_prev):
        start = inputs.Start(nv_prev, jnp.zeros(()), jnp.zeros(3), jnp.zeros(()))
        c = flt.initial_carry(start, noise_f, ones)
        mdl = flt.epoch_model(c, blk, nv, blk.dtheta, blk.dvel, start=start, noise=noise_f, aid=ones,
                              outages=no_outage, layout=lay, vectorized=True)
        R_of = jax.vmap(lambda nz: flt._stack(c, mdl.latches, blk, start, nz, lay, mdl.e_gnss, mdl.a_odo)[2])
        Qd_of = jax.vmap(lambda nz: flt._transitions(mdl.lin, mdl.T, nz, ones.states, lay, blk.gnss_scale,
                                                     vectorized=True)[1])  # (., 2, n, n); Phi computed once
        extra = {}
        if total is not None:
            extra.update(Qd_t=Qd_of(total.noise)[0], R_t=R_of(total.noise)[0])
        if sources is not None:
            extra["R_s"] = R_of(sources.noise)
            if process:
                extra["Qd_s"] = Qd_of(jax.tree_util.tree_map(lambda v: v[jnp.array(process)], sources.noise))
        return Shared(blk, mdl.Phi, mdl.Qd, mdl.H, mdl.R, nv.lla[-1, 2], **extra)

    return jax.vmap(one)(ep, navs, prev)


class WindowOut(NamedTuple):
    """What :func:`window_run` gives for one placement (leading axis C, the configurations)."""

    hv_f: jnp.ndarray  # (C, nb, 2) the filter's horizontal and vertical variance at each stage-B prior
    hv_t: jnp.ndarray | None = None  # (C, nb, 2) the total truth's
    terms: jnp.ndarray | None = None  # (C, m, 2) each source's term at the outage end
    G: tuple | None = None  # (C, nb, 2, n, r) x 2 stages: d var_{H,V} / d K of each gain, gains held
    K: tuple | None = None  # (C, nb, n, r) x 2 stages: the filter's gains (the filter alone)


def window_run(shared: Shared, idx, t_out, aids, noise_f, h0var_f, total: Truth | None, win: Window,
               sources: Truth | None = None, process=(), remat=False, cotangents=False) -> WindowOut:
    """One placement (its epochs ``idx`` (nb,) into ``shared``, its outage from ``t_out``), every
    configuration of ``aids`` (leading axis C): the filter's variance before the stage-B update of
    every epoch and, with a ``total`` truth, the truth's (one recursion, the filter's gains); with
    ``sources`` each source's term at the outage end (the last epoch's stage-B prior) by the
    adjoint sweep of :func:`_adjoint_terms`, and with ``cotangents`` its ``G``; without ``total``
    the filter's gains ``K`` (the sensitivities' second part, :func:`split_jacobians`).  ``remat``:
    rematerialize each epoch in reverse mode.

    The model is discretized once for all configurations: F has no entries in the odometer and
    barometer states (navjax.error_model.system_matrix), so a configuration's masked Phi, Qd
    (navjax.filter._transitions) are the unmasked ones with those rows and columns masked (and
    Phi's diagonal 1 there; tests/test_budget.py checks it)."""
    start = inputs.Start(None, jnp.zeros(()), jnp.zeros(3), jnp.sqrt(h0var_f))  # P0 needs no navigation state
    outages = jnp.full((4, 2), jnp.inf).at[0].set(jnp.stack([t_out, t_out + win.length]))
    A, B = flt.STAGE_A.idx, flt.STAGE_B.idx
    baro = inputs.ROWS["baro"].start
    dh = shared.h_end[idx] - shared.h_end[idx[0]]  # the barometer's reading in the window: its K_zb column
    truth = total is not None

    def p0(aid, tr):
        return jax.vmap(lambda nz, hv: flt.initial_carry(start._replace(h0_sigma=jnp.sqrt(hv)), nz, aid).P)(
            tr.noise, tr.h0_var)

    def body(carry, x):
        e, dh_e = x
        sh = jax.tree_util.tree_map(lambda v: v[e], shared._replace(Qd_s=None, R_s=None))
        H_e = sh.H.at[baro, S.K_ZB].set(dh_e)

        def per_config(aid, P_f, P_t):
            act = aid.states
            mask = jnp.outer(act, act)
            H_all = H_e * act[None, :]
            rows = flt._rows_available(sh.ep, aid, outages)
            out, kept = None, []
            for j, ix in enumerate((A, B)):
                Phi = sh.Phi[j] * mask + jnp.diag(1.0 - act)  # expm of the masked F: 1 on the others
                P_f = _propagate(P_f, Phi, sh.Qd_f[j] * mask)
                if truth:
                    P_t = _propagate(P_t, Phi, sh.Qd_t[j] * mask)
                if j == 1:  # the stage-B prior, where navjax.mc reads the outage-end error
                    out = (_hv(P_f), _hv(P_t) if truth else None)
                _, H, R = kalman.mask_rows(jnp.zeros(ix.shape[0]), H_all[ix], sh.R_f[ix][:, ix], rows[ix])
                K = kalman.gain(P_f, H, R)
                P_f = _joseph(P_f, K, H, R)
                if not truth:
                    kept.append((K,))
                    continue
                a = rows[ix].astype(P_f.dtype)
                R_t = sh.R_t[ix][:, ix] * jnp.outer(a, a)
                X = None
                if cotangents:  # d P_t / d K's factor, K S_t - P_t H^T (0 at the optimal gain), of the true prior
                    PHt = P_t @ H.T
                    X = K @ (H @ PHt + R_t) - PHt
                P_t = _joseph(P_t, K, H, R_t)  # the filter's K, the true R
                kept.append((K, H, X))
            return (P_f, P_t), (out, kept)

        carry, (out, kept) = jax.vmap(per_config)(aids, *carry)
        return carry, (out, kept if (sources is not None or not truth) else None)

    step = jax.checkpoint(body) if remat else body
    carry0 = (jax.vmap(lambda aid: flt.initial_carry(start, noise_f, aid).P)(aids),
              jax.vmap(lambda aid: p0(aid, total)[0])(aids) if truth else None)
    _, (out, kept) = jax.lax.scan(step, carry0, (idx, dh))
    hv_f = jnp.swapaxes(out[0], 0, 1)
    if not truth:
        return WindowOut(hv_f, K=tuple(jnp.swapaxes(k[0], 0, 1) for k in kept))
    hv_t = jnp.swapaxes(out[1], 0, 1)
    if sources is None:
        return WindowOut(hv_f, hv_t)
    P0_s = jax.vmap(lambda aid: p0(aid, sources))(aids)  # (C, m, n, n)
    terms, G = jax.vmap(lambda act, P0, kp: _adjoint_terms(act, P0, shared, idx, kp, process, cotangents),
                        in_axes=(0, 0, 1))(aids.states, P0_s, kept)
    return WindowOut(hv_f, hv_t, terms, G)


def _adjoint_terms(act, P0_s, shared: Shared, idx, kept, process, cotangents=False):
    """Each source's term (m, 2) of the outage-end variance for one configuration, by one sweep
    backwards over the window's epochs (docs/budget.md, "The budget").

    The true error's covariance at the read-out (the last epoch's stage-B prior) is
    ``sum_s Psi_s N_s Psi_s^T + Psi_0 P0 Psi_0^T`` over the stages s, with ``N_s = (I - K H) Qd_s
    (I - K H)^T + K R_s K^T`` the noise a stage lets in and ``Psi_s`` the closed-loop transition from
    stage s to the read-out; every source's term is that sum with its own Qd, R, P0.  Only the
    position rows ``c`` are read, so the sweep carries ``lambda_s = c Psi_s`` (3 x n):
    ``lambda <- lambda (I - K H) Phi`` per stage, from ``lambda = c`` at the read-out, and each term
    takes ``diag(mu Qd mu^T) + diag(nu R nu^T)``, ``mu = lambda (I - K H)``, ``nu = lambda K``; then
    ``diag(lambda_0 P0 lambda_0^T)``.  3 x n rows instead of m full n x n recursions.

    With ``cotangents`` also ``G_s = d var / d K_s`` of each stage with the gains' effect on the
    filter held (the sensitivities' second part, :func:`split_jacobians`): with ``lambda`` the rows
    after the stage and D the read-out's weights (horizontal: N and E; vertical: D),
    ``G = 2 lambda^T D lambda (K S_t - P_t H^T)`` (the derivative of the Joseph form in K; 0 at the
    optimal gain); else None.

    ``idx`` (nb,): the window's epochs in ``shared`` (Phi unmasked, each source's Qd and R);
    ``kept``: (K, H, K S_t - P_t H^T or None) of stages A and B (H masked), leading axis nb; ``process``: the
    indices of the sources with process noise (the rows of ``shared.Qd_s``)."""
    n = act.shape[0]
    mask = jnp.outer(act, act)
    (K_a, H_a, X_a), (K_b, H_b, X_b) = kept
    # the read-out is the last epoch's stage-B prior: its stage B lets in Qd_b and no measurement
    K_b = K_b.at[-1].set(0.0)
    if cotangents:
        X_b = X_b.at[-1].set(0.0)
    proc = jnp.array(process, dtype=jnp.int32)
    A, B = flt.STAGE_A.idx, flt.STAGE_B.idx

    def hv(d):  # (m, 3) diagonals -> (m, 2) horizontal, vertical
        return jnp.stack([d[:, 0] + d[:, 1], d[:, 2]], axis=-1)

    def stage(lam, K, H, X, Phi_j, Qd_j, R_j):
        G = None
        if cotangents:
            lx = lam @ X  # (3, r)
            G = 2.0 * jnp.stack([lam[:2].T @ lx[:2], lam[2:].T @ lx[2:]])  # (2, n, r)
        nu = lam @ K
        mu = lam - nu @ H  # lambda (I - K H)
        d = jnp.einsum("ak,mkl,al->ma", nu, R_j, nu)
        if process:
            mq = mu * act[None, :]  # Qd of the configuration: masked to its states
            d = d.at[proc].add(jnp.einsum("ak,pkl,al->pa", mq, Qd_j, mq))
        Phi_m = Phi_j * mask + jnp.diag(1.0 - act)
        return mu @ Phi_m, hv(d), G

    def back(lam, x):
        e, ka, ha, xa, kb, hb, xb = x
        Phi_e, R_e = shared.Phi[e], shared.R_s[e]
        Qa, Qb = (shared.Qd_s[e, :, 0], shared.Qd_s[e, :, 1]) if process else (None, None)
        lam, tb, gb = stage(lam, kb, hb, xb, Phi_e[1], Qb, R_e[:, B][:, :, B])
        lam, ta, ga = stage(lam, ka, ha, xa, Phi_e[0], Qa, R_e[:, A][:, :, A])
        return lam, (ta + tb, (ga, gb))

    lam, (t, G) = jax.lax.scan(back, jnp.eye(3, n), (idx, K_a, H_a, X_a, K_b, H_b, X_b), reverse=True)
    return t.sum(axis=0) + hv(jnp.einsum("ak,mkl,al->ma", lam, P0_s, lam)), (G if cotangents else None)


@partial(jax.jit, static_argnames=("win", "process"))
def batch(vehicle, pl, aids, noise_f, h0var_f, total: Truth, sources: Truth, *, win: Window, process=()):
    """:func:`window_run` over the placements ``pl`` (:class:`Placements`, P; in batches of
    PLACEMENT_BATCH, which bounds the memory of the adjoint sweep's gains), each configuration of
    ``aids`` (C), on one :func:`shared_models` of their distinct epochs: (C, P, nb, 2) for the filter
    and the total truth, (C, P, m, 2) for the terms."""
    shared = shared_models(vehicle, pl.js, noise_f, total, win, sources, process)
    f = lambda x: window_run(shared, x[0], x[1], aids, noise_f, h0var_f, total, win, sources, process)[:3]  # noqa: E731
    hv_f, hv_t, terms = jax.lax.map(f, (pl.idx, pl.t_out), batch_size=PLACEMENT_BATCH)
    return tuple(jnp.swapaxes(x, 0, 1) for x in (hv_f, hv_t, terms))


PLACEMENT_BATCH = 25


def start_indices(starts_s, win: Window, vehicle) -> np.ndarray:
    """The IMU sample where each placement's window starts (outage starts in profile seconds)."""
    i0 = np.round((np.asarray(starts_s, dtype=np.float64) - win.pre) * win.imu_rate_hz).astype(np.int32)
    if np.any(i0 < 1) or np.any(i0 + win.epochs * win.K > vehicle.t.shape[0]):
        raise ValueError("an outage window does not fit inside the simulated profile")
    return i0


class Budget(NamedTuple):
    configs: tuple
    sources: tuple  # the sources with a nonzero true value, in SOURCES order
    predicted: np.ndarray  # (C, P, 2) the filter's variance at the outage end (horizontal, vertical)
    total: np.ndarray  # (C, P, 2) the true variance
    terms: np.ndarray  # (C, P, m, 2) each source's term
    curves_t: np.ndarray  # (C, P, L, 2) the true variance at each outage second 1..L
    curves_f: np.ndarray  # (C, P, L, 2) the filter's


def budget(vehicle, p_true, p_filter, starts_s, configs, win: Window, h0_var_filter=None, sources=None) -> Budget:
    """The error budget at the outage end for each configuration and placement (module docstring).

    ``h0_var_filter``: the filter's prior variance of b_h; default the true spread of one fix,
    ``sigma_gnss_v^2 + sigma_baro^2`` of the sensors (the start-up takes it from the data, as in
    navjax.mc), so that part of the filter's gains follows the sensors.  ``sources``: the
    sources to compute (default: those with a nonzero true value, in SOURCES order)."""
    _check_layout(p_filter)
    p_true, p_filter = _strong(p_true), _strong(p_filter)
    pt = true_params(p_true, p_filter)
    if sources is None:
        sources = tuple(s for s in SOURCES if float(pt[field(s)]) != 0.0)
    truth = source_truth(pt, tuple(sources))
    process = tuple(i for i, s in enumerate(sources) if s in PROCESS)
    noise_f = noisemap.noise_from_params(p_filter, S.BASE)
    aids = _aids(configs)
    h0f = h0_var(pt) if h0_var_filter is None else jnp.asarray(h0_var_filter, dtype=jnp.float64)
    hv_f, hv_t, terms = exportcache.call("budget_batch", batch,
                                         (vehicle, placements(starts_s, win, vehicle), aids, noise_f, h0f,
                                          total_truth(pt), truth), dict(win=win, process=process))
    return _budget(configs, sources, win, hv_f, hv_t, terms)


def _budget(configs, sources, win: Window, hv_f, hv_t, terms) -> Budget:
    """:class:`Budget` of the outputs of :func:`batch`."""
    hv_f, hv_t, terms = np.asarray(hv_f), np.asarray(hv_t), np.asarray(terms)
    out = slice(win.pre, win.epochs)  # epochs ending 1..L s into the outage
    return Budget(tuple(configs), tuple(sources), hv_f[:, :, -1], hv_t[:, :, -1], terms, hv_t[:, :, out],
                  hv_f[:, :, out])


def _strong(p):
    """Every value a float64 array (a weakly typed Python float would change the jit signature)."""
    return p.__class__({k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.values.items()})


def _aids(configs):
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *[inputs.aiding(c, S.BASE) for c in configs])


def _check_layout(p):
    if noisemap.layout_for(p) != S.BASE:
        raise ValueError("the budget covers the 19+1-state model: the parameters switch optional states on "
                         "(gnss.pos_corr_sigma_m, imu scale factors or the GNSS velocity outliers)")


# ------------------------------------------------------------------------------- sensitivities


class Placements(NamedTuple):
    """The outage placements as the programs take them (:func:`placements`)."""

    js: jnp.ndarray  # (U,) the first sample of each distinct epoch (navjax.budget.epoch_grid)
    idx: jnp.ndarray  # (P, nb) each window's epochs, indices into js
    t_out: jnp.ndarray  # (P,) each outage's start [s]


def placements(starts_s, win: Window, vehicle) -> Placements:
    """:class:`Placements` of the outages starting at ``starts_s`` (profile seconds)."""
    i0 = start_indices(starts_s, win, vehicle)
    js, idx = epoch_grid(i0, win)
    return Placements(jnp.asarray(js), jnp.asarray(idx), _outage_start(vehicle, jnp.asarray(i0), win))


@partial(jax.jit, static_argnames=("win", "keys", "retune"))
def outage_sigma(u, vehicle, pl: Placements, aid, p_true, p_filter, *, win: Window, keys, retune=True):
    """(2,) the true sigma_H, sigma_V at the outage end (RMS over the placements ``pl``) for one
    configuration, with each spec of ``keys`` scaled by ``exp(u_i)`` in the sensors and, with
    ``retune``, in the filter (module docstring)."""
    # the start's priors are the filter's (true_params): a prior key scales the true start, and with
    # retune the filter's prior too
    pt = true_params(scaled(p_true, keys, u), scaled(p_filter, keys, u))
    pf = scaled(p_filter, keys, u) if retune else p_filter
    noise_f = noisemap.noise_from_params(pf, S.BASE)
    aids = jax.tree_util.tree_map(lambda x: x[None], aid)
    total = total_truth(pt)
    shared = shared_models(vehicle, pl.js, noise_f, total, win)

    def run(idx, t_out):  # the total truth's (horizontal, vertical) variance at the outage end
        return window_run(shared, idx, t_out, aids, noise_f, h0_var(pt), total, win, remat=True).hv_t[0, -1]

    var = jnp.mean(jax.vmap(run)(pl.idx, pl.t_out), axis=0)
    return jnp.sqrt(var)


@partial(jax.jit, static_argnames=("win", "keys", "retune"))
def outage_sigma_jacobian(u, vehicle, pl: Placements, aid, p_true, p_filter, *, win: Window, keys, retune=True):
    """(2, len(keys)): d sigma_{H,V} / d ln(spec), reverse mode through the recursion."""
    return jax.jacrev(outage_sigma)(u, vehicle, pl, aid, p_true, p_filter, win=win, keys=keys, retune=retune)


@partial(jax.jit, static_argnames=("win", "keys", "retune", "process"))
def split_jacobians(vehicle, pl: Placements, aids, p_true, p_filter, *, win: Window, keys, retune=True, process=()):
    """``(J, (hv_f, hv_t, terms))``: J (C, 2, k) is :func:`outage_sigma_jacobian` of each
    configuration of ``aids``, and the rest is :func:`batch`'s budget of the sources ``keys``, which
    the first part needs anyway.  J comes in two parts (docs/budget.md, "Sensitivities"):

        d var / d u_k = 2 term_k + sum_s <G_s, d K_s / d u_k>,   d sigma / d u = (d var / d u) / (2 sigma)

    The first holds the gains: each key's term scales with its spec squared (``keys`` are budget
    sources; ``process``: the indices of those with process noise).  The second is the gains'
    effect, ``G_s = d var / d K_s`` from the adjoint sweep (:func:`_adjoint_terms`), through one
    reverse pass of the filter's recursion alone: the truth's recursion is not reversed."""
    pt = true_params(p_true, p_filter)
    noise_f = noisemap.noise_from_params(p_filter, S.BASE)
    total, truth = total_truth(pt), source_truth(pt, keys)
    shared = shared_models(vehicle, pl.js, noise_f, total, win, truth, process)
    f = lambda x: window_run(shared, x[0], x[1], aids, noise_f, h0_var(pt), total, win, truth, process,  # noqa: E731
                             cotangents=True)
    o = jax.lax.map(f, (pl.idx, pl.t_out), batch_size=PLACEMENT_BATCH)  # leaves (P, C, ...)
    var = jnp.mean(o.hv_t[:, :, -1], axis=0)  # (C, 2)
    held = 2.0 * jnp.swapaxes(jnp.mean(o.terms, axis=0), 1, 2)  # (C, 2, k)
    G = jax.tree_util.tree_map(lambda g: jnp.swapaxes(g, 0, 1), o.G)  # (C, P, nb, 2, n, r)

    def gains_part(u, aid, G_c):  # (2,): mean over the placements of sum_s <G_s, K_s(u)>
        pf = scaled(p_filter, keys, u) if retune else p_filter
        h0f = h0_var(true_params(scaled(p_true, keys, u), scaled(p_filter, keys, u)))  # the b_h prior follows
        nf = noisemap.noise_from_params(pf, S.BASE)
        sh = shared_models(vehicle, pl.js, nf, None, win)
        one_aid = jax.tree_util.tree_map(lambda x: x[None], aid)

        def one(x):
            idx, t_out, Ga, Gb = x
            Ka, Kb = window_run(sh, idx, t_out, one_aid, nf, h0f, None, win, remat=True).K
            return jnp.einsum("ewnr,enr->w", Ga, Ka[0]) + jnp.einsum("ewnr,enr->w", Gb, Kb[0])

        return jnp.mean(jax.lax.map(one, (pl.idx, pl.t_out) + tuple(G_c), batch_size=PLACEMENT_BATCH), axis=0)

    u0 = jnp.zeros(len(keys))
    gains = jax.vmap(lambda aid, G_c: jax.jacrev(gains_part)(u0, aid, G_c))(aids, G)
    J = (held + gains) / (2.0 * jnp.sqrt(var))[..., None]
    # and the budget itself (what :func:`batch` gives with sources = keys), computed on the way
    return J, tuple(jnp.swapaxes(x, 0, 1) for x in (o.hv_f, o.hv_t, o.terms))


def sensitivities(vehicle, p_true, p_filter, starts_s, configs, win: Window, keys=None, retune=True):
    """``(keys, {config: jacobian (2, k)})``: d sigma_{H,V} / d ln(spec) for the specs ``keys``
    (budget sources; default: every source with a nonzero true value), by :func:`split_jacobians`."""
    return budget_and_sensitivities(vehicle, p_true, p_filter, starts_s, configs, win, keys, retune)[1]


def budget_and_sensitivities(vehicle, p_true, p_filter, starts_s, configs, win: Window, keys=None, retune=True):
    """``(Budget, (keys, {config: jacobian (2, k)}))`` in one program: :func:`sensitivities` and
    the :func:`budget` of the sources ``keys`` (default: every source with a nonzero true value, so
    the budget is :func:`budget`'s default), which the sensitivities' recursion computes anyway."""
    _check_layout(p_filter)
    p_true, p_filter = _strong(p_true), _strong(p_filter)
    pt = true_params(p_true, p_filter)
    keys = tuple(s for s in SOURCES if float(pt[field(s)]) != 0.0) if keys is None else tuple(keys)
    if not set(keys) <= set(SOURCES):
        raise ValueError(f"sensitivities are of budget sources (navjax.budget.SOURCES), not {sorted(set(keys) - set(SOURCES))}")
    process = tuple(i for i, k in enumerate(keys) if k in PROCESS)
    J, hv = exportcache.call("budget_sensitivities", split_jacobians,
                             (vehicle, placements(starts_s, win, vehicle), _aids(configs), p_true, p_filter),
                             dict(win=win, keys=keys, retune=retune, process=process))
    return (_budget(configs, keys, win, *hv),
            (keys, {name: np.asarray(J[j]) for j, name in enumerate(configs)}))


def summary(b: Budget) -> dict:
    """Per configuration: the RMS sigmas over the placements and each source's mean variance."""
    out = {}
    for j, name in enumerate(b.configs):
        tot = b.total[j].mean(axis=0)
        pred = b.predicted[j].mean(axis=0)
        terms = b.terms[j].mean(axis=0)  # (m, 2)
        out[name] = {
            "horizontal_sigma_m": float(np.sqrt(tot[0])),
            "vertical_sigma_m": float(np.sqrt(tot[1])),
            "predicted_horizontal_sigma_m": float(np.sqrt(pred[0])),
            "predicted_vertical_sigma_m": float(np.sqrt(pred[1])),
            "terms": {s: {"horizontal_variance_m2": float(terms[i, 0]), "vertical_variance_m2": float(terms[i, 1]),
                          "horizontal_share": float(terms[i, 0] / tot[0]) if tot[0] > 0 else 0.0,
                          "vertical_share": float(terms[i, 1] / tot[1]) if tot[1] > 0 else 0.0}
                      for i, s in enumerate(b.sources)},
            "terms_sum_relative_error": [float(abs(terms[:, a].sum() - tot[a]) / tot[a]) for a in (0, 1)],
        }
    return out
