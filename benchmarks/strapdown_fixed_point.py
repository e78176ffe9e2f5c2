"""A study for issue 18, item 4: the epoch's strapdown with all its samples at once, against the
filter's sequential scan (one ``navjax.ins.mech_step`` per sample).

On one lane (``navjax run``, a fit's gradient) the filter's time is mostly XLA's cost per
operation: the strapdown's inner scan runs about 45 small kernels per IMU sample, 50 samples an
epoch, against about 375 for all the rest of the epoch.  The strapdown couples the samples only
weakly through the Earth terms (gravity, Earth and transport rate, Coriolis): given the
trajectory, each sample's velocity and position increment is explicit, and the attitude is
``q_k = Z_k ... Z_1 q_0 B_1 ... B_k`` (the navigation-frame rotations Z on the left, the body
rotations B on the right, which commute as operators).  So a fixed point over the epoch:

    B_1..k        prefix products of the body rotations (IMU data only; jax.lax.associative_scan)
    first guess   no Earth rotation, the start's gravity: v, lla by cumulative sums
    each pass     q_{k-1} from Z_1..k-1 and B_1..k-1; every sample's v_k from its start (the last
                  pass's lla_{k-1}, v_{k-1}) by navjax.ins.velocity_update, all at once; v by a
                  cumulative sum; then lla_k and zeta_k by navjax.ins.position_update with this
                  pass's velocities; Z_1..k by prefix products

The passes contract by about 1e-4 (the Coriolis and gravity couplings over one second), so a few
of them give the scan's answer to rounding.  Same formulas as the scan (the functions of
navjax.ins); not used by the filter.

    python benchmarks/strapdown_fixed_point.py DRIVE --check [--epochs 80]
    python benchmarks/strapdown_fixed_point.py DRIVE --ab --passes 2,3 --rounds 5 [--stub] [--report R]
    python benchmarks/strapdown_fixed_point.py DRIVE --grad --passes 3     # one variant per process
    python benchmarks/strapdown_fixed_point.py DRIVE --count --passes 2

``--check``: the largest difference from the scan, per pass count, over ``--epochs`` epochs of
the drive spread over it (each started from the filter's state at the end of the epoch before).
``--ab``: ``navjax.runner.run``'s program (``full``, the paper parameters) with the scan and
with the fixed point swapped in for ``navjax.filter._strapdown`` while it is traced, alternated
in one process: each variant's trace and compile and its steady-state s/h, and the trajectory's largest difference
from the scan's; ``--stub`` adds the filter with no strapdown at all (wrong answers), which
bounds what any strapdown could save.  ``--grad``: tuning's loss and gradient (the bench's ``grad``
section) with the scan (``--passes 0``) or the fixed point, first call and s/h.  ``--count``:
the size of the filter's program each way, from XLA's optimized module (fusions, instructions,
the kernels of each loop's body).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path


def mechanize_epoch(m, dtheta, dvel, dt, ref, passes: int, z: str = "prefix"):
    """``(Mech at the epoch end, NavState at every sample)``: what the filter's inner scan of
    ``navjax.ins.mech_step`` gives for the epoch's compensated increments (K, 3) and intervals (K,)
    (a sample with dt = 0 changes nothing), by ``passes`` passes of the fixed point (module
    docstring).  ``z="sum"``: Z_1..k as the rotation of the summed zeta (the commutators of
    these 1e-6-rad rotations left out) instead of their prefix products."""
    import jax
    import jax.numpy as jnp

    from navjax import earth, ins
    from navjax.rotations import dcm_from_quat, quat_from_rotvec_series, quat_mul

    K = dt.shape[0]
    ok = dt > 0
    dtheta = jnp.where(ok[:, None], dtheta, 0.0)
    dvel = jnp.where(ok[:, None], dvel, 0.0)
    # each sample's previous increments: those of the last real sample before it (or the carry's)
    last = jax.lax.cummax(jnp.where(ok, jnp.arange(K), -1))
    before = jnp.concatenate([jnp.array([-1]), last[:-1]]) + 1
    dth_all, dv_all = jnp.concatenate([m.dtheta_prev[None], dtheta]), jnp.concatenate([m.dvel_prev[None], dvel])
    dth_p, dv_p = dth_all[before], dv_all[before]

    one = jnp.array([1.0, 0.0, 0.0, 0.0])
    qmul = jax.vmap(quat_mul)
    nav = m.nav

    def shift(x0, x):  # the value at each sample's start
        return jnp.concatenate([x0[None], x[:-1]])

    B = jax.lax.associative_scan(qmul, jax.vmap(quat_from_rotvec_series)(jax.vmap(ins.body_rotation)(dtheta, dth_p)))
    B_prev = shift(one, B)

    def attitude(Z, Bs):
        return jax.vmap(lambda z, b: quat_mul(quat_mul(z, nav.q_nb), b))(Z, Bs)

    # the first guess: no Earth rotation, the start's gravity
    dv_b = jax.vmap(ins.body_velocity_increment)(dtheta, dvel, dth_p, dv_p)
    u = jnp.einsum("kab,kb->ka", jax.vmap(dcm_from_quat)(attitude(jnp.broadcast_to(one, (K, 4)), B_prev)), dv_b)
    e0 = earth.local(nav.lla, ref)
    v = nav.v_n + jnp.cumsum(u + earth.gravity_n_at(e0) * dt[:, None], axis=0)
    v_mid = 0.5 * (shift(nav.v_n, v) + v)
    lla = nav.lla + jnp.cumsum(jax.vmap(earth.lla_rate_at, in_axes=(None, 0))(e0, v_mid) * dt[:, None], axis=0)
    Z = jnp.broadcast_to(one, (K, 4))

    vel = jax.vmap(ins.velocity_update, in_axes=(0, 0, 0, None))
    pos = jax.vmap(ins.position_update, in_axes=(0, 0, 0, 0, None))
    for _ in range(passes):
        lla_p, v_p = shift(nav.lla, lla), shift(nav.v_n, v)
        q_p = attitude(shift(one, Z), B_prev)
        v_new = vel(ins.NavState(lla_p, v_p, q_p), dv_b, dt, ref)
        v = nav.v_n + jnp.cumsum(v_new - v_p, axis=0)
        lla_new, zeta = pos(lla_p, shift(nav.v_n, v), v, dt, ref)
        lla = nav.lla + jnp.cumsum(lla_new - lla_p, axis=0)
        if z == "sum":
            Z = jax.vmap(quat_from_rotvec_series)(-jnp.cumsum(zeta, axis=0))
        else:
            Z = jax.lax.associative_scan(jax.vmap(lambda a, b: quat_mul(b, a)),
                                         jax.vmap(quat_from_rotvec_series)(-zeta))
    q = attitude(Z, B)
    q = q / jnp.linalg.norm(q, axis=1, keepdims=True)
    k = last[-1]
    end = ins.Mech(ins.NavState(lla[-1], v[-1], q[-1]), jnp.where(k >= 0, dth_all[k + 1], m.dtheta_prev),
                   jnp.where(k >= 0, dv_all[k + 1], m.dvel_prev))
    return end, ins.NavState(lla, v, q)


def _fixed_point_strapdown(passes, z="prefix"):
    """A stand-in for navjax.filter._strapdown: :func:`mechanize_epoch` about the given latitude
    (the epoch's start where the filter passes none)."""
    from navjax import earth

    def strapdown(m, dtheta, dvel, dt, ref=None, jacobians=True):
        ref = earth.lat_ref(m.nav.lla[0]) if ref is None else ref
        return mechanize_epoch(m, dtheta, dvel, dt, ref, passes, z)

    return strapdown


STUB = -1  # the pass count that stands for navjax.bench.suite.no_strapdown (--stub)


@contextlib.contextmanager
def swapped(passes, z="prefix"):
    """navjax.filter._strapdown (the epoch's inner scan) replaced by the fixed point (``passes`` >
    0) or the stub (``passes`` = STUB) while the filter is traced."""
    from navjax import filter as flt
    from navjax.bench.suite import no_strapdown

    orig = flt._strapdown
    if passes == STUB:
        flt._strapdown = no_strapdown
    elif passes:
        flt._strapdown = _fixed_point_strapdown(passes, z)
    try:
        yield
    finally:
        flt._strapdown = orig


def check(prep, passes_list, n_epochs, z="prefix"):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navjax import earth, ins
    from navjax import filter as flt
    from navjax import params as prm
    from navjax import runner
    from navjax.rotations import quat_from_euler

    scan = jax.jit(flt._strapdown)  # the filter's own inner scan
    fps = {n: jax.jit(lambda m, a, b, t, r, n=n: mechanize_epoch(m, a, b, t, r, n, z)) for n in passes_list}

    # each tested epoch starts from the filter's state at the end of the epoch before (a free
    # strapdown over the whole drive would drift to speeds no car has)
    res = runner.run(prep, prm.paper(), "full")
    E = prep.epochs
    worst = {n: np.zeros(4) for n in passes_list}
    scale = np.array([earth.A, earth.A, 1.0])
    n_all = int(res.epochs.lla.shape[0])
    for k in np.linspace(1, n_all - 1, n_epochs).astype(int):
        nav = ins.NavState(jnp.asarray(res.epochs.lla[k - 1]), jnp.asarray(res.epochs.v_n[k - 1]),
                           quat_from_euler(jnp.asarray(res.epochs.rpy[k - 1])))
        j = int(np.flatnonzero(E.dt[k - 1] > 0)[-1]) if np.any(E.dt[k - 1] > 0) else 0
        m = ins.init_mech(nav, E.dtheta[k - 1][j], E.dvel[k - 1][j])
        ref = earth.lat_ref(m.nav.lla[0])
        m_s, navs = scan(m, E.dtheta[k], E.dvel[k], E.dt[k], ref)
        for n, f in fps.items():
            m_f, navf = f(m, E.dtheta[k], E.dvel[k], E.dt[k], ref)
            d = [float(np.max(np.abs(np.asarray(navf.lla - navs.lla)) * scale)),
                 float(np.max(np.abs(np.asarray(navf.v_n - navs.v_n)))),
                 float(np.max(np.abs(np.asarray(navf.q_nb - navs.q_nb)))),
                 float(np.max(np.abs(np.asarray(m_f.dtheta_prev - m_s.dtheta_prev))))]
            worst[n] = np.maximum(worst[n], d)
    rows = {str(n): dict(zip(("position_m", "velocity_m_s", "quaternion", "prev_increment"), map(float, w)))
            for n, w in worst.items()}
    for n, r in rows.items():
        print(f"passes {n}: position {r['position_m']:.2e} m, velocity {r['velocity_m_s']:.2e} m/s, "
              f"quaternion {r['quaternion']:.2e}, previous increments {r['prev_increment']:.1e}")
    return rows


def _name(n):
    return "scan" if n == 0 else "no strapdown (stub)" if n == STUB else f"{n} passes"


def ab(prep, passes_list, rounds, z="prefix", stub=False):
    import jax
    import numpy as np

    from navjax import earth, runner
    from navjax import params as prm

    p = prm.paper()
    hours = float(prep.epochs.t_end[-1] - prep.epochs.t_end[0]) / 3600.0
    args, static, nb = _args(prep, p)
    variants = [0, *passes_list] + ([STUB] if stub else [])
    out, progs, lla, loglik0 = {}, {}, {}, None
    for n in variants:  # each traced and compiled on its own (runner's jit cache cleared)
        runner._run_jit.clear_cache()
        with swapped(n, z):
            t = time.perf_counter()
            lowered = runner._run_jit.lower(*args, **static)
            t1 = time.perf_counter()
            progs[n] = lowered.compile()
            t2 = time.perf_counter()
        res = jax.block_until_ready(progs[n](*args))
        lla[n] = np.asarray(res.epochs.lla)[:nb]
        out[n] = {"trace_s": t1 - t, "compile_s": t2 - t1, "s_per_hour": []}
        if n > 0:
            d = np.abs(lla[n] - lla[0]) * np.array([earth.A, earth.A, 1.0])
            out[n]["largest_position_difference_m"] = float(np.max(d))
            out[n]["loglik_difference"] = float(res.loglik - loglik0)
        else:
            loglik0 = res.loglik
    runner._run_jit.clear_cache()
    for _ in range(rounds):
        for n in variants:
            t = time.perf_counter()
            jax.block_until_ready(progs[n](*args))
            out[n]["s_per_hour"].append((time.perf_counter() - t) / hours)
    for n in variants:
        o = out[n]
        print(f"{_name(n)}: trace {o['trace_s']:.2f} s, compile {o['compile_s']:.2f} s, "
              "s/h " + " ".join(f"{x:.3f}" for x in o["s_per_hour"]) + f", best {min(o['s_per_hour']):.3f}"
              + (f"; position vs the scan {o['largest_position_difference_m']:.1e} m, log-likelihood "
                 f"{o['loglik_difference']:+.1e}" if n > 0 else ""))
    return {("scan" if n == 0 else "stub" if n == STUB else f"passes_{n}"): v for n, v in out.items()}


def count(prep, passes_list, z="prefix"):
    """The size of ``navjax run``'s program (``full``) with the scan and with the fixed point, from
    XLA's optimized module: fusions, instructions, and the kernels of each loop's body (the
    instructions that run as one: not tuple plumbing, parameters, constants or bitcasts)."""
    import re

    from navjax import params as prm
    from navjax import runner

    args, static, _ = _args(prep, prm.paper())
    free = ("get-tuple-element", "parameter", "tuple", "constant", "bitcast")
    out = {}
    for n in [0, *passes_list]:
        runner._run_jit.clear_cache()
        with swapped(n, z):
            text = runner._run_jit.lower(*args, **static).compile().as_text()
        comps, cur = {}, None
        for line in text.splitlines():
            m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
            if m and not line.startswith(" "):
                cur = comps[m.group(1)] = []
                continue
            m = re.match(r"^\s+(?:ROOT )?%?([\w.\-]+) = ", line)
            if m and cur is not None:
                op = re.search(r"\}? ([a-z][\w\-]*)\(", line[m.end():])
                cur.append((op.group(1) if op else "?", line))
        loops = []
        for ins in comps.values():
            for op, line in ins:
                if op == "while":
                    body = comps[re.search(r"body=%?([\w.\-]+)", line).group(1)]
                    loops.append(sum(1 for o, _ in body if o not in free))
        out[_name(n)] = {"fusions": text.count(" fusion("), "instructions": sum(len(v) for v in comps.values()),
                         "loop_body_kernels": sorted(loops)}
        print(f"{_name(n)}: {out[_name(n)]['fusions']} fusions, {out[_name(n)]['instructions']} instructions, "
              f"kernels per loop body {sorted(loops)}")
    runner._run_jit.clear_cache()
    return out


def _args(prep, p):
    """runner.run's arguments of its program (``full``, gate on, padded to the bucket), its static
    arguments and the real epoch count."""
    import numpy as np

    from navjax import inputs, noisemap, runner

    layout = noisemap.layout_for(p)
    noise = noisemap.noise_from_params(p, layout)
    epochs, nb = runner.padded(prep.epochs)
    return ((epochs, prep.start, noise, inputs.aiding("full", layout), runner.outage_array(),
             runner.gate_thresholds(runner.GATE_PROB), np.int32(nb)), dict(layout=layout), nb)


def grad(prep, passes, rounds, z="prefix"):
    import jax

    from navjax import params as prm
    from navjax.bench.suite import grad_problem
    from tuning.loss import make_loss

    hours = float(prep.epochs.t_end[-1] - prep.epochs.t_end[0]) / 3600.0
    with swapped(passes, z):
        prob, u0 = grad_problem(prep, prm.paper(), "full")
        t = time.perf_counter()
        loss = make_loss(prob, u0)
        v, g = jax.block_until_ready(loss.value_and_grad(u0))
        first = time.perf_counter() - t
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(loss.value_and_grad(u0))
        times.append((time.perf_counter() - t) / hours)
    print(f"{'scan' if passes == 0 else f'{passes} passes'}: gradient first call {first:.1f} s, s/h "
          + " ".join(f"{x:.3f}" for x in times) + f", value {float(v):.15g}")
    return {"passes": passes, "first_call_s": first, "s_per_hour": times, "value": float(v),
            "grad": [float(x) for x in g]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("drive", type=Path)
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--ab", action="store_true")
    ap.add_argument("--grad", action="store_true")
    ap.add_argument("--count", action="store_true", help="the program's fusions, instructions and loop kernels")
    ap.add_argument("--passes", default="1,2,3,4")
    ap.add_argument("--epochs", type=int, default=80)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--stub", action="store_true", help="--ab: also the filter with no strapdown at all")
    ap.add_argument("--z", choices=("prefix", "sum"), default="prefix",
                    help="the navigation-frame rotations: prefix products, or the rotation of their sum")
    ap.add_argument("--report", type=Path)
    a = ap.parse_args(argv)
    import navjax  # noqa: F401  (x64)
    from navjax import runner
    from navjax.bench.suite import machine
    from navjax.io import read_drive

    prep = runner.prepare(read_drive(a.drive))
    passes = [int(x) for x in a.passes.split(",")]
    rep = {"drive": str(a.drive), "z": a.z, "machine": machine()}
    if a.count:
        rep["count"] = count(prep, [n for n in passes if n > 0], a.z)
    if a.check:
        rep["check"] = check(prep, passes, a.epochs, a.z)
    if a.ab:
        rep["ab"] = ab(prep, [n for n in passes if n > 0], a.rounds, a.z, a.stub)
    if a.grad:
        rep["grad"] = grad(prep, passes[0], a.rounds, a.z)
    if a.report:
        tmp = a.report.with_suffix(a.report.suffix + ".tmp")
        tmp.write_text(json.dumps(rep, indent=2))
        tmp.replace(a.report)
        print(f"wrote {a.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
