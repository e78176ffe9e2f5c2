"""vmap Monte Carlo of GNSS outages: seeds x placements x configurations under one jit.

A run is a window of a simulated drive: ``pre`` seconds of GNSS-aided filtering, then an outage
of ``length`` seconds, then ``post`` seconds.  The vehicle trajectory of the profile is computed
once; every run draws its own sensor errors (a fresh key) on its window, and starts from the true
state perturbed by a draw from the filter's own initial covariance (so the start is consistent
with P0).  All configurations see the same sensor data (paired comparison).  Placements and
lengths are data: windows start at whole seconds and the outage is an array, so one compiled
program serves every placement.

Metrics per run and configuration (seed Table 4): horizontal and height error at the outage end
(filter before the re-acquisition update, minus truth), the maximum horizontal error inside the
outage, the distance travelled, and the filter's predicted sigma at the end; plus the error and
sigma curves through the outage.  The batch is processed in chunks (bounded memory) and each
chunk is sharded across all JAX devices along the run axis.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from navjax import earth, exportcache
from navjax import filter as flt
from navjax import inputs, linalg, noisemap
from navjax import states as S
from navjax.ins import NavState
from navjax.rotations import quat_conj, quat_from_euler, quat_from_rotvec, quat_mul, rotvec_from_quat
from navjax import barometer as baro
from navjax.sim import sensors

GNSS_STRIDE = 50  # samples per second at 50 Hz: epochs are 1 s
CHUNK_PER_DEVICE = 32  # runs per device in a chunk, by default: on the 2-core VM with 2 devices
#                        16/32/64 per device ran 5700-6700/6000-6500/4800-5200 runs per minute
#                        (session 21; benchmarks/mc_devices.py)


def chunk_size(chunk=None, devices=None) -> int:
    """The runs of a chunk that :func:`run_study` uses: ``chunk`` rounded down to a multiple of the
    device count (at least one run per device); None: :data:`CHUNK_PER_DEVICE` on each device."""
    n_dev = len(devices or jax.devices())
    return CHUNK_PER_DEVICE * n_dev if chunk is None else max(n_dev, (chunk // n_dev) * n_dev)


class Window(NamedTuple):
    """Static geometry of a Monte Carlo run (seconds; whole numbers)."""

    pre: int  # GNSS-aided seconds before the outage
    length: int  # longest outage studied
    post: int = 2  # seconds after the longest outage
    imu_rate_hz: float = 50.0

    @property
    def seconds(self):
        return self.pre + self.length + self.post

    @property
    def samples(self):
        return int(round(self.seconds * self.imu_rate_hz))

    @property
    def K(self):
        return int(round(self.imu_rate_hz))


class RunMetrics(NamedTuple):
    """Per run and configuration; curves over the outage seconds 1..length_max."""

    horizontal_error_m: jnp.ndarray  # ()
    vertical_error_m: jnp.ndarray  # ()
    max_horizontal_error_m: jnp.ndarray  # ()
    distance_m: jnp.ndarray  # ()
    predicted_horizontal_sigma_m: jnp.ndarray  # ()
    predicted_vertical_sigma_m: jnp.ndarray  # ()
    h_error_curve: jnp.ndarray  # (L,) horizontal error at each outage second (nan after the end)
    v_error_curve: jnp.ndarray  # (L,)
    h_sigma_curve: jnp.ndarray  # (L,)
    v_sigma_curve: jnp.ndarray  # (L,)
    nees_pos: jnp.ndarray  # () NEES of the position error at the outage end (3 dof)
    nees_aided: jnp.ndarray  # (3,) NEES of position, velocity, attitude (3 dof each) at the last
    #                          GNSS-aided epoch before the outage (after its update)
    nis_aided: jnp.ndarray  # (4,) NIS of each sensor at that epoch (0 where absent)
    nis_dof: jnp.ndarray  # (4,)
    faults: jnp.ndarray  # () epochs with a numerical fault


def _slice_traj(traj, i0, n):
    """The window [i0, i0+n) of a trajectory (dynamic start), with the start state at i0-1."""
    sl = lambda x: jax.lax.dynamic_slice_in_dim(x, i0, n, axis=0)  # noqa: E731
    prev = lambda x: jax.lax.dynamic_index_in_dim(x, i0 - 1, axis=0, keepdims=False)  # noqa: E731
    return traj._replace(
        t=sl(traj.t), lla=sl(traj.lla), v_n=sl(traj.v_n), q_nb=sl(traj.q_nb), rpy=sl(traj.rpy),
        dtheta=sl(traj.dtheta), dvel=sl(traj.dvel), speed=sl(traj.speed), dist=sl(traj.dist) - prev(traj.dist),
        w_nb_b=sl(traj.w_nb_b), lla0=prev(traj.lla), v0=prev(traj.v_n), q0=prev(traj.q_nb), rpy0=prev(traj.rpy),
    )


def _perturbed_start(key, lla, v, q, P0_diag):
    """True state plus a draw from N(0, P0) in the error-state coordinates of navjax.states."""
    e = jax.random.normal(key, (S.NAV.stop,)) * jnp.sqrt(P0_diag[S.NAV])
    lla_ins = lla + earth.ned_to_dlla(e[0:3], lla)  # dr = INS - truth
    v_ins = v + e[3:6]
    q_ins = quat_mul(quat_from_rotvec(-e[6:9]), q)  # C_ins = (I - [phi x]) C_true
    return NavState(lla_ins, v_ins, q_ins / jnp.linalg.norm(q_ins))


def simulate_window(vehicle, p, key, i0, win: Window, lever_arm):
    """Sensor data of one run: the drive's random constants, IMU, GNSS, odometer, barometer."""
    n = win.samples
    k_c, k_i, k_g, k_o, k_b = jax.random.split(key, 5)
    c = sensors.draw_constants(k_c, p)
    traj = _slice_traj(vehicle, i0, n)
    dt = 1.0 / win.imu_rate_hz
    traj = sensors.true_motion(traj, p, c, key, dt)  # mounted and slipping, as navjax.sim
    imu = sensors.imu_measurements(k_i, traj.t, traj.dtheta, traj.dvel, p, c, dt)
    g = sensors.gnss_measurements(k_g, traj, p, stride=win.K, dt=1.0, lever_arm=lever_arm)
    o = sensors.odometer_measurements(k_o, traj, p, c, stride=win.K, dt=1.0)
    b = sensors.barometer_measurements(k_b, traj, p, c, stride=win.K, dt=1.0)
    return traj, imu, g, o, b


