"""The binary cache of parsed tables beside a drive folder (navjax.io.tablecache)."""

import navjax  # noqa: F401  (x64)

import os
import time

import numpy as np
import pytest

from navjax.errors import NavjaxError
from navjax.io import read_drive, tablecache, textfiles
from navjax.io.adapters import check_out
from tests.test_io import _write


@pytest.fixture
def small_cache(monkeypatch):
    """Cache every file, whatever its size (the small test folders are far below MIN_BYTES)."""
    monkeypatch.setattr(tablecache, "MIN_BYTES", 0)
    monkeypatch.delenv("NAVJAX_NO_CACHE", raising=False)


def _age(folder, seconds=3600.0):
    """Give every file of the folder a modification time ``seconds`` ago (settled)."""
    t = time.time() - seconds
    for p in folder.iterdir():
        if p.is_file():
            os.utime(p, (t, t))


def _no_parse(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("parsed the text")

    monkeypatch.setattr(tablecache, "read_table_lines", refuse)


def _same(a, b):
    for x, y in zip(a.drive, b.drive):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
    for x, y in zip(a.truth, b.truth):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()


def test_second_read_loads_the_cache(tmp_path, monkeypatch, small_cache):
    folder = _write(tmp_path / "drive")
    _age(folder)
    first = read_drive(folder)
    assert first.counts["cached_files"] == []
    cached = sorted(p.name for p in (folder / tablecache.CACHE_DIR).iterdir())
    assert cached == ["baro.txt.npz", "gnss.txt.npz", "imu.txt.npz", "odo.txt.npz", "truth.nav.npz"]
    _no_parse(monkeypatch)
    second = read_drive(folder)
    assert sorted(second.counts["cached_files"]) == ["baro.txt", "gnss.txt", "imu.txt", "odo.txt", "truth.nav"]
    _same(first, second)


def test_a_changed_file_is_parsed_again(tmp_path, small_cache):
    folder = _write(tmp_path / "drive")
    _age(folder)
    read_drive(folder)
    imu = folder / "imu.txt"
    text = imu.read_text()
    lines = text.split("\n")
    first_row = lines[1].split()
    first_row[4] = first_row[4][:-1] + str((int(first_row[4][-1]) + 1) % 10)  # another last digit
    lines[1] = " ".join(first_row)
    new = "\n".join(lines)
    assert len(new) == len(text) and new != text  # the same size: only the time tells them apart
    imu.write_text(new)
    _age(folder, 1800.0)
    got = read_drive(folder)
    assert "imu.txt" not in got.counts["cached_files"]
    assert got.drive.dvel[0, 0] == float(first_row[4])


def test_a_fresh_file_is_not_cached(tmp_path, small_cache):
    """A file written less than SETTLE_S ago may still change within its clock tick."""
    folder = _write(tmp_path / "drive")
    read_drive(folder)
    assert not (folder / tablecache.CACHE_DIR).exists()


def test_cache_off_by_environment(tmp_path, monkeypatch, small_cache):
    monkeypatch.setenv("NAVJAX_NO_CACHE", "1")
    folder = _write(tmp_path / "drive")
    _age(folder)
    read_drive(folder)
    assert not (folder / tablecache.CACHE_DIR).exists()


def test_unwritable_folder_reads_without_cache(tmp_path, monkeypatch, small_cache):
    folder = _write(tmp_path / "drive")
    _age(folder)

    def refuse(self, *args, **kwargs):
        raise PermissionError("read-only")

    monkeypatch.setattr(type(folder), "mkdir", refuse)
    got = read_drive(folder)
    assert got.counts["imu"] > 0 and not (folder / tablecache.CACHE_DIR).exists()


def test_a_corrupt_cache_file_is_ignored_and_replaced(tmp_path, monkeypatch, small_cache):
    folder = _write(tmp_path / "drive")
    _age(folder)
    first = read_drive(folder)
    bad = folder / tablecache.CACHE_DIR / "imu.txt.npz"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    again = read_drive(folder)
    assert "imu.txt" not in again.counts["cached_files"]
    _same(first, again)
    _no_parse(monkeypatch)
    assert "imu.txt" in read_drive(folder).counts["cached_files"]


def test_errors_from_a_cached_table_name_the_line(tmp_path, monkeypatch, small_cache):
    """Validation runs on the cached table as on a parsed one, with the rows' own line numbers
    (here a comment line moves every row down one)."""
    folder = _write(tmp_path / "drive")
    odo = folder / "odo.txt"
    rows = odo.read_text().split("\n")
    rows.insert(3, "# a note")
    rows[5] = rows[5].split()[0] + " 500.0"  # an implausible speed on line 6
    odo.write_text("\n".join(rows))
    _age(folder)
    with pytest.raises(NavjaxError) as parsed:
        read_drive(folder)
    assert (folder / tablecache.CACHE_DIR / "odo.txt.npz").exists()
    _no_parse(monkeypatch)
    with pytest.raises(NavjaxError) as cached:
        read_drive(folder)
    assert str(cached.value) == str(parsed.value) and "odo.txt:6:" in str(parsed.value)


def test_a_drive_folder_with_its_cache_may_be_replaced(tmp_path, small_cache):
    folder = _write(tmp_path / "drive")
    _age(folder)
    read_drive(folder)
    assert (folder / tablecache.CACHE_DIR).is_dir()
    assert check_out(folder) == folder


def test_small_files_are_not_cached_by_default(tmp_path, monkeypatch):
    monkeypatch.delenv("NAVJAX_NO_CACHE", raising=False)
    folder = _write(tmp_path / "drive")
    _age(folder)
    read_drive(folder)
    assert not (folder / tablecache.CACHE_DIR).exists() and tablecache.MIN_BYTES >= 1 << 20
    assert textfiles.read_table_lines is tablecache.read_table_lines
