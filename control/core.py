"""ControlCore: the per-tick pipeline calibrate -> estimate -> control -> safety over one preallocated TickOutput.

One `tick(sample, period)` per loop period. Nothing is allocated on the normal path: parameters
are turned into plain floats when they are set, the output record is overwritten in place, and
fault reasons are formatted only when a fault happens. Faults latch until `clear_fault()`; a
fault also stops the controller (`start()` again after clearing).

Modes (controller.mode):
- `vmc`: i_cmd = clamp(i_ff (4.6-4.8) + i_comp + i_pid (4.15, PUSH only, if pid.enabled))
- `pid_force` (4.2): no feed-forward; i_pid = PID on F_des - F_dt in PUSH, clamped to ±i_max
- `sea_position` (4.3): carriage position loop on the spring length towards δ_des (4.22);
  its current is reported in `i_pid`, F_dt is the spring force (4.21).

The force PID's feedback has its own filter (`controller.pid.force_window`). The load-cell
average (3.7) is the thesis' 20 samples taken at 200 Hz; at 1 kHz a 20-sample mean is a 10 ms
delay inside the PID's loop, which a derivative gain turns into oscillation (the trade-off is
measured by `hopperd bench pid-filter`). `force_window` 0 (the default, today's behaviour): the
PID sees the recorded F_dt, the load-cell average; N >= 1: its own moving average of the
unaveraged force over N samples (1 = the raw force), while the recorded F_dt and F_err,int
(4.12) keep the load-cell average, so runs with different PID filters are measured alike.

The simulator's study mode (`study_i_max` > 0, from `sim.actuator: ideal_unlimited`) leaves one
limit, the command clamp: no I²t derating, the PID clamped only by it, no current, cable-force or range faults.

The tick composes the pieces, each defined once: `control.calibration` (3.1, 3.4, 3.7, 3.8),
`control.safety.SafetyMonitor`, `control.estimator.LegEstimator`, `control.controller`
(`Schedule` 4.1, `ForcePid` 4.15, `ThermalBudget`) and the laws in `control.laws`. The fault
codes and the output record belong to the tick-row contract, `control.row`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import msgspec

from control import calibration as K
from control import laws
from control.calibration import ma_push
from control.controller import (
    IN_FALL_RESET,
    IN_FALL_RUN,
    ForcePid,
    Schedule,
    ThermalBudget,
    pid_reset,
    pid_step,
    schedule_step,
    thermal_step,
)
from control.estimator import LegEstimator, accel_scale, est_update, gyro_scale
from control.params import Calibration, Controller, DriveTrain, Estimator, Safety, TestBed, controller_problems
from control.row import (
    FAULT_COMMAND,
    FAULT_ESTIMATE,
    FAULT_NAMES,
    FAULT_NONE,
    FAULT_STALL_LIMIT,
    PUSH,
    TickOutput,
)
from control.safety import (
    SAMPLE_FAULTS,
    STATE_FAULTS,
    SafetyMonitor,
    check_sample,
    check_state,
    explain_sample,
    explain_state,
)
from control.tick import tick_function

__all__ = ["ControlCore", "TickOutput", "validate_controller"]


def validate_controller(ctl: Controller, drivetrain: DriveTrain | None = None) -> Controller:
    """Check a Controller struct like a config file would (ranges and relations); raise ValueError listing problems."""
    if not isinstance(ctl, Controller):
        raise ValueError(f"expected a control.params.Controller, got {type(ctl).__name__}")
    try:
        ctl = msgspec.convert(msgspec.to_builtins(ctl), Controller)  # enforces every field's range
    except msgspec.ValidationError as exc:
        raise ValueError(f"controller: {exc}") from None
    problems = controller_problems(ctl, drivetrain)
    if problems:
        raise ValueError("; ".join(problems))
    return ctl


class ControlCore:
    """Per-tick pipeline: calibrate -> estimate -> control -> safety. No allocation per tick."""

    __slots__ = (
        "tb",
        "drive",
        "cal",
        "est_p",
        "ctl",
        "safety_p",
        "dt",
        "max_period",
        "g",
        "out",
        "est",
        "ma_dt",
        "ma_pid",
        "monitor",
        "schedule",
        "pid",
        "thermal",
        "vmc",
        "_pending",
        # tare offsets
        "x_f_off",
        "x_c2_off",
        "f_dt_off",
        "f_grf_off",
        "x_bs_off",
        "sea",
        "alpha_v",
        "x_bs_prev",
        # controller constants
        "sea_mode",
        "ff_on",
        "pid_on",
        "inv_rp_eta",
        "a_per_n",
        "stall_limit",
        # run state
        "active",
        "fault",
        "fault_reason",
        "seq_prev",
        # the simulator's study mode: the one current clamp left [A] (0.0 = the rig's limits hold)
        "study_lim",
        # simulate()'s sim.true_state: the plant's x_h, L, dL/dt and phi for the switch and laws (off: the estimate)
        "truth_on",
        "truth_x_h",
        "truth_l",
        "truth_l_dot",
        "truth_phi",
        # the calibrations the tick applies (3.1, 3.4, 3.8, the pots, the current monitor), as plain floats
        "pot_u0",
        "pot_k",
        "c2_u0",
        "c2_k",
        "lc_dt_gain",
        "lc_dt_u0",
        "lc_dt_preload",
        "lc_grf_gain",
        "lc_grf_u0",
        "im_u0",
        "im_k",
        "enc_m_per_count",
        "k_sea",
        "l_sea0",
        "sea_k_p",
        "sea_k_d",
        "pid_filter",  # the PID has its own force filter (ma_pid, controller.pid.force_window >= 1)
    )

    def __init__(
        self,
        testbed: TestBed,
        drivetrain: DriveTrain,
        calibration: Calibration,
        estimator: Estimator,
        controller: Controller,
        safety: Safety,
        dt: float,
        *,
        study_i_max: float = 0.0,
    ):
        """`study_i_max` > 0: the simulator's study mode (sim.actuator ideal_unlimited, its `Sim.study_clamp`):
        the command is clamped to it alone: no I²t budget, the PID limited only by it, no measured-current,
        cable-force, monitor or state-range fault (SafetyMonitor.lift_limits). 0.0 (the default): the rig's limits."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (study_i_max >= 0.0 and math.isfinite(study_i_max)):
            raise ValueError(
                f"study_i_max must be a finite current >= 0 [A] (0 = the rig's limits), got {study_i_max!r}"
            )
        self.study_lim = float(study_i_max)
        self.truth_on = False
        self.truth_x_h = self.truth_l = self.truth_l_dot = self.truth_phi = 0.0
        controller = validate_controller(controller, drivetrain)
        self.tb, self.drive, self.cal, self.est_p, self.safety_p, self.dt = (
            testbed,
            drivetrain,
            calibration,
            estimator,
            safety,
            dt,
        )
        self.max_period = safety.max_sample_age  # a longer measured period is integrated as this long
        self.g = testbed.g
        self.out = TickOutput()
        self.est = LegEstimator(testbed, calibration.imu, estimator, dt)
        self.ma_dt = K.MovingAverage(calibration.load_cell_dt.window)
        # the PID's own force filter (controller.pid.force_window >= 1; pid_filter), set by _configure
        self.ma_pid = K.MovingAverage(1)
        self.pid_filter = False
        self.sea = drivetrain.layout == "series_elastic"
        self.pot_u0, self.pot_k = calibration.pot.u_zero, calibration.pot.m_per_v
        self.c2_u0, self.c2_k = calibration.pot_c2.u_zero, calibration.pot_c2.m_per_v
        self.lc_dt_gain = K.load_cell_gain(calibration.load_cell_dt, testbed.g)
        self.lc_dt_u0, self.lc_dt_preload = calibration.load_cell_dt.u_zero, calibration.load_cell_dt.f_preload
        self.lc_grf_gain = K.load_cell_gain(calibration.load_cell_grf, testbed.g)
        self.lc_grf_u0 = calibration.load_cell_grf.u_zero
        self.im_u0, self.im_k = calibration.current_monitor.u_offset, calibration.current_monitor.a_per_v
        self.enc_m_per_count = K.m_per_count(calibration.encoder, drivetrain)
        self.k_sea, self.l_sea0 = drivetrain.k_sea, drivetrain.l_sea0
        self.monitor = SafetyMonitor(safety, calibration, self.sea)
        if self.study_lim:
            self.monitor.lift_limits()
        self._pending: Controller | None = None
        self.x_f_off = self.x_c2_off = self.f_dt_off = self.f_grf_off = self.x_bs_off = 0.0
        self.alpha_v = laws.lowpass_alpha(estimator.v_f_cutoff, dt)
        self.x_bs_prev = math.nan
        self.inv_rp_eta = laws.inv_rp_eta_c(drivetrain)  # (4.7)
        self.a_per_n = laws.amps_per_newton(drivetrain)  # (4.8)
        self.schedule = Schedule(controller, testbed.g)
        self.pid = ForcePid(controller.pid, drivetrain, dt, controller.pid.i_limit)
        self.thermal = ThermalBudget(controller.thermal, controller.i_max)
        self._configure(controller)
        self.active = False
        self.fault = FAULT_NONE
        self.fault_reason = ""
        self.seq_prev = -1
        self.out.i_limit = self.study_lim or self.thermal.limit

    @classmethod
    def from_config(cls, cfg, dt: float | None = None) -> ControlCore:
        """The core a root configuration describes (its sections read by name; dt default 1/loop.rate_hz),
        in the simulator's study mode when the config is (`cfg.sim.study_clamp`)."""
        study = getattr(getattr(cfg, "sim", None), "study_clamp", 0.0)
        return cls(
            cfg.testbed,
            cfg.drivetrain,
            cfg.calibration,
            cfg.estimator,
            cfg.controller,
            cfg.safety,
            1.0 / cfg.loop.rate_hz if dt is None else dt,
            study_i_max=study,
        )

    # ----------------------------------------------------------------- parameters
    def _configure(self, ctl: Controller) -> None:
        self.ctl = ctl
        self.vmc = laws.VmcConstants.of(self.tb, ctl)
        self.sea_k_p, self.sea_k_d = ctl.sea.k_p, ctl.sea.k_d
        self.sea_mode = ctl.mode == "sea_position"
        self.ff_on = ctl.mode == "vmc"
        self.pid_on = ctl.pid.enabled or ctl.mode == "pid_force"
        self.stall_limit = ctl.stall_limit
        window = ctl.pid.force_window
        if window and (not self.pid_filter or self.ma_pid.window != window):
            self.ma_pid = K.MovingAverage(window)  # starts empty: the mean of the samples seen since
        self.pid_filter = window > 0
        self.schedule.configure(ctl, self.g)
        self.pid.configure(
            ctl.pid, self.drive, self.dt, self.study_lim or (ctl.i_max if ctl.mode == "pid_force" else ctl.pid.i_limit)
        )
        self.thermal.configure(ctl.thermal, ctl.i_max)

    def set_controller(self, controller_params: Controller) -> None:
        """Validate new controller parameters now (ValueError if invalid); they take effect at the next tick
        boundary."""
        self._pending = validate_controller(controller_params, self.drive)

    def apply_pending(self) -> None:
        """Take the parameters `set_controller` validated, at this tick boundary (each tick does it first)."""
        if self._pending is not None:
            ctl, self._pending = self._pending, None
            self._configure(ctl)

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

    def tare(
        self,
        samples: Iterable,
        *,
        x_f: float = 0.0,
        f_dt: float = 0.0,
        f_grf: float | None = None,
        x_bs: float | None = None,
        gyro: bool = True,
    ) -> None:
        """Zero offsets from readings averaged at rest (replaces the manual pre-load adjustment, §3).

        samples: Sample-like objects taken at rest. Afterwards the foot pot reads `x_f`, the
        drive-train force reads `f_dt` (in the series-elastic layout: the spring force, via the
        second-carriage offset), the GRF cell reads `f_grf` (if given; usually it carries the
        leg's weight at rest), the screw carriage reads `x_bs` (if given), the gyro bias is the
        mean z rate (if `gyro`) and ψ starts at the mean accelerometer angle.
        """
        rows = list(samples)
        columns = {f: [getattr(s, f) for s in rows] for f in TARE_FIELDS}
        self.tare_columns(columns, x_f=x_f, f_dt=f_dt, f_grf=f_grf, x_bs=x_bs, gyro=gyro)

    def tare_columns(
        self,
        columns,
        *,
        x_f: float = 0.0,
        f_dt: float = 0.0,
        f_grf: float | None = None,
        x_bs: float | None = None,
        gyro: bool = True,
    ) -> None:
        """`tare` from the rest samples' readings by field (TARE_FIELDS: each a sequence, one value per sample)."""
        n = len(columns[TARE_FIELDS[0]])
        if not n:
            raise ValueError("tare needs at least one sample")
        means = [math.fsum(columns[f]) / n for f in TARE_FIELDS]
        if not all(math.isfinite(v) for v in means):
            raise ValueError(f"tare: non-finite readings (means {means})")
        u_pot, u_lc, u_grf, u_c2, enc, ax, ay, gz = means
        cal, g = self.cal, self.g
        self.x_f_off = K.pot_position(u_pot, cal.pot) - x_f
        if x_bs is not None:
            self.x_bs_off = K.x_bs_from_counts(enc, cal.encoder, self.drive) - x_bs
        if self.sea:
            x_bs_now = K.x_bs_from_counts(enc, cal.encoder, self.drive, self.x_bs_off)
            self.x_c2_off = K.pot_position(u_c2, cal.pot_c2) - (x_bs_now - self.drive.l_sea0 - f_dt / self.drive.k_sea)
        else:
            self.f_dt_off = K.f_dt(u_lc, cal.load_cell_dt, g) - f_dt
        self.ma_dt.reset()
        self.ma_pid.reset()
        if f_grf is not None:
            self.f_grf_off = K.f_grf(u_grf, cal.load_cell_grf, g) - f_grf
        if gyro:
            self.est.gyro_bias = gz * gyro_scale(cal.imu)
        a_s = accel_scale(cal.imu)
        self.est.set_attitude(math.atan2(ay * a_s, ax * a_s))

    def set_truth(self, x_h: float, length: float, l_dot: float, phi: float) -> None:
        """simulate()'s sim.true_state: the plant's x_h, L, dL/dt and phi at the instant of the next sample, for the
        switch and the laws in place of the estimate (from the first call on)."""
        core_set_truth(self, x_h, length, l_dot, phi)

    # ----------------------------------------------------------------- the tick
    def tick(self, s, period: float | None = None) -> TickOutput:
        """One loop period: calibrate, estimate, check, control (`core_tick`); returns the (reused) TickOutput.

        `period` is the measured time since the previous tick [s] (ros2_control's update period):
        the estimator, the schedule's timers, the PID, the I²t budget and (4.12) integrate it, so a
        late tick counts as long as it really was. None, a non-finite or a non-positive period means
        the nominal dt; one above `safety.max_sample_age` counts as that long.
        """
        self.apply_pending()
        o = self.out
        core_tick(
            self,
            self.est,
            self.ma_dt,
            self.ma_pid,
            self.monitor,
            self.schedule,
            self.pid,
            self.thermal,
            self.vmc,
            s,
            o,
            math.nan if period is None else period,
        )
        self.explain_latched(s)
        return o

    def explain_latched(self, s) -> None:
        """Put a fault latched on sample `s` (the last tick's) in words, once (fault path only); the output carries
        the reason."""
        if self.fault and not self.fault_reason:
            self.fault_reason = f"{FAULT_NAMES.get(self.fault, 'fault')}: {self._explain(self.fault, s)}"
        self.out.fault_reason = self.fault_reason

    def _explain(self, code: int, s) -> str:
        """The reason of the fault `core_tick` latched on sample `s`, from the state it left."""
        o = self.out
        if code in SAMPLE_FAULTS:
            return explain_sample(code, self.monitor, s)
        if code in STATE_FAULTS:
            return explain_state(code, self.monitor, o)
        if code == FAULT_ESTIMATE:
            return "no valid thigh-angle estimate while running"
        if code == FAULT_COMMAND:
            i = laws.clamp(o.i_ff + o.i_comp + o.i_pid, o.i_limit)
            return f"i = {i!r} (i_ff {o.i_ff!r}, i_comp {o.i_comp!r}, i_pid {o.i_pid!r})"
        if code == FAULT_STALL_LIMIT:
            return f"{self.schedule.stall_count} stalls (limit {self.stall_limit})"
        return f"fault code {code}"


