"""Safety checks as pure comparisons: sensor freshness, link status, NaN/inf, ADC ranges, hip/foot/knee/carriage ranges,
cable force, current.

`check_sample` looks at the raw sample (before anything is computed from it), `check_state` at
the calibrated and estimated values. Each returns a fault code (0 = none); they are tick
functions (control.tick), so they format nothing: `explain_sample` / `explain_state` put a
fault in words afterwards, from the sample and the state the check left, only when one happens.
A status fault also keeps the raw `fault_status` / `fault_code` so that the caller, which knows
the backend, can put them in words (hal.types.describe_status). The monitor does not latch:
ControlCore does.
"""

from __future__ import annotations

import math

from control.params import Calibration, Safety
from control.row import (  # the codes this module checks for (registry: control.row)
    FAULT_CABLE_FORCE,
    FAULT_CURRENT,
    FAULT_LINK,
    FAULT_NAN,
    FAULT_NONE,
    FAULT_RANGE_PHI,
    FAULT_RANGE_X_BS,
    FAULT_RANGE_X_F,
    FAULT_RANGE_X_H,
    FAULT_SENSOR_RANGE,
    FAULT_SEQ_GAP,
    FAULT_STALE,
    FAULT_TIME,
)
from control.tick import tick_function

_FLOAT_FIELDS = (
    "t_dev",
    "u_pot",
    "u_lc_dt",
    "u_lc_grf",
    "u_imon",
    "u_pot_c2",
    "acc_x",
    "acc_y",
    "acc_z",
    "gyr_x",
    "gyr_y",
    "gyr_z",
    "enc_m",
)


def finite(x) -> bool:
    """True for a finite number (False for NaN and ±inf): one chained comparison."""
    return -1e300 < x < 1e300


# the state ranges' limits (Safety fields) the monitor copies into plain floats
_LIMITS = (
    "x_f_min",
    "x_f_max",
    "f_cable_max",
    "i_meas_max",
    "x_bs_min",
    "x_bs_max",
    "x_h_min",
    "x_h_max",
    "phi_min",
    "phi_max",
)


class SafetyMonitor:
    """Freshness state (last sequence number and timestamp) plus the limits, as plain floats."""

    __slots__ = (
        "stale_ticks",
        "max_seq_gap",
        "max_age",
        "pot_lo",
        "pot_hi",
        "c2_lo",
        "c2_hi",
        "im_lo",
        "im_hi",
        "lc_hi",
        "check_c2",
        *_LIMITS,
        "last_seq",
        "last_t",
        "repeats",
        "fault_status",
        "fault_code",
    )

    def __init__(self, safety: Safety, cal: Calibration, sea_layout: bool):
        self.stale_ticks = safety.stale_ticks
        self.max_seq_gap = safety.max_seq_gap
        self.max_age = safety.max_sample_age
        self.pot_lo, self.pot_hi = cal.pot.u_min, cal.pot.u_max
        self.c2_lo, self.c2_hi = cal.pot_c2.u_min, cal.pot_c2.u_max
        self.im_lo, self.im_hi = cal.current_monitor.u_min, cal.current_monitor.u_max
        # the drive-train cell's signal at its input's end: the cable force is beyond what can be read (and the
        # cable-force limit unreachable); the series-elastic layout has no cell
        self.lc_hi = math.inf if sea_layout else cal.load_cell_dt.u_sat
        self.check_c2 = sea_layout
        for name in _LIMITS:
            setattr(self, name, float(getattr(safety, name)))
        self.reset()

    def lift_limits(self) -> None:
        """The simulator's study mode (sim.actuator ideal_unlimited): no measured-current or cable-force limit, any
        current-monitor voltage, and no plausibility range of x_h, x_f, φ, x_bs (an ideal source drives the leg
        through its knee stop; the thesis' ideal-source studies had no safety layer), no load-cell saturation.
        Still checked: freshness,
        the sequence and the timestamps, the link status, NaN and the pot's ADC range."""
        inf = math.inf
        self.f_cable_max = self.i_meas_max = inf
        self.x_h_min = self.x_f_min = self.phi_min = self.x_bs_min = -inf
        self.x_h_max = self.x_f_max = self.phi_max = self.x_bs_max = inf
        self.im_lo, self.im_hi = -inf, inf
        self.lc_hi = inf

    def reset(self) -> None:
        self.last_seq = -1
        self.last_t = 0.0
        self.repeats = 0
        self.fault_status = 0  # Sample.status and Sample.code of the last status fault (0 = none since reset)
        self.fault_code = 0

    def check_sample(self, s, active: bool) -> int:
        """`check_sample` on this monitor."""
        return check_sample(self, s, active)

    def check_state(self, out) -> int:
        """`check_state` on this monitor."""
        return check_state(self, out)


