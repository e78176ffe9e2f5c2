"""``navjax demo --out DIR``: the main job on the bundled demo drive, end to end.

1. simulate the demo drive (campus profile, 15 min, the seed's sensors with "true" noise that
   differs from the datasheet: the GNSS is better and the gyro worse than the paper profile says);
2. fit the noise parameters on it, starting from the datasheet values (``navjax fit``);
3. run the fitted filter with a 20-s outage on a curve (``navjax run --plot``);
4. the vmap Monte Carlo outage study with the fitted parameters, all four configurations
   (``navjax montecarlo``);
5. a markdown report that gathers the numbers and the plots.
Every step is the same command a user would type; ``DIR/commands.sh`` lists them (run from
inside ``DIR``: the paths are relative to it).  The folder is written as a set: the steps run in
a temporary folder beside ``DIR`` that replaces it only when every step has succeeded.
"""

from __future__ import annotations

import json
import os
import shlex
import time
from pathlib import Path

from navjax.errors import NavjaxError

# the demo's "true" sensors: the datasheet (paper) values changed by a factor, as a real unit is
TRUE_FACTORS = {
    ("imu", "gyro_arw_deg_per_sqrt_h"): 1.5,
    ("gnss", "pos_sigma_h_m"): 0.6,
    ("gnss", "pos_sigma_v_m"): 0.8,
    ("gnss", "vel_sigma_m_per_s"): 0.5,
    ("odometer", "speed_sigma_m_per_s"): 1.5,
    ("barometer", "height_sigma_m"): 0.7,
}


def _true_sensors(path: Path) -> dict:
    from navjax import params as prm

    ds = prm.to_datasheet(prm.paper())
    changed = {}
    for (sec, key), f in TRUE_FACTORS.items():
        changed.setdefault(sec, {})[key] = ds[sec][key] * f
    prm.dump(prm.from_datasheet(changed), path, header="navjax demo: the simulated ('true') sensors")
    return changed


DEMO_FILES = ("true_sensors.toml", "commands.sh", "drive", "simulate.json", "params.toml", "fit.json", "run",
              "run.json", "run.png", "run_gnss_ins.json", "mc.json", "mc.png", "mc.md", "fit.png", "report.md")


def cmd_demo(*, out: Path = Path("demo"), quick: bool = False, report: Path | None = None,
             allow_faults: bool = False) -> int:
    """``navjax demo``: simulate, fit, run with an outage, Monte Carlo, and the report and plots
    in the folder ``out`` (written whole, atomically); ``quick``: the small version."""
    from navjax import timing
    from navjax.report import write_report
    from navjax.commands.common import check_outputs
    from navjax.io.atomic import atomic_dir, check_output_folder

    final = Path(out).absolute()
    check_output_folder(final, "--out", DEMO_FILES)
    check_outputs(files={"report": report})
    report_path = None if report is None else Path(report).absolute()
    cwd = os.getcwd()
    t0 = time.perf_counter()
    with atomic_dir(final) as tmp:
        os.chdir(tmp)
        try:
            steps = _demo(Path(), quick, allow_faults)
        finally:
            os.chdir(cwd)
    if report_path is not None:
        # the steps' own reports, as written (their timings_s each); this report's timings_s adds
        # up the stages of all steps (navjax.timing: a command run inside a command)
        rep = {"command": "demo", "out": str(out), "quick": bool(quick),
               "wall_s": time.perf_counter() - t0, "steps": steps}
        write_report(report_path, rep, timing.current())
    print(f"wrote {out} ({Path(out) / 'report.md'})")
    return 0


