"""Build the kernel's parameter record from the config structs, and the plant's rest (equilibrium) pose.

Built once per run; the model-ladder switches (drive-train full / ideal torque, friction,
contact dampers, foot clamp, layout) become numbers the kernel branches on. Derived
quantities (mass-matrix constants, weights, M_dt, efficiencies, ADC levels) are computed here
from one definition each, so the kernel only multiplies. The study mode (`sim.actuator:
ideal_unlimited`) is numbers too: supply current and voltage limits at infinity, the current
monitor's range widened (same resolution), so no kernel branch knows of it.
"""

from __future__ import annotations

import math

import numpy as np

from control.calibration import load_cell_gain  # the slope of (3.4)/(3.8), defined once
from control.estimator import ACCEL_LSB_PER_G, GYRO_LSB_PER_DPS  # the MPU-6050 datasheet tables, defined once
from control.params import Calibration, DriveTrain, TestBed
from hal.types import STATUS_DEVICE_FAULT, STATUS_OK
from sim_backend.physics import layout as L
from sim_backend.physics.params import Sim, Stribeck

STUDY_MONITOR_A = 1e5  # [A] the simulated current monitor's range in the study mode (sim.actuator ideal_unlimited)


def substeps_per_tick(sim: Sim, dt_tick: float) -> int:
    """Number of fixed substeps per control tick (the step is dt_tick / n, the nearest to sim.substep)."""
    return max(1, round(dt_tick / sim.substep))


def ideal_torque_gain(dt: DriveTrain) -> float:
    """tau per ampere of the inverted feed-forward chain (4.7)-(4.8): i_bs i_T eta_bs eta_T k_M r_p eta_c [N m/A]."""
    return dt.i_bs * dt.i_t * dt.eta_bs * dt.eta_t * dt.k_m * dt.r_p * dt.eta_c


def _stribeck(p: np.ndarray, k: int, s: Stribeck) -> None:
    p[k : k + 5] = s.f_s, s.f_c, s.f_v, s.v_s, s.delta  # layout order fs, fc, fv, vs, delta