# the codes each check returns (the core asks which one to have explain a fault)
SAMPLE_FAULTS = frozenset((FAULT_LINK, FAULT_STALE, FAULT_NAN, FAULT_SEQ_GAP, FAULT_TIME, FAULT_SENSOR_RANGE))
STATE_FAULTS = frozenset(
    (FAULT_RANGE_X_F, FAULT_CABLE_FORCE, FAULT_CURRENT, FAULT_RANGE_X_BS, FAULT_RANGE_X_H, FAULT_RANGE_PHI)
)


# ----------------------------------------------------------------- raw sample
@tick_function
def check_sample(mon, s, active: bool) -> int:
    """Status bits, freshness, NaN/inf and ADC ranges of one raw sample. Returns a fault code (`explain_sample` puts
    it in words)."""
    if s.status:
        mon.fault_status, mon.fault_code = s.status, s.code
        return FAULT_LINK
    seq = s.seq
    t = s.t_dev
    last = mon.last_seq
    if seq < 0:  # nothing received yet: only a fault once the controller wants data
        return FAULT_STALE if active else FAULT_NONE
    if not (-1e300 < t < 1e300):
        return FAULT_NAN
    if last >= 0:
        step = seq - last
        if step == 0:
            mon.repeats += 1
            if mon.repeats >= mon.stale_ticks:
                return FAULT_STALE
        else:
            if step < 0 or step > mon.max_seq_gap:
                return FAULT_SEQ_GAP
            dt_dev = t - mon.last_t
            if dt_dev <= 0.0 or dt_dev > mon.max_age:
                return FAULT_TIME
            mon.repeats = 0
    mon.last_seq = seq
    mon.last_t = t
    u_pot = s.u_pot
    u_im = s.u_imon
    if not (
        -1e300 < u_pot < 1e300
        and -1e300 < s.u_lc_dt < 1e300
        and -1e300 < s.u_lc_grf < 1e300
        and -1e300 < u_im < 1e300
        and -1e300 < s.u_pot_c2 < 1e300
        and -1e300 < s.acc_x < 1e300
        and -1e300 < s.acc_y < 1e300
        and -1e300 < s.acc_z < 1e300
        and -1e300 < s.gyr_z < 1e300
        and -1e300 < s.enc_m < 1e300
    ):
        return FAULT_NAN
    if not (mon.pot_lo <= u_pot <= mon.pot_hi):
        return FAULT_SENSOR_RANGE
    if not (mon.im_lo <= u_im <= mon.im_hi):
        return FAULT_SENSOR_RANGE
    if not s.u_lc_dt < mon.lc_hi:
        return FAULT_SENSOR_RANGE
    if mon.check_c2 and not (mon.c2_lo <= s.u_pot_c2 <= mon.c2_hi):
        return FAULT_SENSOR_RANGE
    return FAULT_NONE


