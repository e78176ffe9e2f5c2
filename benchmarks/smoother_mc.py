"""Monte Carlo of the RTS smoother on simulated windows (docs/smoother.md, issue 17).

    python benchmarks/smoother_mc.py [--runs 100] [--configs gnss_ins,full] [--seed 1] [--set KEY=VALUE] [--report mc.json]

Each run: navjax.mc's campus window, 60 s GNSS-aided, a 20-s outage on a curve, 30 s
aided after it, the true parameters (the paper sensors); filtered with its tape and smoothed
(navjax.smoother_mc).  Prints, per configuration, the mean smoothed and filtered NEES of
position, velocity and attitude (3 dof each) 10 s before, in the middle of and 10 s after the
outage with the 95 % bounds of the mean, and the outage bridge: the median smoothed RMS
horizontal error inside the outage beside the median filtered error at the outage end, and the
smoothed odometer and barometer scale factors' error over sigma at the drive's end (mean and mean
square over the runs: a bias, or an over-confident sigma).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--configs", default="gnss_ins,full")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a sensor value of the paper set (navjax.params key, SI), for the sensors and the filter "
                         "alike, e.g. barometer__height_sigma_m=0.05; repeatable")
    ap.add_argument("--report")
    args = ap.parse_args(argv)

    import jax
    from scipy.stats import chi2

    import navjax  # noqa: F401
    from navjax import mc
    from navjax import params as prm
    from navjax import protocols, runner
    from navjax import smoother_mc as smc
    from navjax.sim import profiles, trajectory

    pre, length = 60, 20
    win = mc.Window(pre=pre, length=length, post=30)
    veh = trajectory.ideal_imu(profiles.get("campus"), duration_s=900.0)
    windows = protocols.on_curves(np.asarray(veh.t), np.asarray(veh.w_nb_b[:, 2]), length, 100,
                                  t_min=60.0 + pre + 1.0, min_gap=10.0)
    windows = [w for w in windows if w[1] + win.post + 2 < float(veh.t[-1])]
    starts = np.array([windows[i % len(windows)][0] for i in range(args.runs)])
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.runs)
    p = prm.paper()
    if args.set:
        import jax.numpy as jnp

        p = p.replace(**{k: jnp.asarray(float(v)) for k, v in (a.split("=", 1) for a in args.set)})
    lo, hi = chi2.ppf(0.025, 3 * args.runs) / args.runs, chi2.ppf(0.975, 3 * args.runs) / args.runs
    epochs = {"aided -10 s": pre - 10, "mid-outage": pre + length // 2, "after +10 s": pre + length + 10}
    rep = {"runs": args.runs, "bounds": [lo, hi], "configs": {}}
    print(f"{args.runs} runs; 95 % bounds of the mean NEES (3 dof): {lo:.2f} - {hi:.2f}")
    for cfg in args.configs.split(","):
        t = time.perf_counter()
        r = smc.run_smoothed(veh, p, p, keys, starts, cfg, win, gate=runner.gate_thresholds(), chunk=20)
        wall = time.perf_counter() - t
        inside = np.arange(pre, pre + length)
        rms_in = np.sqrt(np.mean(np.sum(r.e_smooth[:, inside, :2] ** 2, -1), axis=1))
        end = np.hypot(*r.e_prior[:, pre + length - 1, :2].T)
        c = {"wall_s": wall, "faults": int(r.faults.sum()), "nees": {},
             "median_smoothed_rms_in_outage_m": float(np.median(rms_in)),
             "median_filtered_end_error_m": float(np.median(end)),
             "ratio_of_medians": float(np.median(end) / np.median(rms_in))}
        print(f"{cfg}: {wall:.0f} s, faults {c['faults']}")
        for where, k in epochs.items():
            s, f = r.nees[:, k].mean(0), r.nees_filt[:, k].mean(0)
            c["nees"][where] = {"smoothed": s.tolist(), "filtered": f.tolist()}
            print(f"  {where:12s} smoothed NEES pos/vel/att {s[0]:.2f} / {s[1]:.2f} / {s[2]:.2f}   "
                  f"filtered {f[0]:.2f} / {f[1]:.2f} / {f[2]:.2f}")
        # the scale factors at the last epoch (constant in truth with the paper set): a bias shows as a
        # mean of e / sigma away from 0, an over-confident sigma as a mean square above 1
        z = r.scale_err[:, -1] / r.scale_sigma[:, -1]
        c["scale_factors"] = {name: {"mean_e_over_sigma": float(np.mean(z[:, i])),
                                     "mean_e2_over_sigma2": float(np.mean(z[:, i] ** 2))}
                              for i, name in enumerate(("K_xo", "K_zb")) if np.all(r.scale_sigma[:, -1, i] > 0)}
        for name, v in c["scale_factors"].items():
            print(f"  {name} smoothed at the end: mean e/sigma {v['mean_e_over_sigma']:+.2f}, "
                  f"mean (e/sigma)^2 {v['mean_e2_over_sigma2']:.2f}")
        print(f"  outage: median smoothed RMS horizontal inside {c['median_smoothed_rms_in_outage_m']:.2f} m, "
              f"median filtered at the end {c['median_filtered_end_error_m']:.2f} m, ratio {c['ratio_of_medians']:.1f}")
        rep["configs"][cfg] = c
    if args.report:
        with open(args.report, "w") as fh:
            json.dump(rep, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
