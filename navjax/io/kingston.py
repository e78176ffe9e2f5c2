"""The Kingston 2008 downtown drive (MATLAB ``.mat`` files, NavINST lab) into a drive folder.

Source: the public repository ``hanymragab/Full_IMU_Mechanization`` at commit
``6c344ea9e1e5dae583d8141481c4cfbd6494da85``, folder ``2008-06-23_Downtown_Kingston/`` (MIT
licence; see ``data/kingston2008/PROVENANCE.md``).  Files and conversions:

``f_w_IMSseconds_dt.mat`` -> ``imu.txt``
    10 Hz de-noised specific force ``f`` [m/s^2] and angular rate ``w`` [rad/s], body axes
    x = right, y = forward, z = up.  FRD: ``x_frd = y_src, y_frd = x_src, z_frd = -z_src``.
    Checked on the data: at the initial standstill the mean FRD specific force is
    [-0.058, 0.042, -9.805] m/s^2, i.e. pitch -0.34 deg and roll -0.25 deg against the
    reference's -0.31 and -0.21 deg; -w_z correlates 0.99 with the reference azimuth rate and f_y
    (src) 0.92 with the reference acceleration.  Increments over ``(t[i-1], t[i]]`` ending at
    ``t[i]``: ``x[i] (t[i] - t[i-1])`` (``rect``, the default) or the trapezoid rule; the
    first sample uses the second interval (all intervals are 0.1 s).
``rover/Mat/BESTGPSPOS.mat`` + ``BESTGPSVEL.mat`` -> ``gnss.txt`` (13 columns, KF-GINS's order)
    The GPS-only fix (never ``BESTPOS``/``BESTVEL``, which are INS-aided).  ``BGP_Alt`` is above
    mean sea level: ``h = BGP_Alt - offset`` with ``offset`` = median(``BGP_Alt - INS_Alt``) over
    the epochs with ``no_of_GPS >= 4`` (34.09 m on this drive; the PROVENANCE's 35.2 m is the
    *mean*, pulled up by outliers; the receiver's own undulation, seen in BESTPOS - INSPVA, is
    33.8 m) unless given.  σN σE σD = ``BGP_Lat_std BGP_Long_std BGP_Alt_std``.  Velocity ENU ->
    NED ``(vn, ve, -vu)`` with a stated σ (none is published; default 0.1, 0.1, 0.15 m/s: the
    68th percentile of |GPS-only - reference| is 0.06-0.08 m/s horizontally, 0.10 m/s up).
    Epochs with ``no_of_GPS < 4`` (``PointPositioning/GPS_Data_Combined_Nova.mat``) hold
    interpolated, not measured, values: they are dropped (natural outages) and counted.
``OBDII_Speed/CarChip_Speed_interpolated.mat`` -> ``odo.txt``
    ``CarChip_second_1HZ CarChip_Speed_1HZ`` [m/s] (the 10/20 Hz versions are up-sampled copies).
``rover/Mat/INSPVA.mat`` -> ``truth.nav``
    NovAtel SPAN real-time solution, week 1485.  ``INS_Alt`` is ellipsoidal; velocity ENU -> NED.
    SPAN's roll (right-handed about y = forward), pitch (right-handed about x = right) and azimuth
    (clockwise from north) applied azimuth-pitch-roll equal navjax's ZYX roll, pitch, yaw in
    FRD/NED with the same signs (checked against the leveled specific force above); yaw is the
    azimuth wrapped to [-180, 180).
Synthetic barometer (optional, clearly labelled): pressure from the reference height,
    ``pressure_from_height(h + drift + noise)``, with a white height noise, a linear drift and a
    random-walk drift; temperature constant 293.15 K (the atmosphere's sea-level temperature set so
    that it is 293.15 K at the first height, so that seed eq. 8 inverts it exactly).

Every time outside the IMU span ``(t[0] - dt, t[-1]]`` is dropped and counted; the counts, the
offset and every choice go into ``drive.toml [source]``.  A missing, unreadable or malformed
``.mat`` file raises :class:`navjax.errors.NavjaxError` naming the file and variable.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.adapters import check_increasing, drop_outside, imu_span, increments, write_converted
from navjax.io.drive import GNSS_POS_SIGMA, gnss_table

REPOSITORY = "hanymragab/Full_IMU_Mechanization"
COMMIT = "6c344ea9e1e5dae583d8141481c4cfbd6494da85"
FOLDER = "2008-06-23_Downtown_Kingston"
GPS_WEEK = 1485
FILES = {
    "imu": "f_w_IMSseconds_dt.mat",
    "pos": "rover/Mat/BESTGPSPOS.mat",
    "vel": "rover/Mat/BESTGPSVEL.mat",
    "sats": "rover/Mat/PointPositioning/GPS_Data_Combined_Nova.mat",
    "odo": "OBDII_Speed/CarChip_Speed_interpolated.mat",
    "ref": "rover/Mat/INSPVA.mat",
}
VARIABLES = {
    "imu": ("IMU_second", "f", "w"),
    "pos": ("BGP_second", "BGP_Lat", "BGP_Long", "BGP_Alt", "BGP_Lat_std", "BGP_Long_std", "BGP_Alt_std"),
    "vel": ("BGV_second", "BGV_vn", "BGV_ve", "BGV_vu"),
    "sats": ("GPS_sec", "no_of_GPS"),
    "odo": ("CarChip_second_1HZ", "CarChip_Speed_1HZ"),
    "ref": ("INS_second", "INS_Lat", "INS_Long", "INS_Alt", "INS_vn", "INS_ve", "INS_vu",
            "INS_Roll", "INS_Pitch", "INS_Azi"),
}
MIN_SATS = 4
STATIC_SPEED = 0.2  # m/s, reference speed below which the car stands
BARO_TEMPERATURE = 293.15  # K


def find_folder(src) -> Path:
    """The drive folder: ``src`` itself, or its ``2008-06-23_Downtown_Kingston`` subfolder."""
    src = Path(src)
    if not src.is_dir():
        raise NavjaxError("Kingston source folder not found (or not a folder)", path=src)
    if not (src / FILES["imu"]).exists() and (src / FOLDER / FILES["imu"]).exists():
        return src / FOLDER
    return src


def _load(folder: Path, key: str) -> dict:
    """The variables of one ``.mat`` file as float arrays (1-D, or (n, 3) for ``f``/``w``)."""
    import scipy.io

    path = folder / FILES[key]
    if not path.is_file():
        raise NavjaxError(f"missing Kingston file {FILES[key]}", path=path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mat = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False,
                                   variable_names=list(VARIABLES[key]))
    except Exception as exc:  # scipy raises many types on a damaged file  # noqa: BLE001
        text = " ".join(str(exc).split())[:160]
        raise NavjaxError(f"cannot read MATLAB file ({type(exc).__name__}: {text})", path=path) from None
    out = {}
    for name in VARIABLES[key]:
        if name not in mat:
            raise NavjaxError(f"variable {name} missing from {FILES[key]}", path=path, field=name)
        value = mat[name]
        if name in ("f", "w"):
            try:
                value = np.column_stack([_array(getattr(value, a), path, f"{name}.{a}") for a in "xyz"])
            except AttributeError:
                raise NavjaxError(f"{name} must be a struct with fields x, y, z", path=path, field=name) from None
        else:
            value = _array(value, path, name)
        out[name] = value
    n = len(out[VARIABLES[key][0]])
    for name, value in out.items():
        if len(value) != n:
            raise NavjaxError(f"has {len(value)} values, expected {n} (as {VARIABLES[key][0]})",
                              path=path, field=name)
    check_increasing(out[VARIABLES[key][0]], path, field=VARIABLES[key][0])
    return out


def _array(value, path, name) -> np.ndarray:
    """A 1-D finite float64 vector of at least 2 values."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise NavjaxError("is not a numeric array", path=path, field=name) from None
    if a.ndim != 1 or a.size < 2:
        raise NavjaxError(f"must be a vector of at least 2 values, got shape {a.shape}", path=path, field=name)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise NavjaxError(f"non-finite value {float(a[bad[0]])!r} at index {int(bad[0])}", path=path, field=name)
    return a


