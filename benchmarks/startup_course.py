"""The start-up's course without GNSS velocity (navjax.startup._course_from_track) against the
course of the GNSS velocity and the truth, on simulated campus drives with the paper sensors
(1.5 m of fix noise).

    PYTHONPATH=. python benchmarks/startup_course.py

Prints, per drive, the error of each course against the truth's course at the sample it is
assigned to, and when that sample is.
"""

import tempfile

import numpy as np

import navjax  # noqa: F401  (x64)
from navjax import startup
from tests.conftest import _simulated_folder

DRIVES = [(180.0, 3), (240.0, 7), (180.0, 0), (300.0, 1), (180.0, 5)]


def main() -> None:
    root = tempfile.mkdtemp()
    for duration, seed in DRIVES:
        f = _simulated_folder(root, duration, seed, "paper")
        d = f.drive
        positions_only = d._replace(gnss_vel_mask=np.zeros_like(d.gnss_vel_mask))
        i_end = startup._static_end(d, f.config, f.path)
        parts = []
        for name, drive in (("velocity", d), ("track", positions_only)):
            yaw, i_h = startup._course(drive, i_end)
            v = f.truth.v_n[np.searchsorted(f.truth.t, d.t[i_h])]
            err = np.degrees(np.angle(np.exp(1j * (yaw - np.arctan2(v[1], v[0])))))
            parts.append(f"{name}: {err:+.2f} deg at {d.t[i_h] - d.t[0]:.0f} s")
        print(f"{duration:.0f} s seed {seed}: " + " | ".join(parts))


if __name__ == "__main__":
    main()
