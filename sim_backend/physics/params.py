"""Typed parameter structs of the simulated test bed: contacts, friction, ESCON, sensor noise, numerics.

Only the simulator reads these; the machine itself (geometry, masses, drive-train) is in
`control.params`, shared with the controller. Values live in `hopperd/default_config.yaml`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta

from control.params import Params, flag, num


class Stribeck(Params, frozen=True):
    """Continuous Stribeck friction (3.30) at one place."""

    f_s: Annotated[float, num("[N] static (break-away) friction force", ge=0)]
    f_c: Annotated[float, num("[N] Coulomb friction force", ge=0)]
    f_v: Annotated[float, num("[N s/m] viscous friction coefficient", ge=0)]
    v_s: Annotated[float, num("[m/s] Stribeck velocity", gt=0)]
    delta: Annotated[float, num("[-] Stribeck exponent", gt=0, le=10)]


class Friction(Params, frozen=True):
    enabled: Annotated[bool, flag("bearing, drive-train and screw friction on (off: the frictionless model rung)")]
    tanh_gain: Annotated[float, num("[s/m] steepness of the sign smoothing tanh(gain v) in (3.30)", gt=0)]
    hip: Stribeck
    foot: Stribeck
    drivetrain: Stribeck
    screw: Stribeck
    screw_model: Annotated[
        Literal["stribeck", "brake"],
        Meta(
            description=(
                "ball screw: stribeck = (3.19)/(3.20), the friction angle drivetrain.rho_bs and the Stribeck friction "
                "screw (the drive-train study of Figs 3.12/3.13); brake = (3.21) as printed, no friction angle, only "
                "the backwards brake k_bsv (the thesis' model for hopping)"
            )
        ),
    ]
    efficiency: Annotated[
        Literal["power_flow", "direction"],
        Meta(
            description=(
                "which way the motor-to-carriage efficiency switches: power_flow = eta_T eta_fwd while the motor does "
                "positive work, 1/(eta_T eta_back) while the load back-drives it; direction = the thesis' (3.20), "
                "tan(alpha_bs +- rho_bs) by the direction of movement and eta_T a constant gain, so a symmetric "
                "current drifts the carriage (Direction dependent behavior, Figs 3.12/3.13)"
            )
        ),
    ]
    k_bsv: Annotated[float, num("[N] brake model (3.21) force scale", ge=0)]
    brake_tanh: Annotated[float, num("[s/m] brake model (3.21) tanh gain", gt=0)]
    brake_exp: Annotated[float, num("[s/m] brake model (3.21) exponential decay", ge=0)]


class Contacts(Params, frozen=True):
    ground_model: Annotated[
        Literal["cubic", "linear"], Meta(description="ground under the foot: nonlinear (3.27) or linear (3.26)")
    ]
    ground_height: Annotated[
        float, num("[m] ground height (can step during a run for perturbation experiments)", ge=-0.2, le=0.2)
    ]
    a_g: Annotated[float, num("[N/m^3] cubic ground stiffness (3.27)", gt=0)]
    b_g: Annotated[float, num("[s/m] cubic ground damping (3.27)", ge=0)]
    k_g: Annotated[float, num("[N/m] linear ground / hip-stop stiffness (3.26)", gt=0)]
    d_g: Annotated[float, num("[N s/m] linear ground / hip-stop damping (3.26)", ge=0)]
    k_ks: Annotated[float, num("[N/m] knee stop stiffness on the leg length", gt=0)]
    d_ks: Annotated[float, num("[N s/m] knee stop damping (only while extending into the stop)", ge=0)]
    knee_stop: Annotated[
        Literal["spring_damper", "damper"],
        Meta(
            description=(
                "knee stop: spring_damper = k_ks and d_ks on the leg length (the rig's stop is a cable); damper = the "
                "thesis' model: a one-sided rotational damper d_knee against the extension, no spring (3.2.4, m-file "
                "line 76)"
            )
        ),
    ]
    d_knee: Annotated[
        float, num("[N m s/rad] knee stop damping of the thesis' damper model (m-file d_knee = 100)", ge=0)
    ]
    k_stop: Annotated[float, num("[N/m] foot upper stop, fold limit and screw travel stops stiffness", gt=0)]
    d_stop: Annotated[float, num("[N s/m] foot upper stop, fold limit and screw travel stops damping", ge=0)]
    dampers: Annotated[bool, flag("contact dampers on (off: for energy-conservation checks)")]
    foot_clamp: Annotated[
        bool, flag("foot clamped to the ground (held-down experiments; the foot carriage does not move)")
    ]


class Escon(Params, frozen=True):
    tau_i: Annotated[float, num("[s] current-loop first-order lag time constant", gt=0, le=0.1)]
    ripple_a: Annotated[float, num("[A] injected current ripple amplitude (measured +-1 A, Fig. 5.4)", ge=0, le=20)]
    ripple_hz: Annotated[float, num("[Hz] injected current ripple frequency", gt=0, le=10000)]
    sag_fraction: Annotated[
        float, num("[-] injected supply sag: actual current = fraction x set value (1 = none)", ge=0, le=1)
    ]
    fault: Annotated[bool, flag("injected drive fault: output disabled, Ready low")]


class SensorNoise(Params, frozen=True):
    pot_v: Annotated[float, num("[V] potentiometer noise (1 sigma)", ge=0)]
    load_cell_v: Annotated[float, num("[V] load-cell amplifier output noise (1 sigma)", ge=0)]
    current_monitor_v: Annotated[float, num("[V] current monitor noise (1 sigma)", ge=0)]
    accel_g: Annotated[float, num("[g] accelerometer noise (1 sigma)", ge=0)]
    gyro_dps: Annotated[float, num("[deg/s] gyro noise (1 sigma)", ge=0)]
    gyro_bias_dps: Annotated[float, num("[deg/s] gyro bias", ge=-100, le=100)]
    spike_prob: Annotated[float, num("[-] probability per impact tick of an IMU spike sample", ge=0, le=1)]
    spike_g: Annotated[float, num("[g] accelerometer spike magnitude", ge=0)]
    spike_dps: Annotated[float, num("[deg/s] gyro spike magnitude", ge=0)]
    spike_ticks_max: Annotated[int, num("[samples] an impact spike lasts 1 to this many samples", ge=1, le=100)]


class SimSensors(Params, frozen=True):
    """Sensors only the simulator defines (the machine's calibrations are in `calibration`)."""

    encoder_cpr: Annotated[
        int, num("[counts/rev] motor encoder counts per motor revolution (500 CPT quadrature = 2000)", gt=0)
    ]
    pot_c2_u_zero: Annotated[
        float, num("[V] series-elastic layout: second-carriage pot voltage at x_c2 = 0", ge=-10, le=10)
    ]
    pot_c2_m_per_v: Annotated[float, num("[m/V] series-elastic layout: second-carriage pot slope", gt=0)]


class Device(Params, frozen=True):
    """The wall-clock simulated device (its own process, shared memory)."""

    link_timeout: Annotated[
        float, num("[s] the link backend reports link lost when the device heartbeat is older than this", gt=0, le=10)
    ]
    max_catch_up: Annotated[
        int, num("[ticks] a late device steps at most this many ticks at once, then resynchronises", ge=1, le=1000)
    ]
    start_timeout: Annotated[
        float, num("[s] how long start() waits for the device process to come up (numba cache load)", gt=0, le=600)
    ]


class Sim(Params, frozen=True):
    drivetrain: Annotated[
        Literal["full", "ideal_torque"],
        Meta(description="full: motor, screw, cable; ideal_torque: the commanded torque acts on the knee"),
    ]
    actuator: Annotated[
        Literal["escon", "ideal_unlimited"],
        Meta(
            description="escon: the ESCON 50/5 on the rig's supply (drivetrain.i_supply_max, u_supply) and every "
            "rig limit; ideal_unlimited: the study mode of the thesis' ideal-source studies: no supply "
            "current or voltage limit, the current monitor unclipped, and in the controller no I^2t "
            "budget, no PID clamp, no measured-current, cable-force, monitor or state-range fault; the one "
            "clamp left is sim.study_i_max. Simulator only: every hardware backend refuses it"
        ),
    ]
    study_i_max: Annotated[
        float,
        num(
            "[A] study mode only (sim.actuator ideal_unlimited): the one current limit left, the "
            "controller's command clamp (1e5 A: none in effect; the thesis' unlimited map needed up to "
            "470 A, a diverging PID asks for thousands; 10.5 A: the thesis' limited map)",
            gt=0,
            le=1e6,
        ),
    ]
    substep: Annotated[
        float, num("[s] fixed integration step of the leg and contacts (PHYSICS.md 2.6: 10-20 us)", gt=0, le=1e-3)
    ]
    integrator: Annotated[
        Literal["euler", "sync"],
        Meta(
            description="euler: semi-implicit Euler, velocity forces at the stored half-step velocity "
            "(first order; the 10 us reference); sync: the same with velocity forces at the "
            "synchronised velocity v + h/2 a (second order in them)"
        ),
    ]
    drivetrain_substeps: Annotated[
        int,
        num(
            "[-] leg steps per step of the drive-train carriage's own forces (friction, damping, "
            "travel stops; multi-rate r-RESPA, 5 x 20 us = 100 us; coupling forces and the ESCON "
            "lag stay at the leg step; 1 = single rate); must divide the substeps per tick",
            ge=1,
            le=50,
        ),
    ]
    seed: Annotated[int, num("[-] random seed for noise and spikes", ge=0)]
    cable_slack: Annotated[
        float,
        num(
            "[m] cable slack at reset: the carriage starts this far behind the point where the cable is taut (0: "
            "just taut; (3.24) as printed, with the carriage at 0 and the leg at rest, leaves r_p phi0/2 = 14.0 mm)",
            ge=0,
            le=0.05,
        ),
    ]
    true_state: Annotated[
        bool,
        flag(
            "study only (simulate(): hopperd sweep, hopperd reproduce; the daemon refuses it): the controller's switch "
            "and "
            "laws see the plant's true x_h, L, dL/dt and phi instead of its estimate, as the thesis' Simulink model "
            "had no "
            "estimator"
        ),
    ]
    clock: Annotated[
        Literal["lockstep", "wallclock"],
        Meta(
            description=(
                "lockstep: virtual time, the plant advances one control period per loop tick (in the RT process; host "
                "stalls delay the run, never the physics); wallclock: the plant in its own device process in real "
                "time, like hardware (HIL, loop benchmark)"
            )
        ),
    ]
    watchdog_timeout: Annotated[
        float, num("[s] simulated device disables the drive after this long without a command", gt=0, le=10)
    ]
    friction: Friction
    contacts: Contacts
    escon: Escon
    noise: SensorNoise
    sensors: SimSensors
    device: Device

    @property
    def study(self) -> bool:
        """True in the study mode (sim.actuator ideal_unlimited): the rig's limits are lifted."""
        return self.actuator == "ideal_unlimited"

    @property
    def study_clamp(self) -> float:
        """The controller's current clamp in the study mode [A]; 0.0 = not in it (the rig's limits hold).
        What `control.core.ControlCore(..., study_i_max=)` takes."""
        return self.study_i_max if self.study else 0.0
