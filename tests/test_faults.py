"""Faults of settings and outputs (issue 13, items 2-5), each built from a simulated drive.

Every bad setting is a one-line ``navjax: error:`` naming the file and key, exit 2, with nothing
written; a numerical fault of the filter is a one-line warning and exit 3 (0 with
``--allow-faults``) with strict-JSON outputs that say so; fit checkpoints are data that a resume
checks against the fit; output paths are checked before the work, folders are replaced whole,
files get the user's umask.  The sensor faults of the issue's table (item 1) are not here.
"""

import json
import os
import pickle
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

import navjax  # noqa: F401
from navjax import params as prm
from navjax.cli import main

DURATION, SEED = 180.0, 1  # the drive of test_filter.py and test_plots.py (cached for the session)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drive(simulated_folder):
    return simulated_folder(DURATION, seed=SEED)


def _copy(folder, dst: Path) -> Path:
    shutil.copytree(folder.path, dst)
    return dst


def _edit_config(path: Path, edit) -> None:
    cfg = tomllib.loads((path / "drive.toml").read_text())
    edit(cfg)
    (path / "drive.toml").write_text(tomli_w.dumps(cfg))


def _one_line(capsys, rc, code, *words, progress=False):
    """The command exited ``code`` with exactly one line on stderr holding ``words`` (beside a
    progress bar's lines where ``progress``: the message is then the last line)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code, err
    if progress:
        err = [line for line in err if line.startswith("navjax:")] if err[-1].startswith("navjax:") else err
    assert len(err) == 1, err
    prefix = "navjax: error:" if code == 2 else "navjax: warning:"
    assert err[0].startswith(prefix), err[0]
    for w in words:
        assert w in err[0], (w, err[0])
    return err[0]


def _listing(folder: Path) -> set:
    """Every entry under ``folder`` (hidden temporaries included)."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def _strict(text: str):
    def bad(name):
        raise ValueError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=bad)


# ------------------------------------------------------------------------------- drive.toml


def _typo_section(c):
    c["alignmnet"] = c.pop("alignment")


def _typo_key(c):
    c["alignment"]["static_sec"] = c["alignment"].pop("static_s")


DRIVE_TOML_CASES = [
    (_typo_section, ["unknown section [alignmnet]", "did you mean 'alignment'", "drive.toml:"]),
    (_typo_key, ["unknown key 'static_sec' in [alignment]", "did you mean 'static_s'", "alignment.static_sec"]),
    (lambda c: c["alignment"].update(static_s=250.0),
     ["alignment.static_s", "250 s is longer than the standstill", "the car moves at 6"]),
    (lambda c: c["gnss"].update(lever_arm_m=[1000.0, 0.0, 0.0]), ["gnss.lever_arm_m", "1000 m", "beyond 10 m"]),
    (lambda c: c["gnss"].update(lever_arm_m=[0.0, 1e300, 0.0]), ["gnss.lever_arm_m", "1e+300 m", "beyond 10 m"]),
]


@pytest.mark.parametrize("edit,words", DRIVE_TOML_CASES, ids=["section_typo", "key_typo", "static_s_250",
                                                               "lever_1km", "lever_1e300"])
def test_bad_drive_toml_is_one_line_and_writes_nothing(drive, tmp_path, capsys, edit, words):
    d = _copy(drive, tmp_path / "drive")
    _edit_config(d, edit)
    before = _listing(tmp_path)
    rc = main(["run", str(d), "--out", str(tmp_path / "out"), "--report", str(tmp_path / "r.json")])
    _one_line(capsys, rc, 2, *words)
    assert _listing(tmp_path) == before


def test_static_s_within_the_standstill_is_accepted(drive, tmp_path, capsys):
    """The check is not a blanket refusal: 50 s of the 60-s standstill is a valid setting."""
    d = _copy(drive, tmp_path / "drive")
    _edit_config(d, lambda c: c["alignment"].update(static_s=50.0))
    rep = tmp_path / "r.json"
    assert main(["run", str(d), "--config", "gnss_ins", "--report", str(rep)]) == 0
    assert _strict(rep.read_text())["start"]["static_s"] == pytest.approx(50.0, abs=0.05)