def _match(t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """For each time in ``t_from`` the index of the same time in sorted ``t_to`` (-1 if none)."""
    k = np.clip(np.searchsorted(t_to, t_from), 0, len(t_to) - 1)
    return np.where(np.abs(t_to[k] - t_from) < 1e-6, k, -1)


def _gnss(d: dict, span, msl_offset, vel_sigma, min_sats, folder: Path):
    """gnss.txt rows (13 columns, KF-GINS's order), the offset used and the counts."""
    pos, vel, sats, ref = d["pos"], d["vel"], d["sats"], d["ref"]
    t = pos["BGP_second"]
    n_sats = np.full(len(t), -1.0)
    k = _match(t, sats["GPS_sec"])
    n_sats[k >= 0] = sats["no_of_GPS"][k[k >= 0]]
    if msl_offset is None:
        kr = _match(t, ref["INS_second"])
        both = (kr >= 0) & (n_sats >= min_sats)
        if not both.any():
            raise NavjaxError("no epoch with both BGP_Alt and INS_Alt to estimate the MSL offset: give it",
                              path=folder / FILES["pos"], field="BGP_Alt")
        diff = pos["BGP_Alt"][both] - ref["INS_Alt"][kr[both]]
        msl_offset, method = float(np.median(diff)), f"median(BGP_Alt - INS_Alt) over {int(both.sum())} epochs " \
                                                     f"with no_of_GPS >= {min_sats}"
    else:
        method = "given"
    kv = _match(t, vel["BGV_second"])
    inside = (t > span[0]) & (t <= span[1])
    has_count = n_sats >= 0
    enough = n_sats >= min_sats
    keep = inside & has_count & enough & (kv >= 0)
    counts = {
        "gnss_epochs_in_file": len(t),
        "gnss_dropped_outside_imu": int(np.count_nonzero(~inside)),
        "gnss_dropped_no_satellite_count": int(np.count_nonzero(inside & ~has_count)),
        "gnss_dropped_few_satellites": int(np.count_nonzero(inside & has_count & ~enough)),
        "gnss_dropped_no_velocity": int(np.count_nonzero(inside & has_count & enough & (kv < 0))),
        "gnss_dropped_few_satellites_all": int(np.count_nonzero(has_count & ~enough)),
        "gnss_written": int(np.count_nonzero(keep)),
    }
    kk = kv[keep]
    rows = gnss_table(
        t[keep], pos["BGP_Lat"][keep], pos["BGP_Long"][keep], pos["BGP_Alt"][keep] - msl_offset,
        np.column_stack([pos["BGP_Lat_std"][keep], pos["BGP_Long_std"][keep], pos["BGP_Alt_std"][keep]]),
        np.column_stack([vel["BGV_vn"][kk], vel["BGV_ve"][kk], -vel["BGV_vu"][kk]]), np.tile(vel_sigma, (len(kk), 1)),
    )
    sig = rows[:, GNSS_POS_SIGMA[13]]
    bad = np.flatnonzero(~(sig > 0).all(axis=1))
    if bad.size:
        raise NavjaxError(f"position std must be > 0, got {sig[bad[0]].tolist()} at {rows[bad[0], 0]!r} s",
                          path=folder / FILES["pos"], field="BGP_Lat_std")
    if not len(rows):
        raise NavjaxError("no GPS-only fix left inside the IMU span", path=folder / FILES["pos"])
    return rows, msl_offset, method, counts


def _truth(ref: dict) -> np.ndarray:
    """truth.nav rows: week sow lat lon h vN vE vD roll pitch yaw."""
    yaw = (ref["INS_Azi"] + 180.0) % 360.0 - 180.0
    t = ref["INS_second"]
    return np.column_stack([np.full(len(t), float(GPS_WEEK)), t, ref["INS_Lat"], ref["INS_Long"], ref["INS_Alt"],
                            ref["INS_vn"], ref["INS_ve"], -ref["INS_vu"], ref["INS_Roll"], ref["INS_Pitch"], yaw])


def _standstill(t_imu0: float, ref: dict, odo: dict) -> tuple[float | None, str]:
    """Seconds of standstill at the start: reference speed < 0.2 m/s and odometer 0, minus 1 s."""
    speed = np.hypot(ref["INS_vn"], ref["INS_ve"])
    moving = np.flatnonzero(speed >= STATIC_SPEED)
    t_ref = ref["INS_second"][moving[0]] if moving.size else ref["INS_second"][-1]
    moving_o = np.flatnonzero(odo["CarChip_Speed_1HZ"] > 0)
    t_odo = odo["CarChip_second_1HZ"][moving_o[0]] if moving_o.size else t_ref
    t_move = float(min(t_ref, t_odo))
    static = math.floor(t_move - 1.0 - t_imu0)
    why = (f"reference horizontal speed < {STATIC_SPEED} m/s until {float(t_ref)!r} s and odometer 0 until "
           f"{float(t_odo)!r} s; static_s = floor(first motion - 1 s - first IMU time)")
    return (float(static) if static >= 1 else None), why


def synthetic_baro(t: np.ndarray, h: np.ndarray, *, noise_m: float, drift_m_per_h: float,
                   rw_m_per_sqrt_h: float, seed: int) -> np.ndarray:
    """baro.txt rows ``t P T`` synthesized from heights ``h``: noise, linear and random-walk drift.

    ``P = pressure_from_height(h + drift + noise, 101325 Pa, T0)`` with ``T0 = 293.15 K + L h[0]``
    (so the temperature at the first height is 293.15 K, the constant written as the temperature
    column); ``drift = drift_m_per_h (t - t0) / 3600 + random walk of rw_m_per_sqrt_h``.
    """
    from navjax.barometer import L, pressure_from_height

    for name, value in (("--baro-noise-m", noise_m), ("--baro-drift-m-per-h", drift_m_per_h),
                        ("--baro-rw-m-per-sqrt-h", rw_m_per_sqrt_h)):
        if not math.isfinite(value) or (value < 0 and name != "--baro-drift-m-per-h"):
            raise NavjaxError(f"must be a finite number >= 0, got {value!r}", field=name)
    rng = np.random.default_rng(seed)
    hours = (t - t[0]) / 3600.0
    steps = rng.normal(0.0, 1.0, len(t)) * np.sqrt(np.diff(hours, prepend=hours[0]))
    drift = drift_m_per_h * hours + rw_m_per_sqrt_h * np.cumsum(steps)
    h_baro = h + drift + rng.normal(0.0, noise_m, len(t))
    p = pressure_from_height(h_baro, 101325.0, BARO_TEMPERATURE + L * h[0])
    return np.column_stack([t, p, np.full(len(t), BARO_TEMPERATURE)])


def convert_kingston(src, out, *, msl_offset: float | None = None, vel_sigma=(0.1, 0.1, 0.15),
                     min_sats: int = MIN_SATS, integration: str = "rect", baro: dict | None = None) -> dict:
    """Convert the Kingston 2008-06-23 downtown drive into a drive folder.

    Args:
        src: the ``2008-06-23_Downtown_Kingston`` folder (or the folder holding it).
        out: the drive folder to write (atomically).
        msl_offset: MSL minus ellipsoidal height [m]; None: the median of ``BGP_Alt - INS_Alt``.
        vel_sigma: σ of the GPS-only NED velocity [m/s] (none is published).
        min_sats: GPS epochs with fewer satellites (``no_of_GPS``) are dropped.
        integration: ``rect`` or ``trapezoid``, rates to increments (see :func:`increments`).
        baro: None, or ``{noise_m, drift_m_per_h, rw_m_per_sqrt_h, seed}`` to write a baro.txt
            SYNTHESIZED from the reference height.

    Returns:
        a summary: the counts, the offset used, the standstill and the drive reader's counts.
    """
    folder = find_folder(src)
    with np.errstate(all="ignore"):
        return _convert(folder, out, msl_offset, vel_sigma, min_sats, integration, baro)


def _convert(folder: Path, out, msl_offset, vel_sigma, min_sats, integration, baro) -> dict:
    vel_sigma = [float(v) for v in vel_sigma]
    if len(vel_sigma) != 3 or not all(math.isfinite(v) and v > 0 for v in vel_sigma):
        raise NavjaxError(f"must be 3 numbers > 0, got {vel_sigma!r}", field="--vel-sigma")
    if isinstance(min_sats, bool) or not isinstance(min_sats, int) or min_sats < 0:
        raise NavjaxError(f"must be an integer >= 0, got {min_sats!r}", field="--min-sats")
    if msl_offset is not None and not (math.isfinite(msl_offset) and abs(msl_offset) < 200.0):
        raise NavjaxError(f"must be a finite offset below 200 m, got {msl_offset!r}", field="--msl-offset")
    d = {key: _load(folder, key) for key in FILES}
    imu_d = d["imu"]
    t = imu_d["IMU_second"]
    dt = np.diff(t)
    med = float(np.median(dt))
    bad = np.flatnonzero((dt < 0.5 * med) | (dt > 2.0 * med))
    if bad.size:
        raise NavjaxError(f"IMU interval {float(dt[bad[0]])!r} s at index {int(bad[0]) + 1} is outside "
                          f"[0.5, 2] x the median {med!r} s", path=folder / FILES["imu"], field="IMU_second")
    axes = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # FRD from right-forward-up
    w_b, f_b = imu_d["w"] @ axes.T, imu_d["f"] @ axes.T
    imu = np.column_stack([t, increments(t, w_b, integration), increments(t, f_b, integration)])
    span = imu_span(t)
    gnss, offset, method, counts = _gnss(d, span, msl_offset, vel_sigma, min_sats, folder)
    odo, counts["odo_dropped_outside_imu"] = drop_outside(
        np.column_stack([d["odo"]["CarChip_second_1HZ"], d["odo"]["CarChip_Speed_1HZ"]]), span)
    truth = _truth(d["ref"])
    static_s, static_why = _standstill(float(t[0]), d["ref"], d["odo"])
    counts.update({"imu_samples": len(t), "odo_written": len(odo), "truth_rows": len(truth)})
    baro_rows, baro_text = None, "none: this drive has no barometer"
    if baro is not None:
        ref_in, counts["baro_dropped_outside_imu"] = drop_outside(truth[:, [1, 4]], span)
        baro_rows = synthetic_baro(ref_in[:, 0], ref_in[:, 1], **baro)
        counts["baro_written"] = len(baro_rows)
        baro_text = (f"SYNTHESIZED from INSPVA height (not a measured barometer): white noise {baro['noise_m']:g} m "
                     f"at 1 Hz, drift {baro['drift_m_per_h']:g} m/h linear + {baro['rw_m_per_sqrt_h']:g} m/sqrt(h) "
                     f"random walk, seed {baro['seed']}, temperature constant {BARO_TEMPERATURE} K, "
                     "pressure_from_height with T0 = 293.15 K + L h0, P0 = 101325 Pa")
    source = {
        "format": "kingston2008",
        "dataset": "2008-06-23 Downtown Kingston, Ontario (NavINST lab, Queen's University / RMC)",
        "repository": REPOSITORY,
        "commit": COMMIT,
        "folder": FOLDER + "/",
        "license": "MIT (LICENSE beside the data; it must travel with any copy)",
        "path": str(folder),
        "gps_week": GPS_WEEK,
        "imu": f"{FILES['imu']}: 10 Hz de-noised f [m/s^2], w [rad/s]; axes right-forward-up -> FRD",
        "imu_axes": "x_frd = y_src, y_frd = x_src, z_frd = -z_src",
        "imu_increments": ("x[i] * (t[i] - t[i-1])" if integration == "rect" else
                           "(x[i-1] + x[i]) / 2 * (t[i] - t[i-1])")
        + " over (t[i-1], t[i]] ending at t[i]; first sample uses t[1] - t[0]",
        "gnss": f"{FILES['pos']} + {FILES['vel']}: GPS-only (BESTPOS/BESTVEL not used)",
        "gnss_height": "h = BGP_Alt - msl_to_ellipsoid_offset_m (BGP_Alt is above mean sea level)",
        "msl_to_ellipsoid_offset_m": offset,
        "msl_offset_method": method,
        "gnss_sigma": "sN = BGP_Lat_std, sE = BGP_Long_std, sD = BGP_Alt_std",
        "gnss_velocity": "BGV ENU -> NED: vN = BGV_vn, vE = BGV_ve, vD = -BGV_vu",
        "gnss_vel_sigma_m_s": vel_sigma,
        "gnss_min_satellites": min_sats,
        "gnss_outages": f"epochs with no_of_GPS < {min_sats} ({FILES['sats']}) are interpolated values: dropped",
        "odometer": f"{FILES['odo']}: CarChip_Speed_1HZ [m/s] at CarChip_second_1HZ",
        "truth": (f"{FILES['ref']}: NovAtel SPAN real-time (not independent of GNSS); vD = -INS_vu; roll = INS_Roll, "
                  "pitch = INS_Pitch, yaw = INS_Azi wrapped to [-180, 180) (ZYX in FRD/NED, same signs)"),
        "lever_arm": "unknown (not published with the data): written as [0, 0, 0]",
        "standstill": static_why,
        "baro": baro_text,
        "counts": counts,
    }
    config = {"imu": {"rate_hz": float(f"{1.0 / med:.9g}")}, "gnss": {"lever_arm_m": [0.0, 0.0, 0.0]},
              "odometer": {"kind": "speed"}, "source": source}
    if static_s is not None:
        config["alignment"] = {"static_s": static_s}
    drive_counts = write_converted(out, folder, imu=imu, gnss=gnss, odo=odo, baro=baro_rows,
                                   truth=truth, config=config)
    return {"format": "kingston2008", "out": str(out), "msl_to_ellipsoid_offset_m": offset, "static_s": static_s,
            "counts": counts, "drive_counts": drive_counts}
