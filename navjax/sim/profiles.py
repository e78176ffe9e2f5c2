"""Trajectory profiles: static Python descriptions of a drive, compiled later into arrays.

A :class:`Profile` is a ``lead`` sequence of :class:`Segment` (run once) followed by a ``loop``
sequence repeated as often as needed to fill the requested duration.  Each segment changes the
commanded channels of the vehicle frame smoothly:

* speed ``s`` along the vehicle x axis (never negative),
* yaw ``psi`` (turns), pitch ``theta`` (road grade), both through their rates,
* a pitch doublet for a speed bump, and a small roll hump ``bank sin(pi u)^4`` (body roll in a turn).

A change ``d`` over a segment of duration ``T`` follows a trapezoidal *rate* profile with
raised-cosine ramps of length ``r`` (see :func:`navjax.sim.trajectory.step_shape`): the rate
rises as ``(1 - cos(pi t / r)) / 2`` to its plateau ``d / (T - r)`` and falls back the same way.
The rate is C1 (its derivative is continuous), so position, velocity, attitude and the IMU
signals are continuous and the ODE solution is smooth.

Profiles are NamedTuples of floats and tuples: hashable, so they are static arguments of
``jax.jit`` (one compile per profile and duration).

Build one with :class:`Route`, which tracks the current speed and pitch, e.g.::

    r = Route()
    r.standstill(60).accelerate(10).cruise(distance_m=200).turn(90, rate_deg_s=15)
    r.decelerate(0).standstill(5)
    prof = r.profile("mine", loop_from=1)
"""

from __future__ import annotations

import math
from typing import NamedTuple

from navjax.errors import NavjaxError

DEG = math.pi / 180.0
G0 = 9.80665
ROLL_GAIN = 0.08  # body roll [rad] per g of lateral acceleration (outward), about 4.6 deg/g
ORIGIN_CBNU = (36.63, 127.45, 60.0)  # Chungbuk National University, Cheongju: lat, lon [deg], h [m]


class Segment(NamedTuple):
    """One piece of a profile; every change follows the trapezoidal-rate shape over the segment."""

    kind: str  # standstill | accelerate | reverse | cruise | turn | grade | bump (a negative speed needs reverse)
    duration_s: float
    d_speed: float = 0.0  # speed change over the segment [m/s]
    speed_ramp_s: float = 0.0  # ramp length r of the acceleration profile [s]
    d_yaw: float = 0.0  # heading change [rad]
    yaw_ramp_s: float = 0.0
    d_pitch: float = 0.0  # pitch change [rad]
    pitch_ramp_s: float = 0.0
    bump: float = 0.0  # pitch doublet amplitude A [rad]: theta += A sin(2 pi u)(1 - cos(2 pi u))^2
    bank: float = 0.0  # peak roll [rad] of a turn: roll = bank sin(pi u)^4, u = 0..1 over the segment


class Profile(NamedTuple):
    """A drive description: ``lead`` once, then ``loop`` repeated; the initial pose."""

    name: str
    lead: tuple
    loop: tuple
    lat_deg: float = ORIGIN_CBNU[0]
    lon_deg: float = ORIGIN_CBNU[1]
    h_m: float = ORIGIN_CBNU[2]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def segments(self, duration_s: float) -> list:
        """The expanded segment list that covers ``duration_s`` (the last one may overrun)."""
        segs, t = list(self.lead), sum(s.duration_s for s in self.lead)
        if self.loop:
            loop_t = sum(s.duration_s for s in self.loop)
            n = max(0, math.ceil((duration_s - t) / loop_t + 1e-9))
            segs += list(self.loop) * n
        if not segs:
            segs = [Segment("standstill", max(duration_s, 1.0))]
        return segs

    def static_s(self, duration_s: float) -> float:
        """Length of the standstill at the start, capped at ``duration_s``."""
        t = 0.0
        for s in self.segments(duration_s):
            if s.kind != "standstill" or t >= duration_s:
                break
            t += s.duration_s
        return min(t, duration_s)


def _ramped(delta, peak_rate, ramp_s):
    """Duration and ramp length for a change ``delta`` at plateau rate ``peak_rate``."""
    delta, peak_rate = abs(delta), abs(peak_rate)
    if peak_rate <= 0:
        raise NavjaxError("a rate or acceleration must be positive")
    if delta / peak_rate >= ramp_s:
        return delta / peak_rate + ramp_s, ramp_s
    T = 2.0 * delta / peak_rate  # short change: a single raised-cosine pulse with the same peak
    return T, 0.5 * T