# ------------------------------------------------------------------------------ parameter files

PARAM_CASES = [
    ("[gnss]\npos_sigma_h_m = 0.0\n", ["gnss.pos_sigma_h_m", "0.0 is outside", "[0.005, 100]", "switches"]),
    ("[gnss]\npos_sigma_h_m = 1e-300\n", ["gnss.pos_sigma_h_m", "1e-300 is outside", "[0.005, 100]"]),
    ("[barometer]\nheight_sigma_m = 0\n", ["barometer.height_sigma_m", "[0.01, 50]"]),
    ("[priors]\npos_sigma_m = 1e300\n", ["priors.pos_sigma_m", "1e+300 is outside", "[0.001, 1000]"]),
    ("[priors]\nyaw_sigma_deg = 1e300\n", ["priors.yaw_sigma_deg", "[0.001, 180]"]),
]


@pytest.mark.parametrize("text,words", PARAM_CASES, ids=["sigma_0", "sigma_1e-300", "baro_0", "prior_1e300",
                                                          "yaw_1e300"])
def test_parameter_file_out_of_range_is_one_line(drive, tmp_path, capsys, text, words):
    pfile = tmp_path / "p.toml"
    pfile.write_text(text)
    before = _listing(tmp_path)
    rc = main(["run", str(drive.path), "--params", str(pfile), "--out", str(tmp_path / "out"),
               "--report", str(tmp_path / "r.json")])
    _one_line(capsys, rc, 2, str(pfile), *words)
    assert _listing(tmp_path) == before


def test_fit_init_with_a_zero_gnss_sigma_is_an_error_not_a_silent_skip(drive, tmp_path, capsys):
    pfile = tmp_path / "init.toml"
    pfile.write_text("[gnss]\nvel_sigma_m_per_s = 0.0\n")
    rc = main(["fit", str(drive.path), "--init", str(pfile), "--config", "gnss_ins", "--out", str(tmp_path / "f.toml")])
    _one_line(capsys, rc, 2, "gnss.vel_sigma_m_per_s", "[0.001, 10]")
    assert not (tmp_path / "f.toml").exists()


def test_repository_parameter_files_and_zero_switches_still_load(tmp_path):
    files = sorted((ROOT / "examples").glob("*.toml"))
    assert files
    for f in files:
        prm.load(f)
    # 0 switches a term off where Spec.positive is False; the same 0 on a sigma is refused above
    off = [s for s in prm.TABLE if not s.positive]
    assert off
    pfile = tmp_path / "off.toml"
    sections = {}
    for s in off:
        sections.setdefault(s.section, {})[s.key] = 0.0
    pfile.write_text(tomli_w.dumps(sections))
    p = prm.load(pfile)
    assert all(float(p[f"{s.section}__{s.key}"]) == 0.0 for s in off)
    # a file the fit writes (prm.dump of values inside the bounds) reads back
    prm.dump(prm.paper(), tmp_path / "paper.toml")
    assert prm.to_datasheet(prm.load(tmp_path / "paper.toml")) == prm.to_datasheet(prm.paper())


# -------------------------------------------------------------------------- numerical faults


