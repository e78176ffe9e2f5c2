"""``drive.toml``: what the sensor files cannot say, parsed, type-checked and given defaults.

Sections (all optional)::

    [imu]        rate_hz = 100.0                 # default: 1 / median IMU dt
    [gnss]       lever_arm_m = [0.0, 0.0, 0.0]   # antenna in body FRD [m]
    [odometer]   kind = "speed" | "pulses"       # default "speed"
                 pulse_factor = 0.01             # metres per pulse, required for "pulses"
    [alignment]  static_s = 10.0                 # standstill at the start [s]; default None (unknown)
    [drive]      sensors = "paper"               # parameter profile name or relative path; default None
    [source]     ...                             # free-form provenance written by adapters

Every key is checked: an unknown section or key (a typo such as ``[alignmnet]`` or
``static_sec``) is an error naming it, its line and the closest valid name, never silently
ignored (:data:`KNOWN_KEYS`; ``[source]`` is free-form provenance).  The lever arm must be
within :data:`MAX_LEVER_ARM_M` of the IMU.  ``config["meta"]`` is always empty when read (it is
kept for writers: :func:`config_toml` writes its sections at the top level).
"""

from __future__ import annotations

import copy
import difflib
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from navjax.errors import NavjaxError

CONFIG_FILE = "drive.toml"
KNOWN_SECTIONS = ("imu", "gnss", "odometer", "alignment", "drive", "source")
# the keys of each section (None: free-form); a new setting is added here and in normalize_config
KNOWN_KEYS = {
    "imu": ("rate_hz",),
    "gnss": ("lever_arm_m",),
    "odometer": ("kind", "pulse_factor"),
    "alignment": ("static_s",),
    "drive": ("sensors",),
    "source": None,
}
ODOMETER_KINDS = ("speed", "pulses")
MAX_LEVER_ARM_M = 10.0  # a GNSS antenna further than this from the IMU is not on the same car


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
    return normalize_config(raw, path, text=text)


def _line_of(text: str | None, section: str, key: str | None = None) -> int | None:
    """1-based line of ``[section]`` (or of ``key = `` inside it) in the TOML text, if found."""
    if not text:
        return None
    current = None
    for i, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        m = re.match(r"^\[\s*([^\]]+?)\s*\]", stripped)
        if m:
            current = m.group(1).strip().strip('"\'')
            if key is None and current == section:
                return i
            continue
        m = re.match(r"^([A-Za-z0-9_.\"'-]+)\s*=", stripped)
        if m:
            name = m.group(1).strip('"\'')
            if key is None and current is None and name.split(".")[0] == section:
                return i
            if key is not None and (current == section and name == key or current is None and name == f"{section}.{key}"):
                return i
    return None


def _suggest(name: str, choices) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(choices)})"


def check_keys(raw: dict, path=None, text: str | None = None) -> None:
    """An unknown section or key is an error naming it, its line and the closest valid name."""
    for section, value in raw.items():
        if section not in KNOWN_KEYS:
            raise NavjaxError(f"unknown section [{section}]{_suggest(section, KNOWN_SECTIONS)}", path=path,
                              line=_line_of(text, section), field=section)
        if not isinstance(value, dict):
            raise NavjaxError("must be a table ([section])", path=path, field=section)
        keys = KNOWN_KEYS[section]
        if keys is None:
            continue
        for key in value:
            if key not in keys:
                raise NavjaxError(f"unknown key '{key}' in [{section}]{_suggest(key, keys)}", path=path,
                                  line=_line_of(text, section, key), field=f"{section}.{key}")


def normalize_config(raw: dict, path=None, *, text: str | None = None) -> dict:
    """Type-check a parsed ``drive.toml`` and return a new dict with every default filled."""
    check_keys(raw, path, text)
    get = lambda section: copy.deepcopy(raw.get(section, {}))  # noqa: E731
    imu, gnss, odo = get("imu"), get("gnss"), get("odometer")
    alignment, drive = get("alignment"), get("drive")
    if "rate_hz" in imu:
        imu["rate_hz"] = _number(imu["rate_hz"], path, "imu.rate_hz", positive=True)
    gnss["lever_arm_m"] = _vector3(gnss.get("lever_arm_m", [0.0, 0.0, 0.0]), path, "gnss.lever_arm_m")
    big = max(abs(x) for x in gnss["lever_arm_m"]) or 1.0
    arm = big * math.sqrt(sum((x / big) ** 2 for x in gnss["lever_arm_m"]))  # no overflow at 1e300
    if not arm <= MAX_LEVER_ARM_M:
        raise NavjaxError(f"the GNSS antenna is {arm:.6g} m from the IMU; a lever arm beyond {MAX_LEVER_ARM_M:g} m "
                          "is not on the same car (metres, body FRD)", path=path, line=_line_of(text, "gnss", "lever_arm_m"),
                          field="gnss.lever_arm_m")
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
    meta = {}  # unknown sections are errors (check_keys); kept for config_toml's callers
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
