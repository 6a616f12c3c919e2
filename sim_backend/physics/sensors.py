"""Sensor models (PHYSICS.md §3): the exact inverses of the calibrations, with ADC quantization, noise and IMU spikes.

Compiled with numba and writing the raw sample into the buffer record `b`, so a tick costs no Python.
Randomness is a splitmix64 generator whose 64-bit state is kept exactly in the buffer as two
32-bit halves: the same seed and config give bit-identical samples, and nothing global is
touched (several simulations can run side by side in one process).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim_backend.physics.layout import LAYOUT_SEA

INT16_MIN, INT16_MAX = -32768.0, 32767.0

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_SH11, _SH27, _SH30, _SH31, _SH32 = (np.uint64(s) for s in (11, 27, 30, 31, 32))
_LO32 = np.uint64(0xFFFFFFFF)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53
_TWO_PI = 2.0 * math.pi
_RAD2DEG = 180.0 / math.pi


def seed_state(seed: int) -> tuple[float, float]:
    """The generator state for `seed`, as the two 32-bit halves the buffer stores."""
    z = int(seed) & 0xFFFFFFFFFFFFFFFF
    return float(z >> 32), float(z & 0xFFFFFFFF)


@njit(cache=True, error_model="numpy")
def next_u64(b):
    """splitmix64: advance the state by the golden gamma and mix it."""
    z = (np.uint64(b.rng_hi) << _SH32) | np.uint64(b.rng_lo)
    z = z + _GOLDEN
    b.rng_hi = float(z >> _SH32)
    b.rng_lo = float(z & _LO32)
    z = (z ^ (z >> _SH30)) * _MIX1
    z = (z ^ (z >> _SH27)) * _MIX2
    return z ^ (z >> _SH31)


@njit(cache=True, error_model="numpy")
def uniform(b):
    """Uniform on [0, 1) with 53 random bits."""
    return float(next_u64(b) >> _SH11) * _TWO53


@njit(cache=True, error_model="numpy")
def normal(b):
    """Standard normal by Box-Muller; the second value of each pair is kept for the next call."""
    if b.has_spare != 0.0:
        b.has_spare = 0.0
        return b.spare_n
    u1 = (float(next_u64(b) >> _SH11) + 1.0) * _TWO53  # (0, 1]: log is finite
    u2 = uniform(b)
    r = math.sqrt(-2.0 * math.log(u1))
    b.spare_n = r * math.sin(_TWO_PI * u2)
    b.has_spare = 1.0
    return r * math.cos(_TWO_PI * u2)


@njit(cache=True, error_model="numpy")
def noisy(b, sigma):
    """sigma x a standard normal; no draw at all when the noise is off."""
    return sigma * normal(b) if sigma != 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def adc(u, u_min, u_max, levels):
    """ADC quantization over [u_min, u_max] with `levels` = 2^bits - 1 steps; saturates at the rails."""
    code = math.floor((u - u_min) / (u_max - u_min) * levels + 0.5)
    if code < 0.0:
        code = 0.0
    elif code > levels:
        code = levels
    return u_min + code * (u_max - u_min) / levels


@njit(cache=True, error_model="numpy")
def int16(x):
    """Round to counts and saturate at the int16 range (MPU-6050 output registers)."""
    c = math.floor(x + 0.5)
    if c > INT16_MAX:
        return INT16_MAX
    if c < INT16_MIN:
        return INT16_MIN
    return c


@njit(cache=True, error_model="numpy")
def sense(b, p):
    """Fill the raw sample from the true state of the tick just finished.

    - foot pot: u = u_zero + x_f / m_per_v (inverse of x_f = (u - u_zero) m_per_v), + noise, ADC.
    - drive-train load cell (3.4): the cell sees F_cable + F_preload (a mechanical pre-load), so
      U = u_zero + (F_cable + F_pl) / lc_dt_k + noise, lc_dt_k = control.calibration.load_cell_gain (the
      slope of (3.4)), as in its inverse `f_dt_volts`; (3.4) then returns F_cable.
      The series-elastic layout has no cell: U is the amplifier noise.
    - GRF load cell (3.8): U = u_zero + F_GRF / lc_grf_k + noise, lc_grf_k = load_cell_gain (as `f_grf_volts`).
    - ESCON monitor: u = u_offset + i_act / a_per_v + noise, clipped to [u_min, u_max], ADC.
    - MPU-6050 on the thigh at the hip (x along the thigh knee -> hip, y towards the knee side):
      f_x = (a_h + g) cos psi, f_y = (a_h + g) sin psi, f_z = 0 [g]; gyro z = dpsi/dt + bias,
      all + noise, in counts, saturated at int16; impact spikes when the foot lands or the leg
      hits the knee stop (or every tick during an injected spike storm), with probability spike_prob.
    - second-carriage pot (series-elastic layout) and motor encoder counts phi_M = x_bs i_T i_bs (3.1).
    """
    g = p.g
    b.u_pot = adc(p.pot_u0 + b.x_f / p.pot_mpv + noisy(b, p.n_pot), p.pot_umin, p.pot_umax, p.pot_levels)
    if p.layout == LAYOUT_SEA:
        b.u_lc_dt = noisy(b, p.n_lc)
    else:
        b.u_lc_dt = p.lc_dt_u0 + (b.f_cable + p.lc_preload) / p.lc_dt_k + noisy(b, p.n_lc)
    b.u_lc_grf = p.lc_grf_u0 + b.f_grf / p.lc_grf_k + noisy(b, p.n_lc)
    u = p.imon_u0 + b.i_act / p.imon_apv + noisy(b, p.n_imon)
    b.u_imon = adc(u, p.imon_umin, p.imon_umax, p.imon_levels)

    psi = b.psi
    f = (b.a_h + g) / g
    acc_x = f * math.cos(psi) + noisy(b, p.n_acc)
    acc_y = f * math.sin(psi) + noisy(b, p.n_acc)
    acc_z = noisy(b, p.n_acc)
    gyr_x = noisy(b, p.n_gyr)
    gyr_y = noisy(b, p.n_gyr)
    gyr_z = b.psi_dot * _RAD2DEG + p.gyr_bias + noisy(b, p.n_gyr)

    ground = b.f_grf > 0.0
    knee = (b.x_h - b.x_f) > p.l_max
    impact = (ground and b.prev_ground == 0.0) or (knee and b.prev_knee == 0.0)
    b.prev_ground = 1.0 if ground else 0.0
    b.prev_knee = 1.0 if knee else 0.0
    if (impact or p.spike_storm != 0.0) and p.spike_prob > 0.0 and b.spike_left == 0.0:
        if uniform(b) < p.spike_prob:
            b.spike_left = 1.0 + math.floor(uniform(b) * p.spike_ticks)
    if b.spike_left > 0.0:
        b.spike_left -= 1.0
        sx = 1.0 if uniform(b) < 0.5 else -1.0
        sy = 1.0 if uniform(b) < 0.5 else -1.0
        sz = 1.0 if uniform(b) < 0.5 else -1.0
        acc_x += sx * p.spike_g
        acc_y += sy * p.spike_g
        gyr_z += sz * p.spike_dps

    b.acc_x = int16(acc_x * p.acc_lsb)
    b.acc_y = int16(acc_y * p.acc_lsb)
    b.acc_z = int16(acc_z * p.acc_lsb)
    b.gyr_x = int16(gyr_x * p.gyr_lsb)
    b.gyr_y = int16(gyr_y * p.gyr_lsb)
    b.gyr_z = int16(gyr_z * p.gyr_lsb)

    b.u_pot_c2 = adc(p.potc2_u0 + b.x_c2 / p.potc2_mpv + noisy(b, p.n_pot), p.pot_umin, p.pot_umax, p.pot_levels)
    b.enc_m = math.floor(b.x_bs * p.n_gear * p.enc_cpr / _TWO_PI + 0.5)