@pytest.fixture(scope="module")
def faulting_drive(drive, tmp_path_factory):
    """The drive with one GNSS fix reporting sigma 1e200 m: its R overflows to inf, the update's
    S is not finite, and the filter flags that epoch as faulted (and skips its update)."""
    d = _copy(drive, tmp_path_factory.mktemp("fault") / "drive")
    lines = (d / "gnss.txt").read_text().split("\n")
    rows = [i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")]
    i = rows[100]
    cols = lines[i].split()
    cols[7:10] = ["1e200"] * 3  # the position sigma of a 13-column row (KF-GINS's order)
    lines[i] = " ".join(cols)
    (d / "gnss.txt").write_text("\n".join(lines))
    return d, float(cols[0])


def test_a_faulted_run_warns_exits_3_and_writes_strict_json(faulting_drive, tmp_path, capsys):
    d, t_fix = faulting_drive
    rep, out, plot = tmp_path / "r.json", tmp_path / "out", tmp_path / "run.png"
    argv = ["run", str(d), "--no-gating", "--report", str(rep), "--out", str(out), "--plot", str(plot)]
    line = _one_line(capsys, main(argv), 3, "1 epoch with a numerical fault", f"the first at t = {t_fix:.3f} s",
                     "--allow-faults")
    assert "exit 3" in line
    text = rep.read_text()
    assert "NaN" not in text and "Infinity" not in text
    r = _strict(text)
    assert r["faults"] == 1 and r["first_fault_t"] == t_fix
    assert r["faults_by_kind"]["s_not_positive_definite"] == 1
    # the skipped update made the total -inf (null in JSON, with the reason beside it), never a
    # likelihood that looks better than the healthy drive's
    assert r["log_likelihood"] is None and r["log_likelihood_not_finite"] == "-inf"
    assert "faulted update" in r["log_likelihood_note"]
    with np.load(out / "trajectory.npz") as z:
        assert np.count_nonzero(z["fault"]) == 1 and z["t"][np.flatnonzero(z["fault"])[0]] == t_fix
    assert plot.stat().st_size > 0
    # accepted on request: the same warning, exit 0
    rc = main(argv + ["--allow-faults"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 0 and len(err) == 1 and "accepted (--allow-faults)" in err[0]


def test_a_healthy_run_has_no_fault_and_a_finite_likelihood(drive, tmp_path, capsys):
    rep = tmp_path / "r.json"
    assert main(["run", str(drive.path), "--no-gating", "--report", str(rep)]) == 0
    assert capsys.readouterr().err == ""
    r = _strict(rep.read_text())
    assert r["faults"] == 0 and r["first_fault_t"] is None and np.isfinite(r["log_likelihood"])
    assert not any(k.endswith("_not_finite") for k in r)


def test_fit_with_faults_at_the_initial_parameters_is_one_line(faulting_drive, tmp_path, capsys):
    """A faulted update makes the loss +inf: at the start the fit cannot begin, and says where."""
    d, t_fix = faulting_drive
    rc = main(["fit", str(d), "--config", "gnss_ins", "--no-gating", "--steps", "1", "--out", str(tmp_path / "f.toml"),
               "--report", str(tmp_path / "f.json")])
    _one_line(capsys, rc, 2, "not finite at the initial parameters", "numerical fault", f"t = {t_fix:.3f} s")
    assert not (tmp_path / "f.toml").exists() and not (tmp_path / "f.json").exists()


def test_montecarlo_with_a_faulted_run_exits_3(tmp_path, capsys, monkeypatch):
    """The study's fault count decides the exit code (a fault injected into the real study's
    metrics: the filter's healthy runs have none)."""
    from navjax import mc

    real = mc.run_study

    def with_a_fault(*a, **k):
        study = real(*a, **k)
        faults = np.array(study.metrics.faults)
        faults[1, 0] = 2
        return study._replace(metrics=study.metrics._replace(faults=faults))

    monkeypatch.setattr(mc, "run_study", with_a_fault)
    rep = tmp_path / "mc.json"
    rc = main(["montecarlo", "--runs", "2", "--chunk", "2", "--configs", "gnss_ins", "--outage-length", "10",
               "--pre", "30", "--duration", "200", "--report", str(rep)])
    _one_line(capsys, rc, 3, "2 epochs with a numerical fault", "in 1 runs", "window 1 (gnss_ins", progress=True)
    r = _strict(rep.read_text())
    assert r["faults"] == 2 and r["faulted_runs"] == 1 and r["first_faulted_run"]["window"] == 1
    assert r["timings_s"]["montecarlo"] >= 0 and r["timings_s"]["total"] > 0  # written with exit 3 too


# ------------------------------------------------------------------------------- checkpoints


# --keep-unidentifiable: these tests are about the checkpoint; without it, a 2-step fit's
# unidentifiable keys are held and the rest refitted by Fisher scoring (6 min of CI)
BASE_FIT = ["--config", "gnss_ins", "--keep-unidentifiable", "--optimizer", "adam", "--steps", "3"]


@pytest.fixture(scope="module")
def adam_fit(drive, tmp_path_factory):
    """One short Adam fit with a checkpoint; a stale temporary of a killed fit lies beside it."""
    root = tmp_path_factory.mktemp("fit")
    ck = root / "fit.ckpt"
    stale = root / f".fit.ckpt.{_dead_pid()}.abcdefgh.tmp"
    stale.write_bytes(b"half a checkpoint")
    live = root / ".fit.ckpt.1.abcdefgh.tmp"  # pid 1 runs: another writer's, kept
    live.write_bytes(b"x")
    rc = main(["fit", str(drive.path), *BASE_FIT[:-1], "2",
               "--checkpoint", str(ck), "--out", str(root / "p.toml"), "--report", str(root / "fit.json")])
    assert rc == 0
    return root, ck, stale, live


def test_fit_checkpoint_is_data_and_stale_temporaries_are_cleaned(adam_fit):
    from tuning import optimize as fm

    root, ck, stale, live = adam_fit
    assert not stale.exists() and live.exists()
    with np.load(ck, allow_pickle=False) as z:  # a plain npz: no pickle needed to read it
        meta = json.loads(str(z["meta"][()]))
    assert meta["format"] == fm.CHECKPOINT_FORMAT and meta["optimizer"] == "adam" and meta["step"] == 2
    assert meta["identity"]["config"] == "gnss_ins" and meta["identity"]["freeze"] == []
    assert meta["identity"]["drives"][0]["imu_samples"] > 0


@pytest.mark.parametrize("change,words", [
    (["--freeze", "gnss.pos_sigma_v_m"], ["--freeze (checkpoint none, now gnss.pos_sigma_v_m)"]),
    (["--config", "gnss_ins_odo"], ["--config (checkpoint gnss_ins, now gnss_ins_odo)"]),
    (["--optimizer", "lbfgs"], ["--optimizer (checkpoint adam, now lbfgs)"]),
    (["--span", ":150"], ["drives (the same folders, but their data differ"]),
    (["--prior-sigma", "0.5"], ["--prior-sigma (checkpoint none, now 0.5)"]),
], ids=["freeze", "config", "optimizer", "span", "prior"])
def test_resume_of_another_fit_names_what_differs(drive, adam_fit, tmp_path, capsys, change, words):
    _, ck, _, _ = adam_fit
    saved = ck.read_bytes()
    argv = ["fit", str(drive.path), *BASE_FIT, "--checkpoint", str(ck), "--resume", "--out", str(tmp_path / "p.toml")]
    i = argv.index(change[0]) if change[0] in argv else None
    if i is not None:
        argv[i + 1] = change[1]
    else:
        argv += change
    _one_line(capsys, main(argv), 2, str(ck), "belongs to another fit", *words)
    assert not (tmp_path / "p.toml").exists() and ck.read_bytes() == saved


class _Payload:
    """A crafted 'checkpoint': unpickling it would create the marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _truncated(ck, dst):
    dst.write_bytes(ck.read_bytes()[: len(ck.read_bytes()) // 2])


def _pickled(ck, dst):
    dst.write_bytes(pickle.dumps({"u": _Payload(dst.parent / "pwned")}))


def _object_array(ck, dst):
    with open(dst, "wb") as f:
        np.savez(f, meta=np.array("{}"), u=np.array([_Payload(dst.parent / "pwned")], dtype=object))


def _wrong_leaf(ck, dst):
    with np.load(ck, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["leaf_1"] = np.zeros(arrays["leaf_1"].size + 1)
    with open(dst, "wb") as f:
        np.savez(f, **arrays)


def _inconsistent(ck, dst):
    with np.load(ck, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["u_path"] = arrays["u_path"][:-1]
    with open(dst, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("craft,words", [
    (_truncated, ["not a usable navjax fit checkpoint", "truncated"]),
    (_pickled, ["not a usable navjax fit checkpoint", "pickled data"]),
    (_object_array, ["not a usable navjax fit checkpoint", "pickled"]),
    (_wrong_leaf, ["optimizer state array 1"]),
    (_inconsistent, ["inconsistent array shapes"]),
], ids=["truncated", "pickle", "object_array", "wrong_leaf", "inconsistent"])
def test_a_bad_checkpoint_is_one_line_and_runs_no_code(drive, adam_fit, tmp_path, capsys, craft, words):
    _, ck, _, _ = adam_fit
    bad = tmp_path / "bad.ckpt"
    craft(ck, bad)
    rc = main(["fit", str(drive.path), *BASE_FIT, "--checkpoint", str(bad), "--resume", "--out",
               str(tmp_path / "p.toml")])
    _one_line(capsys, rc, 2, str(bad), *words)
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "p.toml").exists()


def test_fit_resumes_from_its_checkpoint(drive, adam_fit, tmp_path):
    root, ck, _, _ = adam_fit
    shutil.copy(ck, tmp_path / "fit.ckpt")
    rep = tmp_path / "fit.json"
    assert main(["fit", str(drive.path), *BASE_FIT, "--checkpoint", str(tmp_path / "fit.ckpt"), "--resume",
                 "--out", str(tmp_path / "p.toml"), "--report", str(rep)]) == 0
    first = _strict((root / "fit.json").read_text())
    more = _strict(rep.read_text())
    assert more["iterations"] == 3
    assert more["history"]["loss"][:3] == first["history"]["loss"]  # continued, not restarted


def test_fisher_fit_writes_its_checkpoint_and_resumes(drive, tmp_path):
    from tuning import optimize as fm

    ck = tmp_path / "fisher.ckpt"
    freeze = "imu.gyro_arw_deg_per_sqrt_h,imu.accel_vrw_m_per_s_per_sqrt_h,imu.gyro_bias_rw_deg_per_h_per_sqrt_h," \
             "imu.accel_bias_rw_mg_per_sqrt_h,gnss.pos_sigma_v_m"
    argv = ["fit", str(drive.path), "--config", "gnss_ins", "--keep-unidentifiable", "--optimizer", "fisher", "--freeze", freeze,
            "--checkpoint", str(ck), "--out", str(tmp_path / "p.toml")]
    assert main(argv + ["--steps", "1", "--report", str(tmp_path / "one.json")]) == 0
    state = fm.load_checkpoint(ck)
    one = _strict((tmp_path / "one.json").read_text())
    assert state["optimizer"] == "fisher" and state["step"] == one["iterations"] == 1
    assert state["identity"]["keys"] == ["gnss.pos_sigma_h_m", "gnss.vel_sigma_m_per_s"]
    assert main(argv + ["--steps", "2", "--resume", "--report", str(tmp_path / "two.json")]) == 0
    two = _strict((tmp_path / "two.json").read_text())
    assert two["history"]["loss"][:2] == one["history"]["loss"]
    assert fm.load_checkpoint(ck)["step"] == two["iterations"] >= 1


# ----------------------------------------------------------------------------------- outputs


def _no_work(monkeypatch):
    """Fail the test if the command starts its computation."""
    from navjax import runner

    def boom(*a, **k):
        raise AssertionError("the computation started before the output check")

    monkeypatch.setattr(runner, "prepare", boom)


@pytest.mark.parametrize("option,target,words", [
    ("--out", "blocker/out", ["--out", "blocker is a file, not a folder"]),
    ("--report", "blocker/r.json", ["--report", "is a file, not a folder"]),
    ("--plot", "a_folder", ["--plot", "is a folder, not a file"]),
])
def test_unwritable_output_is_found_before_the_computation(drive, tmp_path, capsys, monkeypatch, option, target,
                                                           words):
    (tmp_path / "blocker").write_text("a file where a folder should be")
    (tmp_path / "a_folder").mkdir()
    before = _listing(tmp_path)
    _no_work(monkeypatch)
    rc = main(["run", str(drive.path), option, str(tmp_path / target)])
    _one_line(capsys, rc, 2, *words)
    assert _listing(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_found_before_the_computation(drive, tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    _no_work(monkeypatch)
    try:
        rc = main(["run", str(drive.path), "--report", str(ro / "r.json")])
        _one_line(capsys, rc, 2, "--report", "no permission")
    finally:
        ro.chmod(0o755)


def test_fit_and_montecarlo_check_their_outputs_first(tmp_path, capsys, monkeypatch):
    from navjax.commands import montecarlo as mcc

    (tmp_path / "blocker").write_text("x")
    monkeypatch.setattr(mcc, "run", lambda *a: (_ for _ in ()).throw(AssertionError("study started")))
    rc = main(["montecarlo", "--runs", "2", "--table", str(tmp_path / "blocker" / "t.md")])
    _one_line(capsys, rc, 2, "--table", "is a file")
    rc = main(["fit", str(tmp_path / "no_such_drive"), "--out", str(tmp_path / "blocker" / "p.toml")])
    _one_line(capsys, rc, 2, "--out", "is a file")  # before the (missing) drive is even read


def test_out_folder_is_replaced_as_a_set(drive, tmp_path, capsys, monkeypatch):
    """An interrupted write leaves the old folder whole and no temporary behind; a finished one
    replaces both files; a folder holding other files is refused; stale temporaries of a killed
    run are removed; files and folders get the umask."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.csv").write_text("old\n")
    (out / "trajectory.npz").write_text("old\n")
    dead = _dead_pid()
    (tmp_path / f".out.{dead}.abcdefgh.tmp").mkdir()  # a killed run's folder
    (tmp_path / f".r.json.{dead}.abcdefgh.tmp").write_text("{")  # and its report
    argv = ["run", str(drive.path), "--config", "gnss_ins", "--out", str(out), "--report", str(tmp_path / "r.json")]

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(np, "savez_compressed", interrupted)
        assert main(argv) == 130
    capsys.readouterr()
    assert (out / "trajectory.csv").read_text() == "old\n" and (out / "trajectory.npz").read_text() == "old\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.") and str(os.getpid()) in p.name]

    old_mask = os.umask(0o027)
    try:
        assert main(argv) == 0
    finally:
        os.umask(old_mask)
    assert (out / "trajectory.csv").read_text().startswith("# t lat_deg")
    with np.load(out / "trajectory.npz") as z:
        assert "fault" in z.files
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "r.json"]  # the stale ones are gone
    assert (out.stat().st_mode & 0o777) == 0o750
    for f in (out / "trajectory.csv", out / "trajectory.npz", tmp_path / "r.json"):
        assert (f.stat().st_mode & 0o777) == 0o640, f

    (out / "notes.txt").write_text("mine")
    rc = main(argv)
    _one_line(capsys, rc, 2, "--out", "holds files this command did not write", "notes.txt")
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("window,words", [
    ("+170:200", ["--outage", "after the drive's last sample", "cannot be measured"]),
    ("+10:20", ["--outage", "before the filter starts"]),
])
def test_outage_outside_the_filtered_drive_is_an_error(drive, tmp_path, capsys, window, words):
    before = _listing(tmp_path)
    rc = main(["run", str(drive.path), "--outage", window, "--report", str(tmp_path / "r.json")])
    _one_line(capsys, rc, 2, *words)
    assert _listing(tmp_path) == before


def test_gnss_fixes_all_after_the_imu_data_say_so(drive, tmp_path, capsys):
    d = _copy(drive, tmp_path / "drive")
    g = np.loadtxt(d / "gnss.txt")
    g[:, 0] += 1e5
    np.savetxt(d / "gnss.txt", g, fmt="%.10f")
    rc = main(["run", str(d), "--report", str(tmp_path / "r.json")])
    _one_line(capsys, rc, 2, f"all {len(g)} GNSS fixes lie after the IMU data", "do not overlap in time")
    assert not (tmp_path / "r.json").exists()


def test_strict_json_turns_non_finite_numbers_into_null_with_a_reason():
    from navjax.report import strict_json

    r = _strict(strict_json({"a": float("nan"), "b": [1.0, float("inf"), [float("-inf")]], "c": {"d": np.float64(2)}}))
    assert r == {"a": None, "a_not_finite": "nan", "b": [1.0, None, [None]], "b_not_finite": {"1": "inf", "2/0": "-inf"},
                 "c": {"d": 2.0}}
