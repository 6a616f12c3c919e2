"""ControlCore: the per-tick pipeline calibrate -> estimate -> control -> safety over one preallocated TickOutput.

One `tick(sample)` per loop period. Nothing is allocated on the normal path: parameters are
copied into plain float slots when they are set, the output record is overwritten in place,
and fault reasons are formatted only when a fault happens. Faults latch until
`clear_fault()`; a fault also stops the controller (`start()` again after clearing).

Modes (controller.mode):
- `vmc`: i_cmd = clamp(i_ff (4.6-4.8) + i_comp + i_pid (4.15, PUSH only, if pid.enabled))
- `pid_force` (4.2): no feed-forward; i_pid = PID on F_des - F_dt in PUSH, clamped to ±i_max
- `sea_position` (4.3): carriage position loop on the spring length towards δ_des (4.22);
  its current is reported in `i_pid`, F_dt is the spring force (4.21).

Fault codes are re-exported here from `control.safety`; the stand-alone pure functions live
in `control.laws` (4.6-4.22, calculators, PID gain helpers), `control.calibration` (3.1,
3.4, 3.7, 3.8, fits) and `control.estimator` (MPU-6050 decoding, the filter).

Speed: `tick` runs at 1 kHz in CPython, so it fuses the per-tick methods of its helper
objects (SafetyMonitor, MovingAverage, LegEstimator, Schedule, ForcePid, ThermalBudget) into
one function over their state slots, and hands every unusual tick to those methods. The
methods stay the reference: tests/test_control_tick_regression.py checks the fused tick
against them and against main's recorded outputs, bit for bit.
"""

from __future__ import annotations

import math
from math import atan2, cos, sin, sqrt
from typing import Iterable

import msgspec

from control.calibration import MovingAverage, m_per_count
from control.controller import FALL, PUSH, ForcePid, Schedule, ThermalBudget
from control.estimator import LegEstimator, accel_scale, gyro_scale, lowpass_alpha
from control.params import Calibration, Controller, DriveTrain, Estimator, Safety, TestBed
from control.safety import (  # re-exported: the fault codes belong to the core's contract
    FAULT_CABLE_FORCE, FAULT_COMMAND, FAULT_CURRENT, FAULT_ESTIMATE, FAULT_LINK, FAULT_NAMES, FAULT_NAN, FAULT_NONE,
    FAULT_RANGE_PHI, FAULT_RANGE_X_BS, FAULT_RANGE_X_F, FAULT_RANGE_X_H, FAULT_SENSOR_RANGE, FAULT_SEQ_GAP,
    FAULT_STALE, FAULT_STALL_LIMIT, FAULT_TIME, SafetyMonitor,
)

__all__ = [
    "ControlCore", "TickOutput", "validate_controller", "FALL", "PUSH", "FAULT_NAMES",
    "FAULT_NONE", "FAULT_NAN", "FAULT_STALE", "FAULT_SEQ_GAP", "FAULT_TIME", "FAULT_LINK", "FAULT_SENSOR_RANGE",
    "FAULT_RANGE_X_H", "FAULT_RANGE_X_F", "FAULT_RANGE_PHI", "FAULT_RANGE_X_BS", "FAULT_CABLE_FORCE",
    "FAULT_CURRENT", "FAULT_ESTIMATE", "FAULT_STALL_LIMIT", "FAULT_COMMAND",
]


