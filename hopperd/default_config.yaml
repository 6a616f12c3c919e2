# hopperd configuration (SI units). Every key is listed with its unit and meaning.
# A file you pass with --config only needs the keys it changes.

testbed:
  l1: 0.25  # [m] segment length, thigh = shank (Table 3.1)
  w1: 0.005  # [m] segment width (Table 3.1)
  h1: 0.04  # [m] segment height (Table 3.1)
  rho_al: 2700.0  # [kg/m^3] segment material density (aluminium)
  m1: 1.102  # [kg] hip point mass
  m3: 0.3  # [kg] knee point mass
  m4: 0.297  # [kg] foot point mass
  g: 9.81  # [m/s^2] gravitational acceleration
  phi_max: 2.0943951023931953  # [rad] knee stop angle (120 deg; pi = straight leg)
  x_hs: 0.2  # [m] hip stop height (rest position of the hip)
  x_f_max: 0.2  # [m] foot upper stop height
  l_min: 0.05  # [m] fold limit: shortest leg length

drivetrain:
  r_p: 0.034  # [m] pulley radius on the shank (0.049 m is the planned upgrade)
  eta_c: 0.9  # [-] cable efficiency
  k_c: 556650.0  # [N/m] cable stiffness A_c 0.75 E_steel / l_c (3.25)
  k_m: 0.0136  # [N m/A] motor torque constant
  r_m: 0.102  # [ohm] winding resistance
  l_m: 1.63e-05  # [H] winding inductance
  k_e: 0.013641852265019601  # [V s/rad] back-EMF constant, 1/(700 rpm/V)
  theta_m: 3.33e-06  # [kg m^2] rotor inertia
  i_t: 15.166666666666666  # [-] planetary gear ratio GP 42 C (91/6)
  eta_t: 0.81  # [-] gear efficiency
  theta_t: 1.5e-06  # [kg m^2] gear inertia (catalogue 15 g cm^2; the thesis' 15e-6 is a typo)
  p_bs: 0.02  # [m] ball-screw lead
  d_bs: 0.02  # [m] ball-screw diameter
  l_bs: 0.428  # [m] ball-screw length
  theta_bs: 5.3e-05  # [kg m^2] screw inertia, m_bs r^2 / 2 (Table 3.9 prints 5.3e-6)
  alpha_bs: 0.31  # [rad] screw lead angle
  rho_bs: 0.06  # [rad] screw friction angle (1.2 x ideal 0.05)
  eta_bs: 0.72  # [-] screw efficiency used by the feed-forward (Table 3.9)
  d_m: 5e-05  # [N m s/rad] motor viscous damping (estimate)
  u_supply: 24.0  # [V] motor supply voltage
  i_supply_max: 10.5  # [A] supply current limit
  carriage_length: 0.06  # [m] cable carriage length: screw travel is [0, l_bs - carriage_length]
  layout: "load_cell"  # drive-train between the carriages: load cell, or series-elastic spring (thesis 4.3)
  k_sea: 20000.0  # [N/m] series-elastic spring rate between the two carriages (estimate)
  l_sea0: 0.05  # [m] series-elastic spring rest length (estimate)
  m_sea: 0.2  # [kg] mass of the second (cable-side) carriage in the series-elastic layout (estimate)

