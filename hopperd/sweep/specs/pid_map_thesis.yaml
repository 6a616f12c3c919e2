# The thesis' PID map (§4.2, Fig. 4.14) in the thesis' own conditions, as far as the simulator has them: its
# Simulink model measured the drive-train force ideally (no 20-sample average, eq. 3.7, for the PID nor for
# F_err,int: calibration.load_cell_dt.window 1, controller.pid.force_window 1), ran continuous-time (ODE23: here
# a 10 kHz controller), filtered the derivative with Simulink's N = 100 rad/s (the shipped d_cutoff), used the
# hopping screw model (3.21, the shipped one), had no estimator (sim.true_state: the switch and the laws see the
# plant's state) and modelled the knee stop as a one-sided rotational damper (d_knee = 100 N m s/rad, m-file
# line 76), and had no stall timeout (a push that falls short of x_h+ stands until the run ends). F_err,int (4.12) over k_P x k_D, k_I by model I (4.17), ΔW = 5 J, 3 s, on the unlimited actuator;
# the reference cell is the run without the PID.
name: pid_map_thesis
title: "F_err,int over k_P x k_D (k_I by 4.17), ΔW = 5 J, 3 s, unlimited actuator, the thesis' conditions"
duration: 3.0
seeds: same  # every cell sees the same sensor noise: the map shows the gains, not the noise
base:
  sim.actuator: ideal_unlimited
  controller.delta_w: 5.0
  controller.pid.enabled: true
  controller.pid.force_window: 1
  calibration.load_cell_dt.window: 1
  loop.rate_hz: 10000.0
  sim.friction.screw_model: brake  # (3.21), the thesis' model for hopping (the shipped one)
  sim.true_state: true  # no estimator in the thesis' model
  sim.contacts.knee_stop: damper  # the thesis' knee stop
  controller.stall_timeout: 600.0  # none in the thesis' model: a push that falls short stands
grid:
  controller.pid.k_p: {start: 0.1, stop: 1.9, step: 0.2}
  controller.pid.k_d: {start: 0.01, stop: 0.19, step: 0.02}
derived:
  controller.pid.k_i: k_i_critical_model1
reference:
  without PID: {controller.pid.enabled: false}
metrics: [f_err_int, hops, apex, clearance, i_peak, p_m_peak, p_m_mean, f_cable_peak, stalls, push_max]
plot:
  metric: f_err_int
  log: true
  labels: {controller.pid.k_p: "k_P [-]", controller.pid.k_d: "k_D [s]"}
