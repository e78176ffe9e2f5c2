"""``drive.toml``: what the sensor files cannot say, parsed, type-checked and given defaults.

Sections (all optional)::

    [imu]        rate_hz = 100.0                 # default: 1 / median IMU dt
    [gnss]       lever_arm_m = [0.0, 0.0, 0.0]   # antenna in body FRD [m]
    [odometer]   kind = "speed" | "pulses"       # default "speed"
                 pulse_factor = 0.01             # metres per pulse, required for "pulses"
    [alignment]  static_s = 10.0                 # standstill at the start [s]; default None (unknown)
    [drive]      sensors = "paper"               # parameter profile name or relative path; default None
    [source]     ...                             # free-form provenance written by adapters

Unknown keys inside these sections are kept as they are; unknown top-level sections are kept
verbatim under ``config["meta"]`` (and written back at the top level by the writer).
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from navjax.errors import NavjaxError

CONFIG_FILE = "drive.toml"
KNOWN_SECTIONS = ("imu", "gnss", "odometer", "alignment", "drive", "source")
ODOMETER_KINDS = ("speed", "pulses")


def read_config(folder) -> dict:
    """Parse ``folder/drive.toml`` (absent: ``{}``) and fill the defaults; see the module doc."""
    path = Path(folder) / CONFIG_FILE
    if not path.exists():
        return normalize_config({}, path)
    try:
        text = path.read_bytes().decode("utf-8")
        raw = tomllib.loads(text)
    except UnicodeDecodeError:
        raise NavjaxError("drive.toml is not UTF-8 text", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        match = re.search(r"line (\d+)", str(exc))
        line = int(match.group(1)) if match else None
        raise NavjaxError(f"invalid TOML in drive.toml: {exc}", path=path, line=line) from None
    except OSError as exc:
        raise NavjaxError(f"cannot read drive.toml: {exc.strerror}", path=path) from None
    return normalize_config(raw, path)


def normalize_config(raw: dict, path=None) -> dict:
    """Type-check a parsed ``drive.toml`` and return a new dict with every default filled."""
    for section in KNOWN_SECTIONS:
        if section in raw and not isinstance(raw[section], dict):
            raise NavjaxError("must be a table ([section])", path=path, field=section)
    get = lambda section: copy.deepcopy(raw.get(section, {}))  # noqa: E731
    imu, gnss, odo = get("imu"), get("gnss"), get("odometer")
    alignment, drive = get("alignment"), get("drive")
    if "rate_hz" in imu:
        imu["rate_hz"] = _number(imu["rate_hz"], path, "imu.rate_hz", positive=True)
    gnss["lever_arm_m"] = _vector3(gnss.get("lever_arm_m", [0.0, 0.0, 0.0]), path, "gnss.lever_arm_m")
    odo["kind"] = odo.get("kind", "speed")
    if odo["kind"] not in ODOMETER_KINDS:
        raise NavjaxError(f"must be one of {ODOMETER_KINDS}, got {odo['kind']!r}", path=path, field="odometer.kind")
    if odo["kind"] == "pulses" or "pulse_factor" in odo:
        if "pulse_factor" not in odo:
            raise NavjaxError("required when kind = 'pulses'", path=path, field="odometer.pulse_factor")
        odo["pulse_factor"] = _number(odo["pulse_factor"], path, "odometer.pulse_factor", positive=True)
    else:
        odo["pulse_factor"] = None
    static = alignment.get("static_s")
    alignment["static_s"] = None if static is None else _number(static, path, "alignment.static_s", nonneg=True)
    drive["sensors"] = drive.get("sensors")
    if drive["sensors"] is not None and not isinstance(drive["sensors"], str):
        raise NavjaxError("must be a string (profile name or path)", path=path, field="drive.sensors")
    meta = {k: copy.deepcopy(v) for k, v in raw.items() if k not in KNOWN_SECTIONS}
    return {"imu": imu, "gnss": gnss, "odometer": odo, "alignment": alignment, "drive": drive,
            "source": get("source"), "meta": meta}


def _number(value, path, field, *, positive=False, nonneg=False) -> float:
    """A finite int/float (not bool) as float, optionally > 0 or >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise NavjaxError(f"must be a finite number, got {value!r}", path=path, field=field)
    if (positive and value <= 0) or (nonneg and value < 0):
        raise NavjaxError(f"must be {'> 0' if positive else '>= 0'}, got {value!r}", path=path, field=field)
    return float(value)


def _vector3(value, path, field) -> list[float]:
    """A list of three finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise NavjaxError(f"must be a list of 3 numbers, got {value!r}", path=path, field=field)
    return [_number(v, path, field) for v in value]


def config_toml(config: dict) -> str:
    """``drive.toml`` text of a config dict (None values dropped, ``meta`` back at the top level)."""
    config = dict(config)
    meta = config.pop("meta", None) or {}
    if not isinstance(meta, dict):
        raise NavjaxError("config['meta'] must be a dict", field="meta")
    merged = {**{k: v for k, v in meta.items() if k not in config}, **config}
    try:
        return tomli_w.dumps(_plain(merged))
    except (TypeError, ValueError) as exc:
        raise NavjaxError(f"config cannot be written as TOML: {exc}", field="config") from None


def _plain(value):
    """Numpy scalars/arrays to Python values, tuples to lists, None entries removed, recursively."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, np.generic):
        return value.item()
    return value