calibration:
  pot:
    u_zero: 0.5  # [V] potentiometer voltage at x_f = 0 (before tare)
    m_per_v: 0.05  # [m/V] potentiometer slope (foot travel per volt)
    u_min: 0.0  # [V] ADC input range, low end
    u_max: 5.0  # [V] ADC input range, high end
    adc_bits: 12  # [bit] ADC resolution
  pot_c2:
    u_zero: 0.5  # [V] potentiometer voltage at x_f = 0 (before tare)
    m_per_v: 0.05  # [m/V] potentiometer slope (foot travel per volt)
    u_min: 0.0  # [V] ADC input range, low end
    u_max: 5.0  # [V] ADC input range, high end
    adc_bits: 12  # [bit] ADC resolution
  encoder:
    counts_per_rev: 2048  # [counts] motor encoder counts per motor revolution (x_bs = phi_M / (i_T i_bs), 3.1)
  load_cell_dt:
    u_zero: 0.0332223  # [V] amplifier output at zero load: the fit's offset p2 in (3.4), m = (U - u_zero)/k_den k_scale
    k_den: 2.56466  # [-] (3.4): the fit's slope p1 = k_den / k_scale [V/g]
    k_scale: 100000.0  # [-] scale factor of (3.4) (p1 = k_den / k_scale)
    f_preload: 200.0  # [N] cable pre-load subtracted in (3.4)
    window: 20  # [samples] moving-average window (3.7: N = 20 at 200 Hz)
    amp_gain: 100.0  # [-] differential amplifier gain K (3.9)
    u_sat: 4.99  # [V] the signal's saturation: at or above it the cell is at its input's end (the myRIO's MXP AI reads 0-5 V, full code 4.9988 V; the Teensy front end 0-5 V) and the sample faults: the cable force is beyond what can be read
  load_cell_grf:
    u_zero: 0.0215042  # [V] amplifier output at zero load: the fit's offset p2 in (3.8), m = (U - u_zero)/k_den k_scale
    k_den: 6.51085  # [-] (3.8): the fit's slope p1 = k_den / k_scale [V/g]
    k_scale: 100000.0  # [-] scale factor of (3.8) (p1 = k_den / k_scale)
    amp_gain: 100.0  # [-] differential amplifier gain K (3.9)
  current_monitor:
    a_per_v: 3.75  # [A/V] ESCON analog monitor scaling (set in ESCON Studio)
    u_offset: 0.0  # [V] monitor voltage at zero current
    u_min: -4.0  # [V] monitor output range, low end
    u_max: 4.0  # [V] monitor output range, high end
    adc_bits: 12  # [bit] ADC resolution
  imu:
    accel_range_g: 16  # [g] MPU-6050 accelerometer full scale
    gyro_range_dps: 2000  # [deg/s] MPU-6050 gyro full scale

estimator:
  tau_fusion: 0.5  # [s] complementary-filter time constant (gyro trusted below it)
  bias_gain: 1.0  # [1/s^2] integral gain that learns the gyro bias from the accelerometer (Mahony-style; 0 = tare only)
  accel_gate: 0.2  # [-] accelerometer used only while | |a|/g - 1 | is below this
  spike_rate: 4000.0  # [rad/s^2] gyro samples whose change from the last good one, per tick, exceeds this are impact spikes
  spike_max: 3  # [samples] a rate step that persists longer than this is real, not a spike
  spike_hold: 20  # [samples] ticks the accelerometer stays gated after a spike
  accel_spike: 4.0  # [-] |a|/g above this is an impact spike (gates the accelerometer for spike_hold)
  v_f_cutoff: 30.0  # [Hz] foot-velocity derivative filter cut-off
  contact_height: 0.002  # [m] foot counts as on the ground below this height
  knee_stop_margin: 0.003  # [m] leg counts as at the knee stop within this of L_max

