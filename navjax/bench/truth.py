"""The "true" sensors of the fit benchmarks: the datasheet (``paper``) values times a factor of 3
in each fitted noise term, some up and some down.  The suite's fit section
(:func:`navjax.bench.suite.fit_drive`) and the recovery study (benchmarks/fit_recovery.py) both
simulate with them and fit from the datasheet."""

from __future__ import annotations

TRUE_FACTORS = {
    ("imu", "gyro_arw_deg_per_sqrt_h"): 3.0,
    ("imu", "accel_vrw_m_per_s_per_sqrt_h"): 3.0,
    ("gnss", "pos_sigma_h_m"): 1 / 3,
    ("gnss", "pos_sigma_v_m"): 1 / 3,
    ("gnss", "vel_sigma_m_per_s"): 1 / 3,
    ("odometer", "speed_sigma_m_per_s"): 3.0,
    ("barometer", "height_sigma_m"): 1 / 3,
}


def true_params():
    """The "true" sensors (navjax.params.Params): the datasheet values times TRUE_FACTORS."""
    from navjax import params as prm

    ds = prm.to_datasheet(prm.paper())
    sections: dict = {}
    for (sec, key), f in TRUE_FACTORS.items():
        sections.setdefault(sec, {})[key] = ds[sec][key] * f
    return prm.from_datasheet(sections)