class Route:
    """Builder of a segment list that tracks the current speed [m/s] and pitch [rad]."""

    def __init__(self):
        self.segs: list[Segment] = []
        self.speed = 0.0
        self.pitch = 0.0

    def _add(self, seg: Segment) -> "Route":
        if not (seg.duration_s > 0 and math.isfinite(seg.duration_s)):
            raise NavjaxError(f"segment {seg.kind} needs a positive duration, got {seg.duration_s}")
        self.segs.append(seg)
        self.speed += seg.d_speed
        self.pitch += seg.d_pitch
        return self

    def standstill(self, duration_s: float) -> "Route":
        if self.speed != 0.0:
            raise NavjaxError("standstill needs speed 0: decelerate(0) first")
        return self._add(Segment("standstill", float(duration_s)))

    def accelerate(self, to_mps: float, accel_mps2: float = 1.5, ramp_s: float = 1.5) -> "Route":
        """Change speed to ``to_mps`` with plateau acceleration ``accel_mps2`` (jerk ramps ``ramp_s``)."""
        if to_mps < 0:
            raise NavjaxError(f"speed must be >= 0, got {to_mps} (Route.reverse backs up)")
        ds = float(to_mps) - self.speed
        if ds == 0.0:
            return self
        T, r = _ramped(ds, accel_mps2, ramp_s)
        return self._add(Segment("accelerate", T, d_speed=ds, speed_ramp_s=r))

    decelerate = accelerate

    def reverse(self, to_mps: float, accel_mps2: float = 1.0, ramp_s: float = 1.0) -> "Route":
        """Back up: change the speed to ``-to_mps`` (reverse gear, heading kept; the body moves
        along -x); ``decelerate(0.0)`` stops it.  The odometer reports the negative speed."""
        if to_mps < 0:
            raise NavjaxError(f"reverse takes the backing speed as a positive number, got {to_mps}")
        ds = -float(to_mps) - self.speed
        if ds == 0.0:
            return self
        T, r = _ramped(ds, accel_mps2, ramp_s)
        return self._add(Segment("reverse", T, d_speed=ds, speed_ramp_s=r))

    def cruise(self, *, distance_m: float | None = None, duration_s: float | None = None) -> "Route":
        if (distance_m is None) == (duration_s is None):
            raise NavjaxError("cruise takes one of distance_m or duration_s")
        if duration_s is None:
            if self.speed <= 0:
                raise NavjaxError("cruise by distance needs a positive speed")
            duration_s = distance_m / self.speed
        return self._add(Segment("cruise", float(duration_s)))

    def turn(self, angle_deg: float, rate_deg_s: float = 15.0, ramp_s: float = 1.5,
             bank_deg: float | None = None) -> "Route":
        """Heading change ``angle_deg`` (positive = right, clockwise seen from above) at constant speed.

        Without ``bank_deg`` the body rolls outward by ``ROLL_GAIN`` per g of lateral acceleration.
        """
        T, r = _ramped(angle_deg * DEG, rate_deg_s * DEG, ramp_s)
        rate = angle_deg * DEG / (T - r)
        bank = -ROLL_GAIN * self.speed * rate / G0 if bank_deg is None else bank_deg * DEG
        return self._add(Segment("turn", T, d_yaw=angle_deg * DEG, yaw_ramp_s=r, bank=bank))

    def grade(self, percent: float, ramp_s: float = 4.0) -> "Route":
        """Change the road grade (pitch = atan(percent/100)) over ``ramp_s`` at constant speed."""
        dth = math.atan(percent / 100.0) - self.pitch
        if dth == 0.0:
            return self
        return self._add(Segment("grade", float(ramp_s), d_pitch=dth, pitch_ramp_s=0.5 * ramp_s))

    def bump(self, height_m: float = 0.08, length_m: float = 3.0) -> "Route":
        """A speed bump of ``height_m`` over ``length_m`` at the current (positive) speed.

        The road profile is ``height sin(pi u)^6`` (u = 0..1 along the bump); its slope, the pitch
        doublet ``A sin(2 pi u)(1 - cos(2 pi u))^2`` with ``A = 3 pi height / (4 length)``
        (small angles), rises from zero as u^4, so the IMU signals stay smooth at the bump's
        ends (RK4 stays accurate there); no net height change.
        """
        if self.speed <= 0:
            raise NavjaxError("a bump needs a positive speed")
        return self._add(Segment("bump", length_m / self.speed, bump=0.75 * math.pi * height_m / length_m))

    def profile(self, name: str, *, loop_from: int = 0, **pose) -> Profile:
        """Segments before index ``loop_from`` run once; the rest is the loop."""
        lead, loop = tuple(self.segs[:loop_from]), tuple(self.segs[loop_from:])
        if loop:
            if abs(sum(s.d_speed for s in loop)) > 1e-9 or abs(sum(s.d_pitch for s in loop)) > 1e-12:
                raise NavjaxError("a loop must end at the speed and pitch it starts with")
            if abs(sum(s.d_speed for s in lead)) > 1e-9:
                raise NavjaxError("the loop must start at the speed the lead ends with (0)")
        return Profile(name, lead, loop, **{k: float(v) for k, v in pose.items()})


