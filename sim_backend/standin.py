"""A minimal stand-in hopping controller on raw samples, for the simulator's benchmark and plant checks until control/ lands.

Not the product controller (that is control.core.ControlCore): calibration by the plain
linear laws, thigh angle by a complementary filter (gyro + accelerometer), the VMC torque law
(4.6) = (2.47) through the feed-forward chain (4.7)-(4.8), base stiffness (4.10), energy
injection (4.11) and the bang-bang Schmitt trigger on the hip (4.1.1/4.1.3) with loss
compensation. Plain floats and math, preallocated, like the real hot path.
"""

from __future__ import annotations

import math

from control.estimator import ACCEL_LSB_PER_G, GYRO_LSB_PER_DPS  # the MPU-6050 datasheet tables, defined once

PUSH, FALL = 1, 2


class StandInController:
    """`ctl(sample) -> i_set`; `ctl.phase` is PUSH or FALL."""

    __slots__ = (
        "l1", "g", "m", "l0", "x0", "m_red", "w_h", "k0", "dk_gain", "a_per_nm", "i_max", "i_plus", "i_minus",
        "x_h_plus", "x_h_minus", "u_zero", "m_per_v", "gyr_scale", "acc_lsb", "dt", "alpha", "psi", "ll_prev", "phase",
        "started", "x_h", "x_f",
    )

    def __init__(self, cfg, dt: float | None = None):
        tb, dtr, ctl, cal = cfg.testbed, cfg.drivetrain, cfg.controller, cfg.calibration
        self.dt = dt if dt is not None else 1.0 / cfg.loop.rate_hz
        self.l1, self.g, self.m, self.l0, self.x0 = tb.l1, tb.g, ctl.m, ctl.l0, ctl.x0
        self.m_red = tb.m1 + 0.75 * tb.m2 + 0.25 * tb.m3  # the thesis' reduced hip mass (2.45)
        self.w_h = (tb.m1 + tb.m2 + tb.m3 / 2) * tb.g
        self.k0 = ctl.k0(tb.g)  # (4.10)
        self.dk_gain = 6.0 * ctl.delta_w / (ctl.l0 - ctl.x0) ** 3  # (4.11)
        # (4.7)-(4.8): i = tau / (r_p eta_c) / (i_bs i_T eta_bs eta_T k_M)
        self.a_per_nm = 1.0 / (dtr.r_p * dtr.eta_c * dtr.i_bs * dtr.i_t * dtr.eta_bs * dtr.eta_t * dtr.k_m)
        self.i_max, self.i_plus, self.i_minus = ctl.i_max, ctl.i_m_plus, ctl.i_m_minus
        self.x_h_plus, self.x_h_minus = ctl.x_h_plus, ctl.x_h_minus
        self.u_zero, self.m_per_v = cal.pot.u_zero, cal.pot.m_per_v
        self.gyr_scale = math.radians(1.0) / GYRO_LSB_PER_DPS[cal.imu.gyro_range_dps]
        self.acc_lsb = ACCEL_LSB_PER_G[cal.imu.accel_range_g]
        self.alpha = self.dt / (cfg.estimator.tau_fusion + self.dt)
        self.psi = 0.0
        self.ll_prev = 0.0
        self.phase = PUSH
        self.started = False
        self.x_h = self.x_f = 0.0

    def __call__(self, s) -> float:
        x_f = (s.u_pot - self.u_zero) * self.m_per_v
        acc_psi = math.atan2(s.acc_y, s.acc_x)  # at rest f = g (cos psi, sin psi)
        if not self.started:
            self.started = True
            self.psi = acc_psi
        else:
            self.psi += s.gyr_z * self.gyr_scale * self.dt
            ax, ay = s.acc_x, s.acc_y
            n2 = ax * ax + ay * ay
            if 0.0 < n2 and abs(math.sqrt(n2) / self.acc_lsb - 1.0) < 0.2:  # near 1 g: trust the accelerometer a little
                self.psi += self.alpha * (acc_psi - self.psi)
        ll = 2.0 * self.l1 * math.cos(self.psi)  # (3.3)
        x_h = x_f + ll
        self.x_h, self.x_f = x_h, x_f
        if self.phase == PUSH and x_h >= self.x_h_plus:
            self.phase = FALL
        elif self.phase == FALL and x_h <= self.x_h_minus:
            self.phase = PUSH
        if self.phase == PUSH:
            k_v = self.k0
            if ll > self.ll_prev:  # energy injection only while the leg lengthens (4.11)
                k_v += self.dk_gain * (ll - self.x0)
            i_comp = self.i_plus
        else:
            k_v = 0.0
            i_comp = self.i_minus
        self.ll_prev = ll
        # (4.6): tau = 2 cos(phi/2) l1 [...], cos(phi/2) = sin(psi)
        tau = 2.0 * math.sin(self.psi) * self.l1 * (
            (k_v * (self.l0 - ll) - self.m * self.g) / self.m * self.m_red + self.w_h)
        i = tau * self.a_per_nm + i_comp
        if i > self.i_max:
            return self.i_max
        if i < -self.i_max:
            return -self.i_max
        return i
