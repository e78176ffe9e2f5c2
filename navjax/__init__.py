"""navjax: a differentiable GNSS/INS/odometer/barometer error-state Kalman filter in JAX.

Conventions (one set, used everywhere in the package)
-----------------------------------------------------
Frames
    n  navigation frame, local NED (north, east, down) at the vehicle.
    b  body frame, FRD (x forward, y right, z down), the IMU axes.
    e  Earth-centred Earth-fixed (ECEF), i inertial.
Position
    geodetic ``lla = [lat, lon, h]``: latitude and longitude in radians, h ellipsoidal height in
    metres, on WGS84.  Degrees appear only in files and reports.
Attitude
    ``q_nb`` is a unit quaternion, scalar first ``[w, x, y, z]``, that maps body vectors to the
    navigation frame: ``v_n = C_nb @ v_b`` with ``C_nb = dcm_from_quat(q_nb)``.  Euler angles are
    ZYX: ``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.  A matrix ``C_ab`` maps frame b to frame a.
IMU
    increments over one sample: ``dtheta`` [rad] (integral of the body angular rate w.r.t. the
    inertial frame) and ``dvel`` [m/s] (integral of the specific force), both in body axes.
Units and noise
    SI inside the code.  Datasheet units (deg/sqrt(h), ug/sqrt(Hz), deg/h, ppm, mbar) are converted
    once, at the edges (:mod:`navjax.units`, the parameter files).  Noise is a root-PSD (noise
    density); the per-sample standard deviation of an increment over ``dt`` is ``N * sqrt(dt)``.
Numbers
    float64 everywhere: importing navjax turns on ``jax_enable_x64``.  Randomness always takes an
    explicit ``jax.random`` key.
Compilation
    importing navjax adds its XLA options to ``XLA_FLAGS`` (:mod:`navjax.xla`: the CPU backend's
    older fusion emitters, which compile in half the time, and one CPU device per usable core,
    over which the Monte Carlo shards its runs); the user's own flags win.  The filter's small
    Cholesky factors and solves are plain XLA operations (:mod:`navjax.linalg`), not LAPACK calls.
Library
    ``navjax.simulate``, ``read_drive``, ``write_drive``, ``prepare``, ``run`` and ``montecarlo``
    (:mod:`navjax.api`), and ``tuning.fit``: the commands' work with plain arguments.
Names
    follow the maths: ``C_nb``, ``v_n``, ``P``, ``Phi``, ``Qd``, ``K``, ``S``, ``H``; the error-state
    indices live in one table, :mod:`navjax.states`.
"""

from navjax import timing  # first: it notes when the import of navjax began (timings_s)
from navjax import xla

xla.set_defaults()  # XLA's options (navjax.xla), before JAX starts its backend

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
timing.listen()  # count JAX's compile time from the first program on

__version__ = "0.1.0"

# The library (navjax.api), loaded on first use: `import navjax` stays as light as the command
# line's start needs (navjax.timing).
__all__ = ["simulate", "read_drive", "write_drive", "prepare", "run", "montecarlo", "Run", "MonteCarlo"]


def __getattr__(name):
    if name in __all__:
        from navjax import api

        return getattr(api, name)
    raise AttributeError(f"module 'navjax' has no attribute {name!r}")