class TickOutput:
    """One tick's calibrated values, estimates, controller terms and fault state (the recorded /state row)."""

    __slots__ = (
        "seq", "t_dev",
        # calibrated
        "x_f", "f_dt", "f_grf", "i_meas", "x_c2", "x_bs", "v_bs",
        # estimates
        "psi", "psi_dot", "phi", "x_h", "l", "l_dot", "v_f", "on_ground", "at_knee_stop", "est_valid", "imu_spike",
        # controller
        "active", "phase", "t_phase", "k_v", "delta_k", "tau", "f_des", "i_ff", "i_comp", "i_pid", "i_cmd",
        "i_limit", "i2t", "stall_count", "f_err_int",
        # safety
        "fault", "fault_reason",
    )

    FIELDS = __slots__

    def __init__(self) -> None:
        self.seq = -1
        self.t_dev = 0.0
        self.x_f = self.f_dt = self.f_grf = self.i_meas = self.x_c2 = self.x_bs = self.v_bs = 0.0
        self.psi = self.psi_dot = self.phi = self.x_h = self.l = self.l_dot = self.v_f = 0.0
        self.on_ground = self.at_knee_stop = self.est_valid = self.imu_spike = False
        self.active = False
        self.phase = PUSH
        self.t_phase = 0.0
        self.k_v = self.delta_k = self.tau = self.f_des = 0.0
        self.i_ff = self.i_comp = self.i_pid = self.i_cmd = 0.0
        self.i_limit = 0.0
        self.i2t = 0.0
        self.stall_count = 0
        self.f_err_int = 0.0
        self.fault = 0
        self.fault_reason = ""

    def as_dict(self) -> dict:
        return {name: getattr(self, name) for name in TickOutput.__slots__}


def validate_controller(ctl: Controller, drivetrain: DriveTrain | None = None) -> Controller:
    """Check a Controller struct like a config file would (ranges and relations); raise ValueError listing problems."""
    if not isinstance(ctl, Controller):
        raise ValueError(f"expected a control.params.Controller, got {type(ctl).__name__}")
    try:
        ctl = msgspec.convert(msgspec.to_builtins(ctl), Controller)  # enforces every field's range
    except msgspec.ValidationError as exc:
        raise ValueError(f"controller: {exc}") from None
    problems = []
    if ctl.x_h_minus >= ctl.x_h_plus:
        problems.append(f"x_h_minus {ctl.x_h_minus:g} must be below x_h_plus {ctl.x_h_plus:g}")
    if ctl.x0 >= ctl.l0:
        problems.append(f"x0 {ctl.x0:g} must be below l0 {ctl.l0:g}")
    if ctl.thermal.i_cont >= ctl.thermal.i_peak:
        problems.append(f"thermal.i_cont {ctl.thermal.i_cont:g} must be below thermal.i_peak {ctl.thermal.i_peak:g}")
    if drivetrain is not None and ctl.mode == "sea_position" and drivetrain.layout != "series_elastic":
        problems.append("mode sea_position needs drivetrain.layout series_elastic")
    if problems:
        raise ValueError("controller: " + "; ".join(problems))
    return ctl


