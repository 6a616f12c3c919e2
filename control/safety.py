"""Safety checks as pure comparisons: sensor freshness, link status, NaN/inf, ADC ranges, hip/foot/knee/carriage ranges, cable force, current.

`SafetyMonitor.check_sample` looks at the raw sample (before anything is computed from it),
`check_state` at the calibrated and estimated values. Each returns a fault code (0 = none)
and, only when it faults, formats `reason` naming the quantity and its value. A status fault
also keeps the raw `fault_status` / `fault_code` so that the caller, which knows the backend,
can put them in words (hal.types.describe_status). The monitor does not latch: ControlCore does.
"""

from __future__ import annotations

from control.params import Calibration, Safety

FAULT_NONE = 0
FAULT_NAN = 1  # a NaN or inf in a sensor value or in something computed from it
FAULT_STALE = 2  # the sample sequence number stopped advancing (or no sample yet while running)
FAULT_SEQ_GAP = 3  # the sequence number jumped too far or went backwards
FAULT_TIME = 4  # the device timestamp did not advance with the sequence, or jumped too far
FAULT_LINK = 5  # the backend reports a link/device problem in Sample.status
FAULT_SENSOR_RANGE = 6  # an ADC voltage outside its input range (broken wire, wrong scaling)
FAULT_RANGE_X_H = 7
FAULT_RANGE_X_F = 8
FAULT_RANGE_PHI = 9
FAULT_RANGE_X_BS = 10
FAULT_CABLE_FORCE = 11
FAULT_CURRENT = 12  # measured motor current above its limit
FAULT_ESTIMATE = 13  # no valid state estimate while the controller runs
FAULT_STALL_LIMIT = 14  # too many push-phase stalls in one run
FAULT_COMMAND = 15  # the computed command was not finite (never expected; last line of defence)

FAULT_NAMES = {
    FAULT_NONE: "none",
    FAULT_NAN: "non-finite value",
    FAULT_STALE: "stale sensor data",
    FAULT_SEQ_GAP: "sample sequence gap",
    FAULT_TIME: "device timestamp implausible",
    FAULT_LINK: "link or device fault",
    FAULT_SENSOR_RANGE: "sensor voltage out of range",
    FAULT_RANGE_X_H: "hip height out of range",
    FAULT_RANGE_X_F: "foot height out of range",
    FAULT_RANGE_PHI: "knee angle out of range",
    FAULT_RANGE_X_BS: "cable carriage out of range",
    FAULT_CABLE_FORCE: "cable force limit",
    FAULT_CURRENT: "motor current limit",
    FAULT_ESTIMATE: "state estimate invalid",
    FAULT_STALL_LIMIT: "push-phase stall limit",
    FAULT_COMMAND: "non-finite current command",
}