controller:
  mode: "vmc"  # vmc: feed-forward (4.6-4.8) + optional PID; pid_force: PID only (4.2); sea_position (4.3)
  schedule: "bang_bang_continuous"  # stiffness schedule (4.1.1-4.1.3, 5.1.3)
  m: 1.0  # [kg] template mass
  l0: 0.5  # [m] template rest length
  x0: 0.2  # [m] template start length (leg length at rest)
  delta_w: 5.0  # [J] energy injected per upward stroke (4.11)
  k_const: 100.0  # [N/m] stiffness of the constant schedule
  x_h_plus: 0.45  # [m] bang-bang: PUSH ends when x_h reaches this
  x_h_minus: 0.22  # [m] bang-bang: FALL ends when x_h drops to this
  end_at_apex: false  # bang-bang: PUSH also ends at the hip's apex, once the hip has risen and then dropped apex_drop below its highest point, if that comes before x_h+ (off: only x_h+ or the stall timeout end it)
  apex_drop: 0.002  # [m] end_at_apex: how far below its highest point in the PUSH the hip must drop to count as past the apex (above the estimate's noise)
  i_m_plus: 1.0  # [A] loss-compensation current in PUSH
  i_m_minus: -2.5  # [A] loss-compensation current in FALL (back-drives the screw)
  i_max: 10.5  # [A] current command clamp (Table 4.1)
  stall_timeout: 2.0  # [s] PUSH longer than this without reaching x_h+ releases to FALL
  stall_rest: 0.5  # [s] after a stall, FALL lasts at least this long before PUSH may restart
  stall_limit: 0  # [-] stalls in one run that raise a fault (0 = never)
  pid:
    enabled: false  # force PID overlay on F_des - F_dt (4.15), off in FALL
    model: "force"  # force: model I (4.15), the PID's sum is a force added to F_des and made a current by (4.8) (gains [-], [1/s], [s]); current: model II (4.18), the sum is a current itself (gains [A/N], [A/(N s)], [A s/N]); k_I for critical damping: (4.17) resp. (4.19)
    k_p: 1.0  # [-] proportional gain on the force error (model II: [A/N])
    k_i: 33.333333333333336  # [1/s] integral gain (model II: [A/(N s)])
    k_d: 0.03  # [s] derivative gain (model II: [A s/N])
    i_limit: 3.0  # [A] clamp of the PID current contribution
    anti_windup: true  # hold the integrator while the PID's output is clamped in the error's direction (conditional integration); off: it integrates on, as Simulink's PID block does by default (anti-windup method none)
    in_fall: "reset"  # the PID in FALL, where its output is off: reset (integrator and derivative zeroed, it starts afresh at each PUSH), run (its states run on through FALL and only the output is switched, as a Simulink PID block whose output is multiplied by c_switch) or hold (its states held through FALL and resumed at PUSH, as a PID inside an enabled subsystem: its derivative then sees the step from the last PUSH's error at once)
    d_cutoff: 15.915494309189533  # [Hz] low-pass corner of the derivative term (15.9 Hz = 100 rad/s: the filter coefficient N = 100 of Simulink's PID block, the thesis' set-up)
    force_window: 0  # [samples] the PID's own moving average of the drive-train force (1 = the raw force); 0 = the PID sees the recorded F_dt, the load-cell average of calibration.load_cell_dt.window (3.7)
  thermal:
    i_cont: 5.0  # [A] continuous current the drive may carry (ESCON 50/5: 5 A)
    i_peak: 15.0  # [A] peak current (ESCON 50/5: 15 A)
    t_peak: 4.0  # [s] time at i_peak that exhausts the I^2t budget from cold
    derate_start: 0.7  # [-] budget fraction used at which the current limit starts to fall towards i_cont
  sea:
    k_p: 2000.0  # [A/m] series-elastic mode: carriage position gain on the deflection error (4.22)
    k_d: 20.0  # [A s/m] series-elastic mode: carriage velocity gain

safety:
  x_h_min: 0.15  # [m] hip height plausible range, low end
  x_h_max: 0.7  # [m] hip height plausible range, high end
  x_f_min: -0.03  # [m] foot height plausible range, low end
  x_f_max: 0.22  # [m] foot height plausible range, high end
  phi_min: 0.15  # [rad] knee angle plausible range, low end
  phi_max: 2.45  # [rad] knee angle plausible range, high end
  x_bs_min: -0.005  # [m] cable carriage range, low end
  x_bs_max: 0.375  # [m] cable carriage range, high end
  f_cable_max: 2500.0  # [N] cable force limit: the thesis calls forces on the cable above 2500 N not bearable for the test bed (4.1.4, Fig. 4.13); its hopping model (3.21) reaches 1.2-1.5 kN at every lift-off, where the leg hits the knee stop and the carriage drives into the stretched cable (5.1.1)
  i_meas_max: 12.5  # [A] measured current limit (ESCON monitor)
  stale_ticks: 5  # [ticks] same sample sequence number this many ticks in a row = stale sensor
  max_seq_gap: 10  # [samples] a jump in the sample sequence bigger than this is a fault
  max_sample_age: 0.02  # [s] largest device-time step between two samples the loop uses (bigger = implausible timestamp)

