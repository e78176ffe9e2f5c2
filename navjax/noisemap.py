"""The parameters (navjax.params.Params, SI) mapped onto what the filter needs: the state layout
they call for and the :class:`navjax.inputs.Noise` of the filter's noise and priors."""

from __future__ import annotations

import jax.numpy as jnp

from navjax import error_model
from navjax import states as S
from navjax.inputs import Noise

def layout_for(p) -> S.Layout:
    """The state layout the parameters call for (concrete values: decide it before tracing)."""
    from navjax.params import BLOCK_SWITCHES

    return S.Layout(**{block: any(float(p[k]) > 0 for k in keys) for block, keys in BLOCK_SWITCHES.items()})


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
    P0 = (jnp.zeros(layout.n)
          .at[S.POS].set(g["priors__pos_sigma_m"] ** 2).at[S.VEL].set(g["priors__vel_sigma_m_per_s"] ** 2)
          .at[S.ATT].set(jnp.stack([rp**2, rp**2, yaw**2]))
          .at[S.BA].set(g["imu__accel_bias_mg"] ** 2).at[S.BG].set(g["imu__gyro_bias_deg_per_h"] ** 2)
          .at[S.K_XO].set(g["odometer__scale_factor_error"] ** 2)
          .at[S.DPSI].set(g["odometer__yaw_misalignment_deg"] ** 2)
          .at[S.DTHETA].set(g["odometer__pitch_misalignment_deg"] ** 2)
          .at[S.K_ZB].set(g["barometer__scale_factor_error"] ** 2).at[S.B_H].set(g["barometer__bias_sigma_m"] ** 2))
    if layout.imu_scale:
        P0 = P0.at[layout.SA].set(g["imu__accel_scale_factor_ppm"] ** 2).at[layout.SG].set(
            g["imu__gyro_scale_factor_ppm"] ** 2)
    if layout.gnss_gm:
        P0 = P0.at[layout.GM].set(g["gnss__pos_corr_sigma_m"] ** 2)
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