_FLOAT_FIELDS = ("t_dev", "u_pot", "u_lc_dt", "u_lc_grf", "u_imon", "u_pot_c2",
                 "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "enc_m")


def finite(x) -> bool:
    """True for a finite number (False for NaN and ±inf): one chained comparison."""
    return -1e300 < x < 1e300


class SafetyMonitor:
    """Freshness state (last sequence number and timestamp) plus the limits, as plain floats."""

    __slots__ = (
        "p", "stale_ticks", "max_seq_gap", "max_age", "pot_lo", "pot_hi", "c2_lo", "c2_hi", "im_lo", "im_hi",
        "check_c2", "last_seq", "last_t", "repeats", "reason", "fault_status", "fault_code",
    )

    def __init__(self, safety: Safety, cal: Calibration, sea_layout: bool):
        self.p = safety
        self.stale_ticks = safety.stale_ticks
        self.max_seq_gap = safety.max_seq_gap
        self.max_age = safety.max_sample_age
        self.pot_lo, self.pot_hi = cal.pot.u_min, cal.pot.u_max
        self.c2_lo, self.c2_hi = cal.pot_c2.u_min, cal.pot_c2.u_max
        self.im_lo, self.im_hi = cal.current_monitor.u_min, cal.current_monitor.u_max
        self.check_c2 = sea_layout
        self.reason = ""
        self.reset()

    def reset(self) -> None:
        self.last_seq = -1
        self.last_t = 0.0
        self.repeats = 0
        self.fault_status = 0  # Sample.status and Sample.code of the last status fault (0 = none since reset)
        self.fault_code = 0

    # ----------------------------------------------------------------- raw sample
    def check_sample(self, s, active: bool) -> int:
        """Status bits, freshness, NaN/inf and ADC ranges of one raw sample. Returns a fault code."""
        if s.status:
            self.fault_status, self.fault_code = s.status, s.code
            self.reason = f"Sample.status = 0x{s.status:x} (device code {s.code})"
            return FAULT_LINK
        seq = s.seq
        t = s.t_dev
        last = self.last_seq
        if seq < 0:  # nothing received yet: only a fault once the controller wants data
            if active:
                self.reason = "no sensor sample received yet (seq = -1)"
                return FAULT_STALE
            return FAULT_NONE
        if not (-1e300 < t < 1e300):
            self.reason = f"t_dev = {t!r}"
            return FAULT_NAN
        if last >= 0:
            step = seq - last
            if step == 0:
                self.repeats += 1
                if self.repeats >= self.stale_ticks:
                    self.reason = f"seq {seq} unchanged for {self.repeats} ticks (limit {self.stale_ticks})"
                    return FAULT_STALE
            else:
                if step < 0 or step > self.max_seq_gap:
                    self.reason = f"seq jumped from {last} to {seq} (allowed gap {self.max_seq_gap})"
                    return FAULT_SEQ_GAP
                dt_dev = t - self.last_t
                if dt_dev <= 0.0 or dt_dev > self.max_age:
                    self.reason = (f"t_dev stepped by {dt_dev:.6g} s between seq {last} and {seq} "
                                   f"(allowed (0, {self.max_age:g}] s)")
                    return FAULT_TIME
                self.repeats = 0
        self.last_seq = seq
        self.last_t = t
        u_pot = s.u_pot
        u_im = s.u_imon
        if not (-1e300 < u_pot < 1e300 and -1e300 < s.u_lc_dt < 1e300 and -1e300 < s.u_lc_grf < 1e300
                and -1e300 < u_im < 1e300 and -1e300 < s.u_pot_c2 < 1e300 and -1e300 < s.acc_x < 1e300
                and -1e300 < s.acc_y < 1e300 and -1e300 < s.acc_z < 1e300 and -1e300 < s.gyr_z < 1e300
                and -1e300 < s.enc_m < 1e300):
            bad = [f"{n} = {getattr(s, n)!r}" for n in _FLOAT_FIELDS if not finite(getattr(s, n))]
            self.reason = "non-finite sample: " + ", ".join(bad)
            return FAULT_NAN
        if not (self.pot_lo <= u_pot <= self.pot_hi):
            self.reason = f"u_pot = {u_pot:.6g} V outside [{self.pot_lo:g}, {self.pot_hi:g}] V"
            return FAULT_SENSOR_RANGE
        if not (self.im_lo <= u_im <= self.im_hi):
            self.reason = f"u_imon = {u_im:.6g} V outside [{self.im_lo:g}, {self.im_hi:g}] V"
            return FAULT_SENSOR_RANGE
        if self.check_c2 and not (self.c2_lo <= s.u_pot_c2 <= self.c2_hi):
            self.reason = f"u_pot_c2 = {s.u_pot_c2:.6g} V outside [{self.c2_lo:g}, {self.c2_hi:g}] V"
            return FAULT_SENSOR_RANGE
        return FAULT_NONE

    # ----------------------------------------------------------------- calibrated / estimated state
    def check_state(self, out) -> int:
        """Ranges of x_f, x_h, φ, x_bs, cable force and measured current (from a TickOutput). Returns a fault code."""
        p = self.p
        x_f = out.x_f
        if not (p.x_f_min <= x_f <= p.x_f_max):
            self.reason = f"x_f = {x_f:.6g} m outside [{p.x_f_min:g}, {p.x_f_max:g}] m"
            return FAULT_RANGE_X_F
        f = out.f_dt
        if not (-p.f_cable_max <= f <= p.f_cable_max):
            self.reason = f"f_dt = {f:.6g} N beyond ±{p.f_cable_max:g} N"
            return FAULT_CABLE_FORCE
        i = out.i_meas
        if not (-p.i_meas_max <= i <= p.i_meas_max):
            self.reason = f"i_meas = {i:.6g} A beyond ±{p.i_meas_max:g} A"
            return FAULT_CURRENT
        x_bs = out.x_bs
        if not (p.x_bs_min <= x_bs <= p.x_bs_max):
            self.reason = f"x_bs = {x_bs:.6g} m outside [{p.x_bs_min:g}, {p.x_bs_max:g}] m"
            return FAULT_RANGE_X_BS
        if out.est_valid:
            x_h = out.x_h
            if not (p.x_h_min <= x_h <= p.x_h_max):
                self.reason = f"x_h = {x_h:.6g} m outside [{p.x_h_min:g}, {p.x_h_max:g}] m"
                return FAULT_RANGE_X_H
            phi = out.phi
            if not (p.phi_min <= phi <= p.phi_max):
                self.reason = f"phi = {phi:.6g} rad outside [{p.phi_min:g}, {p.phi_max:g}] rad"
                return FAULT_RANGE_PHI
        return FAULT_NONE
