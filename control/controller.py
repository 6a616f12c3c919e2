"""Controller state machines: stiffness schedule with PUSH/FALL phases and stall timeout (4.1), force PID (4.15), I²t
thermal budget.

Small state objects with `__slots__`, stepped once per tick with plain floats; no allocation.
"""

from __future__ import annotations

from control import laws
from control.params import Controller, DriveTrain, Pid, Thermal
from control.row import FALL, PUSH
from control.tick import tick_function

SCHMITT_SCHEDULES = ("bang_bang_continuous", "bang_bang", "kalveram")


class Schedule:
    """Stiffness schedule (4.1.1-4.1.3, 5.1.3): phase, k_v, Δk and the loss-compensation current.

    | schedule              | PUSH k_v              | FALL k_v | i_comp PUSH / FALL   |
    |-----------------------|-----------------------|----------|----------------------|
    | bang_bang_continuous  | k0 + Δk (L rising)    | 0        | i_M+ / i_M-          |
    | bang_bang             | k0                    | 0        | i_M+ / i_M-          |
    | kalveram (5.1.3)      | k0 + Δk (L rising)    | k0       | i_M+ / 0             |
    | continuous (4.1.2)    | k0 + Δk (L rising), no phases (always PUSH)  | 0    |
    | constant              | k_const, no phases (always PUSH)             | 0    |

    Schmitt trigger on the hip: PUSH -> FALL at x_h >= x_h+, FALL -> PUSH at x_h <= x_h-.
    A PUSH that lasts `stall_timeout` without reaching x_h+ releases to FALL, counts a stall
    and keeps FALL for at least `stall_rest`. With `end_at_apex`, a PUSH also ends at the hip's apex.
    """

    __slots__ = (
        "schmitt",
        "use_dk",
        "fall_k0",
        "constant",
        "k0",
        "k_const",
        "dk_gain",
        "x0",
        "x_plus",
        "x_minus",
        "i_plus",
        "i_minus",
        "timeout",
        "rest",
        "phase",
        "t_phase",
        "rest_left",
        "stall_count",
        "k_v",
        "delta_k",
        "i_comp",
        "stalled",
        "at_apex",
        "apex_drop",
        "x_low",
        "x_high",
    )

    def __init__(self, ctl: Controller, g: float):
        self.configure(ctl, g)
        self.start()

    def configure(self, ctl: Controller, g: float) -> None:
        """Take new parameters (between ticks); the phase and counters are kept."""
        sched = ctl.schedule
        self.schmitt = sched in SCHMITT_SCHEDULES
        self.use_dk = sched in ("bang_bang_continuous", "kalveram", "continuous")
        self.fall_k0 = sched == "kalveram"
        self.constant = sched == "constant"
        self.k0 = laws.k0(ctl, g)  # (4.10)
        self.k_const = ctl.k_const
        self.dk_gain = laws.delta_k_gain(ctl)  # (4.11)
        self.x0 = ctl.x0
        self.x_plus = ctl.x_h_plus
        self.x_minus = ctl.x_h_minus
        self.i_plus = ctl.i_m_plus if self.schmitt else 0.0
        self.i_minus = 0.0 if (self.fall_k0 or not self.schmitt) else ctl.i_m_minus
        self.timeout = ctl.stall_timeout
        self.rest = ctl.stall_rest
        self.at_apex = ctl.end_at_apex
        self.apex_drop = ctl.apex_drop

    def start(self) -> None:
        """A run begins in PUSH from rest, with no stalls counted."""
        self.phase = PUSH
        self.t_phase = 0.0
        self.rest_left = 0.0
        self.stall_count = 0
        self.k_v = self.delta_k = self.i_comp = 0.0
        self.stalled = False
        self.x_low = self.x_high = float("nan")  # end_at_apex: the PUSH's lowest hip, then its highest

    def step(self, x_h: float, length: float, l_dot: float, dt: float) -> int:
        """Advance one tick; sets phase, k_v, delta_k, i_comp. Returns the phase (`schedule_step`)."""
        return schedule_step(self, x_h, length, l_dot, dt)


# controller.pid.in_fall as the core's tick compares it: reset, run (states on, output off: a PID block times
# c_switch), hold (states held: a PID in an enabled subsystem)
IN_FALL = ("reset", "run", "hold")
IN_FALL_RESET, IN_FALL_RUN, IN_FALL_HOLD = range(3)