def _campus_half(r: Route) -> Route:
    """Half of the campus loop: identical halves with +180 deg of heading each close the loop
    horizontally, and every climb has a matching descent at the same speed, so each half
    returns to the starting height."""
    r.accelerate(8.0).cruise(distance_m=50.0)
    r.decelerate(3.0).cruise(distance_m=6.0).bump(0.08, 3.0).cruise(distance_m=6.0)
    r.accelerate(10.0).grade(6.0).cruise(distance_m=120.0).grade(0.0).cruise(distance_m=40.0)
    r.turn(25.0, rate_deg_s=6.0, ramp_s=2.0).cruise(distance_m=40.0).turn(-25.0, rate_deg_s=6.0, ramp_s=2.0)
    r.accelerate(15.0).cruise(distance_m=200.0).decelerate(6.0)
    r.turn(90.0, rate_deg_s=18.0)  # a corner
    r.accelerate(10.0).grade(-6.0).cruise(distance_m=120.0).grade(0.0)
    r.decelerate(4.0).bump(0.06, 3.6).accelerate(9.0)
    r.grade(4.0).cruise(distance_m=100.0).grade(0.0).cruise(distance_m=60.0)
    r.grade(-4.0).cruise(distance_m=100.0).grade(0.0)
    r.turn(-12.0, rate_deg_s=4.0, ramp_s=2.0).cruise(distance_m=30.0).turn(12.0, rate_deg_s=4.0, ramp_s=2.0)
    r.decelerate(0.0).standstill(5.0)  # stop line
    r.accelerate(5.0).turn(90.0, rate_deg_s=15.0)  # corner out of the stop
    r.accelerate(8.0).cruise(distance_m=80.0).decelerate(4.0).bump(0.07, 4.0)
    r.accelerate(8.0).cruise(distance_m=40.0).decelerate(0.0).standstill(3.0)
    return r


def campus(lat_deg: float = ORIGIN_CBNU[0], lon_deg: float = ORIGIN_CBNU[1], h_m: float = ORIGIN_CBNU[2],
           yaw_deg: float = 0.0) -> Profile:
    """A campus-like loop: 60 s standstill, then a closed loop at 0-15 m/s with +-4 and +-6 %
    hills, speed bumps (6-8 cm at 3-4 m/s), 90 deg corners at 15-18 deg/s, gentle bends and
    stops; repeated to fill any duration."""
    r = Route().standstill(60.0)
    _campus_half(_campus_half(r))
    return r.profile("campus", loop_from=1, lat_deg=lat_deg, lon_deg=lon_deg, h_m=h_m, yaw_deg=yaw_deg)


def static(lat_deg: float = ORIGIN_CBNU[0], lon_deg: float = ORIGIN_CBNU[1], h_m: float = ORIGIN_CBNU[2],
           yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> Profile:
    """The vehicle at rest for the whole duration, with a fixed attitude."""
    return Route().standstill(60.0).profile(
        "static", loop_from=0, lat_deg=lat_deg, lon_deg=lon_deg, h_m=h_m, yaw_deg=yaw_deg,
        pitch_deg=pitch_deg, roll_deg=roll_deg)


PROFILES = {"campus": campus, "static": static}


def get(name: str, **kw) -> Profile:
    """A named profile (``campus``, ``static``); keyword arguments go to its factory."""
    if name not in PROFILES:
        raise NavjaxError(f"unknown trajectory profile {name!r} (expected one of {', '.join(PROFILES)})")
    return PROFILES[name](**kw)