homing:
  tare_time: 0.5  # [s] drive off, sensors averaged for the tare
  slack_current: 0.5  # [A] current that takes up the cable slack
  slack_force: 5.0  # [N] cable force that means the slack is taken up
  timeout: 3.0  # [s] homing faults if the slack is not taken up within this

stopping:
  ramp: 20.0  # [A/s] rate at which the current ramps to zero
  lower_current: -1.5  # [A] current that back-drives the screw to let the leg down
  rest_height: 0.005  # [m] the hip counts as down within this of its stop
  rest_speed: 0.01  # [m/s] stopping ends when the hip moves slower than this on its stop
  timeout: 5.0  # [s] stopping ends at the latest this long after the ramp

experiment:
  i_max: 10.0  # [A] clamp of every manoeuvre current (the controller's clamp applies too)
  drop_lift_current: 10.0  # [A] drop: the current that lifts the hip
  drop_height: 0.35  # [m] drop: the drive goes off when the hip is this high
  drop_lift_timeout: 3.0  # [s] drop: the manoeuvre fails if the hip is not that high within this long
  drop_off_time: 1.5  # [s] drop: drive off this long (fall, landing, settling)
  steps_current: 7.0  # [A] current steps: the highest level
  steps_n: 7  # [-] current steps: levels k/n * steps_current for k = 1..n, each followed by zero
  steps_time: 0.3  # [s] current steps: how long each level (and each zero between) is held
  push_speed: 0.001  # [m/s] slow push: screw carriage speed, out then back
  push_time: 1.6  # [s] slow push: how long each direction lasts
  push_kp: 1000.0  # [A s/m] slow push: proportional gain on the carriage speed error
  push_ki: 50000.0  # [A/m] slow push: integral gain on the carriage speed error

loop:
  rate_hz: 1000.0  # [Hz] control loop rate
  rt_priority: 80  # [-] SCHED_FIFO priority of the RT loop in real time (0 = do not ask; in virtual time the loop never takes one)
  cpu: 1  # [-] CPU the RT loop is pinned to (-1 = no affinity)
  spin: 5e-05  # [s] busy-wait tail before each deadline (0 = sleep only)
  lock_memory: true  # mlockall the RT process when permitted
  overrun_budget: 10  # [ticks] overruns within overrun_window that raise FAULT
  overrun_window: 1.0  # [s] window over which overruns are counted
  heartbeat_timeout: 0.02  # [s] supervisor faults when the RT heartbeat is older than this
  pace: 1.0  # [-] virtual time only (sim.clock: lockstep): loop ticks per wall-clock period; 1 = real time, 4 = four times as fast (the physics is the same, only the wall clock between ticks shrinks)
  heartbeat_timeout_virtual: 1.0  # [s] the same in virtual time (sim.clock: lockstep), where a stalled host only delays the run: a loop that is alive but has not ticked for this long is hung
  ring_rows: 16384  # [rows] shared-memory tick ring size (the recorder may lag this many ticks)

