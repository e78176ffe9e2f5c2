"""Physical sensor parameters: one table, datasheet units in files, SI inside.

A parameter file is TOML with sections ``[imu] [gnss] [odometer] [barometer] [priors]`` and the
keys of :data:`TABLE` (datasheet units in the key names).  A file may give any subset: the other
keys take the ``paper`` profile's values.  The same file means exactly the same noise to
``navjax simulate`` (which draws errors from it) and to ``navjax run`` / ``navjax fit`` (which
model them): a random constant such as ``[odometer] scale_factor_error`` is a 1-sigma value, drawn
once per simulated drive and used as the prior standard deviation by the filter.

The ``paper`` profile is the hardware of the seed's Tables 1-3 (ST AIS328DQ, A3G4250D, TESEO II,
LPS331AP, OBD odometer).  Where the paper gives a range the choice and its reason are in the
table's ``why`` column.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navjax import units
from navjax.arrays import array_module
from navjax.earth import G0
from navjax.errors import NavjaxError


class Spec(NamedTuple):
    section: str
    key: str
    default: float  # datasheet units
    to_si: callable
    from_si: callable
    positive: bool
    why: str


def _ident(x):
    return x


def _deg(x):
    return x * units.DEG


def _undeg(x):
    return x / units.DEG


def _mbar_to_pa(x):
    return x * 100.0


def _pa_to_mbar(x):
    return x / 100.0


_g = G0
_S = Spec
TABLE = (
    # --- IMU (seed Table 1) -------------------------------------------------------------------
    _S("imu", "gyro_arw_deg_per_sqrt_h", 3.0, units.deg_per_sqrt_h, units.to_deg_per_sqrt_h, True,
       "A3G4250D 0.03-0.15 deg/s/sqrt(Hz) = 1.8-9 deg/sqrt(h); 0.05 deg/s/sqrt(Hz), the typical value"),
    _S("imu", "accel_vrw_m_per_s_per_sqrt_h", 0.12, units.m_per_s_per_sqrt_h, units.to_m_per_s_per_sqrt_h, True,
       "AIS328DQ 100-600 ug/sqrt(Hz); about 200 ug/sqrt(Hz), the normal-mode value"),
    _S("imu", "gyro_bias_deg_per_h", 360.0, units.deg_per_h, units.to_deg_per_h, True,
       "turn-on gyro bias (1 sigma) left after a factory zero-rate calibration, 0.1 deg/s"),
    _S("imu", "accel_bias_mg", 10.0, units.mg, units.to_mg, True,
       "turn-on accelerometer bias (1 sigma) after calibration"),
    _S("imu", "gyro_bias_rw_deg_per_h_per_sqrt_h", 60.0, lambda x: units.deg_per_h(x) / units.SQRT_H,
       lambda x: units.to_deg_per_h(x) * units.SQRT_H, True,
       "gyro bias random walk (rate random walk density): 60 deg/h after one hour, the drift of a "
       "consumer MEMS gyro with temperature; matches a 30 deg/h, 15-min Gauss-Markov drift at short times"),
    _S("imu", "accel_bias_rw_mg_per_sqrt_h", 1.0, lambda x: units.mg(x) / units.SQRT_H,
       lambda x: units.to_mg(x) * units.SQRT_H, True,
       "accelerometer bias random walk density: 1 mg after one hour"),
    _S("imu", "gyro_scale_factor_ppm", 0.0, units.ppm, lambda x: x / 1e-6, False,
       "scale-factor error (1 sigma per axis, random constant); nonzero, the filter estimates it "
       "(6 more states with the accelerometer's); 0 in the paper profile, which has no figure"),
    _S("imu", "accel_scale_factor_ppm", 0.0, units.ppm, lambda x: x / 1e-6, False,
       "scale-factor error (1 sigma per axis, random constant); nonzero, the filter estimates it"),
    _S("imu", "gyro_range_deg_per_s", 250.0, _deg, _undeg, True, "A3G4250D full scale"),
    _S("imu", "accel_range_g", 2.0, lambda x: x * _g, lambda x: x / _g, True, "AIS328DQ full scale"),
    _S("imu", "gyro_quantization_mdps", 8.75, lambda x: x * 1e-3 * units.DEG, lambda x: x / (1e-3 * units.DEG), False,
       "rate LSB, 7.4-10.1 mdps/digit: the nominal 8.75"),
    _S("imu", "accel_quantization_mg", 1.95, lambda x: x * 1e-3 * _g, lambda x: x / (1e-3 * _g), False,
       "acceleration LSB, 1.81-2.12 mg/digit: the nominal 1.95"),
    # --- GNSS (seed Table 2, TESEO II) ----------------------------------------------------------
    _S("gnss", "pos_sigma_h_m", 1.5, _ident, _ident, True, "open-sky single-frequency SBAS fix, per axis"),
    _S("gnss", "pos_sigma_v_m", 3.0, _ident, _ident, True, "vertical is about twice the horizontal"),
    _S("gnss", "vel_sigma_m_per_s", 0.1, _ident, _ident, True, "Doppler velocity, per axis (N, E; and D unless vel_sigma_v_m_per_s)"),
    _S("gnss", "vel_sigma_v_m_per_s", 0.0, _ident, _ident, False,
       "vertical (D) Doppler velocity sigma, where it differs from the horizontal (a receiver's vertical "
       "is typically 1.5-3x worse); 0 = the same as vel_sigma_m_per_s (the seed's one sigma)"),
    _S("gnss", "pos_corr_sigma_m", 0.0, _ident, _ident, False,
       "time-correlated (first-order Gauss-Markov) position error, per axis, at a median fix (scaled "
       "by the DOP factor like pos_sigma_*); nonzero, the filter estimates it (3 more states); off by default"),
    _S("gnss", "pos_corr_tau_s", 60.0, _ident, _ident, True, "its correlation time"),
    _S("gnss", "pos_jump_sigma_m", 0.0, _ident, _ident, False,
       "filter, with pos_corr_sigma_m: a gated fix is taken as a possible jump of the correlated error "
       "(a satellite change, multipath), whose variance grows by this sigma squared (at a median fix)"),
    _S("gnss", "pos_jump_prob", 0.0, _ident, _ident, False,
       "filter likelihood, with pos_jump_sigma_m: the probability that a fix's correlated error has "
       "jumped, the weight of the jump hypothesis N(0, S + J) beside N(0, S) in each fix's likelihood"),
    _S("gnss", "lever_corr_x_m", 0.0, _ident, _ident, False,
       "correction to the drive's GNSS antenna lever arm ([gnss] lever_arm_m of drive.toml), body x "
       "(forward), signed: the filter's rows and the simulator's antenna use lever_arm_m + this; "
       "0: the drive's lever arm is right (a drive whose lever is unknown writes [0, 0, 0])"),
    _S("gnss", "lever_corr_y_m", 0.0, _ident, _ident, False, "the same correction, body y (right), signed"),
    _S("gnss", "lever_corr_z_m", 0.0, _ident, _ident, False, "the same correction, body z (down), signed"),
    _S("gnss", "vel_outlier_sigma_m_per_s", 0.0, _ident, _ident, False,
       "filter likelihood: the sigma of a GNSS velocity outlier (multipath on the Doppler), per axis, "
       "at a median fix; nonzero, each velocity is scored by (1 - p) N(0, S) + p N(0, S + J_v); off by default"),
    _S("gnss", "vel_outlier_prob", 0.0, _ident, _ident, False,
       "filter likelihood, with vel_outlier_sigma_m_per_s: the probability that a GNSS velocity is an "
       "outlier, the weight of N(0, S + J_v)"),
    # --- odometer (seed Table 2, eq. 1-7) -------------------------------------------------------
    _S("odometer", "speed_sigma_m_per_s", 0.1, _ident, _ident, True, "OBD speed noise"),
    _S("odometer", "nhc_sigma_m_per_s", 0.02, _ident, _ident, True,
       "non-holonomic constraint noise (sideways and vertical body speed); the simulated car "
       "slips by it (navjax.sim.trajectory.slip)"),
    _S("odometer", "lever_sigma_m", 0.0, _ident, _ident, False,
       "filter: sigma (per axis) of the lever arm from the IMU to the point the odometer and the "
       "constraints describe (the rear axle's centre); nonzero, the rows' noise grows with the body "
       "rate, sigma^2 [w x][w x]^T (navjax.measurements.odometer_dynamics_cov); off by default"),
    _S("odometer", "lever_x_m", 0.0, _ident, _ident, False,
       "lever arm from the IMU to the point the odometer and the constraints describe (the rear axle's "
       "centre), body x (forward), signed; the filter predicts that point's velocity C_bn v_n + w x l, "
       "the simulator puts the IMU there; 0: the IMU is on the axle (the seed)"),
    _S("odometer", "lever_y_m", 0.0, _ident, _ident, False, "the same lever arm, body y (right), signed"),
    _S("odometer", "lever_z_m", 0.0, _ident, _ident, False, "the same lever arm, body z (down), signed"),
    _S("odometer", "slip_sigma_s", 0.0, _ident, _ident, False,
       "filter: side slip, the lateral constraint's sigma per m/s^2 of lateral acceleration; off by default"),
    _S("odometer", "speed_accel_sigma_s", 0.0, _ident, _ident, False,
       "the speed's sigma per m/s^2 of longitudinal acceleration (sampling, time tag), added in quadrature "
       "to speed_sigma_m_per_s (the simulator draws it too); off by default"),
    _S("odometer", "scale_factor_error", 0.01, _ident, _ident, True, "K_xo, 1 sigma (random constant)"),
    _S("odometer", "yaw_misalignment_deg", 0.5, _deg, _undeg, True, "dpsi, 1 sigma (random constant)"),
    _S("odometer", "pitch_misalignment_deg", 0.5, _deg, _undeg, True, "dtheta, 1 sigma (random constant)"),
    _S("odometer", "scale_factor_rw_per_sqrt_h", 0.0, lambda x: x / units.SQRT_H, lambda x: x * units.SQRT_H, False,
       "optional small random walk of K_xo (tyre wear, load); 0 = random constant as in the seed"),
    _S("odometer", "misalignment_rw_deg_per_sqrt_h", 0.0, lambda x: x * units.DEG / units.SQRT_H,
       lambda x: x / units.DEG * units.SQRT_H, False, "optional random walk of dpsi, dtheta"),
    _S("odometer", "pulse_factor", 900.0 / 637.0, _ident, _ident, True,
       "seed Table 2: Sf_N of eq. 1, metres per pulse count of the OBD speed"),
    _S("odometer", "pulses_per_count", 100.0, _ident, _ident, True,
       "simulator only: the OBD count resolution, 1/100 of Sf_N (1.4 cm); whole pulses are counted"),
    # --- barometer (seed Table 3, LPS331AP, eq. 8-9) --------------------------------------------
    _S("barometer", "height_sigma_m", 0.5, _ident, _ident, True,
       "0.02-0.45 mbar RMS = 0.17-3.8 m; 0.06 mbar (high-resolution mode) = 0.5 m"),
    _S("barometer", "scale_factor_error", 0.02, _ident, _ident, True, "K_zb, 1 sigma (random constant)"),
    _S("barometer", "scale_factor_rw_per_sqrt_h", 0.0, lambda x: x / units.SQRT_H, lambda x: x * units.SQRT_H, False,
       "optional small random walk of K_zb; 0 = random constant as in the seed"),
    _S("barometer", "bias_rw_m_per_sqrt_h", 0.0, lambda x: x / units.SQRT_H, lambda x: x * units.SQRT_H, False,
       "filter: random walk of the barometer height offset b_h (weather drift); 0 in the paper profile"),
    _S("barometer", "bias_sigma_m", 0.0, _ident, _ident, False,
       "filter: prior sigma of b_h added to the sigma of the initial-height average (time-correlated "
       "GNSS height errors make that average worse than sigma/sqrt(n)); 0 for white simulated noise"),
    _S("barometer", "drift_sigma_m", 0.0, _ident, _ident, False,
       "simulator only: weather drift of the barometric height (Gauss-Markov sigma); off by default"),
    _S("barometer", "drift_tau_s", 1800.0, _ident, _ident, True, "its correlation time"),
    _S("barometer", "temperature_k", 293.15, _ident, _ident, True, "cabin temperature (seed: stable)"),
    _S("barometer", "sea_level_pressure_mbar", 1013.25, _mbar_to_pa, _pa_to_mbar, True, "ISA"),
    # --- filter priors: initial standard deviations ---------------------------------------------
    _S("priors", "pos_sigma_m", 5.0, _ident, _ident, True, "initial position sigma"),
    _S("priors", "vel_sigma_m_per_s", 0.5, _ident, _ident, True, "initial velocity sigma"),
    _S("priors", "roll_pitch_sigma_deg", 1.0, _deg, _undeg, True, "after leveling"),
    _S("priors", "yaw_sigma_deg", 5.0, _deg, _undeg, True, "after GNSS-velocity heading"),
)

SECTIONS = ("imu", "gnss", "odometer", "barometer", "priors")
_BY_KEY = {(s.section, s.key): s for s in TABLE}
FIELDS = tuple(f"{s.section}__{s.key}" for s in TABLE)


class Params(NamedTuple):
    """All parameters in SI, one scalar leaf each (a PyTree: differentiate or vmap over it)."""

    values: dict  # field name "section__key" -> scalar (SI; NumPy float64 as read, traced in a fit)

    def __getitem__(self, name):
        return self.values[name]

    def replace(self, **kw):
        v = dict(self.values)
        for k, x in kw.items():
            if k not in v:
                raise NavjaxError(f"unknown parameter {k}")
            v[k] = x
        return Params(v)


def paper() -> Params:
    """The ``paper`` sensor profile, in SI."""
    return from_datasheet({})


def from_datasheet(sections: dict, *, source="parameters") -> Params:
    """Build SI parameters from ``{section: {key: datasheet value}}``; missing keys take ``paper``."""
    for sec, kv in sections.items():
        if sec not in SECTIONS:
            raise NavjaxError(f"unknown section [{sec}] (expected one of {', '.join(SECTIONS)})", path=source)
        if not isinstance(kv, dict):
            raise NavjaxError(f"[{sec}] must be a table", path=source)
        for key, val in kv.items():
            spec = _BY_KEY.get((sec, key))
            if spec is None:
                raise NavjaxError(f"unknown key {key} in [{sec}]", path=source, field=f"{sec}.{key}")
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise NavjaxError(f"must be a finite number, got {val!r}", path=source, field=f"{sec}.{key}")
            if (val < 0 and f"{sec}__{key}" not in SIGNED) or (val == 0 and spec.key.endswith("_tau_s")):
                bound = "positive" if spec.key.endswith("_tau_s") else "non-negative"
                raise NavjaxError(f"must be {bound}, got {val!r}", path=source, field=f"{sec}.{key}")
    values = {}
    for s in TABLE:
        v = sections.get(s.section, {}).get(s.key, s.default)
        values[f"{s.section}__{s.key}"] = np.float64(s.to_si(float(v)))
    return Params(values)


# The keys only the filter reads: the simulator draws no such error (its car has no constraint
# noise that grows with the dynamics, its odometer mounting and barometer bias are constants), so a
# simulated drive's true value of each is 0 (navjax.budget's truth, the demo report's "true").  The
# NHC sigma is not one of them: the simulated car slips by it (navjax.sim.trajectory.slip).
FILTER_ONLY = ("odometer.misalignment_rw_deg_per_sqrt_h",
               "odometer.lever_sigma_m", "odometer.slip_sigma_s",
               "barometer.bias_rw_m_per_sqrt_h", "barometer.bias_sigma_m")

# The keys that may be negative (a position, not a magnitude); every other key is >= 0.  The fit
# (tuning.parameters) takes them in their SI value, the others in ln.
SIGNED = frozenset({"odometer__lever_x_m", "odometer__lever_y_m", "odometer__lever_z_m",
                    "gnss__lever_corr_x_m", "gnss__lever_corr_y_m", "gnss__lever_corr_z_m"})


# Optional filter states (navjax.states.Layout) and the values that switch each on when a
# parameter set has them at 0 (datasheet units): the start of a fit that adds the block.
# the keys whose nonzero value switches each block on (navjax.noisemap.layout_for)
BLOCK_SWITCHES = {
    "gnss_gm": ("gnss__pos_corr_sigma_m",),
    "gnss_vel_outliers": ("gnss__vel_outlier_sigma_m_per_s",),
    "imu_scale": ("imu__gyro_scale_factor_ppm", "imu__accel_scale_factor_ppm"),
}
OPTIONAL_STATES = {
    "gnss_gm": {"gnss__pos_corr_sigma_m": 1.0, "gnss__pos_jump_sigma_m": 3.0, "gnss__pos_jump_prob": 0.02},
    # not a state: the outlier hypothesis of the GNSS velocity in the likelihood (no states added)
    "gnss_vel_outliers": {"gnss__vel_outlier_sigma_m_per_s": 1.0, "gnss__vel_outlier_prob": 0.05},
    "imu_scale": {"imu__gyro_scale_factor_ppm": 1000.0, "imu__accel_scale_factor_ppm": 1000.0},
    # not a state: a vertical GNSS velocity sigma of its own (0 = the horizontal one)
    "gnss_vel_vertical": {"gnss__vel_sigma_v_m_per_s": 0.2},
    # not a state: the odometer/NHC noise that grows with the dynamics (lever arm, side slip, lag)
    "odo_dynamics": {"odometer__lever_sigma_m": 0.3, "odometer__slip_sigma_s": 0.02,
                     "odometer__speed_accel_sigma_s": 0.1},
    # not a state: the odometer point's lever arm, a fitted constant (signed; it starts at 0, so
    # switching it on changes no value: tuning.parameters fits a SIGNED key of an asked block)
    "odo_lever": {"odometer__lever_x_m": 0.0, "odometer__lever_y_m": 0.0, "odometer__lever_z_m": 0.0},
    # not a state: a correction to the drive's GNSS antenna lever arm, a fitted constant (signed, from 0)
    "gnss_lever": {"gnss__lever_corr_x_m": 0.0, "gnss__lever_corr_y_m": 0.0, "gnss__lever_corr_z_m": 0.0},
}


def with_states(p: Params, names) -> Params:
    """``p`` with the optional state blocks ``names`` (keys of OPTIONAL_STATES) switched on: each
    of their keys that is 0 takes its start value; nonzero values are kept."""
    out = p
    for name in names:
        if name not in OPTIONAL_STATES:
            raise NavjaxError(f"unknown state block {name!r} (choose from {', '.join(OPTIONAL_STATES)})",
                              field="--states")
        for field, start in OPTIONAL_STATES[name].items():
            if float(p[field]) == 0.0:
                spec = _BY_KEY[tuple(field.split("__", 1))]
                out = out.replace(**{field: np.float64(spec.to_si(start))})
    return out


def to_datasheet(p: Params) -> dict:
    """``{section: {key: value}}`` in datasheet units (plain floats), for files and reports."""
    out = {sec: {} for sec in SECTIONS}
    for s in TABLE:
        field = f"{s.section}__{s.key}"
        out[s.section][s.key] = datasheet_value(field, p.values[field])
    return out


def load(path_or_name) -> Params:
    """``paper`` or a TOML parameter file."""
    if str(path_or_name) == "paper":
        return paper()
    path = Path(path_or_name)
    if not path.is_file():
        raise NavjaxError("parameter file not found (give a TOML file or 'paper')", path=path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise NavjaxError(f"not valid TOML: {e}", path=path) from None
    p = from_datasheet(data, source=path)
    check_bounds(data, source=path)
    return p


def check_bounds(sections: dict, *, source="parameters") -> None:
    """Every value given in a parameter file must lie in :data:`BOUNDS` (datasheet units): a one-
    line error naming the file and key, with the range.  0 is allowed only where it switches a
    model term off (``Spec.positive`` False); a sigma of 0 elsewhere would make the filter trust a
    sensor completely (or, for a prior, not estimate the state at all).  Call after
    :func:`from_datasheet`, which checks the keys and types."""
    for sec, kv in sections.items():
        for key, val in kv.items():
            spec, (lo, hi) = _BY_KEY[(sec, key)], BOUNDS[f"{sec}__{key}"]
            if val == 0 and not spec.positive:
                continue
            if not lo * (1 - 1e-9) <= val <= hi * (1 + 1e-9):  # a value written at a bound reads back within 1e-16
                zero = " (0 is allowed only for the terms that 0 switches off)" if val == 0 else ""
                raise NavjaxError(f"{val!r} is outside the physical range [{lo:g}, {hi:g}] of {sec}.{key} "
                                  f"(datasheet units){zero}", path=source, field=f"{sec}.{key}")


def dump(p: Params, path, header: str = "") -> None:
    """Write a parameter file atomically (temp file, then rename)."""
    import tomli_w

    from navjax.io.atomic import atomic_write_text

    text = tomli_w.dumps(to_datasheet(p))
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    atomic_write_text(path, text)


# Physical range of each key, in datasheet units: (low, high).  A value outside it is not a
# sensor that exists on a car (a MEMS gyro with 1e-7 deg/sqrt(h) of ARW, a GNSS fix good to
# 1 mm): the fit keeps fitted values inside it and settings files are checked against it.  Keys
# that may be 0 (``Spec.positive`` false: 0 switches a model term off) are checked only when
# non-zero.  The ranges span consumer MEMS to navigation grade.
BOUNDS = {
    "imu__gyro_arw_deg_per_sqrt_h": (1e-3, 30.0),
    "imu__accel_vrw_m_per_s_per_sqrt_h": (1e-3, 3.0),
    "imu__gyro_bias_deg_per_h": (1e-3, 36000.0),
    "imu__accel_bias_mg": (1e-3, 200.0),
    "imu__gyro_bias_rw_deg_per_h_per_sqrt_h": (1e-3, 1000.0),
    "imu__accel_bias_rw_mg_per_sqrt_h": (1e-4, 100.0),
    "imu__gyro_scale_factor_ppm": (1.0, 50000.0),
    "imu__accel_scale_factor_ppm": (1.0, 50000.0),
    "imu__gyro_range_deg_per_s": (10.0, 10000.0),
    "imu__accel_range_g": (1.0, 100.0),
    "imu__gyro_quantization_mdps": (1e-6, 1000.0),
    "imu__accel_quantization_mg": (1e-6, 100.0),
    "gnss__pos_sigma_h_m": (5e-3, 100.0),
    "gnss__pos_sigma_v_m": (5e-3, 200.0),
    "gnss__vel_sigma_m_per_s": (1e-3, 10.0),
    "gnss__vel_sigma_v_m_per_s": (1e-3, 10.0),
    "gnss__pos_corr_sigma_m": (1e-2, 100.0),
    "gnss__pos_corr_tau_s": (1.0, 3600.0),
    "gnss__pos_jump_sigma_m": (1e-2, 100.0),
    "gnss__pos_jump_prob": (1e-4, 0.5),
    "gnss__lever_corr_x_m": (-5.0, 5.0),
    "gnss__lever_corr_y_m": (-5.0, 5.0),
    "gnss__lever_corr_z_m": (-5.0, 5.0),
    "gnss__vel_outlier_sigma_m_per_s": (1e-2, 20.0),
    "gnss__vel_outlier_prob": (1e-4, 0.5),
    "odometer__speed_sigma_m_per_s": (1e-3, 5.0),
    "odometer__nhc_sigma_m_per_s": (1e-3, 2.0),
    "odometer__lever_sigma_m": (1e-3, 5.0),
    "odometer__lever_x_m": (-5.0, 5.0),
    "odometer__lever_y_m": (-5.0, 5.0),
    "odometer__lever_z_m": (-5.0, 5.0),
    "odometer__slip_sigma_s": (1e-4, 1.0),
    "odometer__speed_accel_sigma_s": (1e-4, 2.0),
    "odometer__scale_factor_error": (1e-4, 0.5),
    "odometer__yaw_misalignment_deg": (1e-3, 20.0),
    "odometer__pitch_misalignment_deg": (1e-3, 20.0),
    "odometer__scale_factor_rw_per_sqrt_h": (1e-6, 1.0),
    "odometer__misalignment_rw_deg_per_sqrt_h": (1e-4, 100.0),
    "odometer__pulse_factor": (1e-4, 100.0),
    "odometer__pulses_per_count": (1.0, 1e6),
    "barometer__height_sigma_m": (1e-2, 50.0),
    "barometer__scale_factor_error": (1e-4, 0.5),
    "barometer__scale_factor_rw_per_sqrt_h": (1e-6, 1.0),
    "barometer__bias_rw_m_per_sqrt_h": (1e-3, 100.0),
    "barometer__bias_sigma_m": (1e-3, 100.0),
    "barometer__drift_sigma_m": (1e-3, 100.0),
    "barometer__drift_tau_s": (1.0, 1e6),
    "barometer__temperature_k": (200.0, 350.0),
    "barometer__sea_level_pressure_mbar": (800.0, 1100.0),
    "priors__pos_sigma_m": (1e-3, 1000.0),
    "priors__vel_sigma_m_per_s": (1e-3, 100.0),
    "priors__roll_pitch_sigma_deg": (1e-3, 30.0),
    "priors__yaw_sigma_deg": (1e-3, 180.0),
}


def odometer_lever(p: Params):
    """(3,) the lever arm IMU -> odometer point, body FRD [m]: ``odometer.lever_{x,y,z}_m`` (the
    filter's rows and the simulator's IMU position read the same three keys)."""
    xyz = [p["odometer__lever_x_m"], p["odometer__lever_y_m"], p["odometer__lever_z_m"]]
    return array_module(*xyz).stack(xyz)


def gnss_lever_correction(p: Params):
    """(3,) the correction to the drive's GNSS antenna lever arm, body FRD [m]:
    ``gnss.lever_corr_{x,y,z}_m`` (the filter's rows and the simulator's antenna add it to the
    drive's ``lever_arm_m``)."""
    xyz = [p["gnss__lever_corr_x_m"], p["gnss__lever_corr_y_m"], p["gnss__lever_corr_z_m"]]
    return array_module(*xyz).stack(xyz)


def datasheet_value(field: str, value_si) -> float:
    """The SI value of ``field`` ("section__key") in the datasheet units its name says."""
    spec = _BY_KEY[tuple(field.split("__", 1))]
    return float(spec.from_si(float(value_si)))


def bounds_si(field: str) -> tuple[float, float]:
    """The physical range of ``field`` ("section__key") in SI."""
    spec = _BY_KEY[tuple(field.split("__", 1))]
    lo, hi = BOUNDS[field]
    return float(spec.to_si(lo)), float(spec.to_si(hi))