def window_epochs(traj, imu, g, o, b, win: Window, h0_epochs: int):
    """Filter epochs of a simulated window (regular grid: GNSS and barometer at each epoch end,
    the odometer's mean speed at mid-epoch) and the barometer reference height."""
    K, nb = win.K, win.seconds
    sh = lambda x: x.reshape((nb, K) + x.shape[1:])  # noqa: E731
    full = lambda v: jnp.full(nb, v, dtype=jnp.int32)  # noqa: E731
    dh = baro.relative_height(b.pressure, b.pressure[0], b.temperature[0])
    # seed: the initial height is the mean GNSS height; referred to the barometer's zero
    d = g.lla[:h0_epochs, 2] - dh[:h0_epochs]
    h0 = jnp.mean(d)
    h0_sigma = jnp.std(d, ddof=1)  # per fix: the filter sees the same fixes again (no double count)
    ones = jnp.ones((nb, 3))
    ep = inputs.Epochs(
        dtheta=sh(imu.dtheta), dvel=sh(imu.dvel), dt=jnp.full((nb, K), 1.0 / win.imu_rate_hz),
        t_end=sh(traj.t)[:, -1], gnss_idx=full(K - 1), gnss_t=g.t, gnss_age=jnp.zeros(nb), gnss_lla=g.lla,
        gnss_scale=ones, gnss_vel_ok=jnp.ones(nb, dtype=bool), gnss_vel=g.vel, gnss_vel_scale=ones,
        odo_idx=full(K // 2 - 1), odo_speed=o.speed, baro_idx=full(K - 1), baro_dh=dh,
    )
    return ep, h0, h0_sigma


def _metrics(out: inputs.EpochOut, traj, win: Window, t_out, length):
    """Seed Table-4 metrics of one filter run, outage [t_out, t_out + length)."""
    K = win.K
    truth_lla = traj.lla[K - 1 :: K]  # at each epoch end
    e = jax.vmap(earth.dlla_to_ned)(out.lla_prior - truth_lla, truth_lla)
    h = jnp.hypot(e[:, 0], e[:, 1])
    sh = jnp.hypot(out.sigma_pos_prior[:, 0], out.sigma_pos_prior[:, 1])
    k_end = win.pre + length - 1  # epoch whose end is the outage end
    L = win.length
    idx = win.pre + jnp.arange(L)  # epochs ending 1..L s into the outage
    inside = jnp.arange(1, L + 1) <= length
    nan = jnp.nan
    dist = traj.dist[(win.pre + length) * K - 1] - traj.dist[win.pre * K - 1]
    e_end = e[k_end]
    k_a = win.pre - 2  # last epoch with a GNSS update (the fix ending epoch pre-1 is in the outage)
    truth_v = traj.v_n[K - 1 :: K]
    truth_q = traj.q_nb[K - 1 :: K]
    q_ins = quat_from_euler(out.rpy[k_a])
    phi = rotvec_from_quat(quat_mul(truth_q[k_a], quat_conj(q_ins)))  # C_true C_ins^T = exp([phi x])
    e_post = earth.dlla_to_ned(out.lla[k_a] - truth_lla[k_a], truth_lla[k_a])
    errs = (e_post, out.v_n[k_a] - truth_v[k_a], phi)
    Pn = out.P_nav[k_a]
    nees_aided = jnp.stack([nees(x, Pn[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]) for i, x in enumerate(errs)])
    return RunMetrics(
        horizontal_error_m=h[k_end],
        vertical_error_m=jnp.abs(e[k_end, 2]),
        max_horizontal_error_m=jnp.max(jnp.where(inside, h[idx], -jnp.inf)),
        distance_m=dist,
        predicted_horizontal_sigma_m=sh[k_end],
        predicted_vertical_sigma_m=out.sigma_pos_prior[k_end, 2],
        h_error_curve=jnp.where(inside, h[idx], nan),
        v_error_curve=jnp.where(inside, jnp.abs(e[idx, 2]), nan),
        h_sigma_curve=jnp.where(inside, sh[idx], nan),
        v_sigma_curve=jnp.where(inside, out.sigma_pos_prior[idx, 2], nan),
        nees_pos=nees(e_end, out.P_pos_prior[k_end]),
        nees_aided=nees_aided,
        nis_aided=out.nis[k_a],
        nis_dof=out.nis_dof[k_a],
        faults=jnp.sum(out.fault != 0),
    )


def nees(x, P):
    """x^T P^-1 x through a Cholesky factor."""
    w = linalg.solve_lower(linalg.cholesky(P), x)
    return w @ w


RUNS = "runs"  # the vmap axis of a chunk's runs


def one_run(vehicle, p, noise, aids, gate, key, i0, length, win: Window, lever_arm):
    """All configurations on one simulated window; metrics stacked over configurations (under
    :func:`run_chunk`'s vmap over the runs, axis RUNS)."""
    k_sim, k_start = jax.random.split(key)
    traj, imu, g, o, b = simulate_window(vehicle, p, k_sim, i0, win, lever_arm)
    ep, h0, h0_sigma = window_epochs(traj, imu, g, o, b, win, h0_epochs=win.pre - 1)
    nav0 = _perturbed_start(k_start, traj.lla0, traj.v0, traj.q0, noise.P0_diag)
    start = inputs.Start(nav0, h0, jnp.asarray(lever_arm, dtype=jnp.float64), h0_sigma)
    t_out = traj.t[0] - 1.0 / win.imu_rate_hz + win.pre
    outages = jnp.full((4, 2), jnp.inf).at[0].set(jnp.stack([t_out, t_out + length]))
    # one value for the whole chunk (a sum over the runs' vmap axis): the filter skips the IMU
    # faults' handling in every lane when no lane has a flagged sample (navjax.filter.run)
    imu_faults = jax.lax.psum(flt.any_imu_flag(ep, noise).astype(jnp.int32), RUNS) > 0

    def per_config(aid):  # the seed: batched over the runs and the configurations (navjax.filter.seeded)
        res = flt.run(ep, start, noise, aid, outages, gate, checkpoint=False, likelihood_terms=False, vectorized=True,
                      imu_faults=imu_faults, carry_seed=0.0 * (jnp.sum(nav0.lla) + jnp.sum(aid.states)))
        return _metrics(res.epochs, traj, win, t_out, length)

    return jax.vmap(per_config)(aids)


@partial(jax.jit, static_argnames=("win", "lever_arm"))
def run_chunk(vehicle, p, noise, aids, gate, keys, i0s, lengths, *, win: Window, lever_arm=(0.0, 0.0, 0.0)):
    """A chunk of runs (leading axis B of keys, i0s, lengths) -> RunMetrics (B, C, ...)."""
    f = lambda k, i, L: one_run(vehicle, p, noise, aids, gate, k, i, L, win, lever_arm)  # noqa: E731
    return jax.vmap(f, axis_name=RUNS)(keys, i0s, lengths)


def stack_aiding(names, layout=flt.S.BASE):
    """Aiding flags of several configurations with a leading axis (for vmap)."""
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *[inputs.aiding(n, layout) for n in names])