hal:
  backend: "sim"  # hardware backend
  serial:
    port: "/dev/ttyACM0"  # serial device (or pyserial URL) of the DAQ bridge; "sim" = the emulated bridge on the simulated test bed
    baudrate: 2000000  # [baud] serial line rate
    watchdog_timeout: 0.005  # [s] bridge disables the drive after this long without a valid command
    loss_budget: 0.05  # [-] fraction of lost sample frames within loss_window that raises FAULT
    loss_window: 1.0  # [s] sliding window over which lost sample frames are counted
    link_timeout: 0.01  # [s] no valid frame for this long = link lost
    handshake_timeout: 0.5  # [s] open() gives up when the bridge has not answered HELLO within this
    setpoint: "pwm"  # how the bridge drives the ESCON set value
    setpoint_i_max: 10.5  # [A] current at the set-value end points (ESCON Studio scaling)
    analog_v_at_minus_imax: -10.0  # [V] set-value voltage for -i_max (ESCON Studio scaling)
    analog_v_at_plus_imax: 10.0  # [V] set-value voltage for +i_max
    pwm_duty_at_minus_imax: 0.1  # [-] PWM duty for -i_max (ESCON: duty range 0.1 - 0.9)
    pwm_duty_at_plus_imax: 0.9  # [-] PWM duty for +i_max (ESCON: duty range 0.1 - 0.9)
    pwm_hz: 1000.0  # [Hz] PWM set-value frequency (ESCON: 10 Hz - 5 kHz; accuracy typ. 0.5 % at 1 kHz, 2.5 % at 5 kHz)
    analog_v_min: -10.0  # [V] ESCON analog set-value input range, low end
    analog_v_max: 10.0  # [V] ESCON analog set-value input range, high end
    analog_bits: 12  # [bit] ESCON analog set-value input resolution
    ready_timeout: 0.02  # [s] enabled drive without Ready (or without the bridge's enable) this long = drive fault
    monitor_tolerance: 1.5  # [A] largest |monitor current - set value| that is not a mismatch (ripple +-1 A, Fig. 5.4)
    monitor_persistence: 0.02  # [s] a monitor mismatch lasting this long = drive fault
  canopen:
    interface: "socketcan"  # python-can interface (socketcan, pcan, ...; loopback: the simulated drive's bus)
    channel: "can0"  # python-can channel (can0, ...; loopback: GROUP:PORT)
    bitrate: 1000000  # [bit/s] CAN bit rate
    node_id: 1  # [-] CANopen node id of the EPOS4 drive
    heartbeat_period: 0.01  # [s] host heartbeat period (also the drive's producer time 0x1017)
    rated_torque: 0.0136  # [N m] drive's rated torque 0x6076 (target torque is per mille of it)
    host_node_id: 127  # [-] node id the host's heartbeat is sent under (the drive's 0x1016 watches it)
    consumer_time: 0.02  # [s] drive faults, latched (0x6007 = 1), when the host heartbeat is older than this (0x1016)
    link_timeout: 0.01  # [s] no TPDO from the drive for this long = link lost
    sdo_timeout: 0.1  # [s] wait for each SDO answer while configuring the drive at open
    increments_per_rev: 4096  # [inc] encoder increments per motor turn (0x6064 scale)
  replay:
    file: ""  # recording to replay (replay backend)