class ForcePid:
    """PID on the force error F_err = F_des - F_dt (4.14), output as a current.

    Model I (4.15, `pid.model` "force"): the gains act on force (k_P [-], k_I [1/s], k_D [s]); the
    sum is a force correction turned into current with 1/(i_bs i_T eta_bs eta_T k_M) (4.8).
    Model II (4.18, "current"): the sum is the current itself (gains in A/N). Either is clamped to ±limit. The
    integrator
    stops while the output is saturated in the error's direction (anti-windup; `pid.anti_windup` off: it runs on); the
    derivative is low-pass filtered. In FALL its output is off and its states reset (the knee-stop impact would wind
    it up), run on or held (`pid.in_fall`, the two ways a Simulink model switches a PID: see IN_FALL).
    The force it is fed back is filtered by the caller (`controller.pid.force_window`, see control.core).
    """

    __slots__ = (
        "k_p",
        "k_i",
        "k_d",
        "a_per_n",
        "limit",
        "hold",
        "in_fall",
        "beta",
        "integ",
        "e_prev",
        "d_f",
        "fresh",
        "i_out",
    )

    def __init__(self, pid: Pid, drive: DriveTrain, dt: float, limit: float):
        self.configure(pid, drive, dt, limit)
        self.reset()

    def configure(self, pid: Pid, drive: DriveTrain, dt: float, limit: float) -> None:
        self.k_p, self.k_i, self.k_d = pid.k_p, pid.k_i, pid.k_d
        # model I: force correction -> current (4.8); model II: the sum is a current already (4.18)
        self.a_per_n = laws.amps_per_newton(drive) if pid.model == "force" else 1.0
        self.limit = limit
        self.hold = pid.anti_windup
        self.in_fall = IN_FALL.index(pid.in_fall)
        self.beta = laws.lowpass_alpha(pid.d_cutoff, dt)  # the derivative's low-pass

    def reset(self) -> None:
        pid_reset(self)

    def step(self, f_err: float, dt: float) -> float:
        """One tick; returns the PID current [A] (`pid_step`)."""
        return pid_step(self, f_err, dt)


class ThermalBudget:
    """I²t budget of the drive: used = ∫ (i² - i_cont²) dt, floored at 0, capacity (i_peak² - i_cont²) t_peak.

    The current limit is min(i_max, i_peak) while the used fraction is below `derate_start`
    and falls linearly to i_cont when the budget is exhausted — at i_cont the budget stops
    growing, so a drive held against the knee stop settles at its continuous rating.
    """

    __slots__ = ("i_cont2", "cap", "ds", "lim_cold", "i_cont", "used", "fraction", "limit")
    fraction: float  # of the budget used (thermal_derate)
    limit: float  # [A] the derated current limit (thermal_derate)

    def __init__(self, th: Thermal, i_max: float):
        self.used = 0.0
        self.configure(th, i_max)

    def configure(self, th: Thermal, i_max: float) -> None:
        self.i_cont = min(th.i_cont, i_max)
        self.i_cont2 = th.i_cont * th.i_cont
        self.cap = (th.i_peak * th.i_peak - self.i_cont2) * th.t_peak
        self.ds = th.derate_start
        self.lim_cold = min(i_max, th.i_peak)
        self._derate()

    def reset(self) -> None:
        """Cold drive (e.g. after a long pause the supervisor knows of)."""
        self.used = 0.0
        self._derate()

    def _derate(self) -> None:
        thermal_derate(self)

    def step(self, i_sq: float, dt: float) -> float:
        """Integrate one tick of current² [A²]; returns the derated limit [A] for the next tick (`thermal_step`)."""
        return thermal_step(self, i_sq, dt)


