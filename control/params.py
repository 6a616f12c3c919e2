"""Typed parameter structs of the test bed and the controller (the functional core's inputs).

These are the sections of the configuration that `control/` and `sim_backend/` both read:
machine geometry and masses, drive-train, sensor calibrations, estimator, controller and
safety limits. Values live in the shipped YAML (`hopperd/default_config.yaml`), never here;
each field documents its unit in brackets and its thesis source. Derived quantities are
properties so they are computed from one definition.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta


def num(
    doc: str, *, ge: float | None = None, gt: float | None = None, le: float | None = None, lt: float | None = None
) -> Meta:
    """A number field's unit/doc and allowed range (checked at load and on `set`): `x: Annotated[float, num(...)]`."""
    bounds: dict[str, Any] = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if v is not None}
    return Meta(description=doc, **bounds)


def flag(doc: str) -> Meta:
    """A flag's doc: `x: Annotated[bool, flag(...)]`."""
    return Meta(description=doc)


class Params(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Base of every config section: immutable, no unknown keys, keyword construction."""


# --------------------------------------------------------------------------- machine
class TestBed(Params, frozen=True):
    l1: Annotated[float, num("[m] segment length, thigh = shank (Table 3.1)", gt=0, le=2)]
    w1: Annotated[float, num("[m] segment width (Table 3.1)", gt=0, le=0.5)]
    h1: Annotated[float, num("[m] segment height (Table 3.1)", gt=0, le=0.5)]
    rho_al: Annotated[float, num("[kg/m^3] segment material density (aluminium)", gt=0, le=25000)]
    m1: Annotated[float, num("[kg] hip point mass", gt=0, le=100)]
    m3: Annotated[float, num("[kg] knee point mass", ge=0, le=100)]
    m4: Annotated[float, num("[kg] foot point mass", gt=0, le=100)]
    g: Annotated[float, num("[m/s^2] gravitational acceleration", gt=0, le=20)]
    phi_max: Annotated[float, num("[rad] knee stop angle (120 deg; pi = straight leg)", gt=0, lt=math.pi)]
    x_hs: Annotated[float, num("[m] hip stop height (rest position of the hip)", ge=0, le=1)]
    x_f_max: Annotated[float, num("[m] foot upper stop height", gt=0, le=1)]
    l_min: Annotated[float, num("[m] fold limit: shortest leg length", gt=0, le=1)]

    @property
    def m2(self) -> float:
        """Segment mass m2 = l1 w1 h1 rho [kg]."""
        return self.l1 * self.w1 * self.h1 * self.rho_al

    @property
    def theta_cm(self) -> float:
        """Segment inertia about its centre, m2 (l1^2 + w1^2)/12 [kg m^2]."""
        return self.m2 * (self.l1**2 + self.w1**2) / 12.0

    @property
    def l_max(self) -> float:
        """Leg length at the knee stop, 2 l1 sin(phi_max/2) [m]."""
        return 2.0 * self.l1 * math.sin(self.phi_max / 2.0)


class DriveTrain(Params, frozen=True):
    r_p: Annotated[float, num("[m] pulley radius on the shank (0.049 m is the planned upgrade)", gt=0, le=0.5)]
    eta_c: Annotated[float, num("[-] cable efficiency", gt=0, le=1)]
    k_c: Annotated[float, num("[N/m] cable stiffness A_c 0.75 E_steel / l_c (3.25)", gt=0)]
    k_m: Annotated[float, num("[N m/A] motor torque constant", gt=0, le=10)]
    r_m: Annotated[float, num("[ohm] winding resistance", gt=0, le=100)]
    l_m: Annotated[float, num("[H] winding inductance", gt=0, le=1)]
    k_e: Annotated[float, num("[V s/rad] back-EMF constant, 1/(700 rpm/V)", gt=0, le=10)]
    theta_m: Annotated[float, num("[kg m^2] rotor inertia", ge=0, le=1)]
    i_t: Annotated[float, num("[-] planetary gear ratio GP 42 C (91/6)", gt=0, le=1000)]
    eta_t: Annotated[float, num("[-] gear efficiency", gt=0, le=1)]
    theta_t: Annotated[
        float, num("[kg m^2] gear inertia (catalogue 15 g cm^2; the thesis' 15e-6 is a typo)", ge=0, le=1)
    ]
    p_bs: Annotated[float, num("[m] ball-screw lead", gt=0, le=1)]
    d_bs: Annotated[float, num("[m] ball-screw diameter", gt=0, le=1)]
    l_bs: Annotated[float, num("[m] ball-screw length", gt=0, le=5)]
    theta_bs: Annotated[float, num("[kg m^2] screw inertia, m_bs r^2 / 2 (Table 3.9 prints 5.3e-6)", ge=0, le=1)]
    alpha_bs: Annotated[float, num("[rad] screw lead angle", gt=0, lt=math.pi / 2)]
    rho_bs: Annotated[float, num("[rad] screw friction angle (1.2 x ideal 0.05)", ge=0, lt=math.pi / 2)]
    eta_bs: Annotated[float, num("[-] screw efficiency used by the feed-forward (Table 3.9)", gt=0, le=1)]
    d_m: Annotated[float, num("[N m s/rad] motor viscous damping (estimate)", ge=0)]
    u_supply: Annotated[float, num("[V] motor supply voltage", gt=0, le=60)]
    i_supply_max: Annotated[float, num("[A] supply current limit", gt=0, le=50)]
    carriage_length: Annotated[
        float, num("[m] cable carriage length: screw travel is [0, l_bs - carriage_length]", ge=0)
    ]
    layout: Annotated[
        Literal["load_cell", "series_elastic"],
        Meta(description="drive-train between the carriages: load cell, or series-elastic spring (thesis 4.3)"),
    ]
    k_sea: Annotated[float, num("[N/m] series-elastic spring rate between the two carriages (estimate)", gt=0)]
    l_sea0: Annotated[float, num("[m] series-elastic spring rest length (estimate)", ge=0, le=1)]
    m_sea: Annotated[
        float,
        num("[kg] mass of the second (cable-side) carriage in the series-elastic layout (estimate)", gt=0, le=100),
    ]

    @property
    def i_bs(self) -> float:
        """Ball-screw transmission 2 pi / p_bs [rad/m] (3.1)."""
        return 2.0 * math.pi / self.p_bs

    @property
    def m_dt(self) -> float:
        """Drive-train inertia reflected to the carriage, (theta_M + theta_T + theta_bs/i_T^2)(i_T i_bs)^2 [kg]."""
        return (self.theta_m + self.theta_t + self.theta_bs / self.i_t**2) * (self.i_t * self.i_bs) ** 2

    @property
    def eta_fwd(self) -> float:
        """Screw efficiency driving forward, tan a / tan(a + rho) (3.17)."""
        return math.tan(self.alpha_bs) / math.tan(self.alpha_bs + self.rho_bs)

    @property
    def eta_back(self) -> float:
        """Screw efficiency back-driven, tan(a - rho) / tan a (3.20)."""
        return math.tan(self.alpha_bs - self.rho_bs) / math.tan(self.alpha_bs)


# --------------------------------------------------------------------------- sensors
class Potentiometer(Params, frozen=True):
    u_zero: Annotated[float, num("[V] potentiometer voltage at x_f = 0 (before tare)", ge=-10, le=10)]
    m_per_v: Annotated[float, num("[m/V] potentiometer slope (foot travel per volt)", gt=0)]
    u_min: Annotated[float, num("[V] ADC input range, low end", ge=-10, le=10)]
    u_max: Annotated[float, num("[V] ADC input range, high end", ge=-10, le=10)]
    adc_bits: Annotated[int, num("[bit] ADC resolution", ge=8, le=24)]


# (3.4)/(3.8) read as the calibration fits they are (see `control.calibration.load_cell_gain`): the weights' fit
# U = p1 m + p2 [V, g] inverted, m = (U - p2)/p1 = (U - u_zero)/k_den * k_scale, with p1 = k_den/k_scale
U_ZERO_DOC = "[V] amplifier output at zero load: the fit's offset p2 in (3.4)/(3.8), m = (U - u_zero)/k_den k_scale"


class LoadCellDt(Params, frozen=True):
    u_zero: Annotated[float, num(U_ZERO_DOC.replace("(3.4)/(3.8)", "(3.4)"), ge=-10, le=10)]
    k_den: Annotated[float, num("[-] (3.4): the fit's slope p1 = k_den / k_scale [V/g]", gt=0)]
    k_scale: Annotated[float, num("[-] scale factor of (3.4) (p1 = k_den / k_scale)", gt=0)]
    f_preload: Annotated[float, num("[N] cable pre-load subtracted in (3.4)", ge=0, le=2000)]
    window: Annotated[int, num("[samples] moving-average window (3.7: N = 20 at 200 Hz)", ge=1, le=1000)]
    amp_gain: Annotated[float, num("[-] differential amplifier gain K (3.9)", gt=0)]
    u_sat: Annotated[
        float,
        num(
            "[V] the signal's saturation: at or above it the cell is at its input's end (the myRIO's MXP AI reads "
            "0-5 V, full code 4.9988 V; the Teensy front end 0-5 V) and the sample faults: the cable force is beyond "
            "what can be read",
            gt=0,
            le=10.5,
        ),
    ]


class LoadCellGrf(Params, frozen=True):
    u_zero: Annotated[float, num(U_ZERO_DOC.replace("(3.4)/(3.8)", "(3.8)"), ge=-10, le=10)]
    k_den: Annotated[float, num("[-] (3.8): the fit's slope p1 = k_den / k_scale [V/g]", gt=0)]
    k_scale: Annotated[float, num("[-] scale factor of (3.8) (p1 = k_den / k_scale)", gt=0)]
    amp_gain: Annotated[float, num("[-] differential amplifier gain K (3.9)", gt=0)]


class CurrentMonitor(Params, frozen=True):
    a_per_v: Annotated[float, num("[A/V] ESCON analog monitor scaling (set in ESCON Studio)", gt=0)]
    u_offset: Annotated[float, num("[V] monitor voltage at zero current", ge=-4, le=4)]
    u_min: Annotated[float, num("[V] monitor output range, low end", ge=-10, le=0)]
    u_max: Annotated[float, num("[V] monitor output range, high end", ge=0, le=10)]
    adc_bits: Annotated[int, num("[bit] ADC resolution", ge=8, le=24)]


class Imu(Params, frozen=True):
    accel_range_g: Annotated[Literal[2, 4, 8, 16], Meta(description="[g] MPU-6050 accelerometer full scale")]
    gyro_range_dps: Annotated[Literal[250, 500, 1000, 2000], Meta(description="[deg/s] MPU-6050 gyro full scale")]


class Encoder(Params, frozen=True):
    counts_per_rev: Annotated[
        int, num("[counts] motor encoder counts per motor revolution (x_bs = phi_M / (i_T i_bs), 3.1)", ge=1)
    ]


class Calibration(Params, frozen=True):
    pot: Potentiometer
    pot_c2: Potentiometer
    encoder: Encoder
    load_cell_dt: LoadCellDt
    load_cell_grf: LoadCellGrf
    current_monitor: CurrentMonitor
    imu: Imu


# --------------------------------------------------------------------------- estimator
class Estimator(Params, frozen=True):
    tau_fusion: Annotated[float, num("[s] complementary-filter time constant (gyro trusted below it)", gt=0, le=100)]
    bias_gain: Annotated[
        float,
        num(
            "[1/s^2] integral gain that learns the gyro bias from the accelerometer (Mahony-style; 0 = tare only)",
            ge=0,
            le=100,
        ),
    ]
    accel_gate: Annotated[float, num("[-] accelerometer used only while | |a|/g - 1 | is below this", gt=0, le=10)]
    spike_rate: Annotated[
        float,
        num(
            "[rad/s^2] gyro samples whose change from the last good one, per tick, exceeds this are impact spikes", gt=0
        ),
    ]
    spike_max: Annotated[
        int, num("[samples] a rate step that persists longer than this is real, not a spike", ge=1, le=100)
    ]
    spike_hold: Annotated[int, num("[samples] ticks the accelerometer stays gated after a spike", ge=0, le=1000)]
    accel_spike: Annotated[
        float, num("[-] |a|/g above this is an impact spike (gates the accelerometer for spike_hold)", gt=1, le=100)
    ]
    v_f_cutoff: Annotated[float, num("[Hz] foot-velocity derivative filter cut-off", gt=0, le=500)]
    contact_height: Annotated[float, num("[m] foot counts as on the ground below this height", ge=0, le=0.1)]
    knee_stop_margin: Annotated[float, num("[m] leg counts as at the knee stop within this of L_max", ge=0, le=0.1)]


# --------------------------------------------------------------------------- controller
class Pid(Params, frozen=True):
    enabled: Annotated[bool, flag("force PID overlay on F_des - F_dt (4.15), off in FALL")]
    model: Annotated[
        Literal["force", "current"],
        Meta(
            description="force: model I (4.15), the PID's sum is a force added to F_des and made a current by (4.8) "
            "(gains [-], [1/s], [s]); current: model II (4.18), the sum is a current itself (gains [A/N], "
            "[A/(N s)], [A s/N]); k_I for critical damping: (4.17) resp. (4.19)"
        ),
    ]
    k_p: Annotated[float, num("[-] proportional gain on the force error (model II: [A/N])", ge=0)]
    k_i: Annotated[float, num("[1/s] integral gain (model II: [A/(N s)])", ge=0)]
    k_d: Annotated[float, num("[s] derivative gain (model II: [A s/N])", ge=0)]
    i_limit: Annotated[float, num("[A] clamp of the PID current contribution", ge=0, le=50)]
    anti_windup: Annotated[
        bool,
        flag(
            "hold the integrator while the PID's output is clamped in the error's direction (conditional integration); "
            "off: it integrates on, as Simulink's PID block does by default (anti-windup method none)"
        ),
    ]
    in_fall: Annotated[
        Literal["reset", "run", "hold"],
        Meta(
            description="the PID in FALL, where its output is off: reset (integrator and derivative zeroed, it "
            "starts afresh at each PUSH), run (its states run on through FALL and only the output is switched, "
            "as a Simulink PID block whose output is multiplied by c_switch) or hold (its states held through FALL "
            "and resumed at PUSH, as a PID inside an enabled subsystem: its derivative then sees the step from the "
            "last PUSH's error at once)"
        ),
    ]
    d_cutoff: Annotated[
        float,
        num(
            "[Hz] low-pass corner of the derivative term (15.9 Hz = 100 rad/s: the filter coefficient N = 100 "
            "of Simulink's PID block, the thesis' set-up)",
            gt=0,
            le=500,
        ),
    ]
    force_window: Annotated[
        int,
        num(
            "[samples] the PID's own moving average of the drive-train force (1 = the raw force); 0 = the "
            "PID sees the recorded F_dt, the load-cell average of calibration.load_cell_dt.window (3.7)",
            ge=0,
            le=1000,
        ),
    ]


class Thermal(Params, frozen=True):
    i_cont: Annotated[float, num("[A] continuous current the drive may carry (ESCON 50/5: 5 A)", gt=0, le=50)]
    i_peak: Annotated[float, num("[A] peak current (ESCON 50/5: 15 A)", gt=0, le=100)]
    t_peak: Annotated[float, num("[s] time at i_peak that exhausts the I^2t budget from cold", gt=0, le=600)]
    derate_start: Annotated[
        float, num("[-] budget fraction used at which the current limit starts to fall towards i_cont", ge=0, lt=1)
    ]


class Sea(Params, frozen=True):
    k_p: Annotated[float, num("[A/m] series-elastic mode: carriage position gain on the deflection error (4.22)", ge=0)]
    k_d: Annotated[float, num("[A s/m] series-elastic mode: carriage velocity gain", ge=0)]


class Controller(Params, frozen=True):
    mode: Annotated[
        Literal["vmc", "pid_force", "sea_position"],
        Meta(description="vmc: feed-forward (4.6-4.8) + optional PID; pid_force: PID only (4.2); sea_position (4.3)"),
    ]
    schedule: Annotated[
        Literal["bang_bang_continuous", "bang_bang", "continuous", "constant", "kalveram"],
        Meta(description="stiffness schedule (4.1.1-4.1.3, 5.1.3)"),
    ]
    m: Annotated[float, num("[kg] template mass", gt=0, le=100)]
    l0: Annotated[float, num("[m] template rest length", gt=0, le=2)]
    x0: Annotated[float, num("[m] template start length (leg length at rest)", gt=0, le=2)]
    delta_w: Annotated[float, num("[J] energy injected per upward stroke (4.11)", ge=0, le=100)]
    k_const: Annotated[float, num("[N/m] stiffness of the constant schedule", ge=0)]
    x_h_plus: Annotated[float, num("[m] bang-bang: PUSH ends when x_h reaches this", gt=0, le=2)]
    x_h_minus: Annotated[float, num("[m] bang-bang: FALL ends when x_h drops to this", gt=0, le=2)]
    end_at_apex: Annotated[
        bool,
        flag(
            "bang-bang: PUSH also ends at the hip's apex, once the hip has risen and then dropped apex_drop below its "
            "highest point, if that comes before x_h+ (off: only x_h+ or the stall timeout end it)"
        ),
    ]
    apex_drop: Annotated[
        float,
        num(
            "[m] end_at_apex: how far below its highest point in the PUSH the hip must drop to count as past the apex "
            "(above the estimate's noise)",
            gt=0,
            le=0.1,
        ),
    ]
    i_m_plus: Annotated[float, num("[A] loss-compensation current in PUSH", ge=-50, le=50)]
    i_m_minus: Annotated[float, num("[A] loss-compensation current in FALL (back-drives the screw)", ge=-50, le=50)]
    i_max: Annotated[float, num("[A] current command clamp (Table 4.1)", gt=0, le=50)]
    stall_timeout: Annotated[
        float, num("[s] PUSH longer than this without reaching x_h+ releases to FALL", gt=0, le=600)
    ]
    stall_rest: Annotated[
        float, num("[s] after a stall, FALL lasts at least this long before PUSH may restart", ge=0, le=600)
    ]
    stall_limit: Annotated[int, num("[-] stalls in one run that raise a fault (0 = never)", ge=0)]
    pid: Pid
    thermal: Thermal
    sea: Sea


# --------------------------------------------------------------------------- procedures (control.procedures)
def controller_problems(ctl: Controller, drivetrain: DriveTrain | None = None) -> list[str]:
    """The relations between controller keys that no single range can express, one message per broken one (the
    configuration's checks and the control core's `set` both ask here)."""
    p = []
    for lo, hi, a, b in (
        ("x_h_minus", "x_h_plus", ctl.x_h_minus, ctl.x_h_plus),
        ("x0", "l0", ctl.x0, ctl.l0),
        ("thermal.i_cont", "thermal.i_peak", ctl.thermal.i_cont, ctl.thermal.i_peak),
    ):
        if not a < b:
            p.append(f"controller.{lo}: {a:g} must be below controller.{hi} ({b:g})")
    if drivetrain is not None and ctl.mode == "sea_position" and drivetrain.layout != "series_elastic":
        p.append("controller.mode: sea_position needs drivetrain.layout series_elastic")
    return p


class Homing(Params, frozen=True):
    tare_time: Annotated[float, num("[s] drive off, sensors averaged for the tare", gt=0, le=60)]
    slack_current: Annotated[float, num("[A] current that takes up the cable slack", ge=0, le=5)]
    slack_force: Annotated[float, num("[N] cable force that means the slack is taken up", gt=0, le=500)]
    timeout: Annotated[float, num("[s] homing faults if the slack is not taken up within this", gt=0, le=600)]


class Stopping(Params, frozen=True):
    ramp: Annotated[float, num("[A/s] rate at which the current ramps to zero", gt=0)]
    lower_current: Annotated[float, num("[A] current that back-drives the screw to let the leg down", ge=-5, le=0)]
    rest_height: Annotated[float, num("[m] the hip counts as down within this of its stop", gt=0, le=0.1)]
    rest_speed: Annotated[float, num("[m/s] stopping ends when the hip moves slower than this on its stop", gt=0, le=1)]
    timeout: Annotated[float, num("[s] stopping ends at the latest this long after the ramp", gt=0, le=600)]


class Experiment(Params, frozen=True):
    """Identification manoeuvres (control.experiments; `hopperd experiment NAME`)."""

    i_max: Annotated[
        float, num("[A] clamp of every manoeuvre current (the controller's clamp applies too)", gt=0, le=50)
    ]
    drop_lift_current: Annotated[float, num("[A] drop: the current that lifts the hip", gt=0, le=50)]
    drop_height: Annotated[float, num("[m] drop: the drive goes off when the hip is this high", gt=0, le=2)]
    drop_lift_timeout: Annotated[
        float, num("[s] drop: the manoeuvre fails if the hip is not that high within this long", gt=0, le=600)
    ]
    drop_off_time: Annotated[float, num("[s] drop: drive off this long (fall, landing, settling)", gt=0, le=60)]
    steps_current: Annotated[float, num("[A] current steps: the highest level", gt=0, le=50)]
    steps_n: Annotated[
        int, num("[-] current steps: levels k/n * steps_current for k = 1..n, each followed by zero", ge=1, le=100)
    ]
    steps_time: Annotated[
        float, num("[s] current steps: how long each level (and each zero between) is held", gt=0, le=60)
    ]
    push_speed: Annotated[float, num("[m/s] slow push: screw carriage speed, out then back", gt=0, le=1)]
    push_time: Annotated[float, num("[s] slow push: how long each direction lasts", gt=0, le=60)]
    push_kp: Annotated[float, num("[A s/m] slow push: proportional gain on the carriage speed error", ge=0)]
    push_ki: Annotated[float, num("[A/m] slow push: integral gain on the carriage speed error", ge=0)]


# --------------------------------------------------------------------------- safety
class Safety(Params, frozen=True):
    x_h_min: Annotated[float, num("[m] hip height plausible range, low end", ge=-1, le=2)]
    x_h_max: Annotated[float, num("[m] hip height plausible range, high end", ge=-1, le=2)]
    x_f_min: Annotated[float, num("[m] foot height plausible range, low end", ge=-1, le=2)]
    x_f_max: Annotated[float, num("[m] foot height plausible range, high end", ge=-1, le=2)]
    phi_min: Annotated[float, num("[rad] knee angle plausible range, low end", ge=0, le=math.pi)]
    phi_max: Annotated[float, num("[rad] knee angle plausible range, high end", ge=0, le=math.pi)]
    x_bs_min: Annotated[float, num("[m] cable carriage range, low end", ge=-1, le=5)]
    x_bs_max: Annotated[float, num("[m] cable carriage range, high end", ge=-1, le=5)]
    f_cable_max: Annotated[
        float,
        num(
            "[N] cable force limit: the thesis calls forces on the cable above 2500 N not bearable for the test bed "
            "(4.1.4, Fig. 4.13); its hopping model (3.21) reaches 1.2-1.5 kN at every lift-off, where the leg hits the "
            "knee stop and the carriage drives into the stretched cable (5.1.1)",
            gt=0,
        ),
    ]
    i_meas_max: Annotated[float, num("[A] measured current limit (ESCON monitor)", gt=0, le=100)]
    stale_ticks: Annotated[
        int, num("[ticks] same sample sequence number this many ticks in a row = stale sensor", ge=1)
    ]
    max_seq_gap: Annotated[int, num("[samples] a jump in the sample sequence bigger than this is a fault", ge=1)]
    max_sample_age: Annotated[
        float,
        num(
            "[s] largest device-time step between two samples the loop uses (bigger = implausible timestamp)",
            gt=0,
            le=10,
        ),
    ]