sim:
  drivetrain: "full"  # full: motor, screw, cable; ideal_torque: the commanded torque acts on the knee
  actuator: "escon"  # escon: the ESCON 50/5 on the rig's supply (drivetrain.i_supply_max, u_supply) and every rig limit; ideal_unlimited: the study mode of the thesis' ideal-source studies: no supply current or voltage limit, the current monitor unclipped, and in the controller no I^2t budget, no PID clamp, no measured-current, cable-force, monitor or state-range fault; the one clamp left is sim.study_i_max. Simulator only: every hardware backend refuses it
  study_i_max: 100000.0  # [A] study mode only (sim.actuator ideal_unlimited): the one current limit left, the controller's command clamp (1e5 A: none in effect; the thesis' unlimited map needed up to 470 A, a diverging PID asks for thousands; 10.5 A: the thesis' limited map)
  substep: 2e-05  # [s] fixed integration step of the leg and contacts (PHYSICS.md 2.6: 10-20 us)
  integrator: "sync"  # euler: semi-implicit Euler, velocity forces at the stored half-step velocity (first order; the 10 us reference); sync: the same with velocity forces at the synchronised velocity v + h/2 a (second order in them)
  drivetrain_substeps: 5  # [-] leg steps per step of the drive-train carriage's own forces (friction, damping, travel stops; multi-rate r-RESPA, 5 x 20 us = 100 us; coupling forces and the ESCON lag stay at the leg step; 1 = single rate); must divide the substeps per tick
  seed: 0  # [-] random seed for noise and spikes
  cable_slack: 0.0  # [m] cable slack at reset: the carriage starts this far behind the point where the cable is taut (0: just taut; (3.24) as printed, with the carriage at 0 and the leg at rest, leaves r_p phi0/2 = 14.0 mm)
  true_state: false  # study only (simulate(): hopperd sweep, hopperd reproduce; the daemon refuses it): the controller's switch and laws see the plant's true x_h, L, dL/dt and phi instead of its estimate, as the thesis' Simulink model had no estimator
  clock: "lockstep"  # lockstep: virtual time, the plant advances one control period per loop tick (in the RT process; host stalls delay the run, never the physics); wallclock: the plant in its own device process in real time, like hardware (HIL, loop benchmark)
  watchdog_timeout: 0.005  # [s] simulated device disables the drive after this long without a command
  friction:
    enabled: true  # bearing, drive-train and screw friction on (off: the frictionless model rung)
    tanh_gain: 800.0  # [s/m] steepness of the sign smoothing tanh(gain v) in (3.30)
    hip:
      f_s: 5.0  # [N] static (break-away) friction force
      f_c: 4.0  # [N] Coulomb friction force
      f_v: 5.0  # [N s/m] viscous friction coefficient
      v_s: 0.001  # [m/s] Stribeck velocity
      delta: 1.0  # [-] Stribeck exponent
    foot:
      f_s: 4.5  # [N] static (break-away) friction force
      f_c: 3.6  # [N] Coulomb friction force
      f_v: 5.0  # [N s/m] viscous friction coefficient
      v_s: 0.001  # [m/s] Stribeck velocity
      delta: 1.0  # [-] Stribeck exponent
    drivetrain:
      f_s: 5.0  # [N] static (break-away) friction force
      f_c: 4.0  # [N] Coulomb friction force
      f_v: 5.0  # [N s/m] viscous friction coefficient
      v_s: 0.001  # [m/s] Stribeck velocity
      delta: 1.0  # [-] Stribeck exponent
    screw:
      f_s: 290.0  # [N] static (break-away) friction force
      f_c: 29.0  # [N] Coulomb friction force
      f_v: 0.0  # [N s/m] viscous friction coefficient
      v_s: 0.003  # [m/s] Stribeck velocity
      delta: 1.0  # [-] Stribeck exponent
    screw_model: "brake"  # ball screw: stribeck = (3.19)/(3.20), the friction angle drivetrain.rho_bs and the Stribeck friction screw (the drive-train study of Figs 3.12/3.13); brake = (3.21) as printed, no friction angle, only the backwards brake k_bsv (the thesis' model for hopping)
    efficiency: "power_flow"  # which way the motor-to-carriage efficiency switches: power_flow = eta_T eta_fwd while the motor does positive work, 1/(eta_T eta_back) while the load back-drives it; direction = the thesis' (3.20), tan(alpha_bs +- rho_bs) by the direction of movement and eta_T a constant gain, so a symmetric current drifts the carriage (Direction dependent behavior, Figs 3.12/3.13)
    k_bsv: 10.0  # [N] brake model (3.21) force scale
    brake_tanh: 30.0  # [s/m] brake model (3.21) tanh gain
    brake_exp: 80.0  # [s/m] brake model (3.21) exponential decay
  contacts:
    ground_model: "cubic"  # ground under the foot: nonlinear (3.27) or linear (3.26)
    ground_height: 0.0  # [m] ground height (can step during a run for perturbation experiments)
    a_g: 250000000.0  # [N/m^3] cubic ground stiffness (3.27)
    b_g: 3.0  # [s/m] cubic ground damping (3.27)
    k_g: 1000000.0  # [N/m] linear ground / hip-stop stiffness (3.26)
    d_g: 100.0  # [N s/m] linear ground / hip-stop damping (3.26)
    k_ks: 200000.0  # [N/m] knee stop stiffness on the leg length
    d_ks: 300.0  # [N s/m] knee stop damping (only while extending into the stop)
    knee_stop: "spring_damper"  # knee stop: spring_damper = k_ks and d_ks on the leg length (the rig's stop is a cable); damper = the thesis' model: a one-sided rotational damper d_knee against the extension, no spring (3.2.4, m-file line 76)
    d_knee: 100.0  # [N m s/rad] knee stop damping of the thesis' damper model (m-file d_knee = 100)
    k_stop: 1000000.0  # [N/m] foot upper stop, fold limit and screw travel stops stiffness
    d_stop: 300.0  # [N s/m] foot upper stop, fold limit and screw travel stops damping
    dampers: true  # contact dampers on (off: for energy-conservation checks)
    foot_clamp: false  # foot clamped to the ground (held-down experiments; the foot carriage does not move)
  escon:
    tau_i: 0.0003  # [s] current-loop first-order lag time constant
    ripple_a: 0.0  # [A] injected current ripple amplitude (measured +-1 A, Fig. 5.4)
    ripple_hz: 50.0  # [Hz] injected current ripple frequency
    sag_fraction: 1.0  # [-] injected supply sag: actual current = fraction x set value (1 = none)
    fault: false  # injected drive fault: output disabled, Ready low
  noise:
    pot_v: 0.001  # [V] potentiometer noise (1 sigma)
    load_cell_v: 0.0005  # [V] load-cell amplifier output noise (1 sigma)
    current_monitor_v: 0.005  # [V] current monitor noise (1 sigma)
    accel_g: 0.01  # [g] accelerometer noise (1 sigma)
    gyro_dps: 0.1  # [deg/s] gyro noise (1 sigma)
    gyro_bias_dps: 0.5  # [deg/s] gyro bias
    spike_prob: 0.3  # [-] probability per impact tick of an IMU spike sample
    spike_g: 8.0  # [g] accelerometer spike magnitude
    spike_dps: 600.0  # [deg/s] gyro spike magnitude
    spike_ticks_max: 3  # [samples] an impact spike lasts 1 to this many samples
  sensors:
    encoder_cpr: 2000  # [counts/rev] motor encoder counts per motor revolution (500 CPT quadrature = 2000)
    pot_c2_u_zero: 0.5  # [V] series-elastic layout: second-carriage pot voltage at x_c2 = 0
    pot_c2_m_per_v: 0.1  # [m/V] series-elastic layout: second-carriage pot slope
  device:
    link_timeout: 0.01  # [s] the link backend reports link lost when the device heartbeat is older than this
    max_catch_up: 20  # [ticks] a late device steps at most this many ticks at once, then resynchronises
    start_timeout: 120.0  # [s] how long start() waits for the device process to come up (numba cache load)

