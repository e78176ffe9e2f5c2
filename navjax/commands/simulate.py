"""``navjax simulate --out DIR``: a simulated drive folder (navjax.sim) with its report."""

from __future__ import annotations

import time
from pathlib import Path

from navjax.commands.common import check_outputs, positive_float
from navjax.report import write_report


def cmd_simulate(*, out: Path, profile: str = "campus", sensors: str = "paper", duration: float = 600.0,
                 imu_rate: float = 50.0, seed: int = 0, imu_format: str = "txt", report: Path | None = None) -> int:
    """``navjax simulate``: simulate ``duration`` seconds of ``profile`` with the ``sensors``
    (a name or a parameter TOML), write the drive folder ``out`` and the JSON ``report``."""
    import jax

    from navjax import params as prm
    from navjax import sim
    from navjax.io import write_drive

    check_outputs(files={"report": report})
    from navjax.io.adapters import check_out

    check_out(out)  # replaced whole: only a drive folder may be there
    check_outputs(folders={"out": out})
    from navjax import timing

    with timing.stage("read"):
        p = prm.load(sensors)
        trajectory = sim.profiles.get(profile)
    t = time.perf_counter()
    with timing.stage("simulate"):
        drive = sim.simulate(trajectory, p, jax.random.PRNGKey(seed), duration_s=duration,
                             imu_rate_hz=imu_rate)
        arrays = sim.to_folder_arrays(drive, profile=profile, seed=seed, sensors_name=str(sensors))
        del drive  # its device arrays: the folder's tables are copies (a 10-h drive: 0.5 GB)
    cfg = arrays.pop("config")
    cfg.setdefault("source", {}).update({"seed": seed, "sensors": str(sensors)})
    with timing.stage("write"):
        write_drive(out, config=cfg, imu_binary=imu_format == "bin", **arrays)
    rep = {
        "out": str(out),
        "profile": profile,
        "duration_s": duration,
        "imu_rate_hz": imu_rate,
        "imu_file": "imu.bin" if imu_format == "bin" else "imu.txt",
        "seed": seed,
        "samples": int(arrays["imu"].shape[0]),
        "wall_s": time.perf_counter() - t,
        "params": prm.to_datasheet(p),
    }
    if report:
        write_report(report, rep, timing.current())
    print(f"wrote {out} ({rep['samples']} IMU samples, {duration:g} s) in {rep['wall_s']:.1f} s")
    return 0


def add_parser(sub):
    p = sub.add_parser("simulate", help="simulate a drive folder with the paper's sensors")
    p.add_argument("--profile", default="campus", help="trajectory profile (campus, static)")
    p.add_argument("--sensors", default="paper", help="'paper' or a parameter TOML file")
    p.add_argument("--duration", type=positive_float, default=600.0, help="seconds")
    p.add_argument("--imu-rate", type=positive_float, default=50.0, help="IMU rate [Hz]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--imu-format", choices=("txt", "bin"), default="txt",
                   help="imu.txt (text) or imu.bin (i2Nav binary: 7 little-endian float64 per sample)")
    p.add_argument("--out", type=Path, required=True, help="drive folder to write")
    p.add_argument("--report", type=Path, help="JSON report")
    p.set_defaults(func=cmd_simulate)
