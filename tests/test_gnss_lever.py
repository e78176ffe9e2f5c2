"""The correction to the drive's GNSS antenna lever arm (``gnss.lever_corr_{x,y,z}_m``, ``--states
gnss_lever``): a drive whose lever arm is unknown writes ``[0, 0, 0]`` (Kingston), and the fit finds
where the antenna is.  The filter's GNSS rows and the simulator's antenna both use ``lever_arm_m +
correction``; zero is today's model exactly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import navjax  # noqa: F401  (x64)
from navjax import metrics
from navjax import params as prm
from navjax import runner, sim
from navjax.io import read_drive, write_drive
from tuning import parameters as tp

LEVER = (-0.6, 0.3, -1.2)  # m, IMU -> antenna, body FRD: 0.6 m behind, 0.3 m right, 1.2 m above
KEYS = ("gnss__lever_corr_x_m", "gnss__lever_corr_y_m", "gnss__lever_corr_z_m")
DURATION = 300.0


def _corrected(p, corr):
    return p.replace(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in zip(KEYS, corr)})


def _folder(root, name, p, lever_arm):
    drive = sim.simulate(sim.profiles.get("campus"), p, jax.random.PRNGKey(5), duration_s=DURATION,
                         lever_arm=lever_arm)
    arrays = sim.to_folder_arrays(drive)
    config = arrays.pop("config")
    write_drive(root / name, config=config, **arrays)
    return read_drive(root / name)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """The same simulated drive twice: its drive.toml knows the lever arm (``known``), or it
    writes 0 and the antenna is there by the correction (``unknown``)."""
    root = tmp_path_factory.mktemp("glever")
    known = _folder(root, "known", prm.paper(), LEVER)
    unknown = _folder(root, "unknown", _corrected(prm.paper(), LEVER), (0.0, 0.0, 0.0))
    return known, unknown


def test_the_correction_adds_to_the_drive_lever_arm(drives):
    """The simulator's antenna and the filter's rows both see ``lever_arm_m + correction``: a
    drive that knows its lever arm run without the correction is, bit for bit, the drive that
    writes 0 run with the correction; and a correction of 0 is today's filter."""
    known, unknown = drives
    assert known.config["gnss"]["lever_arm_m"] == list(LEVER) and unknown.config["gnss"]["lever_arm_m"] == [0.0] * 3
    for f in ("gnss_lla", "gnss_vel"):
        np.testing.assert_array_equal(getattr(known.drive, f), getattr(unknown.drive, f))
    outage = [(150.0, 210.0)]
    a = runner.run(runner.prepare(known), prm.paper(), "gnss_ins_odo", outages=outage)
    b = runner.run(runner.prepare(unknown), _corrected(prm.paper(), LEVER), "gnss_ins_odo", outages=outage)
    for x, y in zip(jax.tree_util.tree_leaves(a.epochs), jax.tree_util.tree_leaves(b.epochs)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    z = runner.run(runner.prepare(known), _corrected(prm.paper(), (0.0, 0.0, 0.0)), "gnss_ins_odo", outages=outage)
    for x, y in zip(jax.tree_util.tree_leaves(a.epochs), jax.tree_util.tree_leaves(z.epochs)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_wrong_lever_arm_puts_the_imu_where_the_antenna_is(drives):
    """On the drive whose antenna is 1.4 m from the IMU but whose drive.toml says 0, the filter
    without the correction navigates the antenna, not the IMU: its error against the truth (the
    IMU's path) is about the lever arm, 0.83 m horizontal and 1.3 m vertical; with the true
    correction it is 0.46 and 0.52 m.  Against the paper's 1.5-m GNSS sigma the position
    innovations barely show it (C_nb l turns slowly with the heading): the NIS is about 1 either
    way, so the likelihood's handle is small and a fit needs the turns of a long drive."""
    _, unknown = drives
    prep = runner.prepare(unknown)
    e0, e1 = (runner.run(prep, p, "gnss_ins_odo").epochs for p in (prm.paper(), _corrected(prm.paper(), LEVER)))
    r0, r1 = (metrics.position_rms(np.asarray(e.t), np.asarray(e.lla), unknown.truth) for e in (e0, e1))
    assert r1["horizontal"] < 0.7 * r0["horizontal"] and r1["vertical"] < 0.5 * r0["vertical"], (r0, r1)
    assert r0["vertical"] > 1.0, r0  # the antenna is 1.2 m above the IMU


def test_the_lever_correction_is_a_signed_key_of_its_block(tmp_path):
    """``--states gnss_lever`` adds the three signed keys (fitted in metres, from 0); only GNSS
    configurations see them; a correction beyond 5 m is refused with the key's name."""
    init = prm.with_states(prm.paper(), ["gnss_lever"])
    assert all(float(init[k]) == 0.0 for k in KEYS)
    assert not set(KEYS) & set(tp.DEFAULT)
    keys = tp.keys_for_states(["gnss_lever"])
    assert set(KEYS) <= set(tp.make_spec("gnss_ins", init, keys=keys).keys)
    spec = tp.make_spec("gnss_ins_odo", init, keys=keys)
    i = spec.keys.index("gnss__lever_corr_z_m")
    u = np.asarray(tp.to_unconstrained(_corrected(init, (0.0, 0.0, -1.2)), spec))
    lo, hi = tp.bounds(spec)
    assert u[i] == -1.2 and (lo[i], hi[i]) == (-5.0, 5.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("[gnss]\nlever_corr_z_m = -6.0\n")
    with pytest.raises(Exception, match=r"gnss.lever_corr_z_m"):
        prm.load(bad)


def test_the_fit_finds_the_antenna(drives):
    """From 0, Fisher scoring on the 300-s drive moves the antenna most of the 1.4 m to the true
    one, each axis within 3 of its reported standard errors, and the likelihood improves.  The
    short drive's turns pin it to about 0.1-0.2 m per axis (the docstring above: the handle is
    small), so the test asks for what the information supports, not centimetres."""
    from tuning.fitting import fit_drives

    _, unknown = drives
    fitted, report, _ = fit_drives([unknown], prm.with_states(prm.paper(), ["gnss_lever"]), "gnss_ins_odo",
                                   keys=KEYS, gating=0.9999)
    got = np.array([float(fitted[k]) for k in KEYS])
    err = got - np.array(LEVER)
    se = np.array([report["std_errors"]["gnss"][k.split("__")[1]] for k in KEYS])
    assert np.all(np.isfinite(se)) and np.all(se < 0.25), (got, se)
    assert np.all(np.abs(err) < 3.0 * se), (got, err, se)
    assert np.linalg.norm(err) < 0.3 * np.linalg.norm(LEVER), (got, err)
    assert report["final_loss"] < report["initial_loss"]
