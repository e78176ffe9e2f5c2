"""Trajectory exports for map viewers: GeoJSON, KML and GPX (``navjax run --export FILE``).

The filtered trajectory is cut into segments at the GNSS outage windows, so a viewer shows where
the filter ran on the INS (and odometer, barometer) alone: each segment is a line with
``kind`` = ``"gnss"`` or ``"outage"``, its start and end time (the drive's time, as the run
report's outages) and, for an outage, its window.  Neighbouring segments share their boundary point, so the
line has no gaps.  Coordinates are WGS-84 degrees and ellipsoidal height in metres (GeoJSON and
KML: longitude first).  XML is written with :mod:`xml.etree.ElementTree`.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navjax.errors import NavjaxError

FORMATS = {".geojson": "geojson", ".json": "geojson", ".kml": "kml", ".gpx": "gpx"}
COLORS_KML = {"gnss": "ff1f77b4", "outage": "ff2827d6"}  # aabbggrr: blue, red


class Segment(NamedTuple):
    kind: str  # "gnss" | "outage"
    i0: int  # first epoch
    i1: int  # last epoch (inclusive)
    window: tuple | None  # the outage window (start, end) [s] for an outage


def export_format(path) -> str:
    """The format of an export path from its suffix; a one-line error for any other."""
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise NavjaxError(f"cannot tell the export format of {str(path)!r}: use a file ending in "
                          f"{', '.join(FORMATS)}", field="--export")
    return fmt


def segments(t, windows) -> list[Segment]:
    """The epochs ``t`` cut at the outage ``windows`` [(start, end)]: an epoch inside ``[start,
    end)`` is an outage epoch; each segment ends on the first epoch of the next."""
    t = np.asarray(t, dtype=float)
    label = np.full(t.size, -1)
    for j, (a, b) in enumerate(windows):
        label[(t >= a) & (t < b)] = j
    out, i0 = [], 0
    for i in range(1, t.size + 1):
        if i == t.size or label[i] != label[i0]:
            j = int(label[i0])
            out.append(Segment("gnss" if j < 0 else "outage", i0, min(i, t.size - 1),
                               None if j < 0 else tuple(float(x) for x in windows[j])))
            i0 = i
    return out


def _props(seg: Segment, t) -> dict:
    p = {"kind": seg.kind, "start_s": float(t[seg.i0]), "end_s": float(t[seg.i1])}
    if seg.window is not None:
        p["outage_s"] = list(seg.window)
    return p


def geojson(t, lla, windows, name: str) -> str:
    """A FeatureCollection of one LineString per segment."""
    lat, lon, h = np.rad2deg(lla[:, 0]), np.rad2deg(lla[:, 1]), lla[:, 2]
    feats = []
    for s in segments(t, windows):
        k = slice(s.i0, s.i1 + 1)
        coords = np.column_stack([lon[k], lat[k], h[k]]).round(9).tolist()
        feats.append({"type": "Feature", "properties": _props(s, t),
                      "geometry": {"type": "LineString", "coordinates": coords}})
    return json.dumps({"type": "FeatureCollection", "name": name, "features": feats})


def _xml(root) -> str:
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def kml(t, lla, windows, name: str) -> str:
    """A KML document: one styled Placemark LineString per segment (outages in red)."""
    lat, lon, h = np.rad2deg(lla[:, 0]), np.rad2deg(lla[:, 1]), lla[:, 2]
    root = ET.Element("kml", xmlns="http://www.opengis.net/kml/2.2")
    doc = ET.SubElement(root, "Document")
    ET.SubElement(doc, "name").text = name
    for kind, color in COLORS_KML.items():
        st = ET.SubElement(ET.SubElement(doc, "Style", id=kind), "LineStyle")
        ET.SubElement(st, "color").text = color
        ET.SubElement(st, "width").text = "3"
    for s in segments(t, windows):
        p = _props(s, t)
        pm = ET.SubElement(doc, "Placemark")
        label = "GNSS outage" if s.kind == "outage" else "GNSS aided"
        ET.SubElement(pm, "name").text = f"{label} {p['start_s']:.1f}-{p['end_s']:.1f} s"
        ET.SubElement(pm, "styleUrl").text = f"#{s.kind}"
        ext = ET.SubElement(pm, "ExtendedData")
        for key, val in p.items():
            ET.SubElement(ET.SubElement(ext, "Data", name=key), "value").text = json.dumps(val)
        ls = ET.SubElement(pm, "LineString")
        ET.SubElement(ls, "altitudeMode").text = "absolute"
        k = range(s.i0, s.i1 + 1)
        ET.SubElement(ls, "coordinates").text = " ".join(f"{lon[i]:.9f},{lat[i]:.9f},{h[i]:.3f}" for i in k)
    return _xml(root)


def gpx(t, lla, windows, name: str) -> str:
    """A GPX 1.1 file: one track per segment, named by its kind and time (no absolute times: the
    drive's clock is not UTC)."""
    lat, lon, h = np.rad2deg(lla[:, 0]), np.rad2deg(lla[:, 1]), lla[:, 2]
    root = ET.Element("gpx", version="1.1", creator="navjax", xmlns="http://www.topografix.com/GPX/1/1")
    ET.SubElement(ET.SubElement(root, "metadata"), "name").text = name
    for s in segments(t, windows):
        p = _props(s, t)
        trk = ET.SubElement(root, "trk")
        label = "GNSS outage" if s.kind == "outage" else "GNSS aided"
        ET.SubElement(trk, "name").text = f"{label} {p['start_s']:.1f}-{p['end_s']:.1f} s"
        ET.SubElement(trk, "type").text = s.kind
        seg = ET.SubElement(trk, "trkseg")
        for i in range(s.i0, s.i1 + 1):
            pt = ET.SubElement(seg, "trkpt", lat=f"{lat[i]:.9f}", lon=f"{lon[i]:.9f}")
            ET.SubElement(pt, "ele").text = f"{h[i]:.3f}"
    return _xml(root)


WRITERS = {"geojson": geojson, "kml": kml, "gpx": gpx}


def write(path, t, lla, windows, name: str) -> None:
    """Write the trajectory (``t`` [s], ``lla`` [rad, rad, m]) to ``path`` in the format of its
    suffix, atomically."""
    from navjax.io.atomic import atomic_write_text

    atomic_write_text(path, WRITERS[export_format(path)](np.asarray(t), np.asarray(lla), list(windows), name))
