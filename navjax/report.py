"""Reports: strict JSON written atomically, with the stage timings; the filter's fault keys.

Every command's report goes through :func:`write_report`; scripts and notebooks use it too.
"""

from __future__ import annotations

import json
import os

def write_report(path, report: dict, timings=None, **kw) -> None:
    """Write ``report`` as strict JSON (RFC 8259), atomically: see :func:`strict_json`.

    With ``timings`` (a :class:`navjax.timing.Stopwatch`, normally ``navjax.timing.current()``)
    the report gets ``timings_s`` and ``compiled_programs``, and the write itself is the stage
    ``write``.  The stage covers serializing the whole report and writing it to the temporary
    file; the timings are known only once that is done, so the file is written with a blank slot
    of fixed width where they go, the stage ends, and the timings (taken at that moment, which
    is also the end of ``total``) are written into the slot.  Left out of the figures: that
    overwrite of a few hundred bytes and the final rename.  ``kw`` goes to ``json.dumps``.
    """
    from navjax.io.atomic import atomic_path, atomic_write_text

    if timings is None:
        atomic_write_text(path, strict_json(report, **kw) + "\n")
        return
    slot = json.dumps("@@navjax-timings-slot@@")
    timings.add("write", 0.0)  # the key set of timings_s is fixed from here on
    with atomic_path(path) as tmp:
        with timings.stage("write"):
            keys = list(timings.timings())
            body = {k: v for k, v in report.items() if k not in ("timings_s", "compiled_programs")}
            body.update(timings_s="@@navjax-timings-slot@@", compiled_programs=timings.programs())
            pre, _, post = (strict_json(body, **kw) + "\n").partition(slot)
            width = len(timings_block(dict.fromkeys(keys, 0.0)))
            data = pre.encode() + b" " * width + post.encode()
            with open(tmp, "wb") as f:
                f.write(data)
        timings.stop()
        block = timings_block({k: timings.timings()[k] for k in keys}).encode()
        assert len(block) == width
        with open(tmp, "r+b") as f:
            f.seek(len(pre.encode()))
            f.write(block)


def timings_block(t: dict) -> str:
    """``timings_s`` as one line of fixed width (numbers padded with spaces, valid JSON)."""
    return "{" + ", ".join(f"{json.dumps(k)}: {min(max(v, 0.0), 9.9e7):15.6f}" for k, v in t.items()) + "}"


def strict_json(report: dict, **kw) -> str:
    """JSON text with no bare NaN/Infinity (which JSON does not have and strict parsers reject).

    Every non-finite number becomes ``null`` and the dict holding it gets a sibling key
    ``KEY_not_finite`` saying what it was: ``"-inf"`` for a value, or ``{"index": "nan", ...}``
    for the entries of a list (nested lists: the index path joined by ``/``).
    """
    return json.dumps(_finite(_plain(report)), indent=2, sort_keys=False, allow_nan=False, **kw)


def _plain(x):
    """Numpy scalars and arrays (and anything with ``.item``/``.tolist``) to Python values."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    if hasattr(x, "tolist"):
        return _plain(x.tolist())
    if hasattr(x, "item"):
        return x.item()
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return x  # json.dumps's ``default`` (or its TypeError) decides


def _bad(v) -> bool:
    import math

    return isinstance(v, float) and not math.isfinite(v)


def _list_nonfinite(x, path=""):
    """(index path, repr) of each non-finite number in a nested list; x with them as None."""
    found, out = [], []
    for i, v in enumerate(x):
        where = f"{path}/{i}" if path else str(i)
        if isinstance(v, list):
            f, w = _list_nonfinite(v, where)
            found += f
            out.append(w)
        elif _bad(v):
            found.append((where, repr(v)))
            out.append(None)
        else:
            out.append(_finite(v))
    return found, out


def _finite(x):
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if _bad(v):
                out[k], out[f"{k}_not_finite"] = None, repr(v)
            elif isinstance(v, list):
                found, out[k] = _list_nonfinite(v)
                if found:
                    out[f"{k}_not_finite"] = dict(found)
            else:
                out[k] = _finite(v)
        return out
    if isinstance(x, list):
        return _list_nonfinite(x)[1]
    return None if _bad(x) else x


FAULT_BITS = {1: "s_not_positive_definite", 2: "nonfinite_covariance", 4: "nonfinite_state"}


def fault_summary(fault, t) -> dict:
    """The report keys of the filter's per-epoch fault flags (navjax.filter.FAULT_*)."""
    import numpy as np

    fault = np.asarray(fault)
    bad = np.flatnonzero(fault != 0)
    return {
        "faults": int(bad.size),
        "first_fault_t": float(np.asarray(t)[bad[0]]) if bad.size else None,
        "faults_by_kind": {name: int(np.count_nonzero(fault & bit)) for bit, name in FAULT_BITS.items()},
    }