class ControlCore:
    """Per-tick pipeline: calibrate -> estimate -> control -> safety. No allocation per tick."""

    __slots__ = (
        "tb", "drive", "cal", "est_p", "ctl", "safety_p", "dt", "out",
        "est", "ma_dt", "monitor", "schedule", "pid", "thermal", "_pending",
        # calibration constants and tare offsets
        "pot_zero", "pot_mpv", "x_f_off", "c2_zero", "c2_mpv", "x_c2_off", "lc_gain", "lc_pre", "f_dt_off",
        "grf_gain", "f_grf_off", "im_off", "im_apv", "m_per_count", "x_bs_off", "sea", "k_sea", "l_sea0",
        "alpha_v", "x_bs_prev",
        # controller constants
        "mode", "sea_mode", "ff_on", "pid_on", "l0", "m_g", "m_u_over_m", "w_g", "two_l1", "inv_rp_eta", "a_per_n", "i_max",
        "sea_kp", "sea_kd", "stall_limit",
        # the fused tick's own copies of fixed limits (set once in __init__, see _fast_limits)
        "u_pot_lo", "u_pot_hi", "u_im_lo", "u_im_hi", "u_c2_lo", "u_c2_hi",
        "accel_spike2", "neg_spike_jump", "neg_gate", "neg_two_l1_est",
        "f_cable_max", "neg_f_cable_max", "i_meas_max", "neg_i_meas_max",
        # run state
        "active", "fault", "fault_reason", "seq_prev",
    )

    def __init__(self, testbed: TestBed, drivetrain: DriveTrain, calibration: Calibration, estimator: Estimator,
                 controller: Controller, safety: Safety, dt: float):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        controller = validate_controller(controller, drivetrain)
        self.tb, self.drive, self.cal, self.est_p, self.safety_p, self.dt = (
            testbed, drivetrain, calibration, estimator, safety, dt)
        self.out = TickOutput()
        self.est = LegEstimator(testbed, calibration.imu, estimator, dt)
        self.ma_dt = MovingAverage(calibration.load_cell_dt.window)
        self.sea = drivetrain.layout == "series_elastic"
        self.monitor = SafetyMonitor(safety, calibration, self.sea)
        self._pending = None
        g = testbed.g
        # calibration constants (3.1, 3.4, 3.8)
        cal = calibration
        self.pot_zero, self.pot_mpv, self.x_f_off = cal.pot.u_zero, cal.pot.m_per_v, 0.0
        self.c2_zero, self.c2_mpv, self.x_c2_off = cal.pot_c2.u_zero, cal.pot_c2.m_per_v, 0.0
        lc = cal.load_cell_dt
        self.lc_gain = (g / 1000.0) * (-(lc.k_num / lc.k_den) * lc.k_scale)
        self.lc_pre = lc.f_preload
        self.f_dt_off = 0.0
        lg = cal.load_cell_grf
        self.grf_gain = (g / 1000.0) * (-(lg.k_num / lg.k_den) * lg.k_scale)
        self.f_grf_off = 0.0
        self.im_off, self.im_apv = cal.current_monitor.u_offset, cal.current_monitor.a_per_v
        self.m_per_count = m_per_count(cal.encoder, drivetrain)
        self.x_bs_off = 0.0
        self.k_sea, self.l_sea0 = drivetrain.k_sea, drivetrain.l_sea0
        self.alpha_v = lowpass_alpha(estimator.v_f_cutoff, dt)
        self.x_bs_prev = math.nan
        # controller
        self.schedule = Schedule(controller, g)
        self.pid = ForcePid(controller.pid, drivetrain, dt, controller.pid.i_limit)
        self.thermal = ThermalBudget(controller.thermal, controller.i_max)
        self._configure(controller)
        self.active = False
        self.fault = FAULT_NONE
        self.fault_reason = ""
        self.seq_prev = -1
        self.out.i_limit = self.thermal.limit
        self._fast_limits()

    def _fast_limits(self) -> None:
        """Bounds for the tick's fast sample check, and squared or negated limits (computed once, not per tick).

        A voltage inside its ADC range is also finite when the range itself lies inside ±1e300,
        so the fast check needs no separate finiteness test for it; a range that does not (only
        possible for a struct built by hand) gets NaN bounds, which send every sample to the
        monitor's full check. Without the SEA pot the second-carriage voltage only has to be
        finite: for a float, nextafter(-1e300, 0) <= u is exactly -1e300 < u. Copies, not
        views: the monitor's, the estimator's and the safety limits are fixed at construction
        (neither has a configure()); only the controller parameters change, in _configure.
        """
        mon, est, p = self.monitor, self.est, self.safety_p

        def inside(lo: float, hi: float) -> tuple[float, float]:
            return (lo, hi) if -1e300 < lo and hi < 1e300 else (math.nan, math.nan)

        self.u_pot_lo, self.u_pot_hi = inside(mon.pot_lo, mon.pot_hi)
        self.u_im_lo, self.u_im_hi = inside(mon.im_lo, mon.im_hi)
        if mon.check_c2:
            self.u_c2_lo, self.u_c2_hi = inside(mon.c2_lo, mon.c2_hi)
        else:
            self.u_c2_lo, self.u_c2_hi = math.nextafter(-1e300, 0.0), math.nextafter(1e300, 0.0)
        self.accel_spike2 = est.accel_spike * est.accel_spike
        self.neg_spike_jump = -est.spike_jump
        self.neg_gate = -est.gate
        self.neg_two_l1_est = -est.two_l1
        self.f_cable_max, self.neg_f_cable_max = p.f_cable_max, -p.f_cable_max
        self.i_meas_max, self.neg_i_meas_max = p.i_meas_max, -p.i_meas_max

    # ----------------------------------------------------------------- parameters
    def _configure(self, ctl: Controller) -> None:
        tb, drive, g = self.tb, self.drive, self.tb.g
        self.ctl = ctl
        self.mode = ctl.mode
        self.sea_mode = ctl.mode == "sea_position"
        self.ff_on = ctl.mode == "vmc"
        self.pid_on = ctl.pid.enabled or ctl.mode == "pid_force"
        self.l0 = ctl.l0
        self.m_g = ctl.m * g
        self.m_u_over_m = (tb.m1 + 0.75 * tb.m2 + 0.25 * tb.m3) / ctl.m  # (2.45) mass over template mass
        self.w_g = (tb.m1 + tb.m2 + 0.5 * tb.m3) * g
        self.two_l1 = 2.0 * tb.l1
        self.inv_rp_eta = 1.0 / (drive.r_p * drive.eta_c)  # (4.7)
        self.a_per_n = 1.0 / (drive.i_bs * drive.i_t * drive.eta_bs * drive.eta_t * drive.k_m)  # (4.8)
        self.i_max = ctl.i_max
        self.sea_kp, self.sea_kd = ctl.sea.k_p, ctl.sea.k_d
        self.stall_limit = ctl.stall_limit
        self.schedule.configure(ctl, g)
        self.pid.configure(ctl.pid, drive, self.dt, ctl.i_max if ctl.mode == "pid_force" else ctl.pid.i_limit)
        self.thermal.configure(ctl.thermal, ctl.i_max)

    def set_controller(self, controller_params: Controller) -> None:
        """Validate new controller parameters now (ValueError if invalid); they take effect at the next tick boundary."""
        self._pending = validate_controller(controller_params, self.drive)

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Begin a run: schedule in PUSH from rest, PID reset, F_err,int and the stall count zeroed.

        While a fault is latched nothing starts (clear it first)."""
        self.schedule.start()
        self.pid.reset()
        self.out.f_err_int = 0.0
        self.out.stall_count = 0
        self.active = not self.fault

    def stop(self) -> None:
        """Controller inactive: i_cmd = 0 from the next tick; estimation and safety keep running."""
        self.active = False
        self.pid.reset()

    def clear_fault(self) -> None:
        """Unlatch the fault; the controller stays stopped, freshness tracking restarts."""
        self.fault = FAULT_NONE
        self.fault_reason = ""
        self.monitor.reset()
        self.seq_prev = -1
        if not self.est.valid:
            self.est.reset()

    def _latch(self, code: int, reason: str) -> None:
        if not self.fault:
            self.fault = code
            self.fault_reason = f"{FAULT_NAMES.get(code, 'fault')}: {reason}"
        self.active = False
        self.pid.reset()

    def tare(self, samples: Iterable, *, x_f: float = 0.0, f_dt: float = 0.0, f_grf: float | None = None,
             x_bs: float | None = None, gyro: bool = True) -> None:
        """Zero offsets from readings averaged at rest (replaces the manual pre-load adjustment, §3).

        samples: Sample-like objects taken at rest. Afterwards the foot pot reads `x_f`, the
        drive-train force reads `f_dt` (in the series-elastic layout: the spring force, via the
        second-carriage offset), the GRF cell reads `f_grf` (if given; usually it carries the
        leg's weight at rest), the screw carriage reads `x_bs` (if given), the gyro bias is the
        mean z rate (if `gyro`) and ψ starts at the mean accelerometer angle.
        """
        rows = [(s.u_pot, s.u_lc_dt, s.u_lc_grf, s.u_pot_c2, s.enc_m, s.acc_x, s.acc_y, s.gyr_z) for s in samples]
        if not rows:
            raise ValueError("tare needs at least one sample")
        n = len(rows)
        means = [math.fsum(r[k] for r in rows) / n for k in range(8)]
        if not all(math.isfinite(v) for v in means):
            raise ValueError(f"tare: non-finite readings (means {means})")
        u_pot, u_lc, u_grf, u_c2, enc, ax, ay, gz = means
        self.x_f_off = (u_pot - self.pot_zero) * self.pot_mpv - x_f
        if x_bs is not None:
            self.x_bs_off = enc * self.m_per_count - x_bs
        if self.sea:
            x_bs_now = enc * self.m_per_count - self.x_bs_off
            self.x_c2_off = (u_c2 - self.c2_zero) * self.c2_mpv - (x_bs_now - self.l_sea0 - f_dt / self.k_sea)
        else:
            self.f_dt_off = self.lc_gain * u_lc - self.lc_pre - f_dt
        self.ma_dt.reset()
        if f_grf is not None:
            self.f_grf_off = self.grf_gain * u_grf - f_grf
        if gyro:
            self.est.gyro_bias = gz * gyro_scale(self.cal.imu)
        a_s = accel_scale(self.cal.imu)
        self.est.set_attitude(math.atan2(ay * a_s, ax * a_s))

    # ----------------------------------------------------------------- the tick
    def tick(self, s) -> TickOutput:
        """One loop period: calibrate, estimate, check, control; returns the (reused) TickOutput.

        The helper objects' per-tick methods are fused in here for speed (one Python call per
        tick instead of eight): `SafetyMonitor.check_sample/check_state`, `MovingAverage.push`,
        `LegEstimator.update`, `Schedule.step`, `ForcePid.step`, `ThermalBudget.step`. Each
        fused block does the same float operations in the same order on the same state slots,
        so the result is bit-identical (tests/test_control_tick_regression.py runs both).
        Anything unusual — a fault, a repeated or first sample, a saturated IMU reading, an
        uninitialised attitude — takes the helper's own method, which stays the reference.

        (*) Spelled for CPython 3.11's specialising interpreter: a comparison is fast only right
        before a short conditional jump, so flags are `True if <comparison> else False` (a bare
        `flag = x < y` runs the generic comparison, ~4x slower), ranges are `lo <= x and x <= hi`
        (a chain `lo <= x <= hi` costs ~25 ns more), and long conditions are split or negated so
        their jumps stay short.
        """
        if self._pending is not None:
            ctl, self._pending = self._pending, None
            self._configure(ctl)
        o = self.out
        dt = self.dt
        seq = s.seq
        new = True if seq != self.seq_prev and seq >= 0 else False  # (*)
        self.seq_prev = seq
        o.seq = seq
        o.t_dev = t_dev = s.t_dev
        active = self.active
        u_pot = s.u_pot
        u_lc = s.u_lc_dt
        u_grf = s.u_lc_grf
        u_im = s.u_imon
        u_c2 = s.u_pot_c2
        acc_x = s.acc_x
        acc_y = s.acc_y
        acc_z = s.acc_z
        gyr_z = s.gyr_z
        enc = s.enc_m

        # --- safety on the raw sample: the common case (fresh, finite, in range, IMU not saturated) here,
        # everything else by the monitor (*). Inside their ranges the pot and monitor voltages are finite
        # (_fast_limits); IMU counts strictly inside int16 and encoder counts inside ±2^30 are too, and
        # comparing them with int bounds is several times cheaper than with ±1e300.
        mon = self.monitor
        last = mon.last_seq
        step = seq - last
        clean = False
        if not (not s.status and last >= 0 and 0 < step and step <= mon.max_seq_gap and -1e300 < t_dev
                and t_dev < 1e300 and 0.0 < (dt_dev := t_dev - mon.last_t) and dt_dev <= mon.max_age):
            code = mon.check_sample(s, active)  # link fault, first, repeated or out-of-order sample
        elif not (self.u_pot_lo <= u_pot and u_pot <= self.u_pot_hi
                  and self.u_im_lo <= u_im and u_im <= self.u_im_hi and self.u_c2_lo <= u_c2 and u_c2 <= self.u_c2_hi
                  and -1e300 < u_lc and u_lc < 1e300 and -1e300 < u_grf and u_grf < 1e300
                  and -32768 < acc_x and acc_x < 32767 and -32768 < acc_y and acc_y < 32767
                  and -32768 < acc_z and acc_z < 32767 and -32768 < gyr_z and gyr_z < 32767
                  and -(2**30 - 1) <= enc and enc <= 2**30 - 1):  # 3.11 compares ints below 2^30 fast
            code = mon.check_sample(s, active)  # names the bad value (or passes a saturated IMU sample)
        else:
            mon.repeats = 0
            mon.last_seq = seq
            mon.last_t = t_dev
            code = FAULT_NONE
            clean = True

        # --- calibration (3.1, 3.4, 3.7, 3.8)
        x_f = (u_pot - self.pot_zero) * self.pot_mpv - self.x_f_off
        o.x_f = x_f
        x_bs = enc * self.m_per_count - self.x_bs_off
        o.x_bs = x_bs
        if new:
            xp = self.x_bs_prev
            if xp == xp:
                v_bs = o.v_bs
                o.v_bs = v_bs + self.alpha_v * ((x_bs - xp) / dt - v_bs)
            self.x_bs_prev = x_bs
        if self.sea:
            x_c2 = (u_c2 - self.c2_zero) * self.c2_mpv - self.x_c2_off
            o.x_c2 = x_c2
            o.f_dt = f_dt = self.k_sea * (x_bs - x_c2 - self.l_sea0)  # (4.20, 4.21)
        else:
            f_raw = self.lc_gain * u_lc - self.lc_pre - self.f_dt_off
            ma = self.ma_dt
            if not (-1e300 < f_raw and f_raw < 1e300):
                f_dt = f_raw  # show the bad value instead of the stale mean (MovingAverage.push drops it)
            elif new:  # (3.7): MovingAverage.push
                idx = ma.idx
                buf = ma.buf
                ma.total += f_raw - buf[idx]
                buf[idx] = f_raw
                idx += 1
                window = ma.window
                if idx == window:
                    idx = 0
                    ma.total = math.fsum(buf)  # once per window: no drift
                ma.idx = idx
                count = ma.count
                if count < window:
                    ma.count = count = count + 1
                ma.mean = f_dt = ma.total / count
            else:
                f_dt = ma.mean
            o.f_dt = f_dt
        o.f_grf = self.grf_gain * u_grf - self.f_grf_off
        o.i_meas = i_meas = (u_im - self.im_off) * self.im_apv

        # --- estimation: LegEstimator.update on an initialised attitude and a clean sample
        est = self.est
        if not new or not clean or not est.initialized:
            if new:
                est.update(acc_x, acc_y, acc_z, gyr_z, x_f)
            valid = None  # outputs copied below
        else:
            a_s = est.a_scale
            fx = acc_x * a_s
            fy = acc_y * a_s
            fz = acc_z * a_s
            w = gyr_z * est.w_scale - est.gyro_bias
            if not (-1e300 < w and w < 1e300 and -1e300 < x_f and x_f < 1e300):
                est.update(acc_x, acc_y, acc_z, gyr_z, x_f)  # refuses the sample (fx, fy, fz are finite here)
                valid = False
            else:
                # gyro spike rejection: jump from the last good rate (not saturated: the sample is clean)
                jump = w - est.w_good
                spike = False
                if (jump > est.spike_jump or jump < self.neg_spike_jump) and est.rejects < est.spike_max:
                    spike = True
                    est.rejects += 1
                    w = est.w_good
                else:
                    est.rejects = 0
                    est.w_good = w
                # accelerometer: spike detection and gating (not saturated: the sample is clean)
                a2 = fx * fx + fy * fy + fz * fz
                if a2 > self.accel_spike2:
                    spike = True
                if spike:
                    est.spikes += 1
                    est.hold = hold = est.spike_hold
                else:
                    hold = est.hold
                if hold:
                    est.hold = hold - 1
                    use_acc = False
                else:
                    a_dev = sqrt(a2) - 1.0
                    use_acc = True if self.neg_gate < a_dev and a_dev < est.gate else False  # (*)
                # complementary filter
                psi = est.psi + w * dt  # est.dt is the core's dt
                if use_acc:
                    e = atan2(fy, fx) - psi
                    psi += est.alpha_fusion * e
                    est.gyro_bias -= est.bias_step * e  # integral term: a persistent error is gyro bias
                est.psi = psi
                est.psi_dot = w
                est.accel_used = use_acc
                est.spike = spike
                # kinematics (3.2), (3.3), L_dot
                two_l1 = est.two_l1
                length = two_l1 * cos(psi)
                est.l = length
                est.phi = phi = math.pi - 2.0 * psi
                est.x_h = x_h = x_f + length
                est.l_dot = l_dot = self.neg_two_l1_est * sin(psi) * w
                # foot velocity: filtered difference
                xp = est.x_f_prev
                v_f = est.v_f
                if xp == xp:
                    est.v_f = v_f = v_f + est.alpha_v * ((x_f - xp) / dt - v_f)
                est.x_f_prev = x_f
                est.on_ground = on_ground = True if x_f < est.contact_height else False  # (*)
                est.at_knee_stop = at_stop = True if length >= est.knee_limit else False
                valid = True if -4.0 < psi and psi < 4.0 else False  # a diverged angle is not an estimate
                if not valid:
                    est.initialized = False
                est.valid = valid
                o.psi = psi
                o.psi_dot = w
                o.phi = phi
                o.x_h = x_h
                o.l = length
                o.l_dot = l_dot
                o.v_f = v_f
                o.on_ground = on_ground
                o.at_knee_stop = at_stop
                o.est_valid = valid
                o.imu_spike = spike
        if valid is not True:
            o.psi = est.psi
            o.psi_dot = est.psi_dot
            o.phi = phi = est.phi
            o.x_h = x_h = est.x_h
            o.l = length = est.l
            o.l_dot = l_dot = est.l_dot
            o.v_f = est.v_f
            o.on_ground = est.on_ground
            o.at_knee_stop = est.at_knee_stop
            o.est_valid = valid = est.valid
            o.imu_spike = est.spike

        # --- safety on the state: all in range here, the monitor names the first one that is not
        if code == FAULT_NONE:
            p = self.safety_p
            if not (p.x_f_min <= x_f and x_f <= p.x_f_max
                    and self.neg_f_cable_max <= f_dt and f_dt <= self.f_cable_max
                    and self.neg_i_meas_max <= i_meas and i_meas <= self.i_meas_max
                    and p.x_bs_min <= x_bs and x_bs <= p.x_bs_max
                    and (not valid or (p.x_h_min <= x_h and x_h <= p.x_h_max
                                       and p.phi_min <= phi and phi <= p.phi_max))):
                code = mon.check_state(o)
            if code == FAULT_NONE and active and not valid:
                code = FAULT_ESTIMATE
                mon.reason = "no valid thigh-angle estimate while running"
        if code:
            self._latch(code, mon.reason)
            active = False

        # --- control
        sched = self.schedule
        th = self.thermal
        lim = th.limit
        if active:
            # Schedule.step (4.1)
            sched.stalled = stalled = False
            if sched.schmitt:
                phase = sched.phase
                t = sched.t_phase + dt
                if phase == PUSH:
                    if x_h >= sched.x_plus:
                        phase = FALL
                        t = 0.0
                    elif t >= sched.timeout:
                        phase = FALL
                        t = 0.0
                        sched.stall_count += 1
                        sched.stalled = stalled = True
                        sched.rest_left = sched.rest
                else:
                    rest = sched.rest_left
                    if rest > 0.0:
                        rest -= dt
                        sched.rest_left = rest = rest if rest > 0.0 else 0.0
                    if x_h <= sched.x_minus and rest <= 0.0:
                        phase = PUSH
                        t = 0.0
                sched.phase = phase
                sched.t_phase = t
            else:
                phase = PUSH
                sched.t_phase += dt
            if sched.constant:
                sched.k_v = k_v = sched.k_const
                sched.delta_k = dk = 0.0
                sched.i_comp = i_comp = 0.0
            elif phase == PUSH:
                dk = 0.0
                if sched.use_dk and l_dot > 0.0:  # energy injection on the upward stroke only (4.11)
                    x = length - sched.x0
                    if x > 0.0:
                        dk = sched.dk_gain * x
                sched.delta_k = dk
                sched.k_v = k_v = sched.k0 + dk
                sched.i_comp = i_comp = sched.i_plus
            else:
                sched.delta_k = dk = 0.0
                sched.k_v = k_v = sched.k0 if sched.fall_k0 else 0.0
                sched.i_comp = i_comp = sched.i_minus
            # (4.6): cos(phi/2) = sin(psi)
            tau = self.two_l1 * cos(0.5 * phi) * (
                (k_v * (self.l0 - length) - self.m_g) * self.m_u_over_m + self.w_g)
            f_des = tau * self.inv_rp_eta  # (4.7)
            i_ff = 0.0
            i_pid = 0.0
            if self.sea_mode:
                # (4.22): drive the spring length to l_sea0 + F_des/k_sea with the screw nut
                err = self.l_sea0 + f_des / self.k_sea - (x_bs - o.x_c2)
                i_pid = self.sea_kp * err - self.sea_kd * o.v_bs
            else:
                if self.ff_on:
                    i_ff = f_des * self.a_per_n  # (4.8)
                if self.pid_on:
                    pid = self.pid
                    if phase == PUSH:
                        # ForcePid.step (4.15) on F_err = F_des - F_dt
                        f_err = f_des - f_dt
                        if pid.fresh:
                            pid.fresh = False
                            d = 0.0
                        else:
                            d = pid.d_f
                            d = d + pid.beta * ((f_err - pid.e_prev) / dt - d)
                        pid.d_f = d
                        pid.e_prev = f_err
                        integ0 = pid.integ
                        integ = integ0 + f_err * dt
                        a = pid.a_per_n
                        k_p = pid.k_p
                        k_i = pid.k_i
                        k_d = pid.k_d
                        i_pid = a * (k_p * f_err + k_i * integ + k_d * d)
                        pid_lim = pid.limit
                        if i_pid > pid_lim:
                            if f_err > 0.0:
                                integ = integ0  # hold: would wind further up
                                i_pid = a * (k_p * f_err + k_i * integ + k_d * d)
                            if i_pid > pid_lim:
                                i_pid = pid_lim
                        elif i_pid < -pid_lim:
                            if f_err < 0.0:
                                integ = integ0
                                i_pid = a * (k_p * f_err + k_i * integ + k_d * d)
                            if i_pid < -pid_lim:
                                i_pid = -pid_lim
                        pid.integ = integ
                        pid.i_out = i_pid
                    elif not pid.fresh:
                        pid.reset()  # off in FALL: the knee-stop impact would wind it up
            if phase == PUSH:  # (4.12), c_switch = 1 while the force is tracked
                e = f_des - f_dt
                o.f_err_int += (e if e >= 0.0 else -e) * dt
            i = i_ff + i_comp + i_pid
            if i > lim:
                i = lim
            elif i < -lim:
                i = -lim
            elif not (-1e300 < i and i < 1e300):
                self._latch(FAULT_COMMAND, f"i = {i!r} (i_ff {i_ff!r}, i_comp {i_comp!r}, i_pid {i_pid!r})")
                i = 0.0
            o.phase = phase
            o.k_v = k_v
            o.delta_k = dk
            o.tau = tau
            o.f_des = f_des
            o.i_ff = i_ff
            o.i_comp = i_comp
            o.i_pid = i_pid
            o.stall_count = sched.stall_count
            if stalled and self.stall_limit and sched.stall_count >= self.stall_limit:
                self._latch(FAULT_STALL_LIMIT, f"{sched.stall_count} stalls (limit {self.stall_limit})")
                i = 0.0
        else:
            i = 0.0
            o.k_v = o.delta_k = o.tau = o.f_des = o.i_ff = o.i_comp = o.i_pid = 0.0
        o.i_cmd = i
        o.t_phase = sched.t_phase
        o.active = self.active

        # --- thermal budget (ThermalBudget.step): the larger of commanded and measured current
        i2 = i * i
        im2 = i_meas * i_meas
        if im2 > i2 and im2 < 1e300:
            i2 = im2
        used = th.used + (i2 - th.i_cont2) * dt
        cap = th.cap
        if used < 0.0:
            used = 0.0
        elif used > cap:
            used = cap
        th.used = used
        frac = used / cap  # <= 1: used <= cap and cap > 0 (validate_controller: i_cont < i_peak, t_peak > 0)
        th.fraction = frac
        lim_next = th.lim_cold
        ds = th.ds
        if frac > ds:
            lim_next -= (lim_next - th.i_cont) * (frac - ds) / (1.0 - ds)
        th.limit = lim_next
        o.i_limit = lim  # the limit that applied to this tick's command
        o.i2t = frac
        o.fault = self.fault
        o.fault_reason = self.fault_reason
        return o