def _demo(out: Path, quick: bool, allow_faults: bool) -> list:
    """The demo's steps, writing under ``out`` (relative to the current folder)."""
    from navjax import plots
    from navjax.commands.common import EXIT_FAULTS
    from navjax.cli import main as navjax_main
    from navjax.io.atomic import atomic_write_text

    duration = 420 if quick else 900
    runs = 64 if quick else 400
    truth_file = out / "true_sensors.toml"
    changed = _true_sensors(truth_file)
    steps = [
        ["simulate", "--profile", "campus", "--sensors", str(truth_file), "--duration", str(duration), "--seed", "0",
         "--out", str(out / "drive"), "--report", str(out / "simulate.json")],
        ["fit", str(out / "drive"), "--init", "paper", "--config", "full", "--optimizer", "fisher",
         "--steps", "30", "--out", str(out / "params.toml"), "--report", str(out / "fit.json")],
        ["run", str(out / "drive"), "--params", str(out / "params.toml"), "--config", "full",
         "--outage", "+156:176", "--out", str(out / "run"), "--report", str(out / "run.json"),
         "--plot", str(out / "run.png")],
        ["run", str(out / "drive"), "--params", str(out / "params.toml"), "--config", "gnss_ins",
         "--outage", "+156:176", "--report", str(out / "run_gnss_ins.json")],
        ["montecarlo", "--params", str(out / "params.toml"), "--sensors", str(truth_file), "--profile", "campus",
         "--runs", str(runs), "--outage-length", "20", "--placement", "curve",
         "--configs", "gnss_ins,gnss_ins_odo,gnss_ins_baro,full", "--report", str(out / "mc.json"),
         "--plot", str(out / "mc.png"), "--table", str(out / "mc.md")],
    ]
    if allow_faults:
        steps = [s + ["--allow-faults"] if s[0] in ("run", "montecarlo") else s for s in steps]
    atomic_write_text(out / "commands.sh", "# run from inside this folder (the paths are relative to it)\n"
                      + "".join("navjax " + shlex.join(s) + "\n" for s in steps))
    t0 = time.perf_counter()
    done = []
    for i, s in enumerate(steps, 1):
        print(f"[{i}/{len(steps)}] navjax {shlex.join(s)}", flush=True)
        rc = navjax_main(s)
        if rc == EXIT_FAULTS:
            raise DemoFaults(f"demo step {i} (navjax {s[0]}) had numerical faults; nothing was written to --out "
                             "(--allow-faults goes on)")
        if rc:
            raise NavjaxError(f"demo step {i} (navjax {s[0]}) failed with exit code {rc}; nothing was written to --out")
        rep = Path(s[s.index("--report") + 1])
        step_timings = json.loads(rep.read_text()).get("timings_s")
        done.append({"command": "navjax " + shlex.join(s), "exit": rc, "report": rep.name, "timings_s": step_timings})
    fit = json.loads((out / "fit.json").read_text())
    from navjax import timing

    with timing.stage("plot"):
        plots.save(plots.fit_convergence(fit["history"]["loss"], fit["param_path"]), out / "fit.png")
    with timing.stage("write"):
        _write_report(out, changed, fit, time.perf_counter() - t0)
    return done


class DemoFaults(NavjaxError):
    """A step of the demo exited 3 (numerical faults): the demo exits 3 as well."""

    exit_code = 3


def _write_report(out: Path, changed: dict, fit: dict, wall: float) -> None:
    from navjax import params as prm
    from navjax.io.atomic import atomic_write_text

    paper = prm.to_datasheet(prm.paper())
    run = json.loads((out / "run.json").read_text())
    run15 = json.loads((out / "run_gnss_ins.json").read_text())
    lines = ["# navjax demo report", "",
             f"Simulated campus drive, fitted with `navjax fit`, outage study with `navjax montecarlo`; "
             f"{wall:.0f} s in all. The commands are in `commands.sh`.", "",
             "## Fitted noise parameters", "",
             "| parameter | datasheet (start) | true (simulated) | fitted | std. error of ln | identifiable |",
             "|---|---|---|---|---|---|"]
    for sec, kv in fit["std_errors"].items():
        for key, se in kv.items():
            # a filter-only key (navjax.params.FILTER_ONLY) is 0 in the truth
            true = 0.0 if f"{sec}.{key}" in prm.FILTER_ONLY else changed.get(sec, {}).get(key, paper[sec][key])
            ident = "no" if f"{sec}.{key}" in fit["unidentifiable"] else "yes"
            held = fit.get("frozen_unidentifiable", {}).get(f"{sec}.{key}")
            if held:
                ident = ("no (kept at the start value)" if held.get("held", "start") == "start"
                         else "no (held as near the start as the data allow)")
            se_s = "-" if se is None else f"{se:.3f}"
            lines.append(f"| {sec}.{key} | {paper[sec][key]:.4g} | {true:.4g} | {fit['params'][sec][key]:.4g} "
                         f"| {se_s} | {ident} |")
    lines += ["", f"Fit: {fit['iterations']} iterations ({fit['stop_reason']}), loss {fit['initial_loss']:.4f} -> "
              f"{fit['final_loss']:.4f}, {fit['wall_s']:.0f} s. ![fit](fit.png)", "",
              "## One run with a 20-s outage on a curve", "",
              "| configuration | RMS horizontal [m] | RMS vertical [m] | outage end: horizontal [m] | vertical [m] | predicted sigma h [m] |",
              "|---|---|---|---|---|---|"]
    for name, r in (("full", run), ("gnss_ins", run15)):
        o = next((x for x in r["outages"] if x.get("valid")), None)
        rms = r["position_rms_m"]
        if o:
            lines.append(f"| {name} | {rms['horizontal']:.2f} | {rms['vertical']:.2f} | {o['horizontal_error_m']:.2f} "
                         f"| {o['vertical_error_m']:.2f} | {o['predicted_horizontal_sigma_m']:.2f} |")
    lines += ["", "![run](run.png)", "", "## Monte Carlo outage study (fitted parameters)", "",
              (out / "mc.md").read_text(), "", "![mc](mc.png)", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))


def add_parser(sub):
    p = sub.add_parser("demo", help="the main job on the bundled demo drive: simulate, fit, outage study, report")
    p.add_argument("--out", type=Path, default=Path("demo"), help="output folder")
    p.add_argument("--quick", action="store_true", help="a smaller drive and study (a few minutes)")
    p.add_argument("--report", type=Path, help="JSON report: each step's command and timings_s, and their sum")
    from navjax.commands.common import add_allow_faults

    add_allow_faults(p)
    p.set_defaults(func=cmd_demo)