def shard_batch(x, mesh: Mesh):
    """Place a batch (leading axis) across the mesh's devices."""
    spec = PartitionSpec("runs", *([None] * (x.ndim - 1)))
    return jax.device_put(x, NamedSharding(mesh, spec))


def _host(x) -> np.ndarray:
    """A batch as a NumPy array on this host; sharded over several processes (navjax.distributed),
    every process gets all of it."""
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


class WindowOutsideProfile(ValueError):
    """An outage window that does not fit inside the simulated profile."""


class Study(NamedTuple):
    metrics: RunMetrics  # numpy, (runs, configs, ...)
    configs: tuple
    lengths: np.ndarray  # (runs,) outage length of each run
    starts_s: np.ndarray  # (runs,) outage start, profile time


def run_study(vehicle, p_true, p_filter, keys, outage_starts_s, lengths, configs, win: Window, *,
              gate, chunk: int | None = None, progress=None, devices=None) -> Study:
    """Run ``len(keys)`` Monte Carlo runs in chunks, sharded over ``devices`` (default: all).

    Args:
      vehicle: the profile's ideal trajectory (navjax.sim.trajectory.ideal_imu), long enough.
      p_true: the simulator's parameters; p_filter: the filter's (fixed) parameters.
      keys: (R, 2) PRNG keys, one per run; outage_starts_s: (R,) outage start times (profile time,
        whole seconds, >= win.pre); lengths: (R,) outage lengths (<= win.length).
    """
    devices = devices or jax.devices()
    n_dev = len(devices)
    chunk = chunk_size(chunk, devices)
    mesh = Mesh(np.array(devices), ("runs",))
    layout = noisemap.layout_for(p_filter)
    noise = noisemap.noise_from_params(p_filter, layout)
    aids = stack_aiding(configs, layout)
    R = len(keys)
    rate = win.imu_rate_hz
    starts = np.asarray(outage_starts_s, dtype=np.float64)
    i0 = np.round((starts - win.pre) * rate).astype(np.int32)
    if np.any(i0 < 1) or np.any(i0 + win.samples > vehicle.t.shape[0]):
        raise WindowOutsideProfile("an outage window does not fit inside the simulated profile")
    lens = np.asarray(lengths, dtype=np.int32)
    if n_dev > 1:  # the profile as host values, free to go to every device of the mesh (it may come
        #            committed to one device, as the export cache's output does)
        vehicle = jax.tree_util.tree_map(np.asarray, vehicle)
    outs = []
    for a in range(0, R, chunk):
        b = min(R, a + chunk)
        pad = chunk - (b - a)
        sel = np.concatenate([np.arange(a, b), np.full(pad, b - 1)])
        args = [shard_batch(np.asarray(x)[sel], mesh) for x in (keys, i0, lens)]
        # the traced program from disk when the command line keeps them (navjax.exportcache)
        m = exportcache.call("mc_run_chunk", run_chunk, (vehicle, p_true, noise, aids, gate, *args), dict(win=win),
                             namedtuples=(RunMetrics,))
        m = jax.tree_util.tree_map(lambda x: _host(x)[: b - a], m)
        outs.append(m)
        if progress:
            progress(b - a)
    metrics = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *outs)
    return Study(metrics, tuple(configs), lens, starts)


