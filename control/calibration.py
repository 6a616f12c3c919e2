"""Sensor calibrations: raw volts and counts to SI (3.1, 3.4, 3.7, 3.8), their inverses, the O(1) moving average and the linear fit.

Every function is pure and takes its parameter struct; offsets from a tare are explicit
arguments. The inverses (`*_volts`) are what a sensor model must produce so that the forward
calibration returns the physical value; the benchmark and the tests use them.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from control.params import CurrentMonitor, DriveTrain, Encoder, LoadCellDt, LoadCellGrf, Potentiometer


# --------------------------------------------------------------------------- potentiometers
def pot_position(u: float, p: Potentiometer, offset: float = 0.0) -> float:
    """Linear potentiometer: x = (u - u_zero) m_per_v - offset [m] (foot pot: x_f; SEA pot: x_c2)."""
    return (u - p.u_zero) * p.m_per_v - offset


def pot_volts(x: float, p: Potentiometer, offset: float = 0.0) -> float:
    """Inverse of `pot_position`: the voltage that reads as position x [V]."""
    return (x + offset) / p.m_per_v + p.u_zero


# --------------------------------------------------------------------------- load cells
def lc_dt_gain(lc: LoadCellDt, g: float) -> float:
    """Slope of (3.4) [N/V]: (g/1000) (-(k_num/k_den) k_scale); negative with the thesis constants."""
    return (g / 1000.0) * (-(lc.k_num / lc.k_den) * lc.k_scale)


def f_dt_raw(u: float, lc: LoadCellDt, g: float) -> float:
    """Drive-train load cell (3.4): F = (g/1000)(-(k_num/k_den) k_scale U) - F_pl [N], before tare and averaging."""
    return lc_dt_gain(lc, g) * u - lc.f_preload


def f_dt(u: float, lc: LoadCellDt, g: float, offset: float = 0.0) -> float:
    """(3.4) minus the tare offset [N] (one sample; `MovingAverage` gives (3.7))."""
    return f_dt_raw(u, lc, g) - offset


def f_dt_volts(force: float, lc: LoadCellDt, g: float, offset: float = 0.0) -> float:
    """Inverse of (3.4): the amplifier voltage U at which `f_dt` reads `force` [V]."""
    return (force + offset + lc.f_preload) / lc_dt_gain(lc, g)


def lc_grf_gain(lc: LoadCellGrf, g: float) -> float:
    """Slope of (3.8) [N/V]."""
    return (g / 1000.0) * (-(lc.k_num / lc.k_den) * lc.k_scale)


def f_grf(u: float, lc: LoadCellGrf, g: float, offset: float = 0.0) -> float:
    """Ground-reaction load cell (3.8): F_GRF = (g/1000)(-(k_num/k_den) k_scale U) - offset [N]."""
    return lc_grf_gain(lc, g) * u - offset


def f_grf_volts(force: float, lc: LoadCellGrf, g: float, offset: float = 0.0) -> float:
    """Inverse of (3.8) [V]."""
    return (force + offset) / lc_grf_gain(lc, g)


# --------------------------------------------------------------------------- current monitor, encoder
def current(u: float, cm: CurrentMonitor) -> float:
    """ESCON analog monitor: i_meas = (u - u_offset) a_per_v [A]."""
    return (u - cm.u_offset) * cm.a_per_v


def current_volts(i: float, cm: CurrentMonitor) -> float:
    """Inverse of `current` [V]."""
    return i / cm.a_per_v + cm.u_offset


def m_per_count(enc: Encoder, dt: DriveTrain) -> float:
    """Screw-nut travel per encoder count [m]: phi_M = 2 pi n / counts_per_rev, x_bs = phi_M / (i_T i_bs) (3.1)."""
    return 2.0 * math.pi / enc.counts_per_rev / (dt.i_t * dt.i_bs)


def x_bs_from_counts(counts: int, enc: Encoder, dt: DriveTrain, offset: float = 0.0) -> float:
    """Ball-screw carriage (first carriage, screw nut) position from the motor encoder (3.1) [m]."""
    return counts * m_per_count(enc, dt) - offset


# --------------------------------------------------------------------------- averaging (3.7)
class MovingAverage:
    """O(1) moving average over `window` samples (3.7); non-finite inputs are refused, not summed.

    The running sum is rebuilt from the ring once per window so rounding cannot drift. Until
    the window is full the mean is over the samples seen so far.
    """

    __slots__ = ("window", "buf", "idx", "count", "total", "mean")

    def __init__(self, window: int):
        if window < 1:
            raise ValueError(f"moving-average window must be >= 1, got {window}")
        self.window = window
        self.buf = [0.0] * window
        self.reset()

    def reset(self) -> None:
        self.idx = 0
        self.count = 0
        self.total = 0.0
        self.mean = 0.0
        buf = self.buf
        for k in range(self.window):
            buf[k] = 0.0

    def push(self, x: float) -> float:
        """Add one sample and return the mean; a NaN/inf sample is dropped (the caller faults on it)."""
        if not (-1e300 < x < 1e300):
            return self.mean
        idx = self.idx
        self.total += x - self.buf[idx]
        self.buf[idx] = x
        idx += 1
        if idx == self.window:
            idx = 0
            self.total = math.fsum(self.buf)  # once per window: O(1) amortised, no drift
        self.idx = idx
        if self.count < self.window:
            self.count += 1
        self.mean = self.total / self.count
        return self.mean


# --------------------------------------------------------------------------- fitting
class CalibrationError(ValueError):
    """Calibration data that cannot give a trustworthy linear calibration."""


class LinearFit(NamedTuple):
    """mass = slope * U + intercept, fitted by least squares."""

    slope: float  # [kg/V]
    intercept: float  # [kg]
    rms: float  # [kg] residual
    n: int

    def force(self, u: float, g: float) -> float:
        """The calibrated force of voltage u [N]."""
        return g * (self.slope * u + self.intercept)


def fit_linear(masses: Sequence[float], volts: Sequence[float], min_mass: float) -> LinearFit:
    """Least-squares line through (voltage, mass) pairs of a load-cell calibration.

    Refuses (CalibrationError) pairs below `min_mass` — the cell is non-linear at low load,
    which is why the drive-train cell is pre-loaded (3.4) — as well as fewer than two distinct
    voltages, mismatched lengths and non-finite values.
    """
    if len(masses) != len(volts):
        raise CalibrationError(f"{len(masses)} masses but {len(volts)} voltages")
    for m, u in zip(masses, volts):
        if not (math.isfinite(m) and math.isfinite(u)):
            raise CalibrationError(f"non-finite calibration pair (mass {m!r}, voltage {u!r})")
    low = [m for m in masses if m < min_mass]
    if low:
        raise CalibrationError(
            f"{len(low)} pair(s) below {min_mass:g} kg (lightest {min(low):g} kg): the cell is non-linear "
            "there; calibrate with a pre-load"
        )
    n = len(masses)
    if n < 2:
        raise CalibrationError(f"need at least 2 calibration pairs, got {n}")
    mu = math.fsum(volts) / n
    mm = math.fsum(masses) / n
    suu = math.fsum((u - mu) ** 2 for u in volts)
    if suu <= 1e-18 * max(1.0, mu * mu):
        raise CalibrationError("all calibration voltages are equal: the slope is undefined")
    sum_ = math.fsum((u - mu) * (m - mm) for u, m in zip(volts, masses))
    slope = sum_ / suu
    intercept = mm - slope * mu
    rms = math.sqrt(math.fsum((m - (slope * u + intercept)) ** 2 for u, m in zip(volts, masses)) / n)
    return LinearFit(slope, intercept, rms, n)