def explain_sample(code: int, mon: SafetyMonitor, s) -> str:
    """The words for a fault `check_sample` returned on sample `s`, from the state it left in `mon` (fault path
    only)."""
    seq, t = s.seq, s.t_dev
    if code == FAULT_LINK:
        return f"Sample.status = 0x{mon.fault_status:x} (device code {mon.fault_code})"
    if code == FAULT_STALE:
        if seq < 0:
            return "no sensor sample received yet (seq = -1)"
        return f"seq {seq} unchanged for {mon.repeats} ticks (limit {mon.stale_ticks})"
    if code == FAULT_NAN:
        if not finite(t):
            return f"t_dev = {t!r}"
        bad = [f"{n} = {getattr(s, n)!r}" for n in _FLOAT_FIELDS if not finite(getattr(s, n))]
        return "non-finite sample: " + ", ".join(bad)
    last = mon.last_seq  # a gap or a time step leaves the last good sample in place
    if code == FAULT_SEQ_GAP:
        return f"seq jumped from {last} to {seq} (allowed gap {mon.max_seq_gap})"
    if code == FAULT_TIME:
        return f"t_dev stepped by {t - mon.last_t:.6g} s between seq {last} and {seq} (allowed (0, {mon.max_age:g}] s)"
    if code == FAULT_SENSOR_RANGE:
        for name, value, lo, hi in (
            ("u_pot", s.u_pot, mon.pot_lo, mon.pot_hi),
            ("u_imon", s.u_imon, mon.im_lo, mon.im_hi),
            ("u_pot_c2", s.u_pot_c2, mon.c2_lo, mon.c2_hi),
        ):
            if not (lo <= value <= hi):
                return f"{name} = {value:.6g} V outside [{lo:g}, {hi:g}] V"
        if not s.u_lc_dt < mon.lc_hi:
            return (
                f"u_lc_dt = {s.u_lc_dt:.6g} V at the end of the drive-train load cell's input "
                f"(calibration.load_cell_dt.u_sat {mon.lc_hi:g} V): the cable force is beyond what it reads"
            )
    return f"fault code {code}"


# ----------------------------------------------------------------- calibrated / estimated state
@tick_function
def check_state(mon, out) -> int:
    """Ranges of x_f, cable force, measured current, x_bs, and with a valid estimate x_h and φ (from a TickOutput),
    checked in that order. Returns the first one's fault code (`explain_state` puts it in words)."""
    if not (mon.x_f_min <= out.x_f <= mon.x_f_max):
        return FAULT_RANGE_X_F
    if not (-mon.f_cable_max <= out.f_dt <= mon.f_cable_max):
        return FAULT_CABLE_FORCE
    if not (-mon.i_meas_max <= out.i_meas <= mon.i_meas_max):
        return FAULT_CURRENT
    if not (mon.x_bs_min <= out.x_bs <= mon.x_bs_max):
        return FAULT_RANGE_X_BS
    if out.est_valid:
        if not (mon.x_h_min <= out.x_h <= mon.x_h_max):
            return FAULT_RANGE_X_H
        if not (mon.phi_min <= out.phi <= mon.phi_max):
            return FAULT_RANGE_PHI
    return FAULT_NONE


# (TickOutput field, unit, fault code, its limits) of each state range check_state names
_STATE_RANGES = (
    ("x_f", "m", FAULT_RANGE_X_F, lambda m: (m.x_f_min, m.x_f_max)),
    ("f_dt", "N", FAULT_CABLE_FORCE, lambda m: (-m.f_cable_max, m.f_cable_max)),
    ("i_meas", "A", FAULT_CURRENT, lambda m: (-m.i_meas_max, m.i_meas_max)),
    ("x_bs", "m", FAULT_RANGE_X_BS, lambda m: (m.x_bs_min, m.x_bs_max)),
    ("x_h", "m", FAULT_RANGE_X_H, lambda m: (m.x_h_min, m.x_h_max)),
    ("phi", "rad", FAULT_RANGE_PHI, lambda m: (m.phi_min, m.phi_max)),
)


def explain_state(code: int, mon: SafetyMonitor, out) -> str:
    """The words for a fault `check_state` returned on `out` (fault path only)."""
    for name, unit, c, limits in _STATE_RANGES:
        if c == code:
            lo, hi = limits(mon)
            return f"{name} = {getattr(out, name):.6g} {unit} outside [{lo:g}, {hi:g}] {unit}"
    return f"fault code {code}"
