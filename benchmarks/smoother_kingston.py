"""The Kingston smoother tables of docs/smoother.md from two `navjax smooth` reports of the KF-GINS
protocol: one against SPAN (truth.nav), one truth-free (``--reference smoothed``).

    navjax smooth D --params examples/kingston_handset.toml --config gnss_ins_odo --span 1500: \\
        --outage-protocol kfgins --report smooth.json
    navjax smooth D ... --reference smoothed --report smooth_truthfree.json
    python benchmarks/smoother_kingston.py smooth.json smooth_truthfree.json

Prints the summary (RMS, mean % of distance and worst of the per-outage maximum horizontal error,
filtered and smoothed), how many outages the smoother lowers and by what median factor, how the
truth-free errors compare with SPAN's, and the per-outage markdown table.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        raise SystemExit(__doc__)
    span, free = (json.load(open(a)) for a in argv)
    ws = sorted((w for w in span["protocol"]["windows"] if w["valid"]), key=lambda w: w["start_s"])
    wf = {(w["shift_s"], w["start_s"]): w for w in free["protocol"]["windows"] if w["valid"]}
    f = np.array([w["filtered_max_horizontal_error_m"] for w in ws])
    s = np.array([w["smoothed_max_horizontal_error_m"] for w in ws])
    tf = np.array([wf[(w["shift_s"], w["start_s"])]["filtered_max_horizontal_error_m"] for w in ws])
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    P, Q = span["protocol"]["filtered"], span["protocol"]["smoothed"]
    print("| KF-GINS protocol, %d outages of 60 s | filtered | smoothed |" % len(ws))
    print("|---|---:|---:|")
    print(f"| RMS of the max horizontal error, against SPAN [m] | {P['rms_max_horizontal_error_m']:.2f} | {Q['rms_max_horizontal_error_m']:.2f} |")
    print(f"| mean max horizontal error, % of distance | {P['mean_max_horizontal_error_percent_of_distance']:.2f} | "
          f"{Q['mean_max_horizontal_error_percent_of_distance']:.2f} |")
    print(f"| worst [m] | {P['worst_max_horizontal_error_m']:.2f} | {Q['worst_max_horizontal_error_m']:.2f} |")
    print(f"| RMS of the max horizontal error, truth-free (reference = smoothed full drive) [m] | "
          f"{free['protocol']['filtered']['rms_max_horizontal_error_m']:.2f} | {free['protocol']['smoothed']['rms_max_horizontal_error_m']:.2f} |")
    print(f"| whole test span, RMS horizontal error against SPAN (no outages) [m] | "
          f"{span['position_rms_m']['horizontal']:.2f} | {span['smoothed']['position_rms_m']['horizontal']:.2f} |")
    rel = tf / f - 1.0
    print(f"\nsmoother lowers the maximum in {int(np.sum(s < f))} of {len(ws)} outages, median factor {np.median(f / s):.2f}x")
    print(f"truth-free: pooled RMS {rms(tf):.2f} m against {rms(f):.2f} m ({rms(tf) / rms(f) - 1:+.0%}); "
          f"{int(np.sum(np.abs(rel) <= 0.2))} of {len(ws)} within 20 %; median |difference| {np.median(np.abs(tf - f)):.2f} m, "
          f"RMS {rms(tf - f):.2f} m")
    sig = free["reference"].get("sigma_in_protocol_windows", {}).get("horizontal_m", {})
    if sig:
        print(f"reference sigma over the windows: mean {sig['mean']:.2f} m, max {sig['max']:.2f} m")
    t0 = float(span["start"]["t"]) if isinstance(span.get("start"), dict) and "t" in span["start"] else None
    print("\n| shift [s] | outage start [s after the filter's start] | distance [m] | filtered vs SPAN [m] | smoothed vs SPAN [m] "
          "| filtered vs smoothed full drive (truth-free) [m] | truth-free − SPAN |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for w, a, b, c, r in zip(ws, f, s, tf, rel):
        start = w["start_s"] - t0 if t0 is not None else w["start_s"]
        print(f"| {w['shift_s']} | {start:.0f} | {w['distance_m']:.0f} | {a:.2f} | {b:.2f} | {c:.2f} | {r:+.0%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
