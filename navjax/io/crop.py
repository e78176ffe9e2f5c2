"""Crop a drive folder to a time span (``navjax run --span`` and ``navjax fit --span``).

A span is ``START:END`` in seconds from the drive's first IMU sample (like the ``+S:E`` outage
offsets); either end may be empty (``:1500`` = the first 1500 s, ``1500:`` = from 1500 s to the
end).  :func:`crop` keeps the IMU samples with ``t`` in ``[t0 + START, t0 + END]`` together with
the measurements aligned to them (each keeps its ``dt`` to its IMU sample) and the reference rows
in the same interval, and the GNSS sigma reference of the whole drive (the unit of the DOP
factor, :func:`navjax.io.drive.gnss_sigma_reference`: parameters fitted on one span then mean the
same noise on another).  A span that does not start at the drive start drops
``[alignment] static_s`` (the standstill it describes is no longer at the start), so the start-up
detects a standstill itself or makes a moving start.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from navjax.errors import NavjaxError
from navjax.io.drive import DriveFolder, gnss_sigma_reference

MIN_SPAN_S = 60.0
_SCALAR = {"odo": "odo_mask", "baro": "baro_mask"}


def parse_span(text: str, field: str = "--span") -> tuple[float | None, float | None]:
    """``START:END`` seconds from the drive start (either may be empty) as ``(start, end)``;
    errors name ``field`` (the option that gave the span)."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise NavjaxError(f"span must be START:END seconds from the drive start (either may be empty), got {text!r}",
                          field=field)
    out = []
    for part in parts:
        part = part.strip()
        if not part:
            out.append(None)
            continue
        try:
            value = float(part)
        except ValueError:
            raise NavjaxError(f"span must be START:END seconds from the drive start, got {text!r}",
                              field=field) from None
        if not math.isfinite(value):
            raise NavjaxError(f"span ends must be finite seconds, got {text!r}", field=field)
        out.append(value)
    start, end = out
    if start is not None and start < 0:
        raise NavjaxError(f"span start must be >= 0 s from the drive start, got {text!r}", field=field)
    if start is not None and end is not None and not end > start:
        raise NavjaxError(f"span end must follow its start, got {text!r}", field=field)
    return start, end


def crop(folder: DriveFolder, start_s: float | None = None, end_s: float | None = None, *,
         field: str = "--span") -> DriveFolder:
    """The drive cut to ``[t0 + start_s, t0 + end_s]`` (``None``: that end of the drive); errors
    name ``field``.

    Raises:
        NavjaxError: the span leaves less than 60 s of IMU data or no GNSS fix.
    """
    d = folder.drive
    t0 = float(d.t[0])
    lo = -math.inf if start_s is None else t0 + float(start_s)
    hi = math.inf if end_s is None else t0 + float(end_s)
    keep = (d.t >= lo) & (d.t <= hi)
    what = f"span {'' if start_s is None else f'{start_s:g}'}:{'' if end_s is None else f'{end_s:g}'} s"
    n = int(np.count_nonzero(keep))
    dur = float(d.t[keep][-1] - d.t[keep][0]) if n >= 2 else 0.0
    if dur < MIN_SPAN_S:
        raise NavjaxError(f"{what} leaves {dur:.1f} s of IMU data (the drive is {float(d.t[-1]) - t0:.1f} s), "
                          f"need at least {MIN_SPAN_S:g} s", path=folder.path, field=field)
    if not d.gnss_mask[keep].any():
        raise NavjaxError(f"{what} holds no GNSS fix", path=folder.path, field=field)
    drive = d._replace(**{name: np.asarray(getattr(d, name))[keep].copy() for name in d._fields})

    truth = folder.truth
    n_truth_dropped = 0
    if truth is not None:
        tk = (truth.t >= lo) & (truth.t <= hi)
        n_truth_dropped = int(np.count_nonzero(~tk))
        truth = truth._replace(**{name: None if getattr(truth, name) is None else getattr(truth, name)[tk].copy()
                                  for name in truth._fields})

    config = copy.deepcopy(folder.config)
    if not bool(keep[0]):  # the span no longer starts at the drive start
        config["alignment"] = {**(config.get("alignment") or {}), "static_s": None}

    counts = dict(folder.counts)
    counts["imu_dropped_span"] = int(len(d.t) - n)
    counts["imu"] = n
    for name, mask in (("gnss", "gnss_mask"), ("gnss_vel", "gnss_vel_mask"), *_SCALAR.items()):
        if name in counts:
            used = int(np.count_nonzero(getattr(drive, mask)))
            counts[f"{name}_dropped_span"] = int(np.count_nonzero(getattr(d, mask))) - used
            counts[name] = used
    if "truth" in counts:
        counts["truth_dropped_span"] = n_truth_dropped
        counts["truth"] = 0 if truth is None else len(truth.t)
    ref = folder.gnss_sigma_ref if folder.gnss_sigma_ref is not None else gnss_sigma_reference(d)
    return DriveFolder(path=folder.path, drive=drive, truth=truth, config=config, counts=counts, gnss_sigma_ref=ref)


def apply_span(folder: DriveFolder, text: str | None, field: str = "--span") -> DriveFolder:
    """``crop`` by a ``--span`` string (errors name ``field``); ``None`` returns the folder unchanged."""
    if text is None:
        return folder
    return crop(folder, *parse_span(text, field), field=field)
