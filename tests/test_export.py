"""`navjax run --export`: the trajectory as GeoJSON, KML and GPX, cut at the outage windows
(navjax/io/export.py), read back with json and ElementTree."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from navjax.cli import main
from navjax.io import export

OUTAGE = "120:140"  # seconds from the drive start


@pytest.fixture(scope="module")
def exported(simulated_folder, tmp_path_factory):
    folder = simulated_folder(180.0, seed=2)
    d = tmp_path_factory.mktemp("export")
    files = [d / "t.geojson", d / "t.kml", d / "t.gpx"]
    argv = ["run", str(folder.path), "--config", "gnss_ins", "--outage", OUTAGE, "--out", str(d / "run")]
    for f in files:
        argv += ["--export", str(f)]
    assert main(argv) == 0
    traj = np.load(d / "run" / "trajectory.npz")
    return folder, traj, files


def _lines_geojson(path):
    fc = json.loads(path.read_text())
    assert fc["type"] == "FeatureCollection"
    return [(f["properties"], np.asarray(f["geometry"]["coordinates"])) for f in fc["features"]]


def _lines_kml(path):
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    out = []
    for pm in ET.parse(path).getroot().iterfind(".//k:Placemark", ns):
        props = {d.get("name"): json.loads(d.find("k:value", ns).text) for d in pm.iterfind(".//k:Data", ns)}
        text = pm.find(".//k:coordinates", ns).text.split()
        out.append((props, np.array([[float(x) for x in c.split(",")] for c in text])))
    return out


def _lines_gpx(path):
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    out = []
    for trk in ET.parse(path).getroot().iterfind("g:trk", ns):
        pts = [(float(p.get("lon")), float(p.get("lat")), float(p.find("g:ele", ns).text))
               for p in trk.iterfind(".//g:trkpt", ns)]
        out.append(({"kind": trk.find("g:type", ns).text}, np.array(pts)))
    return out


@pytest.mark.parametrize("fmt, read", [(0, _lines_geojson), (1, _lines_kml), (2, _lines_gpx)],
                         ids=["geojson", "kml", "gpx"])
def test_the_export_is_the_trajectory_cut_at_the_outage(exported, fmt, read):
    folder, traj, files = exported
    lines = read(files[fmt])
    assert [p["kind"] for p, _ in lines] == ["gnss", "outage", "gnss"]
    # the segments share their boundary points and hold every epoch once
    pts = np.concatenate([lines[0][1]] + [c[1:] for _, c in lines[1:]])
    want = np.column_stack([np.rad2deg(traj["lla"][:, 1]), np.rad2deg(traj["lla"][:, 0]), traj["lla"][:, 2]])
    assert pts.shape == want.shape
    np.testing.assert_allclose(pts[:, :2], want[:, :2], atol=1e-8)
    np.testing.assert_allclose(pts[:, 2], want[:, 2], atol=1e-3)
    # the outage segment covers the window's epochs
    t = traj["t"]  # the drive's time, as the --outage window
    n_in = int(np.sum((t >= 120.0) & (t < 140.0)))
    assert len(lines[1][1]) == n_in + 1
    if fmt < 2:
        p = lines[1][0]
        assert p["outage_s"] == pytest.approx([120.0, 140.0])
        assert 120.0 <= p["start_s"] < 121.0 and 140.0 <= p["end_s"] < 141.0


def test_segments_without_outages_is_one_line():
    assert export.segments(np.arange(10.0), []) == [export.Segment("gnss", 0, 9, None)]
    s = export.segments(np.arange(10.0), [(0.0, 3.0), (8.0, 20.0)])
    assert [(x.kind, x.i0, x.i1) for x in s] == [("outage", 0, 3), ("gnss", 3, 8), ("outage", 8, 9)]


def test_an_unknown_export_format_is_a_one_line_error(simulated_folder, tmp_path, capsys):
    folder = simulated_folder(180.0, seed=2)
    bad = tmp_path / "t.shp"
    rc = main(["run", str(folder.path), "--config", "gnss_ins", "--export", str(bad), "--report", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--export" in err[0] and ".geojson" in err[0]
    assert not bad.exists() and not (tmp_path / "r.json").exists()