# the readings a tare averages (ControlCore.tare)
TARE_FIELDS = ("u_pot", "u_lc_dt", "u_lc_grf", "u_pot_c2", "enc_m", "acc_x", "acc_y", "gyr_z")


# --------------------------------------------------------------------------- the tick, a function of the parts
@tick_function
def core_set_truth(core, x_h: float, length: float, l_dot: float, phi: float) -> None:
    """sim.true_state: the plant's x_h, L, dL/dt, phi for the next tick's switch and laws (ControlCore.set_truth)."""
    core.truth_on = True
    core.truth_x_h = x_h
    core.truth_l = length
    core.truth_l_dot = l_dot
    core.truth_phi = phi


@tick_function
def core_latch(core, pid, code: int) -> None:
    """Latch fault `code` (the first one stands; ControlCore puts it in words); the controller stops."""
    if not core.fault:
        core.fault = code
    core.active = False
    pid_reset(pid)


@tick_function
def core_tick(core, est, ma_dt, ma_pid, mon, sched, pid, th, vmc, s, o, period: float) -> None:
    """One loop period of the control core over its parts' states: calibrate (3.1, 3.4, 3.7, 3.8), check the
    sample, estimate, check the state, control ((4.1), (4.6)-(4.8), (4.15), (4.12), (4.22)), the I²t budget;
    writes TickOutput `o`. `period` [s]: the measured time since the last tick (NaN or <= 0: the nominal dt)."""
    dt = core.dt
    if period > 0.0:  # NaN fails both comparisons
        dt = period if period <= core.max_period else core.max_period
    seq = s.seq
    new = seq != core.seq_prev and seq >= 0
    core.seq_prev = seq
    o.seq = seq
    o.t_dev = s.t_dev
    active = core.active

    # --- safety on the raw sample (status, freshness, NaN, ADC ranges)
    code = check_sample(mon, s, active)

    # --- calibration (3.1, 3.4, 3.7, 3.8)
    o.x_f = x_f = K.linear_position(s.u_pot, core.pot_u0, core.pot_k, core.x_f_off)
    o.x_bs = x_bs = K.counts_position(s.enc_m, core.enc_m_per_count, core.x_bs_off)
    if new:
        xp = core.x_bs_prev
        if xp == xp:
            o.v_bs += core.alpha_v * ((x_bs - xp) / dt - o.v_bs)
        core.x_bs_prev = x_bs
    if core.sea:
        o.x_c2 = x_c2 = K.linear_position(s.u_pot_c2, core.c2_u0, core.c2_k, core.x_c2_off)
        o.f_dt = f_raw = laws.sea_force(x_bs, x_c2, core.k_sea, core.l_sea0)  # (4.20, 4.21)
    else:
        f_raw = K.load_cell_force(s.u_lc_dt, core.lc_dt_gain, core.lc_dt_u0, core.lc_dt_preload, core.f_dt_off)
        if not (-1e300 < f_raw < 1e300):
            o.f_dt = f_raw  # show the bad value instead of the stale mean (push drops it)
        else:
            o.f_dt = ma_push(ma_dt, f_raw) if new else ma_dt.mean  # (3.7)
    if not core.pid_filter:
        f_pid = o.f_dt  # the PID's feedback: the recorded F_dt
    elif not (-1e300 < f_raw < 1e300):
        f_pid = f_raw
    else:
        f_pid = ma_push(ma_pid, f_raw) if new else ma_pid.mean  # its own filter (controller.pid.force_window)
    o.f_grf = K.load_cell_force(s.u_lc_grf, core.lc_grf_gain, core.lc_grf_u0, 0.0, core.f_grf_off)
    o.i_meas = i_meas = K.monitor_current(s.u_imon, core.im_u0, core.im_k)

    # --- estimation
    if new:
        est_update(est, s.acc_x, s.acc_y, s.acc_z, s.gyr_z, x_f, dt)
    o.psi = est.psi
    o.psi_dot = est.psi_dot
    o.phi = phi = est.phi
    o.x_h = x_h = est.x_h
    o.l = length = est.l
    o.l_dot = est.l_dot
    o.v_f = est.v_f
    o.on_ground = est.on_ground
    o.at_knee_stop = est.at_knee_stop
    o.est_valid = valid = est.valid
    o.imu_spike = est.spike

    # --- safety on the state
    if code == FAULT_NONE:
        code = check_state(mon, o)
        if code == FAULT_NONE and active and not valid:
            code = FAULT_ESTIMATE
    if code:
        core_latch(core, pid, code)
        active = False

    # --- control
    lim = core.study_lim if core.study_lim else th.limit
    if active:
        l_dot = est.l_dot
        if core.truth_on:  # a study on the plant's true state (sim.true_state)
            x_h, length, l_dot, phi = core.truth_x_h, core.truth_l, core.truth_l_dot, core.truth_phi
        phase = schedule_step(sched, x_h, length, l_dot, dt)  # (4.1)
        k_v = sched.k_v
        tau = laws.torque_law(k_v, length, phi, vmc)  # (4.6)
        f_des = laws.force_from_torque(tau, core.inv_rp_eta)  # (4.7)
        f_dt = o.f_dt
        i_ff = 0.0
        i_pid = 0.0
        if core.sea_mode:
            # (4.22): drive the spring length to l_sea0 + F_des/k_sea with the screw nut
            err = laws.sea_deflection_des(f_des, core.k_sea, core.l_sea0) - laws.sea_deflection(x_bs, o.x_c2)
            i_pid = core.sea_k_p * err - core.sea_k_d * o.v_bs
        else:
            if core.ff_on:
                i_ff = laws.current_from_force(f_des, core.a_per_n)  # (4.8)
            if core.pid_on:
                if phase == PUSH:
                    i_pid = pid_step(pid, f_des - f_pid, dt)  # (4.15)
                elif pid.in_fall == IN_FALL_RUN:
                    pid_step(pid, f_des - f_pid, dt)  # its states run on, its output is switched off
                elif pid.in_fall == IN_FALL_RESET and not pid.fresh:
                    pid_reset(pid)  # off in FALL: the knee-stop impact would wind it up
        if phase == PUSH:  # (4.12), c_switch = 1 while the force is tracked
            o.f_err_int = laws.force_error_step(o.f_err_int, f_des, f_dt, dt)
        i_comp = sched.i_comp
        i = laws.clamp(i_ff + i_comp + i_pid, lim)  # |i| <= lim: i_max (Table 4.1), the I^2t or the study limit
        if not (-1e300 < i < 1e300):  # a NaN passes the clamp
            core_latch(core, pid, FAULT_COMMAND)
            i = 0.0
        o.phase = phase
        o.k_v = k_v
        o.delta_k = sched.delta_k
        o.tau = tau
        o.f_des = f_des
        o.i_ff = i_ff
        o.i_comp = i_comp
        o.i_pid = i_pid
        o.stall_count = sched.stall_count
        if sched.stalled and core.stall_limit and sched.stall_count >= core.stall_limit:
            core_latch(core, pid, FAULT_STALL_LIMIT)
            i = 0.0
    else:
        i = 0.0
        o.k_v = o.delta_k = o.tau = o.f_des = o.i_ff = o.i_comp = o.i_pid = 0.0
    o.i_cmd = i
    o.t_phase = sched.t_phase
    o.active = core.active

    # --- thermal budget: the larger of commanded and measured current
    i2 = i * i
    im2 = i_meas * i_meas
    if im2 > i2 and im2 < 1e300:
        i2 = im2
    thermal_step(th, i2, dt)
    o.i_limit = lim  # the limit that applied to this tick's command
    o.i2t = th.fraction
    o.fault = core.fault
