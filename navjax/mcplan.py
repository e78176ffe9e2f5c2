"""The plan of a Monte Carlo study of GNSS outages (navjax.mc runs it): the window, how much
of the profile to simulate, where the outages go, and one PRNG key per run.

One *run* is one seed and one outage placement: a window of the profile (``pre`` GNSS-aided
seconds, the outage, 2 s after the longest outage) with its own sensor errors, filtered by every
configuration on the same data (paired).  With several ``lengths`` every run is repeated for each
outage length (same seed, same placement), so the study holds ``runs x lengths`` windows.

Placements: ``curve`` cycles through the whole seconds where the profile's yaw rate is at least
``min_yaw_rate`` deg/s (:func:`navjax.protocols.on_curves`; run i uses placement i mod P);
``random`` draws one uniform start per run (:func:`navjax.protocols.random_windows`).  The profile
is simulated for one full loop beyond the earliest start unless ``duration`` says otherwise.

Bad arguments raise a NavjaxError naming the argument (``navjax montecarlo`` names its option).
"""

from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple

import jax
import numpy as np

from navjax.errors import NavjaxError

PLACEMENTS = ("curve", "random")
DEFAULT_CONFIGS = ("gnss_ins", "gnss_ins_odo", "gnss_ins_baro", "full")


def whole_seconds(value, field: str, minimum: int = 1) -> int:
    """A whole number of seconds >= ``minimum`` (``20``, ``20.0`` or ``"20"``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise NavjaxError(f"must be a whole number of seconds, got {value!r}", field=field) from None
    if not math.isfinite(v) or v != round(v) or v < minimum:
        raise NavjaxError(f"must be a whole number of seconds >= {minimum}, got {value!r}", field=field)
    return int(round(v))


def _names(value) -> tuple:
    """A comma-separated string or a sequence, as a tuple of stripped non-empty strings."""
    parts = str(value).split(",") if isinstance(value, str) else [str(x) for x in value]
    return tuple(x.strip() for x in parts if x.strip())


def parse_configs(value, field: str = "configs") -> tuple:
    """Configuration names (``"gnss_ins,full"`` or a sequence), each known, none repeated."""
    from navjax.inputs import configuration

    names = _names(value)
    if not names:
        raise NavjaxError("no configuration given", field=field)
    for n in names:
        configuration(n, field=field)
    if len(set(names)) != len(names):
        raise NavjaxError(f"a configuration is repeated in {value!r}", field=field)
    return names


def parse_lengths(value, field: str = "lengths") -> tuple:
    """Outage lengths in whole seconds (``"10,20,60"`` or a sequence), none repeated."""
    parts = _names(value)
    if not parts:
        raise NavjaxError("no outage length given", field=field)
    lengths = tuple(whole_seconds(x, field) for x in parts)
    if len(set(lengths)) != len(lengths):
        raise NavjaxError(f"an outage length is repeated in {value!r}", field=field)
    return lengths


def _params(value):
    from navjax import params as prm

    return value if isinstance(value, prm.Params) else prm.load(value)


class Setup:
    """The validated plan of a study, everything but the arrays.

    Args:
      profile: a trajectory profile name (navjax.sim.profiles: ``campus``, ``static``).
      params: the filter's fixed parameters: ``"paper"``, a TOML file or a navjax.params.Params.
      sensors: the simulator's true parameters, the same kinds (None: ``params``).
      configs: configuration names (a sequence or ``"a,b"``).
      outage_length: the outage length of the study's main table [whole s].
      lengths: several outage lengths [whole s] (each run once per length; None: ``outage_length``).
      pre: GNSS-aided seconds before each outage [whole s, >= 3].
      duration: seconds of profile to simulate (None: one loop of the profile beyond the first start).
      min_yaw_rate: the curve placement's yaw-rate threshold [deg/s].
      drive: instead of the profile, a recorded drive folder (navjax.io.DriveFolder) with a
        reference: its true motion (navjax.vehicle.from_drive) is the trajectory, and ``duration``
        (None: all of it) counts from its first IMU sample.  Only the covariance analysis
        (navjax budget) walks a drive; a Monte Carlo simulates its sensors along a profile.
    """

    def __init__(self, *, profile="campus", params="paper", sensors=None, configs=DEFAULT_CONFIGS,
                 outage_length=20, lengths=None, pre=60, duration=None, min_yaw_rate: float = 5.0, drive=None):
        from navjax.mc import Window
        from navjax.sim import profiles

        self.configs = parse_configs(configs)
        self.outage_length = whole_seconds(outage_length, "outage_length")
        self.lengths = parse_lengths(lengths) if lengths else (self.outage_length,)
        self.lengths_given = bool(lengths)  # the report then lists every length
        self.main_length = self.outage_length if self.outage_length in self.lengths else self.lengths[0]
        self.pre = whole_seconds(pre, "pre", minimum=3)
        if not min_yaw_rate > 0:
            raise NavjaxError(f"must be positive, got {min_yaw_rate:g}", field="min_yaw_rate")
        self.min_yaw_rate = float(min_yaw_rate)
        self.p_filter = _params(params)
        self.p_true = _params(sensors) if sensors is not None else self.p_filter
        self._vehicle = None  # a drive's trajectory, made once (navjax.vehicle.from_drive)
        # the window starts once the car has left its standstill: the filter's own start-up never
        # begins at rest with an unknown heading (it takes the heading when the car moves), and a
        # window that did would start the odometer/NHC updates on a yaw error of several degrees
        if drive is not None:
            from navjax import vehicle

            self.profile_name, self.profile = None, None
            self._vehicle = vehicle.from_drive(drive)
            rate = float(round(1.0 / float(self._vehicle.t[0])))  # t[0] = dt (navjax.vehicle)
            self.win = Window(pre=self.pre, length=max(self.lengths), imu_rate_hz=rate)
            # the whole second in which the car starts to move, as a profile's lead ends on one
            self.first_start = int(math.floor(vehicle.first_moving_s(self._vehicle))) + self.pre + 1
            recorded = float(np.floor(float(self._vehicle.t[-1]) + 1e-6))
            self.duration = recorded if duration is None else min(float(whole_seconds(duration, "duration")), recorded)
        else:
            self.profile_name = profile
            self.profile = profiles.get(profile)
            self.win = Window(pre=self.pre, length=max(self.lengths))
            lead = sum(s.duration_s for s in self.profile.lead)
            loop = sum(s.duration_s for s in self.profile.loop)
            self.first_start = int(math.ceil(lead)) + self.pre + 1
            self.last_start_min = self.first_start + lead + loop  # one loop of starts beyond the first
            if duration is None:
                self.duration = float(math.ceil(self.last_start_min + self.win.length + self.win.post + 1))
            else:
                self.duration = float(whole_seconds(duration, "duration"))
        self.last_start = int(math.floor(self.duration - self.win.length - self.win.post))
        if self.last_start < self.first_start:
            where = "of profile" if drive is None else "of the drive after it first moves"
            raise NavjaxError(
                f"a {self.win.seconds}-s window (pre {self.pre} s, outage {self.win.length} s, post {self.win.post} s) "
                f"does not fit in {self.duration:g} s {where}", field="duration")

    def vehicle(self):
        """The true trajectory over ``duration``: the profile's ideal one
        (navjax.sim.trajectory.ideal_imu) or the drive's (navjax.vehicle.from_drive)."""
        from navjax import exportcache
        from navjax.sim import trajectory

        if self._vehicle is not None:
            return self._vehicle
        # the traced program from disk when the command line keeps them (navjax.exportcache)
        return jax.block_until_ready(exportcache.call(
            "ideal_imu", trajectory.ideal_imu, (),
            dict(profile=self.profile, duration_s=self.duration, imu_rate_hz=self.win.imu_rate_hz),
            namedtuples=(trajectory.Trajectory,)))