recording:
  enabled: true  # record every run
  directory: "recordings"  # directory for .mcap files (relative = to the cwd)
  chunk_size: 262144  # [byte] MCAP chunk size (a crash loses at most about one chunk)
  compression: "zstd"  # MCAP chunk compression
  split_size: 1073741824  # [byte] start a new file after this many bytes
  split_duration: 3600.0  # [s] start a new file after this long
  pretrigger: 2.0  # [s] a new file starts with this much of what came before it
  note: ""  # operator note written into the recording metadata
  required: true  # home and start are refused while recording is enabled but cannot work (false: run unrecorded, with a warning)
  min_free_mb: 100.0  # [MB] free space kept on the recording disk: below it the open file is closed, indexed, and recording stops until there is room

api:
  socket_path: "/run/hopperd/hopperd.sock"  # control socket path (Unix domain)
  socket_group: ""  # group owning the socket (empty = the daemon's group)
  allowed_uids: []  # peer uids allowed besides the daemon's own and root
  allowed_gids: []  # peer gids allowed besides the socket group
  max_line: 65536  # [byte] longest request line accepted
  telemetry_hz: 50.0  # [Hz] telemetry subscription rate
  max_clients: 32  # [-] connections served at once; beyond it a connection gets one request, and only estop and status are served (the e-stop is never refused), anything else is refused with the reason
  idle_timeout: 300.0  # [s] a connection that sends no request for this long is closed (a subscription never idles)

foxglove:
  enabled: false  # serve the live channels to the Foxglove app over WebSocket (read-only; control stays on the Unix socket)
  host: "127.0.0.1"  # IP address the WebSocket server binds to (127.0.0.1 = this machine only; 0.0.0.0 = every interface)
  port: 8765  # [-] TCP port of the WebSocket server (0 = any free port, named in the start event and in status)
  state_hz: 200.0  # [Hz] /state message rate (decimated from the loop rate; loop.rate_hz = every tick)
  allow_from: []  # client addresses or networks (CIDR) the installed systemd unit lets reach the server besides localhost (IPAddressAllow=); only with a non-loopback host
  backlog: 1024  # [messages] per viewer: a viewer that falls this far behind loses its oldest messages, nobody else's