def summarize(study: Study, length=None) -> dict:
    """``configs.<name>.{horizontal,vertical}_error_m.{mean,rms,p50,p95}`` and the predicted sigma."""
    sel = np.ones(len(study.lengths), bool) if length is None else study.lengths == length
    out = {}
    for j, name in enumerate(study.configs):
        m = jax.tree_util.tree_map(lambda x: x[sel, j], study.metrics)

        def stats(x):
            return {"mean": float(np.mean(x)), "rms": float(np.sqrt(np.mean(x**2))),
                    "p50": float(np.median(x)), "p95": float(np.percentile(x, 95))}

        out[name] = {
            "horizontal_error_m": stats(m.horizontal_error_m),
            "vertical_error_m": stats(m.vertical_error_m),
            "max_horizontal_error_m": stats(m.max_horizontal_error_m),
            "error_percent_of_distance": stats(100 * m.horizontal_error_m / np.maximum(m.distance_m, 1e-9)),
            "predicted_horizontal_sigma_m": float(np.sqrt(np.mean(m.predicted_horizontal_sigma_m**2))),
            "predicted_vertical_sigma_m": float(np.sqrt(np.mean(m.predicted_vertical_sigma_m**2))),
            "distance_m": float(np.mean(m.distance_m)),
            "nees_pos_mean": float(np.mean(m.nees_pos)),
            "runs": int(sel.sum()),
            "faults": int(np.sum(m.faults)),
        }
    return out


CONSISTENCY_TOLERANCE = 0.15


