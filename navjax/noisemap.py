"""The parameters (navjax.params.Params, SI) mapped onto what the filter needs: the state layout
they call for and the :class:`navjax.inputs.Noise` of the filter's noise and priors."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from navjax import error_model
from navjax import states as S
from navjax.arrays import array_module
from navjax.inputs import Noise


def layout_for(p) -> S.Layout:
    """The state layout the parameters call for (concrete values: decide it before tracing)."""
    from navjax.params import BLOCK_SWITCHES

    return S.Layout(**{block: any(float(p[k]) > 0 for k in keys) for block, keys in BLOCK_SWITCHES.items()})


def _diagonal(n: int, entries):
    """The (n,) vector with ``entries`` [(index, value or list of values)] and zeros elsewhere;
    NumPy for plain numbers (nothing to compile: navjax.arrays), jax.numpy for traced ones (the fit)."""
    if array_module(*[x for _, v in entries for x in (v if isinstance(v, list) else [v])]) is np:
        d = np.zeros(n)
        for idx, v in entries:
            d[idx] = v
        return d
    d = jnp.zeros(n)
    for idx, v in entries:
        d = d.at[idx].set(jnp.stack(v) if isinstance(v, list) else v)
    return d


def noise_from_params(p, layout: S.Layout | None = None) -> Noise:
    """Map the SI parameter set (navjax.params.Params) onto the filter's noise and priors, for
    ``layout`` (default: :func:`layout_for` of ``p``, which needs concrete values)."""
    from navjax.params import gnss_lever_correction, odometer_lever

    layout = layout_for(p) if layout is None else layout
    g = p.values
    proc = error_model.ProcessNoise(
        vrw=g["imu__accel_vrw_m_per_s_per_sqrt_h"],
        arw=g["imu__gyro_arw_deg_per_sqrt_h"],
        ba_rw=g["imu__accel_bias_rw_mg_per_sqrt_h"],
        bg_rw=g["imu__gyro_bias_rw_deg_per_h_per_sqrt_h"],
        kxo_rw=g["odometer__scale_factor_rw_per_sqrt_h"],
        mis_rw=g["odometer__misalignment_rw_deg_per_sqrt_h"],
        kzb_rw=g["barometer__scale_factor_rw_per_sqrt_h"],
        bh_rw=g["barometer__bias_rw_m_per_sqrt_h"],
    )
    rp, yaw = g["priors__roll_pitch_sigma_deg"], g["priors__yaw_sigma_deg"]
    var = [(S.POS, g["priors__pos_sigma_m"] ** 2), (S.VEL, g["priors__vel_sigma_m_per_s"] ** 2),
           (S.ATT, [rp**2, rp**2, yaw**2]), (S.BA, g["imu__accel_bias_mg"] ** 2),
           (S.BG, g["imu__gyro_bias_deg_per_h"] ** 2), (S.K_XO, g["odometer__scale_factor_error"] ** 2),
           (S.DPSI, g["odometer__yaw_misalignment_deg"] ** 2), (S.DTHETA, g["odometer__pitch_misalignment_deg"] ** 2),
           (S.K_ZB, g["barometer__scale_factor_error"] ** 2), (S.B_H, g["barometer__bias_sigma_m"] ** 2)]
    if layout.imu_scale:
        var += [(layout.SA, g["imu__accel_scale_factor_ppm"] ** 2), (layout.SG, g["imu__gyro_scale_factor_ppm"] ** 2)]
    if layout.gnss_gm:
        var.append((layout.GM, g["gnss__pos_corr_sigma_m"] ** 2))
    P0 = _diagonal(layout.n, var)
    return Noise(
        process=proc,
        gnss_pos_h=g["gnss__pos_sigma_h_m"],
        gnss_pos_v=g["gnss__pos_sigma_v_m"],
        gnss_vel=g["gnss__vel_sigma_m_per_s"],
        gnss_vel_v=g["gnss__vel_sigma_v_m_per_s"],
        odo_speed=g["odometer__speed_sigma_m_per_s"],
        odo_nhc=g["odometer__nhc_sigma_m_per_s"],
        baro_h=g["barometer__height_sigma_m"],
        P0_diag=P0,
        gnss_gm_sigma=g["gnss__pos_corr_sigma_m"],
        gnss_gm_tau=g["gnss__pos_corr_tau_s"],
        gnss_jump=g["gnss__pos_jump_sigma_m"],
        gnss_jump_prob=g["gnss__pos_jump_prob"],
        gnss_vel_out=g["gnss__vel_outlier_sigma_m_per_s"],
        gnss_vel_out_prob=g["gnss__vel_outlier_prob"],
        gyro_range=g["imu__gyro_range_deg_per_s"],
        accel_range=g["imu__accel_range_g"],
        odo_lever=g["odometer__lever_sigma_m"],
        odo_lever_b=odometer_lever(p),
        gnss_lever_db=gnss_lever_correction(p),
        odo_slip=g["odometer__slip_sigma_s"],
        odo_speed_accel=g["odometer__speed_accel_sigma_s"],
    )