# --------------------------------------------------------------------------- the per-tick steps
# Functions of the state object: CPython runs them on the classes above (their methods call them), and numba compiles
# the same source over a record with the same field names (sim_backend.physics.control_kernel).
@tick_function
def schedule_step(sc, x_h: float, length: float, l_dot: float, dt: float) -> int:
    """Advance one tick; sets phase, k_v, delta_k, i_comp. Returns the phase."""
    sc.stalled = False
    if sc.schmitt:
        phase = sc.phase
        t = sc.t_phase + dt
        if phase == PUSH:
            if x_h >= sc.x_plus or (sc.at_apex and schedule_past_apex(sc, x_h)):
                phase = FALL
                t = 0.0
            elif t >= sc.timeout:
                phase = FALL
                t = 0.0
                sc.stall_count += 1
                sc.stalled = True
                sc.rest_left = sc.rest
        else:
            rest = sc.rest_left
            if rest > 0.0:
                rest -= dt
                sc.rest_left = rest if rest > 0.0 else 0.0
            if x_h <= sc.x_minus and sc.rest_left <= 0.0:
                phase = PUSH
                t = 0.0
                sc.x_low = sc.x_high = x_h
        sc.phase = phase
        sc.t_phase = t
    else:
        phase = PUSH
        sc.t_phase += dt
    if sc.constant:
        sc.k_v = sc.k_const
        sc.delta_k = 0.0
        sc.i_comp = 0.0
        return phase
    if phase == PUSH:
        # energy injection on the upward stroke only (4.11)
        dk = laws.delta_k(length, sc.x0, sc.dk_gain) if sc.use_dk and l_dot > 0.0 else 0.0
        sc.delta_k = dk
        sc.k_v = sc.k0 + dk
        sc.i_comp = sc.i_plus
    else:
        sc.delta_k = 0.0
        sc.k_v = sc.k0 if sc.fall_k0 else 0.0
        sc.i_comp = sc.i_minus
    return phase


@tick_function
def schedule_past_apex(sc, x_h: float) -> bool:
    """end_at_apex: the hip came up from the PUSH's lowest point by more than apex_drop and has now dropped
    apex_drop below the highest point since (NaN bounds at a run's first PUSH: set by the first tick)."""
    lo, hi = sc.x_low, sc.x_high
    if not x_h >= lo:  # also the first tick of a run (NaN)
        sc.x_low = sc.x_high = x_h
        return False
    if x_h > hi:
        sc.x_high = x_h
        return False
    return hi - lo > sc.apex_drop and hi - x_h > sc.apex_drop


@tick_function
def pid_reset(pid) -> None:
    """Integrator, derivative and output zeroed; the next step has no derivative."""
    pid.integ = 0.0
    pid.e_prev = 0.0
    pid.d_f = 0.0
    pid.fresh = True
    pid.i_out = 0.0


@tick_function
def pid_step(pid, f_err: float, dt: float) -> float:
    """One tick; returns the PID current [A]."""
    if pid.fresh:
        pid.fresh = False
        d = 0.0
    else:
        d = pid.d_f + pid.beta * ((f_err - pid.e_prev) / dt - pid.d_f)
    pid.d_f = d
    pid.e_prev = f_err
    integ = pid.integ + f_err * dt
    a = pid.a_per_n
    i = a * (pid.k_p * f_err + pid.k_i * integ + pid.k_d * d)
    lim = pid.limit
    if i > lim:
        if f_err > 0.0 and pid.hold:
            integ = pid.integ  # hold: would wind further up
            i = a * (pid.k_p * f_err + pid.k_i * integ + pid.k_d * d)
        if i > lim:
            i = lim
    elif i < -lim:
        if f_err < 0.0 and pid.hold:
            integ = pid.integ
            i = a * (pid.k_p * f_err + pid.k_i * integ + pid.k_d * d)
        if i < -lim:
            i = -lim
    pid.integ = integ
    pid.i_out = i
    return i


@tick_function
def thermal_derate(th) -> None:
    """The used fraction and the derated limit from the budget used."""
    frac = th.used / th.cap
    if frac > 1.0:
        frac = 1.0
    th.fraction = frac
    lim = th.lim_cold
    if frac > th.ds:
        lim -= (lim - th.i_cont) * (frac - th.ds) / (1.0 - th.ds)
    th.limit = lim


@tick_function
def thermal_step(th, i_sq: float, dt: float) -> float:
    """Integrate one tick of current² [A²]; returns the derated limit [A] for the next tick."""
    used = th.used + (i_sq - th.i_cont2) * dt
    cap = th.cap
    if used < 0.0:
        used = 0.0
    elif used > cap:
        used = cap
    th.used = used
    thermal_derate(th)
    return th.limit
