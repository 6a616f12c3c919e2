"""ESCON 50/5 set-value scaling (analog volts or PWM duty <-> current) and the monitor read-back check.

The ESCON Module 50/5 has no bus interface: it takes its current set value as an analog
voltage (12-bit input, -10...+10 V) or as a PWM duty cycle (10...90 % <-> -I_max...+I_max,
10 Hz - 5 kHz), both mapped to current by a two-point scaling set in ESCON Studio. It
reports the actual current on an analog monitor output (-4...+4 V, `calibration.current_monitor`).
The DAQ bridge applies the map host -> drive; the emulator applies it both ways (the bridge
and then the ESCON itself), so the whole set-value path is tested. Pure functions of floats
plus one small persistence filter; every number is a parameter.
"""

from __future__ import annotations

import math


class SetpointMap:
    """The ESCON Studio two-point map: set value `s_minus` at -i_max, `s_plus` at +i_max (linear, clamped).

    `s` is volts (analog) or duty in [0, 1] (PWM). Outside the end points the set value is
    clamped, so a command beyond +-i_max asks for exactly +-i_max.
    """

    __slots__ = ("i_max", "s_minus", "s_plus", "s_lo", "s_hi", "slope")

    def __init__(self, i_max: float, s_minus: float, s_plus: float):
        if not (i_max > 0 and math.isfinite(i_max)):
            raise ValueError(f"i_max must be a positive number, got {i_max!r}")
        if s_minus == s_plus:
            raise ValueError(f"set values at -i_max and +i_max must differ (both {s_minus!r})")
        self.i_max = float(i_max)
        self.s_minus = float(s_minus)
        self.s_plus = float(s_plus)
        self.s_lo = min(self.s_minus, self.s_plus)
        self.s_hi = max(self.s_minus, self.s_plus)
        self.slope = (self.s_plus - self.s_minus) / (2.0 * self.i_max)  # set-value units per ampere

    def setpoint(self, i: float) -> float:
        """Set value for current `i` [A]: s = s_minus + (i + i_max)(s_plus - s_minus)/(2 i_max), i clamped."""
        if i != i:  # NaN asks for nothing
            i = 0.0
        if i > self.i_max:
            i = self.i_max
        elif i < -self.i_max:
            i = -self.i_max
        return self.s_minus + (i + self.i_max) * self.slope

    def current(self, s: float) -> float:
        """Current [A] the drive makes of set value `s` (the inverse map, s clamped to the end points)."""
        if s > self.s_hi:
            s = self.s_hi
        elif s < self.s_lo:
            s = self.s_lo
        return (s - self.s_minus) / self.slope - self.i_max


def analog_map(i_max: float, v_at_minus_imax: float, v_at_plus_imax: float) -> SetpointMap:
    """Analog set value: volts at -i_max and +i_max (ESCON: -10 V and +10 V at most)."""
    return SetpointMap(i_max, v_at_minus_imax, v_at_plus_imax)


def pwm_map(i_max: float, duty_at_minus_imax: float, duty_at_plus_imax: float) -> SetpointMap:
    """PWM set value: duty (0...1) at -i_max and +i_max (ESCON: 0.1 and 0.9)."""
    return SetpointMap(i_max, duty_at_minus_imax, duty_at_plus_imax)


def quantize(v: float, v_min: float, v_max: float, bits: int) -> float:
    """`v` as an offset-binary ADC of `bits` over [v_min, v_max) reads it: code = round((v - v_min)/lsb), clamped.

    lsb = (v_max - v_min) / 2^bits, codes 0 ... 2^bits - 1, so the mid-range (0 V) is a code
    and the top code is v_max - lsb. The ESCON analog set-value input is 12 bit over
    -10...+10 V: lsb = 20 V / 4096 = 4.88 mV.
    """
    n = 1 << bits
    lsb = (v_max - v_min) / n
    code = round((v - v_min) / lsb) if v == v else n // 2
    if code < 0:
        code = 0
    elif code > n - 1:
        code = n - 1
    return v_min + code * lsb


def monitor_current(u_imon: float, a_per_v: float, u_offset: float) -> float:
    """Actual current [A] from the ESCON analog monitor voltage: i = (u - u_offset) a_per_v."""
    return (u_imon - u_offset) * a_per_v


def monitor_voltage(i: float, a_per_v: float, u_offset: float, u_min: float, u_max: float) -> float:
    """Monitor output voltage for actual current `i` (the inverse, clamped to the output range)."""
    u = u_offset + i / a_per_v
    if u > u_max:
        return u_max
    if u < u_min:
        return u_min
    return u


class MonitorCheck:
    """Persistence filter on |i_monitor - i_expected| > tolerance: a fault only after `persistence` samples in a row.

    The actual current lags the set value (current loop, about 0.3 ms) and ripples about
    +-1 A on the rig (PHYSICS 2.5, Fig. 5.4), so single samples must not trip it; a drive
    that does not follow its command for `persistence` samples (supply sag, broken wire,
    current flowing while disabled) does.
    """

    __slots__ = ("tolerance", "persistence", "count", "fault", "worst")

    def __init__(self, tolerance: float, persistence: int):
        if tolerance <= 0 or persistence < 1:
            raise ValueError("tolerance must be > 0 and persistence >= 1")
        self.tolerance = float(tolerance)
        self.persistence = int(persistence)
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self.fault = False
        self.worst = 0.0  # largest mismatch seen in the current run of mismatches [A]

    def update(self, i_expected: float, i_monitor: float) -> bool:
        """Feed one new sample; True while the mismatch has persisted for `persistence` samples."""
        err = abs(i_monitor - i_expected)
        if err > self.tolerance or err != err:
            self.count += 1
            if err > self.worst or err != err:
                self.worst = err
            if self.count >= self.persistence:
                self.fault = True
        else:
            self.count = 0
            self.worst = 0.0
            self.fault = False
        return self.fault