def consistency(summary: dict, study=None, length=None) -> dict:
    """Predicted sigma / Monte Carlo RMS per configuration, horizontal and vertical.

    ``interval_if_consistent`` is where the ratio falls with 95 % probability for a consistent
    filter: the sum of squared end errors over the runs is then a sum of sigma_i^2 chi-square(k)
    terms (k = 2 horizontal, 1 vertical), taken as chi-square with the Satterthwaite degrees of
    freedom ``k (sum sigma_i^2)^2 / sum sigma_i^4`` (``k x runs`` when every run has the same sigma).
    With few runs a ratio outside the +-15 % tolerance can still be chance; a ratio inside the
    tolerance but outside the interval is a real (if small) mismatch.
    """
    out = {}
    for j, (name, s) in enumerate(summary.items()):
        row = {}
        for axis, dof, key_e, key_s in (("horizontal", 2, "horizontal_error_m", "predicted_horizontal_sigma_m"),
                                         ("vertical", 1, "vertical_error_m", "predicted_vertical_sigma_m")):
            rms = s[key_e]["rms"]
            ratio = s[key_s] / rms if rms > 0 else float("inf")
            k = dof * s["runs"]
            if study is not None:
                sel = study.lengths == length
                var = np.asarray(getattr(study.metrics, key_s))[sel, study.configs.index(name)] ** 2
                k = dof * float(np.sum(var)) ** 2 / max(float(np.sum(var**2)), 1e-300)
            row[axis] = {
                "predicted_sigma_m": s[key_s],
                "mc_rms_m": rms,
                "ratio": ratio,
                "pass": bool(abs(ratio - 1.0) <= CONSISTENCY_TOLERANCE),
                "interval_if_consistent": list(_ratio_interval(k)),
                "effective_dof": k,
            }
        row["pass"] = row["horizontal"]["pass"] and row["vertical"]["pass"]
        out[name] = row
    return {"tolerance": CONSISTENCY_TOLERANCE, "definition": "ratio = predicted sigma (RMS over runs) / "
            "Monte Carlo RMS error at the outage end; pass: |ratio - 1| <= tolerance",
            "all_pass": all(r["pass"] for r in out.values()), "configs": out}


_INTERVALS = {}


def _ratio_interval(k: float):
    """95 % interval of sqrt(k / X), X ~ chi-square(k) (k rounded to 0.01 for the cache)."""
    k = max(round(float(k), 2), 0.01)
    if k not in _INTERVALS:
        from navjax.runner import chi2_quantile

        lo, hi = chi2_quantile(0.025, k), chi2_quantile(0.975, k)
        _INTERVALS[k] = (math.sqrt(k / hi), math.sqrt(k / lo))
    return _INTERVALS[k]


def fault_report(study) -> dict:
    """Faulted epochs over the study, and where the first faulted run is (report keys)."""
    f = np.asarray(study.metrics.faults)  # (windows, configs)
    runs = np.argwhere(f != 0)
    first = None
    if runs.size:
        i, j = (int(x) for x in runs[0])
        first = {"window": i, "config": study.configs[j], "length_s": int(study.lengths[i]),
                 "start_s": float(study.starts_s[i]), "epochs": int(f[i, j])}
    return {"faulted_runs": int(runs.shape[0]), "first_faulted_run": first}


def _f(x, nd=2):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def markdown_table(summary: dict, *, title: str | None = None) -> str:
    """A seed-Table-4-style table: one row per configuration (``summary``: navjax.mc.summarize).

    Columns: horizontal error at the outage end (mean, RMS, p50, p95), height error (the same),
    the maximum horizontal error inside the outage (mean over runs), the end error as % of the
    distance travelled (mean), and the filter's predicted sigma at the end (RMS over runs).
    """
    head = ["configuration", "runs", "H mean [m]", "H RMS [m]", "H p50 [m]", "H p95 [m]",
            "V mean [m]", "V RMS [m]", "V p50 [m]", "V p95 [m]", "max H in outage, mean [m]",
            "H error [% of distance]", "predicted σ_H [m]", "predicted σ_V [m]"]
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|")
    for name, s in summary.items():
        h, v = s["horizontal_error_m"], s["vertical_error_m"]
        row = [name, str(s["runs"]), *(_f(h[k]) for k in ("mean", "rms", "p50", "p95")),
               *(_f(v[k]) for k in ("mean", "rms", "p50", "p95")), _f(s["max_horizontal_error_m"]["mean"]),
               _f(s["error_percent_of_distance"]["mean"]), _f(s["predicted_horizontal_sigma_m"]),
               _f(s["predicted_vertical_sigma_m"])]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