def pack_params(tb: TestBed, dt: DriveTrain, cal: Calibration, sim: Sim, dt_tick: float) -> np.ndarray:
    """The one-record parameter array (layout.P_DTYPE) for one configuration."""
    pa = L.new_params()
    p = L.flat(pa)
    m1, m2, m3, m4, g = tb.m1, tb.m2, tb.m3, tb.m4, tb.g
    # leg, §2.1
    p[L.P_L1] = tb.l1
    p[L.P_M11] = m1 + m3 / 4 + 5 * m2 / 8
    p[L.P_M22] = m4 + m3 / 4 + 5 * m2 / 8
    p[L.P_M12] = m3 / 4 + 3 * m2 / 8
    p[L.P_G_A] = m3 + m2 / 2
    p[L.P_THETA_CM] = tb.theta_cm
    p[L.P_W_H] = (m1 + m2 + m3 / 2) * g
    p[L.P_W_F] = (m4 + m2 + m3 / 2) * g
    p[L.P_G] = g
    # stops and ground, §2.2
    c = sim.contacts
    damp = 1.0 if c.dampers else 0.0
    p[L.P_L_MAX] = tb.l_max
    p[L.P_X_HS] = tb.x_hs
    p[L.P_X_F_MAX] = tb.x_f_max
    p[L.P_L_MIN] = tb.l_min
    p[L.P_GROUND_MODEL] = L.GROUND_CUBIC if c.ground_model == "cubic" else L.GROUND_LINEAR
    p[L.P_H_G] = c.ground_height
    p[L.P_A_G] = c.a_g
    p[L.P_B_G] = c.b_g * damp
    p[L.P_K_G] = c.k_g
    p[L.P_D_G] = c.d_g * damp
    p[L.P_D_HS] = c.d_g * damp
    thesis_stop = c.knee_stop == "damper"  # a rotational damper only (3.2.4): no spring, no leg-length damper
    p[L.P_K_KS] = 0.0 if thesis_stop else c.k_ks
    p[L.P_D_KS] = 0.0 if thesis_stop else c.d_ks * damp
    p[L.P_D_KNEE] = c.d_knee * damp if thesis_stop else 0.0
    p[L.P_K_STOP] = c.k_stop
    p[L.P_D_STOP] = c.d_stop * damp
    p[L.P_FOOT_CLAMP] = 1.0 if c.foot_clamp else 0.0
    # friction, §2.3
    f = sim.friction
    p[L.P_FR_ON] = 1.0 if f.enabled else 0.0
    p[L.P_TANH_GAIN] = f.tanh_gain
    _stribeck(p, L.P_HIP_FS, f.hip)
    _stribeck(p, L.P_FOOT_FS, f.foot)
    _stribeck(p, L.P_DT_FS, f.drivetrain)
    _stribeck(p, L.P_SCREW_FS, f.screw)
    p[L.P_SCREW_MODEL] = L.SCREW_STRIBECK if f.screw_model == "stribeck" else L.SCREW_BRAKE
    p[L.P_K_BSV] = f.k_bsv
    p[L.P_BRAKE_TANH] = f.brake_tanh
    p[L.P_BRAKE_EXP] = f.brake_exp
    # drive-train and cable, §2.4
    n_gear = dt.i_t * dt.i_bs
    p[L.P_DT_MODE] = L.DT_FULL if sim.drivetrain == "full" else L.DT_IDEAL
    p[L.P_LAYOUT] = L.LAYOUT_LOAD_CELL if dt.layout == "load_cell" else L.LAYOUT_SEA
    p[L.P_K_IDEAL] = ideal_torque_gain(dt)
    p[L.P_R_P] = dt.r_p
    p[L.P_ETA_C] = dt.eta_c
    p[L.P_K_C] = dt.k_c
    p[L.P_PSI0] = 0.0  # set at each reset, from the pose (kernel.take_up_cable)
    p[L.P_SLACK0] = sim.cable_slack
    p[L.P_K_FORCE] = dt.k_m * n_gear
    # the screw's friction angle rho acts in (3.19)/(3.20) only; (3.21) is tau = F r_bs tan(alpha_bs) - F_bs,v
    eta_fwd, eta_back = (dt.eta_fwd, dt.eta_back) if f.screw_model == "stribeck" else (1.0, 1.0)
    p[L.P_ETA_F] = dt.eta_t * eta_fwd
    if f.efficiency == "direction":  # (3.20): tan(alpha - rho) moving back whoever drives; eta_T a constant gain
        p[L.P_ETA_B] = dt.eta_t / eta_back
        p[L.P_ETA_DIR] = 1.0
    else:
        p[L.P_ETA_B] = 1.0 / (dt.eta_t * eta_back)
        p[L.P_ETA_DIR] = 0.0
    p[L.P_M_DT] = dt.m_dt
    p[L.P_D_DT] = dt.d_m * n_gear**2
    p[L.P_X_BS_MAX] = dt.l_bs - dt.carriage_length
    p[L.P_K_SEA] = dt.k_sea
    p[L.P_M_SEA] = dt.m_sea
    p[L.P_N_GEAR] = n_gear
    # ESCON, §2.5
    n_sub = substeps_per_tick(sim, dt_tick)
    h = dt_tick / n_sub
    e = sim.escon
    p[L.P_K_E] = dt.k_e
    p[L.P_R_M] = dt.r_m
    p[L.P_U_SUP] = dt.u_supply
    p[L.P_I_SUP_MAX] = dt.i_supply_max
    p[L.P_ESC_ALPHA] = 1.0 - math.exp(-h / e.tau_i)  # exact first-order lag over one step
    p[L.P_RIPPLE_A] = e.ripple_a
    p[L.P_RIPPLE_W] = 2.0 * math.pi * e.ripple_hz
    p[L.P_SAG] = e.sag_fraction
    p[L.P_FAULT] = 1.0 if e.fault else 0.0
    if sim.study:  # sim.actuator ideal_unlimited: an ideal current source behind the same lag
        p[L.P_U_SUP] = math.inf
        p[L.P_I_SUP_MAX] = math.inf
    # numerics, §2.6
    p[L.P_H] = h
    p[L.P_N_SUB] = n_sub
    p[L.P_DT_TICK] = dt_tick
    n_dt = sim.drivetrain_substeps
    if n_sub % n_dt:
        raise ValueError(f"sim.drivetrain_substeps = {n_dt} must divide the {n_sub} substeps per tick")
    p[L.P_N_DT] = n_dt
    p[L.P_SCHEME] = L.SCHEME_EULER if sim.integrator == "euler" else L.SCHEME_SYNC
    p[L.P_STATUS_OK] = STATUS_OK
    p[L.P_STATUS_FAULT] = STATUS_DEVICE_FAULT
    # sensors, §3
    pot, lc, lg, im, nz = cal.pot, cal.load_cell_dt, cal.load_cell_grf, cal.current_monitor, sim.noise
    p[L.P_POT_U0] = pot.u_zero
    p[L.P_POT_MPV] = pot.m_per_v
    p[L.P_POT_UMIN] = pot.u_min
    p[L.P_POT_UMAX] = pot.u_max
    p[L.P_POT_LEVELS] = 2**pot.adc_bits - 1
    p[L.P_LC_DT_K] = load_cell_gain(lc, g)  # N per V of (3.4), as the calibration's slope
    p[L.P_LC_DT_U0] = lc.u_zero  # the amplifier's output at zero load
    p[L.P_LC_PRELOAD] = lc.f_preload
    p[L.P_LC_GRF_K] = load_cell_gain(lg, g)  # N per V of (3.8), as the calibration's slope
    p[L.P_LC_GRF_U0] = lg.u_zero
    p[L.P_IMON_APV] = im.a_per_v
    p[L.P_IMON_U0] = im.u_offset
    p[L.P_IMON_UMIN] = im.u_min
    p[L.P_IMON_UMAX] = im.u_max
    p[L.P_IMON_LEVELS] = 2**im.adc_bits - 1
    if sim.study:  # the monitor reads any current: its range widened to +-STUDY_MONITOR_A at the same resolution
        widen = STUDY_MONITOR_A / (max(abs(im.u_min - im.u_offset), abs(im.u_max - im.u_offset)) * im.a_per_v)
        p[L.P_IMON_UMIN] = im.u_offset + (im.u_min - im.u_offset) * widen
        p[L.P_IMON_UMAX] = im.u_offset + (im.u_max - im.u_offset) * widen
        p[L.P_IMON_LEVELS] = (2**im.adc_bits - 1) * widen
    p[L.P_ACC_LSB] = ACCEL_LSB_PER_G[cal.imu.accel_range_g]
    p[L.P_GYR_LSB] = GYRO_LSB_PER_DPS[cal.imu.gyro_range_dps]
    p[L.P_N_POT] = nz.pot_v
    p[L.P_N_LC] = nz.load_cell_v
    p[L.P_N_IMON] = nz.current_monitor_v
    p[L.P_N_ACC] = nz.accel_g
    p[L.P_N_GYR] = nz.gyro_dps
    p[L.P_GYR_BIAS] = nz.gyro_bias_dps
    p[L.P_SPIKE_PROB] = nz.spike_prob
    p[L.P_SPIKE_G] = nz.spike_g
    p[L.P_SPIKE_DPS] = nz.spike_dps
    p[L.P_SPIKE_TICKS] = nz.spike_ticks_max
    p[L.P_SPIKE_STORM] = 0.0
    p[L.P_ENC_CPR] = sim.sensors.encoder_cpr
    p[L.P_POTC2_U0] = sim.sensors.pot_c2_u_zero
    p[L.P_POTC2_MPV] = sim.sensors.pot_c2_m_per_v
    return pa


def rest_pose(pa: np.ndarray) -> tuple[float, float]:
    """(x_h, x_f) of the static equilibrium at rest: hip on its stop, foot on the ground, no torque.

    The stop and the ground each carry their generalized weight (§2.1 Q_h = Q_f = 0):
    x_h = x_hs - W_h / k_g (3.26); x_f = h_g - (W_f / a_g)^(1/3) (3.27) or h_g - W_f / k_g (3.26);
    with the foot clamped, x_f = h_g.
    """
    p = L.flat(pa)
    x_h = p[L.P_X_HS] - p[L.P_W_H] / p[L.P_K_G]
    if p[L.P_FOOT_CLAMP] != 0.0:
        x_f = p[L.P_H_G]
    elif p[L.P_GROUND_MODEL] == L.GROUND_CUBIC:
        x_f = p[L.P_H_G] - (p[L.P_W_F] / p[L.P_A_G]) ** (1.0 / 3.0)
    else:
        x_f = p[L.P_H_G] - p[L.P_W_F] / p[L.P_K_G]
    return float(x_h), float(x_f)