def placements(setup: Setup, kind: str, runs: int, vehicle, key) -> np.ndarray:
    """Outage start times [s] of the placements (whole seconds, each fits in the profile):
    ``curve`` (every start on a curve, cycled over the runs) or ``random`` (``runs`` uniform
    starts drawn with ``key``)."""
    from navjax import protocols

    if kind == "curve":
        t = np.asarray(vehicle.t)
        w = protocols.on_curves(t, np.asarray(vehicle.w_nb_b[:, 2]), float(setup.win.length), n=10**9,
                                t_min=float(setup.first_start), min_rate_deg_s=setup.min_yaw_rate)
        starts = np.array([a for a, _ in w if a <= setup.last_start])
        if not starts.size:
            raise NavjaxError(f"no curve (yaw rate >= {setup.min_yaw_rate:g} deg/s) leaves room for a "
                              f"{setup.win.seconds}-s window in {setup.duration:g} s of profile", field="placement")
    elif kind == "random":
        span = setup.win.length + setup.win.post
        w = protocols.random_windows(key, runs, float(span), float(setup.first_start),
                                     float(setup.last_start + span + 1) - 1e-9)
        starts = np.array([a for a, _ in w])
    else:
        raise NavjaxError(f"unknown placement {kind!r} (choose {', '.join(PLACEMENTS)})", field="placement")
    if np.any(starts < setup.first_start) or np.any(starts > setup.last_start):
        raise NavjaxError("an outage placement does not fit in the simulated profile", field="placement")
    return starts


class Draw(NamedTuple):
    """The study's windows: one row per simulated window (``runs x lengths``)."""

    vehicle: object  # the ideal trajectory (navjax.sim.trajectory)
    starts: np.ndarray  # (P,) the placements' outage starts [s]
    keys: np.ndarray  # (W, 2) PRNG key of each window
    outage_starts: np.ndarray  # (W,) [s]
    lengths: np.ndarray  # (W,) [s]
    vehicle_s: float  # seconds the trajectory took


@functools.partial(jax.jit, static_argnums=1)
def _keys(seed, runs: int):
    """The runs' keys and the random placement's key (:func:`draw`), as one program: eagerly,
    each of the key functions is a program of its own to compile or load."""
    base = jax.random.PRNGKey(seed)
    return jax.random.split(jax.random.fold_in(base, 0), runs), jax.random.fold_in(base, 1)


def draw(setup: Setup, runs: int, placement: str = "curve", seed: int = 0) -> Draw:
    """The vehicle, the placements and one key per run (``jax.random.PRNGKey(seed)``: keys from
    ``fold_in(key, 0)``, the random placement from ``fold_in(key, 1)``); run i uses placement
    i mod P, and every run is repeated once per outage length."""
    runs = int(runs)
    if runs <= 0:
        raise NavjaxError(f"must be positive, got {runs}", field="runs")
    run_keys, placement_key = (np.asarray(k) for k in _keys(seed, runs))
    t = time.perf_counter()
    vehicle = setup.vehicle()
    vehicle_s = time.perf_counter() - t
    starts = placements(setup, placement, runs, vehicle, placement_key)
    run_starts = starts[np.arange(runs) % len(starts)]
    n = len(setup.lengths)
    return Draw(vehicle, starts, np.tile(run_keys, (n, 1)), np.tile(run_starts, n),
                np.repeat(np.asarray(setup.lengths), runs), vehicle_s)
